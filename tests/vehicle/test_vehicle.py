"""simbridge.vehicle.autopilot and companion.runner in-process over memory links, fake clock."""

from __future__ import annotations

import math
import sys
import types
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from companion.errors import HandshakeTimeout
from companion.mavlink.link import MavlinkLink
from companion.mavlink.messages import (
    MAV,
    Attitude,
    AutopilotVersion,
    CommandAck,
    CommandLong,
    Heartbeat,
    LocalPositionNed,
    Odometry,
    PositionTargetLocalNed,
    SetpointLocalNed,
    StatusText,
    SystemTime,
)
from companion.mavlink.transport import MemoryTransport
from companion.runner import LinkSettings, Runner, RunnerState, SetpointMode, exploration_rng
from simbridge.errors import SimbridgeError
from simbridge.sim.scenario import episode_streams, load_scenario, parse_scenario
from simbridge.vehicle.autopilot import MODE_GUIDED, EpisodeStepper, Vehicle, VehicleSettings

KEY = bytes(range(32))


class FakeClock:
    """Monotonic seconds that move only when told (or by ``auto_s`` on every read)."""

    def __init__(self, auto_s: float = 0.0) -> None:
        self.t = 1000.0
        self.auto_s = auto_s

    def __call__(self) -> float:
        self.t += self.auto_s
        return self.t


class StubPilot:
    def __init__(self, command=(0.5, -0.25)) -> None:
        self.command = np.array(command, dtype=float)
        self.observations: list[np.ndarray] = []
        self.restarts = 0

    def step(self, obs):
        self.observations.append(obs.copy())
        rec = SimpleNamespace(
            state_estimate=obs, timing_s={"total": 1e-4}, mpc=None, deadline_missed=False
        )
        return self.command.copy(), rec

    def restart(self) -> None:
        self.restarts += 1


def scenario(**episode):
    data = {
        "disturbance": {"type": "none"},
        "initial_state": [3.0, 2.0, 0.5, 0.0],
        "observation": {"noise_std": 0.0},
    }
    if episode:
        data["episode"] = episode
    return parse_scenario(data, source="test").resolve(episode_streams(0))


def _connect(a: MemoryTransport, b: MemoryTransport) -> None:
    a.other, b.other = b, a


class Loop:
    """A vehicle and (optionally) a runner on one fake clock."""

    def __init__(
        self,
        *,
        sc=None,
        lockstep=True,
        pilot=None,
        key=None,
        seed=0,
        vehicle_settings=None,
        link_settings=None,
        runner=True,
    ):
        self.clock = FakeClock()
        self.key = key
        self.events: list[str] = []
        self.va = MemoryTransport("vehicle")
        self.vlink = MavlinkLink(self.va, 1, 1, signing_key=key, clock=self.clock)
        sc = sc if sc is not None else scenario(max_steps=10_000, reach_radius=1e-6)
        vs = vehicle_settings or VehicleSettings(lockstep=lockstep)
        stepper = EpisodeStepper(sc, noise_rng=episode_streams(seed).noise)
        self.vehicle = Vehicle(
            self.vlink,
            stepper,
            settings=vs,
            clock=self.clock,
            say=lambda lvl, text: self.events.append(text),
        )
        # the base Vehicle is the ideal profile: the companion talks acceleration to it
        self.link_settings = link_settings or LinkSettings(setpoint_mode=SetpointMode.ACCEL)
        self.runner = None
        self.pilot = pilot or StubPilot()
        if runner:
            self.runner = self.new_runner(self.pilot)

    def new_runner(self, pilot, **runner_kwargs):
        transport = MemoryTransport("companion")
        _connect(self.va, transport)
        link = MavlinkLink(
            transport, 1, 191, signing_key=self.key, signing_link_id=1, clock=self.clock
        )
        self.runner = Runner(
            link,
            pilot,
            dt_s=0.1,
            settings=self.link_settings,
            clock=self.clock,
            say=lambda lvl, text: self.events.append(text),
            **runner_kwargs,
        )
        return self.runner

    def run(self, seconds, *, dt=0.01, vehicle=True, runner=True, until=None):
        end = self.clock.t + seconds
        while self.clock.t < end:
            if vehicle:
                self.vehicle.poll(0.0)
            if runner and self.runner is not None:
                self.runner.poll(0.0)
            if until is not None and until():
                return True
            self.clock.t += dt
        return False


class FakeCompanion:
    """Hand-written MAVLink from system 1 / component 191 straight into a vehicle."""

    def __init__(self, loop: Loop, *, sysid=1, compid=191, key=None):
        self.loop = loop
        self.transport = MemoryTransport("fake")
        _connect(loop.va, self.transport)
        self.link = MavlinkLink(self.transport, sysid, compid, signing_key=key, clock=loop.clock)

    def send(self, *messages):
        self.link.send(*messages)
        self.loop.vehicle.poll(0.0)
        return self.link.recv()

    def command(self, command, *params):
        p = (tuple(float(x) for x in params) + (0.0,) * 7)[:7]
        return self.send(CommandLong(command, p, 1, 1))

    def guided_and_armed(self):
        self.command(MAV.MAV_CMD_DO_SET_MODE, 1, MODE_GUIDED)
        self.command(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1)

    def setpoint(self, t_ms=0, *, accel=(0.5, 0.5, 0.0), velocity=None, frame=1, mask=None):
        if velocity is not None:
            sp = SetpointLocalNed(t_ms, 1, 1, frame, mask or 0x0DC7, velocity_m_s=velocity)
        else:
            sp = SetpointLocalNed(t_ms, 1, 1, frame, mask or 0x0C3F, accel_m_s2=accel)
        return self.send(sp)


