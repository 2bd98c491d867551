# Ablation (docs/results.md): paper.yaml with ONE change: eq. 22 residual with the known dt and k_f (authors)
# 30 initial states; the seeds are paper.yaml's, so these episodes pair with its first 30.
extends: paper.yaml
name: ablation-known-residual
description: "paper.yaml with one change: eq. 22 residual with the known dt and k_f (authors)"
episodes: 30
disturbances: [none, swirl, constant]
observations: [[partial, none], [partial, kf]]
pilot:
  identification:
    residual_model: known
