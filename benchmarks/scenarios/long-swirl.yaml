# The embedded swirl for 3,000 steps that never reach the target (reach radius 0): the lockstep
# loop with full 300-sample identification windows, where the default scenario's 98-step
# episodes never get past 98 (docs/performance.md, "The lockstep loop").
#   simbridge bench-loop --scenario benchmarks/scenarios/long-swirl.yaml --seeds 1
disturbance: {type: swirl, k: 1.2, x0: 2.0, y0: -3.0}
initial_state: [7.0, 6.0, 0.0, -0.5]
observation: {noise_std: 0.1}
episode: {reach_radius: 0.0, fail_distance: 1000.0, max_steps: 3000}
