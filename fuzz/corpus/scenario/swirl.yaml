# Swirl (eq 4): strength k around (x0, y0); k > 0 turns clockwise.
disturbance: {type: swirl, k: 1.2, x0: 2.0, y0: -3.0}
initial_state: [7.0, 6.0, 0.0, -0.5]
observation: {noise_std: 0.1}
