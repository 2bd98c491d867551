# The paper's grid with the settings of the authors' public code (jparras/mpc_linear, files
# main.py, experiment.py, env.py, kalman.py, estimators.py) that the paper does not state.  Each
# key below names the file it comes from.  Also the authors' and already our defaults:
#   * initial states uniform in [-10,10]^2 x [-2,2]^2, failure at 20 m, 500 steps (env.py);
#   * re-estimation every 5 samples, entries below 0.01 zeroed (estimators.py: train_every=5,
#     LS_Estimator clip=0.01), field parameters bounded by +-20 (estimators.py: bound_val=20);
#   * during the counted episode the window holds the KF's estimates (experiment.py:
#     next_agent_input = kalman_est), as in paper.yaml (identification.samples: estimate).
# Not carried over (not settings of ours): the authors' MPC (agents.py is not public), the
# ridge they add when A^T A is near-singular (never with 500+ samples), the +-50 clip of Â, B̂.
extends: paper.yaml
name: paper-authors
description: >
  The paper's grid with the authors' code settings: 500-step random burn-in of raw observations
  (not counted, no filter), KF R = 0.5 I, P0 = diag(9, 9, 4, 4), Q with position-velocity terms
  and its covariance on the true A; the eq. 22 residual with the known dt and k_f, FDE on all
  samples with the shared warm start, the authors' 3-parameter L-BFGS-B and the 1e-3 tie rule,
  eq. 21 on the 1000-sample window.
burn_in_steps: 500        # main.py: burnin_its = 500, burnin_type = 'random' for the MPC agent
burn_in_source: raw       # experiment.py: the burn-in feeds env.get_obs() to the estimator; no KF
kf_covariance: true_a     # kalman.py: P = Fjac P Fjac^T + Q with Fjac the env's true F (env.py
                          # get_kalman); set_linear_matrices changes only the state prediction
pilot:
  kalman:
    observation_noise_std: [0.7071067811865476, 0.7071067811865476, 0.7071067811865476, 0.7071067811865476]  # env.py get_kalman: R = 0.5 I
    initial_std: [3.0, 3.0, 2.0, 2.0]   # env.py get_kalman: P = diag(9, 9, 4, 4)
    process_noise_covariance:           # env.py get_kalman: Q
      - [0.1, 0.0, 0.05, 0.0]
      - [0.0, 0.1, 0.0, 0.05]
      - [0.05, 0.0, 0.1, 0.0]
      - [0.0, 0.05, 0.0, 0.1]
  identification:
    window: 1000            # estimators.py LS_Estimator.estimate: the last n = 1000 samples
    residual_model: known   # estimators.py get_perts: (v' - v)/delta - u + k v, the known Δ, k_f
    eq21_samples: window    # estimators.py estimate: the field corrects every stored sample,
                            # then least squares on the last 1000
  fde:
    max_samples: 1000       # estimators.py get_perts: the field is fitted on every stored sample
                            # (at most 500 burn-in + 500 episode = 1000)
    tie_rule: constant_if_all  # estimators.py estimate_params_and_pert: (max - min)/min of the
    tie_tolerance: 1.0e-3      # objectives <= 1e-3 selects the constant field
    warm_start: shared      # estimators.py estimate: every family starts from prev_pert_par (the
                            # last selected parameters), np.ones(3) before the first fit
    solver: full            # estimators.py PerturbationRegressor.bfgs_estimate: L-BFGS-B over
                            # all three parameters (ours by default: k eliminated, projected)
