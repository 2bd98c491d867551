# The paper's grid with the settings of the authors' public code (jparras/mpc_linear) that the
# paper does not state:
#   * initial states uniform in [-10,10]^2 x [-2,2]^2 and failure at 20 m (also our defaults);
#   * a 500-step random-control burn-in from the same initial state that pre-fills the
#     estimators' sample window and is counted neither in cost nor in steps;
#   * a KF with R = 0.5 I and P0 = diag(9, 9, 4, 4);
#   * least squares on at most the last 1000 samples (our default window);
#   * the residual of eq. 22 computed with the KNOWN dt and k_f instead of the estimated A, B.
extends: paper.yaml
name: paper-authors
description: >
  The paper's grid with the authors' code settings: 500-step random burn-in (not counted),
  KF R = 0.5 I, P0 = diag(9, 9, 4, 4), the eq. 22 residual with the known dt and k_f.
burn_in_steps: 500
pilot:
  kalman:
    observation_noise_std: [0.7071067811865476, 0.7071067811865476, 0.7071067811865476, 0.7071067811865476]
    initial_std: [3.0, 3.0, 2.0, 2.0]
  identification:
    window: 1000
    residual_model: known
