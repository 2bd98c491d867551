# Ablation (docs/results.md): paper.yaml with ONE change: 100 exploration steps instead of 20 (counted in cost, for every model)
# 30 initial states; the seeds are paper.yaml's, so these episodes pair with its first 30.
extends: paper.yaml
name: ablation-exploration-100
description: "paper.yaml with one change: 100 exploration steps instead of 20 (counted in cost, for every model)"
episodes: 30
disturbances: [none, swirl, constant]
observations: [[partial, none], [partial, kf]]
pilot:
  exploration:
    steps: 100
