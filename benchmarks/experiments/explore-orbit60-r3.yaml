# A benchmark experiment (docs/identification.md, "Cheaper exploration"): explore-base20.yaml
# (ours.yaml on held-out states, seed 4242) with 20 uniform steps, then for 60 steps the MPC
# tracks a point circling the goal at 3 m, one turn in 10 s.
# Run: simbridge sweep benchmarks/experiments/explore-orbit60-r3.yaml --out runs/explore-orbit60-r3
extends: explore-base20.yaml
name: explore-orbit60-r3
description: "explore-base20.yaml with 20 uniform steps, then for 60 steps the MPC tracks a point circling the goal at 3 m, one turn in 10 s"
pilot:
  exploration:
    steps: 20
    orbit_steps: 60
    orbit_radius_m: 3.0
    orbit_period_s: 10.0
