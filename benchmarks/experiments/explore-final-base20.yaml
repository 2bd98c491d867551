# A benchmark experiment (docs/identification.md, "Cheaper exploration"): the baseline of the
# final comparison, explore-base20.yaml (20 uniform exploration steps, the default) on 40 initial
# states per field of a seed no screening run used (5151; the explore-*.yaml screens used 4242),
# partial observation with and without the KF.
# Run: simbridge sweep benchmarks/experiments/explore-final-base20.yaml --out runs/final-base20
extends: explore-base20.yaml
name: explore-final-base20
description: "20 uniform exploration steps (the default), 40 held-out states (seed 5151), P/N and P/KF"
seed: 5151
episodes: 40
observations: [[partial, none], [partial, kf]]
