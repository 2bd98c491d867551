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
    assert all(gaps.add(d) is None for d in (0, 0, 0, 100, 100, 100, 100, 100))


#: (vx, vy) observed and (ux, uy) commanded, m/s and m/s^2, the first 22 steps of the audit's
#: demo (a swirl of k 1.2 at dt 0.2 through the ideal vehicle's velocity setpoints; rounded to
#: 0.01): one step's velocity change follows the command (correlation 0.9), yet four disjoint
#: windows of four steps had a negative slope and the run was said not to follow.
AUDIT_DT_02 = [
    (0.0, -0.5, -0.54, 0.05), (0.04, -0.55, -0.17, -1.07), (0.15, -0.83, -1.52, 0.79),
    (0.01, -0.75, 1.64, 1.64), (0.44, -0.51, -1.81, 0.18), (0.28, -0.49, 0.62, 1.09),
    (0.5, -0.32, -1.13, -0.87), (0.41, -0.54, 0.46, -0.66), (0.6, -0.77, -0.1, -0.6),
    (0.7, -0.97, 1.65, 1.0), (1.12, -0.84, -1.44, 0.75), (0.94, -0.72, -1.48, -1.12),
    (0.69, -0.96, -0.47, 0.48), (0.62, -0.93, -1.19, 0.8), (0.45, -0.82, 1.14, -1.66),
    (0.75, -1.17, -1.69, 1.44), (0.56, -1.04, 0.03, 0.81), (0.59, -0.86, 1.03, 1.33),
    (0.89, -0.65, -0.95, 0.71), (0.77, -0.55, 0.53, 0.98), (0.92, -0.41, -2.0, -2.0),
    (0.69, -0.77, -2.0, 1.53),
]


def test_the_audits_run_at_a_long_period_follows():
    check = FollowCheck(2.0, 0.2)
    verdicts = [
        check.add(n * 200, np.array(row[:2]), np.array(row[2:]))
        for n, row in enumerate(AUDIT_DT_02)
    ]
    assert [v for v in verdicts if v is not None] == [] and check.following is True
    against = FollowCheck(2.0, 0.2)  # the same run with the commands' signs flipped
    verdicts = [
        against.add(n * 200, np.array(row[:2]), -np.array(row[2:]))
        for n, row in enumerate(AUDIT_DT_02)
    ]
    assert [v for v in verdicts if v is not None] == ["no response"]
