# A benchmark experiment (docs/identification.md, "Cheaper exploration"): explore-base20.yaml
# (ours.yaml on held-out states, seed 4242) with 40 uniform exploration steps.
# Run: simbridge sweep benchmarks/experiments/explore-uniform40.yaml --out runs/explore-uniform40
extends: explore-base20.yaml
name: explore-uniform40
description: "explore-base20.yaml with 40 uniform exploration steps"
pilot:
  exploration:
    steps: 40
