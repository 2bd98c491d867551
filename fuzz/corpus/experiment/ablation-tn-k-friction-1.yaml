# Ablation (docs/results.md): sensitivity of the cost to a WRONG model. Model K only, with the
# MPC/KF model built from k_f = 1.0 1/s while the vehicle has k_f = 0.5 (||A - Â||² = 0.005).
# 30 initial states; the seeds are paper.yaml's, so these episodes pair with its first 30.
extends: paper.yaml
name: ablation-tn-k-friction-1
description: "paper.yaml with one change: model K is built with k_f = 1.0 instead of the true 0.5"
episodes: 30
disturbances: [swirl, hcurrent, constant]
observations: [[total, none]]
models: [K]
pilot:
  known_friction_per_s: 1.0
