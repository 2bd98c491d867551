# Ablation (docs/results.md): paper.yaml with ONE change: the authors' 500-step random burn-in
# 30 initial states; the seeds are paper.yaml's, so these episodes pair with its first 30.
extends: paper.yaml
name: ablation-burn-in
description: "paper.yaml with one change: the authors' 500-step random burn-in"
episodes: 30
disturbances: [none, swirl, constant]
observations: [[partial, none], [partial, kf]]
burn_in_steps: 500