def acks(inbound):
    return [
        (i.message.command, i.message.result) for i in inbound if isinstance(i.message, CommandAck)
    ]


def of_type(inbound, cls):
    return [i.message for i in inbound if isinstance(i.message, cls)]


# --------------------------------------------------------------------------- determinism


def test_episode_stepper_follows_run_episode_exactly():
    from companion.nav.config import load_pilot_config
    from companion.nav.pilot import Pilot
    from simbridge.sim.episode import run_episode

    seed = 0
    sc = load_scenario("swirl").resolve(episode_streams(seed))
    config = load_pilot_config(None)
    ref = run_episode(sc, config, seed=seed, wire_float32=True)
    streams = episode_streams(seed)
    stepper = EpisodeStepper(sc, noise_rng=streams.noise)
    pilot = Pilot(config, rng=streams.exploration)
    while not stepper.done:
        u, _ = pilot.step(stepper.observe())
        stepper.advance(u)
    assert stepper.n == ref.steps and stepper.reached == ref.reached
    np.testing.assert_array_equal(np.array(stepper.states), ref.states)
    assert stepper.cost == ref.cost


def test_lockstep_over_a_signed_memory_link_equals_run_episode():
    from companion.nav.config import load_pilot_config
    from companion.nav.pilot import Pilot
    from simbridge.sim.episode import run_episode

    seed = 3
    sc = load_scenario("swirl").resolve(episode_streams(seed))
    config = load_pilot_config(None)
    ref = run_episode(sc, config, seed=seed, wire_float32=True)
    loop = Loop(sc=sc, key=KEY, seed=seed, pilot=Pilot(config, rng=exploration_rng(seed)))
    assert loop.run(30.0, dt=0.001, until=lambda: loop.vehicle.stepper.done)
    s = loop.vehicle.summary()
    np.testing.assert_array_equal(np.array(s["states"]), ref.states)
    assert s["steps"] == ref.steps and s["reached"] == ref.reached
    assert s["setpoints_applied"] == ref.steps
    assert s["late_setpoints"] == s["missing_setpoints"] == s["failsafes"] == 0
    assert loop.runner.steps == ref.steps


def test_exploration_rng_is_the_episode_exploration_stream():
    a = exploration_rng(42).uniform(-2, 2, size=(5, 2))
    b = episode_streams(42).exploration.uniform(-2, 2, size=(5, 2))
    np.testing.assert_array_equal(a, b)


# --------------------------------------------------------------------------- vehicle


