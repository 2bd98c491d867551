# A benchmark experiment (docs/identification.md, "Cheaper exploration"): explore-base20.yaml
# (ours.yaml on held-out states, seed 4242) with 20 exploration steps, each uniform draw held 5
# steps.
# Run: simbridge sweep benchmarks/experiments/explore-hold5.yaml --out runs/explore-hold5
extends: explore-base20.yaml
name: explore-hold5
description: "explore-base20.yaml with 20 exploration steps, each uniform draw held 5 steps"
pilot:
  exploration:
    steps: 20
    hold_steps: 5
