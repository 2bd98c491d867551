# Vertical current (eq 3, right): k exp(-(x - x0)^2 / width^2) along y.
disturbance: {type: vcurrent, k: -1.2, x0: -2.0, width: 4.5}
initial_state: [6.0, 7.0, 0.0, 0.0]
observation: {noise_std: 0.1}
