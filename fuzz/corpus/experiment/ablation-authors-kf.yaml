# Ablation (docs/results.md): paper.yaml with ONE change: the authors' KF, R = 0.5 I and P0 = diag(9, 9, 4, 4)
# 30 initial states; the seeds are paper.yaml's, so these episodes pair with its first 30.
extends: paper.yaml
name: ablation-authors-kf
description: "paper.yaml with one change: the authors' KF, R = 0.5 I and P0 = diag(9, 9, 4, 4)"
episodes: 30
disturbances: [none, swirl, constant]
observations: [[partial, none], [partial, kf]]
pilot:
  kalman:
    observation_noise_std: [0.7071067811865476, 0.7071067811865476, 0.7071067811865476, 0.7071067811865476]
    initial_std: [3.0, 3.0, 2.0, 2.0]
