# A benchmark experiment (docs/identification.md, "Cheaper exploration"): explore-base20.yaml
# (ours.yaml on held-out states, seed 4242) with 20 uniform steps, then 20 MPC steps plus a dither
# of half the actuator box.
# Run: simbridge sweep benchmarks/experiments/explore-dither20.yaml --out runs/explore-dither20
extends: explore-base20.yaml
name: explore-dither20
description: "explore-base20.yaml with 20 uniform steps, then 20 MPC steps plus a dither of half the actuator box"
pilot:
  exploration:
    steps: 20
    dither_steps: 20
    dither_amplitude: 0.5
