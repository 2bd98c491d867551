# Ablation (docs/results.md): paper.yaml with ONE change: T/N cells only, the authors' 500-step burn-in
# 30 initial states; the seeds are paper.yaml's, so these episodes pair with its first 30.
extends: paper.yaml
name: ablation-tn-burn-in
description: "paper.yaml with one change: T/N cells only, the authors' 500-step burn-in"
episodes: 30
disturbances: [swirl, hcurrent, constant]
observations: [[total, none]]
burn_in_steps: 500