def test_every_command_long_is_acknowledged():
    loop = Loop(runner=False)
    fc = FakeCompanion(loop)
    assert acks(fc.command(12345)) == [(12345, MAV.MAV_RESULT_UNSUPPORTED)]
    assert acks(fc.command(MAV.MAV_CMD_DO_SET_MODE, 1, 99)) == [(176, MAV.MAV_RESULT_DENIED)]
    assert acks(fc.command(MAV.MAV_CMD_DO_SET_MODE, math.nan, 4)) == [(176, MAV.MAV_RESULT_DENIED)]
    assert acks(fc.command(MAV.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 1e5)) == [
        (511, MAV.MAV_RESULT_DENIED)
    ]
    # an item that does not exist: set_current_cmd fails, MAV_RESULT_FAILED (GCS_Common.cpp)
    assert acks(fc.command(MAV.MAV_CMD_DO_SET_MISSION_CURRENT, 5)) == [
        (224, MAV.MAV_RESULT_FAILED)
    ]
    got = fc.command(MAV.MAV_CMD_REQUEST_MESSAGE, MAV.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert acks(got) == [(512, MAV.MAV_RESULT_ACCEPTED)] and of_type(got, AutopilotVersion)
    got = fc.command(MAV.MAV_CMD_REQUEST_MESSAGE, MAV.MAVLINK_MSG_ID_LOCAL_POSITION_NED)
    assert of_type(got, LocalPositionNed)[0].time_boot_ms == 0
    assert acks(fc.command(MAV.MAV_CMD_DO_SET_MODE, 1, MODE_GUIDED)) == [(176, 0)]
    got = fc.command(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert acks(got) == [(400, 0)]
    hb = of_type(got, Heartbeat)[-1]
    assert hb.armed and hb.custom_mode == MODE_GUIDED and hb.type == MAV.MAV_TYPE_SUBMARINE
    assert hb.autopilot == MAV.MAV_AUTOPILOT_ARDUPILOTMEGA
    assert loop.vehicle.handler_errors == 0


def test_message_interval_disables_and_restores_a_stream():
    loop = Loop(runner=False)
    fc = FakeCompanion(loop)
    assert acks(fc.command(MAV.MAV_CMD_SET_MESSAGE_INTERVAL, MAV.MAVLINK_MSG_ID_ODOMETRY, -1)) == [
        (511, 0)
    ]
    loop.clock.t += 0.2
    assert not of_type(fc.send(), Odometry)
    fc.command(MAV.MAV_CMD_SET_MESSAGE_INTERVAL, MAV.MAVLINK_MSG_ID_ODOMETRY, 0)
    loop.clock.t += 0.2
    assert of_type(fc.send(), Odometry)


def vehicle_datagrams(loop: Loop, since: int = 0) -> list[list]:
    """The vehicle's datagrams from the ``since``-th on, each decoded on its own (as the
    :class:`FakeCompanion`, 1/191, gets them)."""
    decoder = MavlinkLink(MemoryTransport("decoder"), 1, 191)
    out = []
    for data in loop.va.sent[since:]:
        decoder.transport.inject(data, "vehicle")
        out.append([i.message for i in decoder.recv()])
    return out


def step_datagrams(loop: Loop, since: int) -> list[tuple[int, list]]:
    """(time_boot_ms, datagram) of each datagram with a LOCAL_POSITION_NED (one each)."""
    out = []
    for datagram in vehicle_datagrams(loop, since):
        positions = [m for m in datagram if isinstance(m, LocalPositionNed)]
        if positions:
            assert len(positions) == 1, datagram
            out.append((positions[0].time_boot_ms, datagram))
    return out


def lockstep_steps(fc: FakeCompanion, steps: int, **setpoint) -> int:
    """Arm, then answer ``steps`` observations with the wall clock nearly still (10 ms a step,
    a lockstep run at 100 steps/s); the index of the first datagram sent from the arming on."""
    loop = fc.loop
    fc.command(MAV.MAV_CMD_DO_SET_MODE, 1, MODE_GUIDED)
    since = len(loop.va.sent)
    fc.command(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    for _ in range(steps):
        loop.clock.t += 0.01
        fc.setpoint(loop.vehicle.t_ms, **setpoint)
    return since


def before(datagram: list, cls: type, other: type) -> bool:
    """``cls``'s message comes before ``other``'s in the datagram."""
    kinds = [type(m) for m in datagram]
    return kinds.index(cls) < kinds.index(other)


@pytest.mark.parametrize("interval_us, every", [(100_000, 1), (50_000, 1), (1_000_000, 10)])
def test_lockstep_streams_go_by_vehicle_time_in_the_steps_datagrams(interval_us, every):
    """Lockstep: a stream of period P goes out on the first step at or past its due vehicle
    time, in that step's datagram before LOCAL_POSITION_NED, built from that step's state;
    the wall clock (here 10 ms a step) does not matter."""
    loop = Loop(runner=False)
    fc = FakeCompanion(loop)
    fc.command(MAV.MAV_CMD_SET_MESSAGE_INTERVAL, MAV.MAVLINK_MSG_ID_ATTITUDE, interval_us)
    steps = step_datagrams(loop, lockstep_steps(fc, 25))
    assert [t for t, _ in steps] == [100 * n for n in range(26)]  # no resend: one per step
    for t, datagram in steps:
        attitudes = [m for m in datagram if isinstance(m, Attitude)]
        times = [m.time_boot_ms for m in datagram if isinstance(m, SystemTime)]
        assert times == ([t] if t % 1000 == 0 else []), (t, datagram)  # telemetry_period_s
        if (t // 100) % every:
            assert not attitudes, (t, datagram)
            continue
        assert [a.time_boot_ms for a in attitudes] == [t], (t, datagram)
        assert before(datagram, Attitude, LocalPositionNed)


def test_lockstep_interval_changes_apply_from_the_next_step_and_requests_at_once():
    loop = Loop(runner=False)
    fc = FakeCompanion(loop)
    since = lockstep_steps(fc, 3)  # the default 1 s: ATTITUDE at 0 ms only
    got = fc.command(MAV.MAV_CMD_REQUEST_MESSAGE, MAV.MAVLINK_MSG_ID_ATTITUDE)
    assert [a.time_boot_ms for a in of_type(got, Attitude)] == [300]  # at once, alone
    fc.command(MAV.MAV_CMD_SET_MESSAGE_INTERVAL, MAV.MAVLINK_MSG_ID_ATTITUDE, 200_000)
    for _ in range(4):
        fc.setpoint(loop.vehicle.t_ms)
    fc.command(MAV.MAV_CMD_SET_MESSAGE_INTERVAL, MAV.MAVLINK_MSG_ID_ATTITUDE, -1)
    for _ in range(3):
        fc.setpoint(loop.vehicle.t_ms)
    sent = [m.time_boot_ms for d in vehicle_datagrams(loop, since) for m in d
            if isinstance(m, Attitude)]  # fmt: skip
    assert sent == [0, 300, 400, 600] and loop.vehicle.t_ms == 1000


def test_lockstep_the_arming_ack_arrives_with_the_first_observation():
    """The first observation (with every wall stream due at 0 ms) and the arming's COMMAND_ACK
    share a datagram: a companion handles a datagram whole, so it starts on the ACK and answers
    that observation at once, with no resend."""
    loop = Loop(runner=False)
    fc = FakeCompanion(loop)
    fc.command(MAV.MAV_CMD_DO_SET_MODE, 1, MODE_GUIDED)
    since = len(loop.va.sent)
    fc.command(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    [first] = [d for d in vehicle_datagrams(loop, since)
               if any(isinstance(m, LocalPositionNed) for m in d)][:1]  # fmt: skip
    assert any(isinstance(m, CommandAck) for m in first)
    assert any(isinstance(m, SystemTime) for m in first)


def test_datagrams_keep_the_queue_order_and_never_split_a_step():
    """What a poll queues after a step's datagram (a command's answer) describes a later state:
    it goes after it, never before (a ground station saw MISSION_CURRENT 3, 2, 3 when it did)."""
    from simbridge.vehicle.autopilot import _DATAGRAM_MESSAGES, _datagrams

    step = tuple(Heartbeat(12, 3) for _ in range(11))
    ack = CommandAck(400, 0)
    assert _datagrams([step, ack]) == [[*step, ack]]
    loose = [CommandAck(i, 0) for i in range(10)]
    out = _datagrams([*loose, step, ack])
    assert [m for d in out for m in d] == [*loose, *step, ack]
    assert all(len(d) <= _DATAGRAM_MESSAGES for d in out)
    assert any(d[: len(step)] == list(step) for d in out)  # the step in one datagram


def _bluerov2_loop(pilot=None) -> Loop:
    """ArduSub on the BlueROV2 (heading 1 rad, still water, exact sensors) in lockstep, with a
    runner that asks for the vehicle's report when ``pilot`` is given."""
    from simbridge.sim.profiles import ArduSubProfile
    from simbridge.vehicle.ardusub import ArduSubVehicle

    sc = parse_scenario(
        {"disturbance": {"type": "none"}, "initial_state": [3.0, 2.0, 0.0, 0.0],
         "plant": {"model": "bluerov2", "heading": 1.0}, "observation": {"noise_std": 0.0},
         "episode": {"max_steps": 10_000, "reach_radius": 1e-6}},
        source="test",
    ).resolve(episode_streams(0))  # fmt: skip
    loop = Loop(runner=False, link_settings=LinkSettings(vehicle_report=True))
    streams = episode_streams(0)
    stepper = EpisodeStepper(
        sc, noise_rng=streams.noise, plant_rng=streams.plant, sensor_rng=streams.sensors
    )
    loop.vehicle = ArduSubVehicle(
        loop.vlink, stepper, profile=ArduSubProfile(sc.dt_s, accel_limit_m_s2=2.0),
        settings=VehicleSettings(lockstep=True), clock=loop.clock,
        say=lambda lvl, text: loop.events.append(text),
    )  # fmt: skip
    if pilot is not None:
        loop.pilot = pilot
        loop.new_runner(pilot)
    return loop


def test_lockstep_servo_output_raw_is_in_every_steps_datagram_on_the_bluerov2():
    """ArduSub on the BlueROV2: SERVO_OUTPUT_RAW and ATTITUDE asked at 100 ms are in each
    step's datagram with that step's time, motors and heading, before LOCAL_POSITION_NED."""
    from companion.mavlink.messages import ServoOutputRaw

    loop = _bluerov2_loop()
    v = loop.vehicle
    fc = FakeCompanion(loop)
    for mid in (MAV.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW, MAV.MAVLINK_MSG_ID_ATTITUDE):
        assert acks(fc.command(MAV.MAV_CMD_SET_MESSAGE_INTERVAL, mid, 100_000)) == [(511, 0)]
    fc.command(MAV.MAV_CMD_DO_SET_MODE, 1, MODE_GUIDED)
    fc.command(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    motors = []
    for _ in range(12):
        since = len(loop.va.sent)
        loop.clock.t += 0.01
        fc.setpoint(v.t_ms, velocity=(0.5, 0.0, 0.0))
        [(t, datagram)] = step_datagrams(loop, since)
        [servo] = [m for m in datagram if isinstance(m, ServoOutputRaw)]
        [attitude] = [m for m in datagram if isinstance(m, Attitude)]
        assert servo.time_usec == t * 1000 and attitude.time_boot_ms == t == v.t_ms
        assert before(datagram, ServoOutputRaw, LocalPositionNed)
        assert before(datagram, Attitude, LocalPositionNed)
        # built from that step's state, the one the vehicle is in now
        assert servo.servo_raw_us == v._servo_output_raw().servo_raw_us
        assert attitude.yaw_rad == np.float32(v._yaw_rad())
        motors.append(servo.servo_raw_us[:4])
    assert v.t_ms == 1200 and v.setpoints_applied == 12
    assert len(set(motors)) > 1 and motors[-1] != (1500,) * 4  # driven, changing


def test_invalid_setpoints_are_rejected_and_never_applied():
    loop = Loop(runner=False)
    fc = FakeCompanion(loop)
    fc.guided_and_armed()
    for accel in (
        (math.nan, 0.0, 0.0),
        (math.inf, 0.0, 0.0),
        (0.0, -25.0, 0.0),
        (0.0, 0.0, math.nan),
    ):
        fc.setpoint(0, accel=accel)
    fc.setpoint(0, frame=MAV.MAV_FRAME_BODY_NED)
    fc.setpoint(0, mask=0x0FFF)
    fc.setpoint(0, velocity=(math.nan, 0.0, 0.0))
    fc.setpoint(0, velocity=(11.0, 0.0, 0.0))
    fc.setpoint(500)  # a future state, in lockstep
    v = loop.vehicle
    assert v.link.counters.rejected_setpoint == 9
    assert v.stepper.n == 0 and v.setpoints_applied == 0
    got = fc.setpoint(0, accel=(5.0, -0.5, 0.0))  # valid, saturated to the actuator limit
    assert v.stepper.n == 1
    np.testing.assert_array_equal(v.stepper.commands[-1], [2.0, -0.5])
    echo = of_type(got, PositionTargetLocalNed)[0]
    assert echo.time_boot_ms == 0 and echo.accel_m_s2[0] == 5.0
    assert of_type(got, LocalPositionNed)[0].time_boot_ms == 100
    assert v.handler_errors == 0


def test_velocity_setpoints_use_a_deadbeat_loop():
    loop = Loop(runner=False)
    fc = FakeCompanion(loop)
    fc.guided_and_armed()
    fc.setpoint(0, velocity=(0.6, 0.1, 0.0))
    v0 = loop.vehicle.stepper.states[0][2:]
    expected = np.clip((np.array([0.6, 0.1]) - v0) / 0.1, -2.0, 2.0)
    np.testing.assert_allclose(loop.vehicle.stepper.commands[-1], expected, atol=1e-6)


def test_setpoints_are_ignored_unless_armed_in_guided():
    loop = Loop(runner=False)
    fc = FakeCompanion(loop)
    fc.setpoint(0)
    fc.command(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1)  # armed but MANUAL
    fc.setpoint(0)
    assert loop.vehicle.setpoints_ignored == 2 and loop.vehicle.stepper.n == 0


def test_foreign_systems_are_ignored_and_the_gcs_is_answered():
    loop = Loop(runner=False)
    stranger = FakeCompanion(loop, sysid=7)
    assert acks(stranger.command(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1)) == []
    assert not loop.vehicle.armed and loop.vlink.counters.ignored_foreign == 1
    gcs = FakeCompanion(loop, sysid=255, compid=190)
    assert acks(gcs.command(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1)) == [(400, 0)]
    assert loop.vehicle.armed


def test_unsigned_commands_are_rejected_with_signing():
    loop = Loop(runner=False, key=KEY)
    plain = FakeCompanion(loop)
    plain.command(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    wrong = FakeCompanion(loop, key=bytes(32))
    wrong.command(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert not loop.vehicle.armed
    c = loop.vlink.counters
    assert c.rejected_unsigned == 1 and c.rejected_bad_signature == 1


def test_realtime_counts_late_and_missing_setpoints():
    loop = Loop(lockstep=False, runner=False)
    fc = FakeCompanion(loop)
    fc.guided_and_armed()
    fc.setpoint(0)
    loop.clock.t += 0.1
    fc.send()  # tick: step 0 integrated with the on-time setpoint
    loop.clock.t += 0.1
    fc.send()  # tick: no answer for state 1 -> missing, latest setpoint applies
    fc.setpoint(100)  # an answer to state 1, now that state 2 is current -> late
    v = loop.vehicle
    assert v.stepper.n == 2 and v.setpoints_applied == 2
    assert v.missing_setpoints == 1 and v.late_setpoints == 1


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    st.lists(
        st.one_of(
            st.binary(max_size=200),
            st.tuples(
                st.integers(0, 1000),
                st.lists(
                    st.floats(allow_nan=True, allow_infinity=True, width=32), min_size=7, max_size=7
                ),
            ),
            st.tuples(
                st.integers(0, 2**16 - 1),
                st.integers(0, 20),
                st.floats(allow_nan=True, allow_infinity=True, width=32),
            ),
        ),
        max_size=20,
    )
)
def test_the_vehicle_survives_anything(items):
    loop = Loop(runner=False)
    fc = FakeCompanion(loop)
    fc.guided_and_armed()
    for item in items:
        if isinstance(item, bytes):
            loop.va.inject(item)
            loop.vehicle.poll(0.0)
        elif len(item) == 2:
            fc.send(CommandLong(item[0], tuple(item[1]), 1, 1))
        else:
            mask, frame, value = item
            fc.send(
                SetpointLocalNed(0, 1, 1, frame, mask, (value,) * 3, (value,) * 3, (value,) * 3)
            )
    assert loop.vehicle.handler_errors == 0
    assert all(np.all(np.isfinite(s)) for s in loop.vehicle.stepper.states)


# --------------------------------------------------------------------------- failsafes


def test_failsafes_then_a_new_companion_resumes_control():
    loop = Loop(lockstep=False)
    assert loop.run(3.0, until=lambda: loop.vehicle.setpoints_applied >= 10)
    v = loop.vehicle
    # the companion dies: nothing from it any more
    assert loop.run(1.2, runner=False, until=lambda: v.failsafe)
    assert v.armed and v._system_status() == MAV.MAV_STATE_CRITICAL
    assert any("no setpoint" in e for e in loop.events)
    applied = v.setpoints_applied
    assert loop.run(5.0, runner=False, until=lambda: not v.armed)
    assert any("heartbeat" in e and "disarmed" in e for e in loop.events)
    assert v.failsafe_counts == {"setpoint": 1, "heartbeat": 1}
    assert 8 <= v.missing_setpoints <= 12  # the second of silence before the failsafe
    # a new companion process
    loop.new_runner(StubPilot())
    assert loop.run(3.0, until=lambda: v.setpoints_applied >= applied + 10)
    assert v.armed and not v.failsafe and v._system_status() == MAV.MAV_STATE_ACTIVE


def test_lockstep_handshake_goes_on_while_the_kernels_compile_and_arming_waits_for_them():
    """companion --lockstep: the runner holds only the arming step on its arm gate (a real
    KernelGate whose load is held by the test: a 'compile' of any length), polls meanwhile
    (heartbeats out, the vehicle's messages in) and arms once the gate opens.  The vehicle is
    simbridge's ideal one, whose 1 s setpoint failsafe (wall clock, from armed + GUIDED) would
    fire during a wait after arming: disarmed, it does not."""
    import threading

    from companion.nav.kernels import KernelGate

    said: list[str] = []
    loaded = threading.Event()
    gate = KernelGate(
        cold=True, compile_fn=lambda: None, load_fn=loaded.wait, release_fn=lambda: 0.0,
        say=lambda level, text: said.append(text),
    ).start()  # fmt: skip
    loop = Loop(runner=False)
    r = loop.new_runner(loop.pilot, arm_gate=gate)
    v = loop.vehicle
    assert not loop.run(5.0, until=lambda: v.armed or r.steps > 0)  # 5 s > the failsafe's 1 s
    assert r.state is RunnerState.HANDSHAKE and v.mode == MODE_GUIDED and not v.armed
    assert r._steps[0].name == "arming" and r._steps[0].tries == 0  # held, never sent
    assert v.failsafe_counts == {"setpoint": 0, "heartbeat": 0} and not v.started
    assert v._last_companion_hb_s > loop.clock.t - 1.5  # the runner kept polling
    assert [t for t in said if t.startswith("lockstep: handshake done up to arming")]
    assert not any("control starts" in e for e in loop.events)
    loaded.set()
    assert gate.wait(10.0)
    assert loop.run(2.0, until=lambda: r.steps >= 5)
    assert v.armed and sum(v.failsafe_counts.values()) == 0
    assert r.handshake_failures == 0 and gate.status()["waited_s"] > 0.0


def test_runner_velocity_mode_sends_estimate_plus_accel_times_lead():
    loop = Loop(
        pilot=StubPilot((1.0, -1.0)),
        link_settings=LinkSettings(setpoint_mode=SetpointMode.VELOCITY, velocity_lead_s=0.1),
    )
    assert loop.run(1.0, until=lambda: loop.vehicle.stepper.n >= 3)
    v = loop.vehicle.stepper
    obs0 = v.observations[0]
    expected = obs0[2:] + np.array([1.0, -1.0]) * 0.1  # v̂ + a·lead (v̂ = o_n for the stub)
    np.testing.assert_allclose(
        v.commands[0], np.clip((expected - v.states[0][2:]) / 0.1, -2, 2), atol=1e-5
    )
    assert loop.vlink.counters.rejected_setpoint == 0


def test_runner_link_loss_then_handshake_again_and_pilot_restart():
    loop = Loop(lockstep=False)
    r = loop.runner
    assert loop.run(2.0, until=lambda: r.steps >= 5)
    assert loop.run(1.5, vehicle=False, until=lambda: r.state is RunnerState.WAITING)
    assert r.link_losses == 1 and any("link lost" in e for e in loop.events)
    steps = r.steps
    assert loop.run(3.0, until=lambda: r.steps >= steps + 5)
    assert r.handshakes == 2 and loop.pilot.restarts == 1


def test_runner_gives_a_clear_handshake_timeout():
    clock = FakeClock()
    a, b = MemoryTransport.pair()
    vehicle = MavlinkLink(a, 1, 1, clock=clock)
    runner = Runner(
        MavlinkLink(b, 1, 191, clock=clock),
        StubPilot(),
        dt_s=0.1,
        settings=LinkSettings(ack_timeout_s=0.1, retries=2, max_handshake_failures=1),
        clock=clock,
        say=lambda *_: None,
    )
    vehicle.send(Heartbeat(12, 3))  # a vehicle that never acknowledges
    with pytest.raises(HandshakeTimeout, match="stream interval after 2 tries"):
        for _ in range(100):
            vehicle.send(LocalPositionNed(0, 1.0, 1.0))
            runner.poll(0.0)
            clock.t += 0.05


def test_runner_steps_once_per_observation():
    loop = Loop()
    r = loop.runner
    assert loop.run(1.0, until=lambda: r.state is RunnerState.ACTIVE)
    vehicle_side = MavlinkLink(MemoryTransport(), 1, 1)  # frames as the vehicle would send
    before = len(loop.pilot.observations)
    obs = LocalPositionNed(777_000, 1.0, 2.0, 0.0, 0.1, 0.2, 0.0)
    for _ in range(3):
        r.link.transport.inject(
            vehicle_side.encode(obs, Odometry(777_000_000, (1, 2, 0), (0.1, 0.2, 0)))
        )
        r.poll(0.0)
    assert len(loop.pilot.observations) == before + 1
    assert r.setpoints_resent >= 2


def test_runner_pauses_when_the_operator_disarms_and_resumes_on_rearm():
    loop = Loop(lockstep=False)
    r = loop.runner
    assert loop.run(2.0, until=lambda: r.steps >= 3)
    gcs = MavlinkLink(MemoryTransport(), 255, 190)
    loop.va.inject(gcs.encode(CommandLong(400, (0.0,) * 7, 1, 1)))  # operator disarms
    assert loop.run(1.5, until=lambda: r.state is RunnerState.PAUSED)
    steps = r.steps
    loop.run(0.5)
    assert r.steps == steps  # no stepping while paused
    loop.va.inject(gcs.encode(CommandLong(400, (1.0,) + (0.0,) * 6, 1, 1)))  # and re-arms
    assert loop.run(2.0, until=lambda: r.steps >= steps + 3)
    assert loop.pilot.restarts == 1 and r.handshakes == 1


def test_runner_notices_a_restarted_vehicle():
    loop = Loop(lockstep=False)
    r = loop.runner
    assert loop.run(2.0, until=lambda: r.steps >= 5)
    restarted = Loop(lockstep=False, runner=False)
    restarted.clock = loop.clock
    new = Vehicle(
        MavlinkLink(restarted.va, 1, 1, clock=loop.clock),
        EpisodeStepper(scenario(max_steps=10_000), noise_rng=np.random.default_rng(0)),
        settings=VehicleSettings(),
        clock=loop.clock,
        say=lambda *_: None,
    )
    _connect(restarted.va, r.link.transport)
    loop.vehicle = new
    assert loop.run(3.0, until=lambda: r.vehicle_restarts == 1 and r.state is RunnerState.ACTIVE)
    assert loop.run(2.0, until=lambda: new.setpoints_applied >= 3)


@pytest.mark.parametrize("lockstep", [True, False], ids=["lockstep", "real time"])
def test_stale_or_replayed_observations_are_counted_never_a_restart(lockstep):
    """LOCAL_POSITION_NED earlier than the last step's, between the vehicle's own (a reordered
    UDP datagram, or a signed frame replayed from another of the vehicle's channels, which
    passes the signature check): counted, ignored, and the run goes on.  Taking it for a
    vehicle restart redid the handshake on every such datagram."""
    loop = Loop(lockstep=lockstep)
    r = loop.runner
    assert loop.run(2.0, until=lambda: r.steps >= 5)
    old = MavlinkLink(MemoryTransport(), 1, 1)  # the vehicle's identity, an old time
    for _ in range(3):
        for t_ms in (0, 100, 200):  # a burst inside restart_confirm_s, polled one by one
            r.link.transport.inject(old.encode(LocalPositionNed(t_ms, 50.0, 50.0)))
            r.poll(0.0)
        steps = r.steps
        assert loop.run(2.0, until=lambda steps=steps: r.steps >= steps + 3)
    assert r.vehicle_restarts == 0 and r.handshakes == 1 and r.state is RunnerState.ACTIVE
    assert r.stale_observations == 9
    assert all(abs(o[0]) < 20 for o in loop.pilot.observations)
    assert r.summary()["stale_observations"] == 9


def test_runner_ignores_spoofed_telemetry_with_signing():
    loop = Loop(key=KEY)
    r = loop.runner
    assert loop.run(1.0, until=lambda: r.steps >= 1)
    spoofer = MavlinkLink(MemoryTransport(), 1, 1)  # unsigned, claims to be the vehicle
    r.link.transport.inject(spoofer.encode(LocalPositionNed(999_000, 50.0, 50.0)))
    other = MavlinkLink(MemoryTransport(), 2, 1, signing_key=KEY)  # another system
    r.link.transport.inject(other.encode(LocalPositionNed(999_000, 50.0, 50.0)))
    r.poll(0.0)
    assert all(abs(o[0]) < 20 for o in loop.pilot.observations)
    c = r.link.counters
    assert c.rejected_unsigned == 1 and c.ignored_foreign == 1


def test_shutdown_disarms_the_vehicle():
    loop = Loop()
    r = loop.runner
    assert loop.run(1.0, until=lambda: r.steps >= 2)
    loop.clock.auto_s = 0.01  # _disarm waits on the clock; nobody answers in this thread
    r.shutdown()
    loop.clock.auto_s = 0.0
    loop.vehicle.poll(0.0)
    assert not loop.vehicle.armed
    assert any("disarmed" in e for e in loop.events)


def test_statustext_on_events_and_summary_keys():
    loop = Loop()
    got = []
    loop.run(1.0, until=lambda: loop.runner.steps >= 2)
    for data in loop.va.sent:
        got += MavlinkLink(MemoryTransport(), 255, 190)._mav.parse_buffer(data) or []
    texts = [m.text for m in got if m.get_type() == "STATUSTEXT"]
    assert "armed" in texts and "mode GUIDED" in texts
    s = loop.vehicle.summary()
    for key in ("reached", "steps", "cost", "setpoints_applied", "late_setpoints", "failsafes"):
        assert key in s
    for key in (
        "received",
        "bad_data",
        "rejected_signature",
        "ignored_foreign",
        "rejected_setpoint",
        "handler_errors",
    ):
        assert key in s["link"]
    assert s["link"]["handler_errors"] == 0
    assert isinstance(StatusText(0, "x"), StatusText)


# --------------------------------------------------------------------------- CLIs


def test_simbridge_registers_run_demo_and_bench_loop():
    from simbridge.cli import build_parser

    parser, handlers = build_parser()
    assert {"run", "demo", "bench-loop"} <= set(handlers)
    args = parser.parse_args(
        ["run", "--out", "udpout:127.0.0.1:1", "--out", "udpout:127.0.0.1:2", "--lockstep"]
    )
    assert args.out == ["udpout:127.0.0.1:1", "udpout:127.0.0.1:2"] and args.lockstep


def test_companion_inspect_dispatches_to_its_module(monkeypatch):
    from companion import cli

    seen = []
    fake = types.ModuleType("companion.log.inspect")
    fake.main = lambda argv: seen.append(argv) or 7
    monkeypatch.setitem(sys.modules, "companion.log.inspect", fake)
    assert cli.main(["inspect", "log.mcap", "--json"]) == 7
    assert seen == [["log.mcap", "--json"]]


def test_companion_parser_defaults():
    from companion.cli import build_parser

    args = build_parser().parse_args([])
    assert args.udp is None and args.setpoint == "velocity" and args.log_dir == "logs"


def test_after_the_episode_the_vehicle_sleeps_until_its_next_timer():
    """The linger after the end does not spin: the resend timer only counts while waiting."""
    loop = Loop(sc=scenario(max_steps=3, reach_radius=0.0))
    assert loop.run(10.0, until=lambda: loop.vehicle.stepper.done)
    loop.run(0.5)  # past every resend deadline
    assert loop.vehicle.stepper.end_reason == "step_cap"
    assert loop.vehicle._timeout_s() > 0.0


def test_the_companion_says_so_when_positions_stop_while_it_is_in_control():
    loop = Loop(lockstep=False)
    r = loop.runner
    assert loop.run(3.0, until=lambda: r.steps >= 5)
    loop.vehicle._step_every[MAV.MAVLINK_MSG_ID_LOCAL_POSITION_NED] = 0  # telemetry goes on
    assert loop.run(3.0, until=lambda: r.not_following >= 1)
    assert r.state is RunnerState.ACTIVE and r.link_losses == 0
    assert any("no LOCAL_POSITION_NED" in e and "position estimate" in e for e in loop.events)
    steps = r.steps
    loop.vehicle._step_every[MAV.MAVLINK_MSG_ID_LOCAL_POSITION_NED] = 1
    assert loop.run(3.0, until=lambda: r.steps >= steps + 5)
    assert r.not_following == 1  # counted once per silence


@pytest.mark.parametrize("lockstep, speedup, expected_s", [(True, 5.0, 0.02), (True, 1.0, 0.1),
                                                           (False, 5.0, 0.1)])  # fmt: skip
def test_speedup_shortens_the_self_flown_lockstep_tick_only(lockstep, speedup, expected_s):
    """``simbridge run --speedup``: in lockstep the modes ArduSub flies itself step every
    dt / speedup of wall time; real time keeps dt (its failsafes are wall-clock)."""
    from simbridge.sim.profiles import ArduSubProfile
    from simbridge.vehicle.ardusub import ArduSubVehicle

    sc = scenario(max_steps=100)
    vehicle = ArduSubVehicle(
        MavlinkLink(MemoryTransport("vehicle"), 1, 1, clock=FakeClock()),
        EpisodeStepper(sc, noise_rng=episode_streams(0).noise),
        profile=ArduSubProfile(sc.dt_s, accel_limit_m_s2=2.0),
        settings=VehicleSettings(lockstep=lockstep, speedup=speedup),
        clock=FakeClock(),
    )
    assert vehicle._tick_s == pytest.approx(expected_s)


@pytest.mark.parametrize("bad", [0.0, -1.0, math.inf, math.nan])
def test_speedup_must_be_a_positive_number(bad):
    with pytest.raises(SimbridgeError, match="speedup: expected a positive number"):
        VehicleSettings(speedup=bad)


def test_speedup_without_lockstep_is_refused_before_anything_starts(capsys):
    from simbridge.cli import main as simbridge_main

    assert simbridge_main(["run", "--speedup", "3", "--no-log"]) != 0
    assert "--speedup 3: only with --lockstep" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("output", "pwm"),
    [(0.0, 1500), (1.0, 1900), (-1.0, 1100), (0.5, 1700), (0.0049, 1501), (-0.0049, 1498),
     (1.7, 1900), (-2.0, 1100)],
)  # fmt: skip
def test_motor_pwm_is_ardusubs_calc_thrust_to_pwm(output, pwm):
    # AP_Motors6DOF::calc_thrust_to_pwm: 1500 + 400 * output, truncated to an integer (C++'s
    # float -> int16_t), constrained to MOT_PWM_MIN/MAX
    from simbridge.sim.ardusub.motors import motor_pwm_us

    assert motor_pwm_us(output) == pwm


class ReportPilot(StubPilot):
    """A StubPilot that keeps what the runner hands it besides the observation."""

    def __init__(self) -> None:
        super().__init__(command=(0.3, 0.0))
        self.reports: list[dict] = []

    def step(self, obs, **report):
        self.reports.append(report)
        return super().step(obs)


def test_runner_hands_the_pilot_the_bluerov2s_heading_and_motors_with_every_observation():
    pilot = ReportPilot()
    loop = _bluerov2_loop(pilot)
    assert loop.run(5.0, until=lambda: loop.runner.steps >= 15)
    assert len(pilot.reports) >= 15 and all(pilot.reports)  # o_0's included
    v = loop.vehicle
    assert pilot.reports[0]["heading_rad"] == pytest.approx(1.0, abs=1e-6)  # float32 wire
    assert pilot.reports[-1]["heading_rad"] == np.float32(v._yaw_rad())
    # the motors of the datagram's step: driven once the setpoints come
    assert pilot.reports[0]["motors_pwm_us"].tolist() == [1500.0] * 4
    last_motors = list(v._servo_output_raw().servo_raw_us[:4])
    assert pilot.reports[-1]["motors_pwm_us"].tolist() == last_motors
    assert loop.runner.summary()["vehicle_reports"] == loop.runner.steps


def test_a_vehicle_without_motors_outputs_is_flown_without_reports_and_not_asked_for_attitude():
    """simbridge's ideal vehicle refuses SERVO_OUTPUT_RAW: the handshake goes on, ATTITUDE is
    not asked (its 1 s default stays), the Pilot gets the observation alone."""
    pilot = ReportPilot()
    loop = Loop(pilot=pilot, link_settings=LinkSettings(
        setpoint_mode=SetpointMode.ACCEL, vehicle_report=True))  # fmt: skip
    assert loop.run(5.0, until=lambda: loop.runner.steps >= 5)
    assert pilot.reports and not any(pilot.reports)
    assert any("motors' (SERVO_OUTPUT_RAW) stream refused" in e for e in loop.events)
    assert loop.vehicle._wall_period_s[MAV.MAVLINK_MSG_ID_ATTITUDE] == 1.0
    assert loop.runner.summary()["vehicle_reports"] == 0


def test_a_report_older_than_report_max_age_is_not_handed_on():
    pilot = ReportPilot()
    loop = _bluerov2_loop(pilot)
    r = loop.runner
    r._heading, r._motors = (0.5, 10.0), (np.full(4, 1600.0), 10.2)
    assert r._report(10.2) == {"heading_rad": 0.5, "motors_pwm_us": r._motors[0]}
    assert r._report(10.26) == {}  # the heading is 0.26 s old (report_max_age_s 0.25)
    r._heading = None
    assert r._report(10.2) == {}
