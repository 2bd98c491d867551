# A benchmark experiment: the companion's defaults (ours.yaml = config/companion.yaml's pipeline,
# the default exploration with its orbit round the goal) on initial states of a seed no
# exploration screen or confirmation used (6161), partial observation with and without the KF,
# K, T and TFDE: issue 8's detection and T/K checks on main.
# Run: simbridge sweep benchmarks/experiments/defaults-heldout.yaml --out runs/defaults-heldout
extends: ../../config/experiments/ours.yaml
name: defaults-heldout
description: "the companion's defaults on held-out states (seed 6161), P/N and P/KF, K/T/TFDE"
seed: 6161
episodes: 20
observations: [[partial, none], [partial, kf]]
models: [K, T, TFDE]
