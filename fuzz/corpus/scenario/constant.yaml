# Constant field (eq 2): k m/s^2 towards angle alpha (rad, from +x).
disturbance: {type: constant, k: 1.0, alpha: 2.2}
initial_state: [8.0, -5.0, 0.0, 0.5]
observation: {noise_std: 0.1}
