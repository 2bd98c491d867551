model: TCDE+D
state_estimator: none
identification: {every: 2, max_standard_error: 0.2}
mpc: {horizon: 10, q_diag: [1, 1, 0, 0]}
fde: {families: [swirl, constant]}
