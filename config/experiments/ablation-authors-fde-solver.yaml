# Ablation (docs/results.md): paper-authors.yaml with ONE change: the FDE's non-constant families
# fitted by our variable projection (k eliminated in closed form) instead of the authors'
# estimators.py bfgs_estimate (L-BFGS-B over all three parameters on the mean-square objective,
# scipy's default ftol, gtol 1e-10), which paper-authors.yaml uses.
# With total observation and no field the residual is round-off (objectives ~1e-28): our
# projected fits follow it family by family (objectives 0.1-0.3 % apart, outside the 1e-3 tie
# rule, so round-off picks the family: the constant field in 0.02 of the T/N no-field episodes
# of the full run, helper measurement at fingerprint 8689c2496f76b494), while the full fit from
# (1, 1, 1) leaves k at ~0 and every objective within 1e-3 of the constant's, so the tie rule
# selects the constant field (27 of 30; the paper's T/N None row: 0.92).
# 30 initial states; the seeds are paper.yaml's, so these episodes pair with its first 30.
extends: paper-authors.yaml
name: ablation-authors-fde-solver
description: "paper-authors.yaml with one change: our projected FDE fit instead of the authors' L-BFGS-B"
episodes: 30
disturbances: [none, swirl, constant]
observations: [[total, none], [partial, kf]]
models: [K, T, TFDE]
pilot:
  fde:
    solver: projected   # ours; paper-authors.yaml: full (estimators.py bfgs_estimate)
