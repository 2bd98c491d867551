# Ablation (docs/results.md): paper.yaml with ONE change: least squares on raw observations instead of state estimates
# 30 initial states; the seeds are paper.yaml's, so these episodes pair with its first 30.
extends: paper.yaml
name: ablation-observation-samples
description: "paper.yaml with one change: least squares on raw observations instead of state estimates"
episodes: 30
disturbances: [none, swirl, constant]
observations: [[partial, none], [partial, kf]]
pilot:
  identification:
    samples: observation
