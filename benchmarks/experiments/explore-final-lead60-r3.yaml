# A benchmark experiment (docs/identification.md, "Cheaper exploration"): the candidate of the
# final comparison, explore-lead60-r3.yaml (20 uniform steps, then 60 steps chasing the point
# 45 degrees ahead on the 3 m circle round the goal) on the 40 initial states per field of
# explore-final-base20.yaml (seed 5151, no screen used it), partial observation with and
# without the KF.
# Run: simbridge sweep benchmarks/experiments/explore-final-lead60-r3.yaml --out runs/final-lead
extends: explore-lead60-r3.yaml
name: explore-final-lead60-r3
description: "20 uniform steps then a 60-step 3 m orbit round the goal, 40 held-out states (seed 5151), P/N and P/KF"
seed: 5151
episodes: 40
observations: [[partial, none], [partial, kf]]
