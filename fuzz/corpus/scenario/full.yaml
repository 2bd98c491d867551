disturbance: {type: hcurrent, k: -0.8, y0: 1.5, width: 4.0}
initial_state: [7.0, 6.0, 0.0, -0.5]
observation: {noise_std: 0.0}
dynamics: {dt: 0.1, friction: 0.5}
episode: {reach_radius: 1.0, fail_distance: 20.0, max_steps: 500}
