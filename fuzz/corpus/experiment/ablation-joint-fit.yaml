# Ablation (docs/results.md): paper.yaml with ONE change: joint (A, B, p) least squares instead of Algorithm 1/2's alternation
# 30 initial states; the seeds are paper.yaml's, so these episodes pair with its first 30.
extends: paper.yaml
name: ablation-joint-fit
description: "paper.yaml with one change: joint (A, B, p) least squares instead of Algorithm 1/2's alternation"
episodes: 30
disturbances: [none, swirl, constant]
observations: [[partial, none], [partial, kf]]
pilot:
  identification:
    disturbance_fit: joint
