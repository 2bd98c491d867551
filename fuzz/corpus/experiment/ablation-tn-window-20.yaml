# Ablation (docs/results.md): paper.yaml with ONE change: T/N cells only, least squares on the last 20 samples
# 30 initial states; the seeds are paper.yaml's, so these episodes pair with its first 30.
extends: paper.yaml
name: ablation-tn-window-20
description: "paper.yaml with one change: T/N cells only, least squares on the last 20 samples"
episodes: 30
disturbances: [swirl, hcurrent, constant]
observations: [[total, none]]
pilot:
  identification:
    window: 20
    min_samples: 10
