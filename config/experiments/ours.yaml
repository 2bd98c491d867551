# Our pipeline (the companion's defaults, config/companion.yaml) on the paper's grid, with our
# models: where the paper's eq. 19/21 and Algorithm 1/2 are replaced by
#   * identification.method: trajectory      - kinematics and field fitted together by output
#     error over the whole window, the family chosen by a calibrated likelihood-ratio test
#     (companion/nav/trajectory.py, docs/identification.md),
#   * identification.apply_delay_steps: 5    - an update started at step n is used from step
#     n + 5, as the companion's worker delivers it (the control step never waits for it),
#   * identification.samples: observation    - the window holds raw observations (no KF lock-in),
#   * kalman.predict_with_disturbance: true  - the KF prior includes dt * d̂(ŝ) for TCDE/TFDE,
# and TCDE+D / TFDE+D put the estimated field into the MPC prediction.
extends: paper.yaml
name: ours
description: >
  The paper's grid with the companion's defaults (trajectory-level output-error identification
  of the kinematics and the field, applied 5 steps after it starts; raw observations; KF prior
  with the estimated field) and all six models, including TCDE+D and TFDE+D (the estimated
  disturbance inside the MPC prediction).
models: [K, T, TCDE, TFDE, TCDE+D, TFDE+D, K+D]
pilot:
  exploration:                  # the companion's default (paper.yaml pins the paper's 20 steps)
    orbit_steps: 60
    orbit_radius_m: 3.0
    orbit_lead_deg: 45.0
    at_new_goal: unconfident    # orbit a later goal again when the identification is unsure
  identification:
    method: trajectory
    apply_delay_steps: 5
    samples: observation
  kalman:
    predict_with_disturbance: true
