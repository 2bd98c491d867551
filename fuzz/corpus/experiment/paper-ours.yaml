# The paper's grid and settings plus our own models (beyond the paper, docs/architecture.md): the estimated
# disturbance inside the MPC prediction (an affine term evaluated along the previous plan,
# offset-free style), on top of CDE (TCDE+D) and FDE (TFDE+D).  Cost gains against K, T and the
# base model appear in tables.md under "Our models".
# The per-episode settings equal paper.yaml's, so a finished paper run can be extended instead of
# re-run:  cp -r runs/paper runs/paper-ours &&
#          simbridge sweep config/experiments/paper-ours.yaml --out runs/paper-ours --resume
extends: paper.yaml
name: paper-ours
description: >
  paper.yaml plus TCDE+D and TFDE+D: the estimated field enters the MPC prediction.
models: [K, T, TCDE, TFDE, TCDE+D, TFDE+D]
