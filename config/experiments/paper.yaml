# The grid of the paper's Section 4.1.4 (Barreno, Parras, Zazo 2023), with the paper's settings:
# 5 disturbances x 100 initial states x 3 (observation, state estimator) x 4 models = 6,000
# episodes.  Common random numbers: one seed per (disturbance, initial state) gives every model
# and every observation setting the same disturbance parameters, initial state, observation
# noise and exploration controls (see simbridge/experiments/tasks.py).
# Run: simbridge sweep config/experiments/paper.yaml --out runs/paper
name: paper
description: >
  The paper's grid and settings (Section 4.1): dt 0.1 s, k_f 0.5, N0 20, Q diag(100,100,1,1),
  R diag(0.1,0.1), boxes |x|,|y| <= 10, |v| <= 2, |u| <= 2; re-estimation every 5 steps with
  entries below 0.01 zeroed; k ~ U[-1.5,1.5], centres ~ N(0,3), alpha ~ U[0,2pi), width ~ N(5,1);
  noise std 0.1; reach radius 1 m, 500 steps; Algorithm 1/2 as printed (alternating, eq. 22 with
  the previous estimated model), least squares on the state estimates, a KF on Â, B̂ alone. What
  the paper leaves open takes the companion's defaults (exploration 20 random steps, first
  estimate after 10 samples, KF R = 0.01 I, Q = diag(1e-4, 1e-4, 2.5e-3, 2.5e-3), P0 = I) and the
  authors' initial-state box and 20 m failure distance; no burn-in.
seed: 0
episodes: 100
disturbances: [none, swirl, hcurrent, vcurrent, constant]
observations: [[total, none], [partial, none], [partial, kf]]
models: [K, T, TCDE, TFDE]
noise_std: 0.1
burn_in_steps: 0
distributions:
  k_range: [-1.5, 1.5]
  center_std: 3.0
  width_mean: 5.0
  width_std: 1.0
  position_range: 10.0
  velocity_range: 2.0
episode: {reach_radius: 1.0, fail_distance: 20.0, max_steps: 500}
pilot:             # companion defaults (config/companion.yaml) except where the paper is explicit
  exploration:
    steps: 20                      # 20 random steps (the paper's protocol, as the authors' code)
    orbit_steps: 0                 # no orbit round the goal (companion default: 60 steps at 3 m)
    at_new_goal: never             # nor at a later goal (companion default: when unconfident)
  identification:
    method: paper                  # eq. 19/21 + Algorithm 1/2 (companion default: trajectory)
    apply_delay_steps: 0           # each update is used in the step that computed it
    disturbance_fit: alternating   # Algorithm 1/2 as printed (companion default: joint)
    residual_model: estimated      # eq. 22 with the previous Â, B̂
    samples: estimate              # the window stores ŝ_n, the state estimates (default: raw o_n)
  kalman:
    predict_with_disturbance: false  # the paper's KF uses Â, B̂ only (default: adds dt * d̂)
figure_index: null  # trajectory figures: the first initial state >= 8 m from the target
