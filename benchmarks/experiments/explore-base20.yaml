# A benchmark experiment (docs/identification.md, "Cheaper exploration"): ours.yaml with the
# default exploration (20 uniform random steps) on held-out initial states (seed 4242, not the 0
# of the paper's grid nor the 777 of exploration-*.yaml), partial observation with the KF (add
# [partial, none] with the final candidates), K, T and TFDE: the baseline of explore-*.yaml.
# Run: simbridge sweep benchmarks/experiments/explore-base20.yaml --out runs/e20
extends: ../../config/experiments/ours.yaml
name: explore-base20
description: "ours.yaml, 20 uniform exploration steps (the default), held-out states (seed 4242)"
seed: 4242
episodes: 40
observations: [[partial, kf]]
models: [K, T, TFDE]
pilot:
  exploration:
    steps: 20
    orbit_steps: 0       # uniform steps only (the companion's default adds a 60-step orbit)
