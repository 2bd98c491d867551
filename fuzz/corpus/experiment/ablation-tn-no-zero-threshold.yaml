# Ablation (docs/results.md): paper.yaml with ONE change: T/N cells only, no zeroing of small entries of the estimates
# 30 initial states; the seeds are paper.yaml's, so these episodes pair with its first 30.
extends: paper.yaml
name: ablation-tn-no-zero-threshold
description: "paper.yaml with one change: T/N cells only, no zeroing of small entries of the estimates"
episodes: 30
disturbances: [swirl, hcurrent, constant]
observations: [[total, none]]
pilot:
  identification:
    zero_threshold: 0.0
