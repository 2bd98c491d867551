"""What of the truth a simulated Pilot may be given: settings that exist in simbridge only.

A companion in the water knows neither the true transition matrix nor the true field, so none of
this can be expressed in the companion's configuration (``PilotConfig``); an experiment file
asks for it and :func:`simbridge.sim.episode.run_episode` hands the truth to the Pilot:

* ``field_in_prediction`` — the oracle model ``K+D``: known kinematics (model K) with the TRUE
  field inside the MPC prediction (evaluated along the previous plan, as the +D models do with
  their estimate), and in the KF prior when ``kalman.predict_with_disturbance`` is on.  It says
  how much any estimator of the field could gain.
* ``kf_covariance_true_a`` — the KF propagates its covariance with the TRUE A while its state
  follows the model in use (the authors' ``kalman.py``: ``P = Fjac P Fjac^T + Q`` with ``Fjac``
  the environment's F, fixed, while ``set_linear_matrices`` only changes the state prediction).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from companion.nav.config import PilotConfig
from companion.nav.disturbance import FamilyFit
from companion.nav.model import DisturbanceKind, paper_matrices
from simbridge.errors import SimbridgeError
from simbridge.sim.scenario import Scenario

if TYPE_CHECKING:
    from companion.nav.pilot import Pilot

__all__ = ["TruthAccess", "NO_TRUTH", "BURN_IN_SOURCES", "make_pilot", "true_field_fit"]


@dataclass(frozen=True)
class TruthAccess:
    """Which parts of the truth the Pilot is given (module docstring); all off by default."""

    field_in_prediction: bool = False
    kf_covariance_true_a: bool = False

    @property
    def any(self) -> bool:
        return self.field_in_prediction or self.kf_covariance_true_a


NO_TRUTH = TruthAccess()
#: How the authors' burn-in feeds the estimators: ``pilot`` (every burn-in step is a Pilot step:
#: KF, the window of ``identification.samples``, identification on schedule) or ``raw`` (the
#: authors' experiment.py: raw observations straight into the window, no KF, no
#: identification before the counted episode).
BURN_IN_SOURCES = ("pilot", "raw")


def true_field_fit(scenario: Scenario) -> FamilyFit | None:
    """The scenario's field as the Pilot's field estimate (None without a field)."""
    d = scenario.disturbance
    if d.kind is DisturbanceKind.NONE:
        return None
    return FamilyFit(d.kind, tuple(float(p) for p in d.params), 0.0, 0, True)


def make_pilot(
    config: PilotConfig,
    scenario: Scenario,
    truth: TruthAccess,
    *,
    rng: np.random.Generator,
    executor: Any = None,
) -> Pilot:
    """A :class:`Pilot` for ``config``, given the parts of the truth that ``truth`` asks for."""
    from companion.nav.pilot import Pilot  # here: the MAVLink vehicle imports this module

    pilot = Pilot(config, rng=rng, executor=executor)
    if truth.field_in_prediction:
        if config.model.estimates_transition or config.model.disturbance_estimator is not None:
            raise SimbridgeError(
                f"the true field is given to the known model K only, not {config.model.value}"
            )
        pilot.disturbance = true_field_fit(scenario)  # never replaced: K runs no identification
        pilot.field_in_prediction = True
    if truth.kf_covariance_true_a and pilot.kf is not None:
        a_true, _b = paper_matrices(scenario.dt_s, scenario.friction_per_s)
        pilot.kf.covariance_a = a_true
    return pilot
