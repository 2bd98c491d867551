# Our pipeline (the companion's defaults, config/companion.yaml) on the paper's grid, with our
# models: where the paper's Algorithm 1/2 and state-estimate samples are replaced by
#   * identification.disturbance_fit: joint  - min over (A, B, p) at once (variable projection),
#   * identification.samples: observation    - least squares on raw observations (no KF lock-in),
#   * kalman.predict_with_disturbance: true  - the KF prior includes dt * d̂(ŝ) for TCDE/TFDE,
# and TCDE+D / TFDE+D put the estimated field into the MPC prediction.
extends: paper.yaml
name: ours
description: >
  The paper's grid with the companion's defaults (joint field and model fit, least squares on
  raw observations, KF prior with the estimated field) and all six models, including TCDE+D and
  TFDE+D (the estimated disturbance inside the MPC prediction).
models: [K, T, TCDE, TFDE, TCDE+D, TFDE+D]
pilot:
  identification:
    disturbance_fit: joint
    samples: observation
  kalman:
    predict_with_disturbance: true
