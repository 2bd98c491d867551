# Mismatch (issue 21, deliverable 5): the paper plant with each knob of the real-water issue
# (issue 20: `plant: {model: paper, drag, process_noise_std, actuator_lag_s}`,
# simbridge/sim/plants/spec.py) turned on alone, beside the exact paper plant as the reference,
# in the five field families, with ours.yaml's pipeline (the companion's identification) for
# models T, TFDE and TFDE+D, partial observation with the KF (P/KF).  The held-out grid of
# issue 21's must-show:
#   * false fields <= 0.10 of no-field episodes; the true family in >= 0.8 of swirl and
#     constant episodes, >= 0.6 of each current's (TFDE; tables.md marks misses with ✗);
#   * TFDE/T cost gain >= -1 % in every no-field cell.
#
# The plant axis (`plants:`): every variant runs the same initial states with the same seeds,
# so the cells of two plants pair like the cells of two models.
#
# Seeds: base 20000, i.e. seed 20000 + 100000 * code(field) + i for initial state i (codes
# none 0, swirl 1, hcurrent 2, vcurrent 3, constant 4): 20000..20099, 120000..120099, ...,
# 420000..420099.  Disjoint from every grid the project reports or calibrates on:
#   * config/experiments/*.yaml: base 0 (0..99 + 100000 * code);
#   * benchmarks/experiments/*.yaml: bases 777, 4242, 5151, 6161 (at most 60 states each);
#   * benchmarks/identification_calibration.py: closed-loop windows on base 0 with states
#     5000.. (--seed-offset 5000, at most a few hundred), and --mismatch on raw seeds 900000..;
#   * the bench commands (bench-hold, bench-mission, bench-loop): seeds 0..N-1, --seeds N small.
# Nothing was tuned on these seeds: no setting of this file or of the companion was chosen on
# them.  Keep it so: a setting chosen on this grid must be reported on another one.
#
# Run: simbridge sweep config/experiments/mismatch.yaml --out runs/mismatch
# (6 plants x 5 fields x 100 initial states x 3 models = 9,000 episodes; --episodes N for fewer)
extends: ours.yaml
name: mismatch
description: >
  The paper plant with one mismatch knob at a time (process noise 0.05 and 0.1 m/s², drag
  0.3/0.6 1/s per axis, actuator lag 0.15 and 0.25 s) beside the exact paper plant, in the five
  field families, with ours.yaml's pipeline: models T, TFDE, TFDE+D, partial observation with the
  KF, held-out seeds (base 20000).
seed: 20000
episodes: 100
models: [T, TFDE, TFDE+D]
observations: [[partial, kf]]
plants:
  - name: exact                    # the paper's eq. 32-34 exactly (the reference row)
    plant: paper
  - name: noise-0.05               # white acceleration noise, m/s² per axis
    plant: {model: paper, process_noise_std: 0.05}
  - name: noise-0.1
    plant: {model: paper, process_noise_std: 0.1}
  - name: drag-0.3-0.6             # friction 0.3 1/s along x, 0.6 along y (paper: 0.5 both)
    plant: {model: paper, drag: [0.3, 0.6]}
  - name: lag-0.15                 # first-order lag on the commanded acceleration, s
    plant: {model: paper, actuator_lag_s: 0.15}
  - name: lag-0.25
    plant: {model: paper, actuator_lag_s: 0.25}
