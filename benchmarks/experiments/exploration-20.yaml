# A benchmark experiment (docs/identification.md, "Exploration buys detection"): ours.yaml
# with exploration.steps 20 (the companion's default and the paper's: 20 random steps in the
# actuator box).  30 initial states of their own (seed 777), partial observation with the KF,
# K, T and TFDE.  Run: simbridge sweep benchmarks/experiments/exploration-20.yaml --out runs/x20
extends: ../../config/experiments/ours.yaml
name: exploration-20
description: "ours.yaml with 20 exploration steps: what a longer random start buys the field's detection, and costs"
seed: 777
episodes: 30
observations: [[partial, kf]]
models: [K, T, TFDE]
pilot:
  exploration:
    steps: 20
    orbit_steps: 0       # uniform steps only (the companion's default adds a 60-step orbit)
