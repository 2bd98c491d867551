"""FollowCheck (pure): the companion's test that the vehicle follows its setpoints."""

from __future__ import annotations

import numpy as np

from companion.runner import FollowCheck


def _drive(check, gain, *, steps=25, seed=0):
    rng = np.random.default_rng(seed)
    v, verdicts = np.zeros(2), []
    for n in range(steps):
        u = rng.uniform(-2, 2, size=2)
        verdicts.append(check.add(n * 100, v.copy(), u))
        v = v + gain * u * 0.1 + rng.normal(0.0, 0.02, size=2)
    return [x for x in verdicts if x is not None]


def test_a_vehicle_whose_velocity_answers_follows():
    check = FollowCheck(2.0, 0.1)
    assert _drive(check, 0.5) == [] and check.following is True


def test_a_vehicle_that_goes_against_the_commands_is_said_once():
    check = FollowCheck(2.0, 0.1)
    assert _drive(check, -0.5, steps=70) == ["no response"]  # said once, at 2 s
    assert check.following is False


def test_acceleration_setpoints_need_an_echo():
    check = FollowCheck(2.0, 0.1, needs_echo=True)
    assert _drive(check, 1.0) == ["no echo"]  # even a vehicle that moves: only an echo proves
    echoed = FollowCheck(2.0, 0.1, needs_echo=True)
    echoed.echo()
    assert _drive(echoed, 0.0) == [] and echoed.following is True
    echoed.restart()
    assert echoed.following is None


def test_period_check_warns_once_when_the_vehicle_steps_at_another_period():
    from companion.runner import PeriodCheck

    same = PeriodCheck(0.1, count=5)
    assert all(same.add(100 + j) is None for j in (-5, 0, 5, 0, 3, 0, 0))  # jitter is fine
    slow = PeriodCheck(0.1, count=5)
    said = [slow.add(200) for _ in range(8)]
    assert said[:4] == [None] * 4 and said[5:] == [None] * 3
    assert "every 200 ms" in said[4] and "dt_s is 0.1 s" in said[4]
    gaps = PeriodCheck(0.1, count=5)  # a resent or repeated stamp (0) is not an interval
    assert all(gaps.add(d) is None for d in (0, 100, 0, 100, 100, 300, 100))
