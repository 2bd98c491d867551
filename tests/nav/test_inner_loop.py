"""The identification's input behind a velocity loop (companion/nav/inner_loop.py)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from companion.errors import ConfigError
from companion.nav.config import ExplorationConfig, ModelKind, PilotConfig, load_mapping
from companion.nav.inner_loop import (
    GRAVITY_M_S2,
    GuidedInput,
    InnerLoopConfig,
    InnerLoopDrag,
    InnerLoopFrame,
    InnerLoopKind,
)
from companion.nav.model import paper_matrices
from companion.nav.pilot import Pilot
from companion.nav.updates import IdentificationSnapshot, identify


def _guided(frame=InnerLoopFrame.VECTORED, drag=InnerLoopDrag.LINEAR, **kw) -> GuidedInput:
    return GuidedInput(InnerLoopConfig(frame=frame, drag=drag, **kw), dt_s=0.1, lead_s=1.0)


def test_a_small_command_comes_back_as_itself():
    g = _guided()
    w = g.step(np.array([0.05, -0.03]), np.zeros(2))
    # P e plus one step of I, through atan: within a few per cent of u for a small u
    np.testing.assert_allclose(w, [0.05, -0.03], rtol=0.03)


def test_saturation_the_vector_limit_and_the_vectored_mix():
    g = _guided()
    along = g.step(np.array([2.0, 0.0]), np.zeros(2))
    g.reset()
    diagonal = g.step(np.array([2.0, 2.0]), np.zeros(2))
    scale = GRAVITY_M_S2 * math.radians(45.0) / 6.0
    np.testing.assert_allclose(along, [scale, 0.0], atol=1e-12)  # full throttle on one axis
    # the mix divides by |forward| + |lateral|; roll = atan(a_e cos(pitch) / g) < pitch
    assert abs(diagonal.sum() - scale) < 1e-12 and diagonal[0] > diagonal[1] > 0.4 * scale
    g = _guided(frame=InnerLoopFrame.NONE)
    lean = g.step(np.array([2.0, 2.0]), np.zeros(2))
    assert 0.75 * scale < lean[0] < 0.8 * scale  # atan(6.9 / g) / 45 deg without the mix


def test_quadratic_drag_takes_the_signed_square_root_of_the_share():
    lin, quad = _guided(), _guided(drag=InnerLoopDrag.QUADRATIC)
    for v_sp in ([0.05, -0.03], [2.0, 0.0], [2.0, -2.0]):
        w_lin = lin.step(np.array(v_sp), np.zeros(2))
        w_quad = quad.step(np.array(v_sp), np.zeros(2))
        share = w_lin / lin.scale
        np.testing.assert_allclose(w_quad, np.sign(share) * np.sqrt(np.abs(share)) * lin.scale)


def test_the_integrator_accumulates_and_is_held_when_the_output_is_limited():
    g = _guided()
    for _ in range(10):
        g.step(np.array([0.1, 0.0]), np.zeros(2))
    np.testing.assert_allclose(g.integrator, [10 * 0.5 * 0.1 * 0.1, 0.0])
    g.reset()
    g.step(np.array([3.0, 0.0]), np.zeros(2))  # limited: the next step may not grow I
    before = g.integrator.copy()
    g.step(np.array([3.0, 0.0]), np.zeros(2))
    np.testing.assert_allclose(g.integrator, before)


@pytest.mark.parametrize(
    ("data", "needle"),
    [
        ({"model": "px4"}, "inner_loop.model: expected one of"),
        ({"vel_xy_p": 0}, "vel_xy_p: expected a number > 0"),
        ({"vel_xy_i": -1}, "vel_xy_i: expected a number >= 0"),
        ({"angle_max_deg": 90}, "angle_max_deg: expected a number in (0, 85]"),
        ({"frame": "x"}, "inner_loop.frame: expected one of"),
        ({"drag": "cubic"}, "inner_loop.drag: expected one of"),
        ({"gain": 1}, "inner_loop.gain: unknown key"),
    ],
)
def test_inner_loop_keys_are_validated(data, needle):
    with pytest.raises(ConfigError, match=needle.replace("(", r"\(").replace("]", r"\]")):
        load_mapping(PilotConfig, {"inner_loop": data}, source="t.yaml")


def test_the_inner_loop_is_opt_in():
    assert PilotConfig().inner_loop.model is InnerLoopKind.NONE
    assert PilotConfig().inner_loop.drag is InnerLoopDrag.QUADRATIC  # when it is turned on


def test_inner_loop_keys_load():
    cfg = load_mapping(
        PilotConfig,
        {"inner_loop": {"model": "none", "frame": "none", "drag": "linear"}},
        source="t.yaml",
    )
    assert cfg.inner_loop.model is InnerLoopKind.NONE
    assert cfg.inner_loop.frame is InnerLoopFrame.NONE
    assert cfg.inner_loop.drag is InnerLoopDrag.LINEAR


def _drive(pilot, steps):
    a, b = paper_matrices()
    s = np.array([6.0, -4.0, 0.5, 0.0])
    for _ in range(steps):
        u, _rec = pilot.step(s)
        s = a @ s + b @ u


def test_the_window_holds_u_unless_the_commands_are_velocity_setpoints():
    cfg = PilotConfig(model=ModelKind.T, exploration=ExplorationConfig(steps=12))
    on = cfg.replace(inner_loop=replace(cfg.inner_loop, model=InnerLoopKind.ARDUSUB_GUIDED))
    accel = Pilot(on, rng=np.random.default_rng(0))
    velocity = Pilot(on, rng=np.random.default_rng(0), velocity_setpoints=True)
    off = Pilot(cfg, rng=np.random.default_rng(0), velocity_setpoints=True)  # the default
    for p in (accel, velocity, off):
        _drive(p, 8)  # exploration only: the same draws
    _s, u_accel, _n = accel.window.arrays()
    _s, u_off, _n = off.window.arrays()
    _s, w, _n = velocity.window.arrays()
    assert accel.inner is None and off.inner is None and velocity.inner is not None
    np.testing.assert_array_equal(u_accel, u_off)
    # exploration draws at the box: the thrust share is saturated, not u
    assert np.all(np.abs(w) <= velocity.inner.scale + 1e-12)
    assert not np.allclose(w, u_accel)
    gain = velocity._input_gain(w)
    assert gain.shape == (2,) and np.all((gain > 0.05) & (gain < 1.0))


def test_identify_turns_the_effective_input_gain_into_the_models_b():
    rng = np.random.default_rng(3)
    a, b = paper_matrices()
    s = np.zeros((120, 4))
    u = rng.uniform(-2, 2, (120, 2))
    for n in range(119):
        s[n + 1] = a @ s[n] + b @ u[n]
    cfg = PilotConfig(model=ModelKind.T)
    snap = dict(
        step=120, method=cfg.identification.method, model_kind=cfg.model, dt_s=0.1,
        state=s[:-1], control=u[:-1], next_state=s[1:], a=None, b=None,
    )
    plain = identify(IdentificationSnapshot(**snap), cfg)
    scaled = identify(IdentificationSnapshot(**snap, input_gain=np.array([0.5, 2.0])), cfg)
    assert plain.found and scaled.found
    np.testing.assert_allclose(scaled.b, plain.b * [0.5, 2.0])
    np.testing.assert_array_equal(scaled.a, plain.a)
