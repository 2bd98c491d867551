"""companion.nav.pilot: exploration at a new goal, decided by the identification's confidence."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from companion.errors import ConfigError
from companion.nav.config import ExplorationConfig, ModelKind, PilotConfig
from companion.nav.model import DisturbanceKind as K
from companion.nav.model import paper_matrices
from companion.nav.pilot import Pilot, selection_margin
from companion.nav.trajectory import TrajectoryEstimate, TrajectoryFit, TrajectoryOptions


def _fit(kind: K, statistic: float, plausible: bool = True) -> TrajectoryFit:
    return TrajectoryFit(kind, (), (0.95, 0.95), (0.1, 0.1), 1.0, statistic, 1, plausible)


def _estimate(selected: K, stats: dict[K, float]) -> TrajectoryEstimate:
    fits = tuple(_fit(k, v) for k, v in stats.items())
    sel = next(f for f in fits if f.kind is selected)
    return TrajectoryEstimate(
        True, sel, fits, np.eye(4), np.zeros((4, 2)), 100, 1, 0.1, True, 3, 0.01, "ok"
    )


def test_selection_margin_of_a_field_is_its_lead_over_the_runner_up():
    est = _estimate(K.SWIRL, {K.NONE: 0.0, K.SWIRL: 150.0, K.CONSTANT: 120.0, K.HCURRENT: 10.0})
    assert selection_margin(est, TrajectoryOptions(threshold=80.0)) == pytest.approx(30.0)


def test_selection_margin_of_no_field_is_the_best_fields_distance_below_the_threshold():
    est = _estimate(K.NONE, {K.NONE: 0.0, K.SWIRL: 20.0, K.CONSTANT: 35.0})
    assert selection_margin(est, TrajectoryOptions(threshold=80.0)) == pytest.approx(45.0)
    implausible = replace(est, fits=(est.fits[0], _fit(K.SWIRL, 79.0, plausible=False)))
    assert selection_margin(implausible, TrajectoryOptions(threshold=80.0)) == float("inf")


def test_selection_margin_uses_the_thrusters_statistics_when_they_chose():
    est = _estimate(K.CONSTANT, {K.NONE: 0.0, K.SWIRL: 150.0, K.CONSTANT: 20.0})
    est = replace(est, meta={"thrust_lr_swirl": 30.0, "thrust_lr_constant": 52.0,
                             "thrust_samples": 90.0})  # fmt: skip
    opts = TrajectoryOptions(threshold=80.0)
    assert selection_margin(est, opts) == pytest.approx(22.0)
    none = replace(est, selected=est.fits[0])
    assert selection_margin(none, opts) == pytest.approx(opts.thrust.threshold - 52.0)


def _pilot(at_new_goal: str, model: ModelKind = ModelKind.TFDE) -> Pilot:
    config = PilotConfig(
        model=model,
        exploration=ExplorationConfig(steps=2, orbit_steps=5, at_new_goal=at_new_goal),
    )
    return Pilot(config, rng=np.random.default_rng(0))


def _run(pilot: Pilot, steps: int) -> list:
    records = []
    for _ in range(steps):
        _cmd, rec = pilot.step(np.array([1.0, 1.0, 0.0, 0.0]))
        records.append(rec)
    return records


@pytest.mark.parametrize(
    ("mode", "confident", "orbits"),
    [("never", False, 0), ("always", True, 1), ("unconfident", False, 1), ("unconfident", True, 0)],
)
def test_a_new_goal_is_orbited_as_the_mode_and_the_confidence_say(mode, confident, orbits):
    pilot = _pilot(mode)
    _run(pilot, 10)  # past the first orbit
    stats = {K.NONE: 0.0, K.SWIRL: 200.0 if confident else 90.0, K.CONSTANT: 85.0}
    pilot._warm_start[pilot.config.identification.method] = _estimate(K.SWIRL, stats)
    assert pilot.identification_confident() is confident
    pilot.set_goal((4.0, -3.0))
    assert pilot.new_goal_orbits == orbits
    assert pilot.update_counters["new_goal_orbits"] == orbits
    pilot.set_goal((4.0, -3.0))  # the same goal again is not a new goal
    assert pilot.new_goal_orbits == orbits


def test_the_orbit_at_a_new_goal_changes_the_commands_for_orbit_steps():
    """Two Pilots with the same model, draws and observations: the one that orbits the new goal
    commands otherwise during the orbit's steps, and the orbit starts at the goal change."""
    pilots = [_pilot("always"), _pilot("never")]
    commands = {}
    for pilot in pilots:
        pilot._set_model(*paper_matrices(0.1, 0.5))
        _run(pilot, 10)
        pilot.set_goal((1.5, 1.5))  # near the vehicle: the commands are not saturated
        commands[pilot.config.exploration.at_new_goal.value] = [
            pilot.step(np.array([1.0, 1.0, 0.0, 0.0]))[0] for _ in range(5)
        ]
    assert pilots[0]._orbit_start == 10 and pilots[1]._orbit_start == 2
    for a, b in zip(commands["always"], commands["never"], strict=True):
        assert not np.allclose(a, b)


def test_the_first_goal_and_models_that_identify_nothing_do_not_orbit_again():
    pilot = _pilot("always")
    pilot.set_goal((4.0, -3.0))  # before the first orbit: it goes round this goal
    assert pilot.new_goal_orbits == 0
    known = _pilot("always", model=ModelKind.K)
    _run(known, 10)
    known.set_goal((4.0, -3.0))
    assert known.new_goal_orbits == 0


def test_the_new_goal_exploration_options_are_validated():
    with pytest.raises(ValueError, match="sometimes"):
        ExplorationConfig(at_new_goal="sometimes")
    with pytest.raises(ConfigError, match="confident_lr"):
        ExplorationConfig(confident_lr=-1.0)
