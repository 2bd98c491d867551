# No disturbance: the paper's baseline row.
disturbance: {type: none}
initial_state: [-6.0, 7.0, 1.0, 0.0]
observation: {noise_std: 0.1}
