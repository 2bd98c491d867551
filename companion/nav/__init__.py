"""The pure numeric core and the Pilot: vehicle model and disturbance fields (eq. 2-4, 32-34),
Kalman filter, least-squares and disturbance identification, the PIQP MPC, the Pilot's
configuration, and the Pilot that ties them into one observation -> command step.

Nothing here does I/O (no sockets, files or clocks beyond timing the work): this layer imports
only numpy, scipy, piqp, yaml (config files are read once, in :mod:`companion.nav.config`) and
:mod:`companion.errors`. The import contracts in pyproject.toml keep it that way.
"""
