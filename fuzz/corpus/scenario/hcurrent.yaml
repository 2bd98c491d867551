# Horizontal current (eq 3, left): k exp(-(y - y0)^2 / width^2) along x.
disturbance: {type: hcurrent, k: 1.2, y0: 1.5, width: 5.0}
initial_state: [-7.0, 6.0, 0.5, 0.0]
observation: {noise_std: 0.1}
