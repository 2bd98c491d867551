# Ablation (docs/results.md): paper.yaml with ONE change: T/N cells only, 6 exploration steps and the first estimate after 6 samples
# 30 initial states; the seeds are paper.yaml's, so these episodes pair with its first 30.
extends: paper.yaml
name: ablation-tn-exploration-6
description: "paper.yaml with one change: T/N cells only, 6 exploration steps and the first estimate after 6 samples"
episodes: 30
disturbances: [swirl, hcurrent, constant]
observations: [[total, none]]
pilot:
  exploration:
    steps: 6
  identification:
    min_samples: 6
