# A harder field: strengths k ~ U[-3, 3] m/s^2 against the actuator limit |u| <= 2 m/s^2 (a third
# of the fields are stronger than the vehicle).  An MPC that ignores the disturbance plans inside
# its state box and is pushed out of it; the +D models predict the push.  The "none" disturbance
# is left out (nothing changes there).  Everything else is paper.yaml.
extends: paper.yaml
name: hard
description: >
  Fields near and beyond the actuator limit: k ~ U[-3, 3] with |u| <= 2, paper settings
  otherwise, the paper's models plus TCDE+D and TFDE+D.
disturbances: [swirl, hcurrent, vcurrent, constant]
models: [K, T, TCDE, TFDE, TCDE+D, TFDE+D]
distributions:
  k_range: [-3.0, 3.0]
