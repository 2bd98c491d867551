# A benchmark experiment (docs/identification.md, "Cheaper exploration"): explore-base20.yaml
# (ours.yaml on held-out states, seed 4242) with 15 uniform steps, then for 65 steps the MPC
# chases the point 45 degrees ahead of the vehicle's bearing on the 2 m circle round the goal.
# Run: simbridge sweep benchmarks/experiments/explore-s15-lead65-r2.yaml --out runs/explore-s15-lead65-r2
extends: explore-base20.yaml
name: explore-s15-lead65-r2
description: "explore-base20.yaml with 15 uniform steps, then for 65 steps the MPC chases the point 45 degrees ahead of the vehicle's bearing on the 2 m circle round the goal"
pilot:
  exploration:
    steps: 15
    orbit_steps: 65
    orbit_radius_m: 2.0
    orbit_lead_deg: 45.0
