"""The companion's main loop: handshake, one Pilot step per new observation, setpoints, failsafes.

States (:class:`RunnerState`)::

    WAITING --vehicle HEARTBEAT--> HANDSHAKE --4 acks--> ACTIVE <--> PAUSED
       ^                               |                   |
       +------ telemetry silent for link_loss_timeout_s ---+  (and handshake timeouts)

* HANDSHAKE: SET_MESSAGE_INTERVAL(LOCAL_POSITION_NED, dt), with ``vehicle_report``
  SET_MESSAGE_INTERVAL(SERVO_OUTPUT_RAW, dt) then (ATTITUDE, dt) (optional: a refusal drops
  both and the rest goes on), REQUEST_MESSAGE(SYSTEM_TIME),
  DO_SET_MODE(GUIDED), ARM, each resent every ``ack_timeout_s`` (``retries`` tries) until its
  COMMAND_ACK says ACCEPTED; on timeout we say which step failed and start over.  With an
  ``arm_gate`` (``companion --lockstep``: the identification's kernels) the ARM step is not
  sent before ``arm_gate.ready()``: the rest of the handshake goes on while they load or
  compile, and a disarmed vehicle has no failsafe to fire meanwhile (see :class:`ArmGate`).
* ACTIVE: every LOCAL_POSITION_NED with a new ``time_boot_ms`` is one ``Pilot.step``; the
  setpoint echoes that ``time_boot_ms`` (the lockstep frame counter).  A repeated observation
  (the vehicle resending while it waits) gets the cached setpoint again, never a second step.
  ODOMETRY and SIM_STATE never drive a step (SIM_STATE is truth; the companion never uses it).
* Missions: with a :class:`~companion.navigator.MissionNavigator` the runner hands it every
  message and each step's state estimate, and sends what it returns (mission download,
  MISSION_ITEM_REACHED); the navigator moves the Pilot's goal.  AUTO (3) is flown like GUIDED.
* PAUSED: someone else disarmed the vehicle or left GUIDED (or AUTO); we stop sending and do
  not fight the operator; back to ACTIVE when it is armed in GUIDED (or AUTO) again.  After a
  link loss or a vehicle restart (its SYSTEM_TIME epoch changed, or ``time_boot_ms`` earlier
  than the last step's for ``restart_confirm_s`` with no later one between) the whole
  handshake is redone.  A lone earlier observation is a stale, reordered or replayed datagram:
  ignored and counted (``stale_observations``), never a restart.
* Whenever control resumes after an interruption the Pilot is ``restart()``-ed so no sample of
  its identification window links across the gap.

The loop is ``poll(timeout_s)`` on an injectable clock and link, so tests drive it in-process.

Size: one module on purpose. The runner is one state machine (waiting, handshake, active,
paused on link loss) over one link and one Pilot; split up, each state would reach into the others.
"""

from __future__ import annotations

import enum
import math
import sys
import time
from array import array
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol, cast

import numpy as np

from companion.errors import CompanionError, ConfigError, HandshakeTimeout
from companion.mavlink.link import Inbound, MavlinkLink
from companion.mavlink.messages import (
    MAV,
    MODE_AUTO,
    MODE_GUIDED,
    MODE_MANUAL,
    Attitude,
    CommandAck,
    CommandLong,
    Heartbeat,
    LocalPositionNed,
    Message,
    PositionTargetLocalNed,
    ServoOutputRaw,
    SetpointLocalNed,
    StatusText,
    SystemTime,
)
from companion.nav.navigation import velocity_setpoint

__all__ = [
    "ArmGate",
    "SetpointMode",
    "LinkSettings",
    "Runner",
    "RunnerState",
    "exploration_rng",
    "percentiles_us",
    "TYPE_MASK_ACCEL",
    "TYPE_MASK_VELOCITY",
    "UNREAD_IDS",
    "companion_link",
    "MODE_GUIDED",
    "MODE_MANUAL",
]

#: SET_POSITION_TARGET_LOCAL_NED type masks: acceleration only / velocity only.
TYPE_MASK_ACCEL = 0x0C3F
TYPE_MASK_VELOCITY = 0x0DC7
_FLOWN_MODES = (MODE_GUIDED,)  # in AUTO ArduSub flies its own mission: we stand by
#: Streams the vehicle sends that neither the runner nor the navigator reads: the companion's
#: link drops them undecoded, with every message we have no dataclass for (``skip_unmodelled``).
#: ArduSub streams ATTITUDE, GLOBAL_POSITION_INT, SYS_STATUS and SERVO_OUTPUT_RAW; simbridge's
#: vehicle adds ODOMETRY and SIM_STATE (truth): two of the four frames of a lockstep step.
UNREAD_IDS = frozenset(
    {
        MAV.MAVLINK_MSG_ID_ODOMETRY,
        MAV.MAVLINK_MSG_ID_SIM_STATE,
        MAV.MAVLINK_MSG_ID_ATTITUDE,
        MAV.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
        MAV.MAVLINK_MSG_ID_SYS_STATUS,
        MAV.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW,
    }
)
#: What the vehicle reports with each observation for the thrusters' field selection
#: (``LinkSettings.vehicle_report``): its heading and its motors' outputs.
REPORT_IDS = (MAV.MAVLINK_MSG_ID_ATTITUDE, MAV.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW)


def companion_link(
    transport: Any, *, signing_key: bytes | None = None, vehicle_report: bool = False
) -> MavlinkLink:
    """The companion's link: system 1, component 191 (MAV_COMP_ID_ONBOARD_COMPUTER), signing
    link id 1 when signed, and the frames of :data:`UNREAD_IDS` (but those of
    :data:`REPORT_IDS` with ``vehicle_report``) and of every unmodelled id dropped
    undecoded."""
    skip = UNREAD_IDS - set(REPORT_IDS) if vehicle_report else UNREAD_IDS
    return MavlinkLink(
        transport, system_id=1, component_id=191, signing_key=signing_key, signing_link_id=1,
        skip_ids=skip, skip_unmodelled=True,
    )  # fmt: skip


#: A refusal of these results ends the handshake at once (no point resending the command).
_REFUSALS = (MAV.MAV_RESULT_DENIED, MAV.MAV_RESULT_FAILED, MAV.MAV_RESULT_UNSUPPORTED)


class SetpointMode(enum.StrEnum):
    ACCEL = "accel"
    VELOCITY = "velocity"  # v̂ + a·dt, for a real ArduSub (ignores acceleration-only targets)


@dataclass(frozen=True)
class LinkSettings:
    """How the companion talks to its vehicle (times in seconds)."""

    heartbeat_period_s: float = 1.0
    link_loss_timeout_s: float = 1.0
    ack_timeout_s: float = 0.5
    retries: int = 5
    time_budget_s: float = 0.05  # observation received -> setpoint sent
    setpoint_mode: SetpointMode = SetpointMode.VELOCITY
    velocity_lead_s: float = 1.0  # velocity setpoints: v̂ + u * lead (PilotConfig.velocity_lead_s)
    target_system: int = 1
    target_component: int = 1
    max_handshake_failures: int | None = None  # None: keep trying forever
    report_period_s: float = 5.0  # how often "still waiting" is said
    # LOCAL_POSITION_NED earlier than the last stepped one is a vehicle restart only once such
    # observations have come for this long with none at or after it in between; before that
    # they are stale, reordered or replayed datagrams, ignored and counted
    restart_confirm_s: float = 0.3
    # after the vehicle refused a handshake step (no position estimate: GUIDED FAILED), try
    # again this long after, not at the next heartbeat (a DVL may find the bottom later)
    refusal_retry_s: float = 5.0
    # the vehicle must show it follows our setpoints this soon after control starts (vehicle
    # time): an echo in POSITION_TARGET_LOCAL_NED, or a velocity that answers them
    follow_check_s: float = 2.0
    # ask the vehicle for SERVO_OUTPUT_RAW and ATTITUDE at the control period in the handshake
    # (optional steps: a vehicle that refuses reports nothing) and hand the Pilot its heading
    # and motors with each observation, when they came within report_max_age_s of it
    vehicle_report: bool = False
    report_max_age_s: float = 0.25

    def __post_init__(self) -> None:
        for name in (
            "heartbeat_period_s",
            "link_loss_timeout_s",
            "ack_timeout_s",
            "time_budget_s",
            "report_period_s",
            "velocity_lead_s",
            "restart_confirm_s",
            "refusal_retry_s",
            "follow_check_s",
            "report_max_age_s",
        ):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ConfigError(f"{name}: expected a positive number of seconds, got {value!r}")
        if self.retries < 1:
            raise ConfigError(f"retries: expected an integer >= 1, got {self.retries}")
        for name in ("target_system", "target_component"):
            if not 1 <= getattr(self, name) <= 255:
                raise ConfigError(f"{name}: expected 1..255, got {getattr(self, name)}")
        if self.max_handshake_failures is not None and self.max_handshake_failures < 1:
            raise ConfigError(
                f"max_handshake_failures: expected >= 1 or None, got {self.max_handshake_failures}"
            )


class PilotLike(Protocol):
    def step(self, observation: np.ndarray, **report: Any) -> tuple[np.ndarray, Any]: ...

    def restart(self) -> None: ...


class ArmGate(Protocol):
    """What arming waits for (:class:`companion.nav.kernels.KernelGate` in lockstep).

    Why arming and not control: a lockstep vehicle stands still until it gets the setpoint of
    its state, and an armed one in GUIDED may have a failsafe that runs meanwhile (simbridge's
    ideal vehicle: no setpoint for 1 s on the wall clock, ``simbridge.vehicle.autopilot``).
    Disarmed, nothing runs: ArduSub's FS_GCS does nothing while the motors are disarmed
    (``ArduSub/failsafe.cpp`` ``failsafe_gcs_check``), and the episode starts at arming.  No
    keep-alive is needed, so none is sent.  ``hold(what)`` is called once when the runner
    starts to wait (the gate says so, and counts the wait)."""

    def ready(self) -> bool: ...

    def hold(self, what: str) -> None: ...


class RunnerState(enum.Enum):
    WAITING = "waiting for vehicle"
    HANDSHAKE = "handshake"
    ACTIVE = "active"
    PAUSED = "paused"


def exploration_rng(seed: int | None) -> np.random.Generator:
    """The Pilot's exploration stream for ``seed``: the 4th child of ``SeedSequence(seed)``,
    exactly ``simbridge.sim.scenario.episode_streams(seed).exploration`` (the companion does not
    import simbridge); None gives fresh OS entropy."""
    if seed is None:
        return np.random.default_rng()
    if seed < 0:
        raise ConfigError(f"seed: expected an integer >= 0, got {seed}")
    return np.random.default_rng(np.random.SeedSequence(seed).spawn(4)[3])


def percentiles_us(seconds: list[float]) -> dict[str, float | None]:
    """p50/p99/max/mean of durations in seconds, in microseconds (None when empty)."""
    if not seconds:
        return {"p50": None, "p99": None, "max": None, "mean": None}
    arr = np.asarray(seconds, dtype=float) * 1e6
    return {
        "mean": float(arr.mean()),
        "p50": float(np.percentile(arr, 50)),
        "p99": float(np.percentile(arr, 99)),
        "max": float(arr.max()),
    }


class PeriodCheck:
    """Is the vehicle's position period our ``dt_s``?  The model is identified and predicts
    per step of ``dt_s``; a vehicle whose LOCAL_POSITION_NED comes every 200 ms (a simulator
    stepping at 0.2 s, a stream rate set elsewhere) makes every estimate wrong by that factor.
    :meth:`add` takes the vehicle-time interval between consecutive observations and, once
    ``count`` intervals are in, returns a warning if their median is off by more than
    ``tolerance`` (relative), at most once."""

    def __init__(self, dt_s: float, *, count: int = 20, tolerance: float = 0.2) -> None:
        self.dt_ms = dt_s * 1000.0
        self.count = count
        self.tolerance = tolerance
        self._intervals_ms: list[int] = []

    def add(self, interval_ms: int) -> str | None:
        if len(self._intervals_ms) >= self.count or interval_ms <= 0:
            return None  # decided (said or not) once ``count`` are in
        self._intervals_ms.append(interval_ms)
        if len(self._intervals_ms) < self.count:
            return None
        median = float(np.median(self._intervals_ms))
        if abs(median - self.dt_ms) <= self.tolerance * self.dt_ms:
            return None
        return (
            f"the vehicle's position comes every {median:.0f} ms (median of {self.count}), but "
            f"dt_s is {self.dt_ms / 1000:g} s: the model's time step is wrong; set dt_s in the "
            "companion's config to the vehicle's period"
        )


class FollowCheck:
    """Does the vehicle follow our setpoints?  Decided ``window_s`` (vehicle time) after
    control starts, and again every ``window_s`` while it does not.

    It follows if it echoed a setpoint in POSITION_TARGET_LOCAL_NED (simbridge's ideal
    vehicle does; ArduSub sends none, and drops acceleration-only targets, so with
    ``needs_echo`` an echo is the only proof), or if its velocity answers the commands: over
    every window of ``lag_steps`` steps (overlapping), the observed velocity change regressed on
    the commanded one, ``sum(u_j dt)``, has a positive slope (under exploration the commands
    are independent of the observation noise).  :meth:`add` returns None while it follows or
    is undecided, else the reason (``"no echo"`` with ``needs_echo``, else ``"no
    response"``) once per transition to not following.
    """

    #: the regression decides on at least this many (overlapping) windows of ``lag_steps``
    MIN_WINDOWS = 8

    def __init__(
        self, window_s: float, dt_s: float, *, needs_echo: bool = False, lag_steps: int = 4
    ) -> None:
        self.window_ms = window_s * 1000.0
        self.dt_s = dt_s
        self.needs_echo = needs_echo  # acceleration setpoints: only an echo shows they are taken
        self.lag = lag_steps
        self.restart()

    def restart(self) -> None:
        self._start_ms: int | None = None
        self._v: list[np.ndarray] = []
        self._u: list[np.ndarray] = []
        self.following: bool | None = None  # None: not decided yet

    def echo(self) -> None:
        self.following = True

    def add(self, t_ms: int, velocity_m_s: np.ndarray, command: np.ndarray) -> str | None:
        if self.following:
            return None
        if self._start_ms is None:
            self._start_ms = t_ms
        self._v.append(np.array(velocity_m_s, dtype=float))
        self._u.append(np.array(command, dtype=float))
        if t_ms - self._start_ms < self.window_ms or len(self._v) < self.lag + self.MIN_WINDOWS:
            return None  # (a longer dt_s gives fewer samples a window: wait for enough)
        responds = not self.needs_echo and self._responds()
        was = self.following
        self._start_ms, self._v, self._u = t_ms, [], []
        if responds:
            self.following = True
            return None
        self.following = False
        if was is False:
            return None  # still not following: said already
        return "no echo" if self.needs_echo else "no response"

    def _responds(self) -> bool:
        v, u, lag = np.array(self._v), np.array(self._u), self.lag
        # every window, overlapping: with a fast velocity loop (ArduSub at a long dt_s, the
        # ideal vehicle's deadbeat loop) a window's change follows its last command more than
        # the sum, and four disjoint windows of 17 samples could all but cancel (a dt-0.2 run
        # that followed at a one-step correlation of 0.9 was said not to)
        k = np.arange(0, len(v) - lag)
        if k.size == 0:
            return False
        dv = np.stack([v[i + lag] - v[i] for i in k])  # (windows, 2)
        du = np.stack([u[i : i + lag].sum(axis=0) * self.dt_s for i in k])
        sxx = float(np.sum(du * du))
        return sxx > 0 and float(np.sum(du * dv)) / sxx > 0.0


@dataclass
class _HandshakeStep:
    name: str
    command: CommandLong
    tries: int = 0
    sent_s: float = -math.inf
    gated: bool = False  # not sent before the runner's arm_gate is ready
    # a refusal or a timeout drops this step and the rest of its group instead of failing the
    # handshake (the vehicle-report streams: a vehicle without motors outputs refuses them)
    optional_group: str | None = None


def _stderr(level: str, text: str) -> None:
    print(
        f"companion: {text}" if level == "info" else f"companion: {level}: {text}",
        file=sys.stderr,
        flush=True,
    )


class Runner:
    """Drive ``pilot`` from the vehicle at the other end of ``link``; see the module docstring.

    ``recorder`` (None: no logging) gets ``record_step(record, log_time_ns=, extra=)``,
    ``log_event(level, text, log_time_ns=)`` and ``close()``.
    """

    def __init__(
        self,
        link: MavlinkLink,
        pilot: PilotLike,
        *,
        dt_s: float,
        settings: LinkSettings | None = None,
        recorder: Any = None,
        clock: Callable[[], float] = time.monotonic,
        say: Callable[[str, str], None] = _stderr,
        navigator: Any = None,
        arm_gate: ArmGate | None = None,
    ) -> None:
        if not (math.isfinite(dt_s) and dt_s > 0):
            raise ConfigError(f"dt_s: expected a positive number of seconds, got {dt_s}")
        self.link = link
        self.pilot = pilot
        self.dt_s = dt_s
        self.settings = settings or LinkSettings()
        self.recorder = recorder
        self.navigator = navigator  # a MissionNavigator, or None
        self.arm_gate = arm_gate
        self._arm_held = False  # arm_gate.hold() was called
        self.recorder_stats: dict[str, Any] | None = None
        self.clock = clock
        self._say = say
        self.link.accept_system_ids = {self.settings.target_system}
        self.state = RunnerState.WAITING
        self.vehicle: Heartbeat | None = None
        self._steps: list[_HandshakeStep] = []
        self._stop = False
        now = clock()
        self._next_heartbeat_s = now
        self._last_rx_s = -math.inf
        self._last_report_s = now
        self._epoch_us: int | None = None
        self._last_t_ms: int | None = None
        # the first of a run of observations earlier than _last_t_ms (cleared by any other)
        self._backwards_since_s: float | None = None
        self._cached_setpoint: SetpointLocalNed | None = None
        self._restart_pilot = False
        self._retry_at_s = -math.inf  # no handshake before this (after a refusal)
        self._last_position_s = -math.inf  # the last LOCAL_POSITION_NED (wall clock)
        self._blind_said = False  # "no position" counted for this silence
        self._vehicle_text = ""  # its last STATUSTEXT: named when it refuses a step
        # its last ATTITUDE yaw and SERVO_OUTPUT_RAW motors 1-4, with when they came
        self._heading: tuple[float, float] | None = None
        self._motors: tuple[np.ndarray, float] | None = None
        self._follow = FollowCheck(
            self.settings.follow_check_s,
            self.dt_s,
            needs_echo=self.settings.setpoint_mode is SetpointMode.ACCEL,
        )
        self._period = PeriodCheck(self.dt_s)
        # statistics
        self.steps = 0
        self.setpoints_sent = 0
        self.setpoints_resent = 0
        self.deadline_misses = 0
        self.bad_observations = 0
        self.stale_observations = 0
        self.handshakes = 0
        self.handshake_failures = 0
        self.not_following = 0  # detections that the vehicle does not follow our setpoints
        self.link_losses = 0
        self.vehicle_restarts = 0
        self.vehicle_reports = 0  # steps given the vehicle's heading and motors (vehicle_report)
        # per-step figures for the summary's percentiles, 8 bytes each (a run lasts hours)
        self.latency_s = array("d")
        self.pilot_step_s = array("d")
        self.mpc_solve_s = array("d")
        self.update_wait_s = array("d")  # lockstep's waits for due updates (not deadline misses)
        self.fallbacks: dict[str, int] = {}

    # ------------------------------------------------------------------ public

    def request_stop(self) -> None:
        """Ask :meth:`run` to stop (safe from a signal handler)."""
        self._stop = True

    def run(self) -> None:
        """Poll until :meth:`request_stop`; then disarm the vehicle and close."""
        try:
            while not self._stop:
                self.poll(self._timeout_s())
        finally:
            self.shutdown()

    def poll(self, timeout_s: float = 0.0) -> None:
        """Receive what arrived within ``timeout_s``, react, and run the timers."""
        inbound = self.link.recv(timeout_s)
        newest: Inbound | None = None
        for item in inbound:
            if item.component_id != self.settings.target_component:
                continue
            self._last_rx_s = item.received_s
            self.link.set_peer(item.address)
            msg = item.message
            if isinstance(msg, LocalPositionNed):
                self._last_position_s = item.received_s
                if newest is None or msg.time_boot_ms >= newest.message.time_boot_ms:  # type: ignore[union-attr]
                    newest = item
            elif isinstance(msg, Attitude):
                self._heading = (float(msg.yaw_rad), item.received_s)
            elif isinstance(msg, ServoOutputRaw):
                self._motors = (np.array(msg.servo_raw_us[:4], dtype=float), item.received_s)
            else:
                self._on_message(msg)
        if newest is not None and self.state in (RunnerState.ACTIVE, RunnerState.PAUSED):
            self._on_observation(newest)
        self._timers(self.clock())

    def shutdown(self) -> None:
        """Disarm the vehicle if we may have armed it and it still answers; close everything."""
        try:
            if self._may_be_armed():
                self._disarm()
        finally:
            self._close_recorder()
            self.link.close()

    def _may_be_armed(self) -> bool:
        """Armed by us (ACTIVE), armed per its last heartbeat, or our arm command is out."""
        if self.vehicle is None or self.state is RunnerState.WAITING:
            return False
        first = self._steps[0] if self._steps else None
        arming = self.state is RunnerState.HANDSHAKE and (
            first is None
            or (first.command.command == MAV.MAV_CMD_COMPONENT_ARM_DISARM and first.tries > 0)
        )
        return self.state is RunnerState.ACTIVE or self.vehicle.armed or arming

    def summary(self) -> dict[str, Any]:
        return {
            "state": self.state.value,
            "steps": self.steps,
            "setpoints_sent": self.setpoints_sent,
            "setpoints_resent": self.setpoints_resent,
            "setpoint_mode": self.settings.setpoint_mode.value,
            "time_budget_s": self.settings.time_budget_s,
            "deadline_misses": self.deadline_misses,
            "bad_observations": self.bad_observations,
            "stale_observations": self.stale_observations,
            "latency_us": percentiles_us(self.latency_s),
            "pilot_step_us": percentiles_us(self.pilot_step_s),
            "mpc_solve_us": percentiles_us(self.mpc_solve_s),
            "update_waits": len(self.update_wait_s),
            "update_wait_us": percentiles_us(self.update_wait_s),
            "update_wait_s_total": float(sum(self.update_wait_s)),
            "fallbacks": sum(self.fallbacks.values()),
            "fallback_reasons": dict(self.fallbacks),
            "handshakes": self.handshakes,
            "handshake_failures": self.handshake_failures,
            "not_following": self.not_following,
            "link_losses": self.link_losses,
            "vehicle_restarts": self.vehicle_restarts,
            "vehicle_reports": self.vehicle_reports,
            "link": self.link.counters.as_dict(),
            "recorder": self._recorder_stats(),
            # late_updates, skipped_updates, failed_updates (and started, applied, rejected)
            **dict(getattr(self.pilot, "update_counters", None) or {}),
            **({} if self.navigator is None else {"mission_reached": list(self.navigator.reached)}),
        }

    def _recorder_stats(self) -> dict[str, Any] | None:
        """The log's counters (records, dropped, written, lost, write_errors, bytes), if any."""
        if self.recorder is not None:
            return dict(getattr(self.recorder, "stats", {}) or {})
        return self.recorder_stats

    # ------------------------------------------------------------------ messages

    def _on_message(self, msg: Message) -> None:
        if self.navigator is not None:
            self.link.send(*self.navigator.on_message(msg, self.clock()))
        if isinstance(msg, Heartbeat):
            self._on_heartbeat(msg)
        elif isinstance(msg, CommandAck):
            self._on_ack(msg)
        elif isinstance(msg, SystemTime) and msg.time_unix_usec > 0:
            epoch_us = int(msg.time_unix_usec) - int(msg.time_boot_ms) * 1000
            jumped = self._epoch_us is not None and abs(epoch_us - self._epoch_us) > 1_000_000
            self._epoch_us = epoch_us
            if jumped and self.state in (RunnerState.ACTIVE, RunnerState.PAUSED):
                self._vehicle_restarted("its SYSTEM_TIME epoch changed")
        elif isinstance(msg, StatusText):
            self._vehicle_text = msg.text
            self.say("info", f"vehicle says: {msg.text}")
        elif isinstance(msg, PositionTargetLocalNed):
            self._follow.echo()

    def _on_heartbeat(self, hb: Heartbeat) -> None:
        if hb.autopilot == MAV.MAV_AUTOPILOT_INVALID or hb.type in (
            MAV.MAV_TYPE_GCS,
            MAV.MAV_TYPE_ONBOARD_CONTROLLER,
        ):
            return
        self.vehicle = hb
        guided = hb.armed and hb.custom_mode in _FLOWN_MODES
        if self.state is RunnerState.WAITING:
            if self.clock() < self._retry_at_s:
                return
            self.say(
                "info",
                f"vehicle {self.settings.target_system} is there (type {hb.type}, mode "
                f"{hb.custom_mode}, {'armed' if hb.armed else 'disarmed'}): handshake",
            )
            self._begin_handshake()
        elif self.state is RunnerState.ACTIVE and not guided:
            if not hb.armed:
                what = "is disarmed"
            elif hb.custom_mode == MODE_AUTO:
                what = "flies its own mission in AUTO (we stand by: we log, we send nothing)"
            else:
                what = f"left GUIDED (mode {hb.custom_mode})"
            self.say(
                "warning",
                f"the vehicle {what}: setpoints stopped until it is armed in GUIDED again",
            )
            self.state = RunnerState.PAUSED
        elif self.state is RunnerState.PAUSED and guided:
            self.say("info", "the vehicle is armed in GUIDED again: control resumes")
            self._activate()

    def _on_ack(self, ack: CommandAck) -> None:
        if self.state is not RunnerState.HANDSHAKE or not self._steps:
            return
        step = self._steps[0]
        if ack.command != step.command.command:
            return
        if ack.result == MAV.MAV_RESULT_ACCEPTED:
            self._steps.pop(0)
            if self._steps:
                self._send_step(self.clock())
            elif self.vehicle is not None and self.vehicle.custom_mode == MODE_AUTO:
                self.say("info", "the vehicle flies its own mission in AUTO: we stand by")
                self._activate()
                self.state = RunnerState.PAUSED
            else:
                self.say("info", "handshake done: GUIDED and armed, control starts")
                self._activate()
        elif ack.result in _REFUSALS and step.optional_group is not None:
            self._skip_group(step, f"refused (MAV_RESULT {ack.result})")
        elif ack.result in _REFUSALS:
            self._handshake_refused(step, ack.result, self.clock())
        elif ack.result != MAV.MAV_RESULT_IN_PROGRESS:
            self.say("warning", f"the vehicle refused {step.name} (MAV_RESULT {ack.result})")

    def _report_steps(self, cmd: Callable[..., CommandLong]) -> list[_HandshakeStep]:
        """With ``vehicle_report``: SERVO_OUTPUT_RAW, then (if the vehicle took that) ATTITUDE,
        at the control period; optional steps, so a vehicle without motors' outputs (the
        paper plant) is flown as before and is not asked for ATTITUDE either."""
        if not self.settings.vehicle_report:
            return []
        interval_us = round(self.dt_s * 1e6)
        return [
            _HandshakeStep(
                f"the {what} stream", cmd(MAV.MAV_CMD_SET_MESSAGE_INTERVAL, mid, interval_us),
                optional_group="vehicle report",
            )  # fmt: skip
            for what, mid in (
                ("motors' (SERVO_OUTPUT_RAW)", MAV.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW),
                ("heading's (ATTITUDE)", MAV.MAVLINK_MSG_ID_ATTITUDE),
            )
        ]

    def _report(self, now: float) -> dict[str, Any]:
        """``Pilot.step``'s heading and motors keywords, with ``vehicle_report``, when both came
        within ``report_max_age_s`` of ``now`` (else none)."""
        heading, motors, age = self._heading, self._motors, self.settings.report_max_age_s
        if not self.settings.vehicle_report or heading is None or motors is None:
            return {}
        if now - heading[1] > age or now - motors[1] > age:
            return {}
        return {"heading_rad": heading[0], "motors_pwm_us": motors[0]}

    def _vehicle_restarted(self, why: str) -> None:
        self.vehicle_restarts += 1
        self.say("warning", f"the vehicle restarted ({why}): redoing the handshake")
        self._last_t_ms = None
        self._begin_handshake()

    def _on_observation(self, item: Inbound) -> None:
        lpn = cast(LocalPositionNed, item.message)
        t_ms = int(lpn.time_boot_ms)
        if self._last_t_ms is not None and t_ms < self._last_t_ms:
            now = item.received_s
            if self._backwards_since_s is None:
                self._backwards_since_s = now
            if now - self._backwards_since_s >= self.settings.restart_confirm_s:
                self._vehicle_restarted(
                    f"its time went back from {self._last_t_ms} to {t_ms} ms for "
                    f"{now - self._backwards_since_s:.1f} s"
                )
            else:
                self.stale_observations += 1
            return
        self._backwards_since_s = None
        if self.state is not RunnerState.ACTIVE:
            return
        if t_ms == self._last_t_ms:
            if self._cached_setpoint is not None:
                self.link.send(self._cached_setpoint)
                self.setpoints_resent += 1
            return
        obs = np.array([lpn.x_m, lpn.y_m, lpn.vx_m_s, lpn.vy_m_s], dtype=float)
        if not np.all(np.isfinite(obs)):
            self.bad_observations += 1
            return
        if self._restart_pilot:
            self.pilot.restart()
            self._restart_pilot = False
        report = self._report(item.received_s)
        self.vehicle_reports += bool(report)
        try:
            command, record = self.pilot.step(obs, **report)
        except CompanionError as exc:
            self.say("error", f"Pilot.step failed on the observation at {t_ms} ms: {exc}")
            return
        setpoint = self._setpoint(t_ms, np.asarray(command, dtype=float), record)
        self.link.send(setpoint)
        latency = self.clock() - item.received_s
        if self.navigator is not None:
            estimate = np.asarray(record.state_estimate, dtype=float)[:2]
            self.link.send(*self.navigator.on_estimate(estimate, t_ms / 1000.0))
        if self._last_t_ms is not None and (warning := self._period.add(t_ms - self._last_t_ms)):
            self.say("warning", warning)
        self._last_t_ms = t_ms
        self._cached_setpoint = setpoint
        self._check_following(t_ms, obs, np.asarray(command, dtype=float))
        self.steps += 1
        self.setpoints_sent += 1
        self._account(record, latency)
        self._record(record, t_ms, latency)

    def _check_following(self, t_ms: int, obs: np.ndarray, command: np.ndarray) -> None:
        verdict = self._follow.add(t_ms, obs[2:4], command)
        if verdict is None:
            return
        self.not_following += 1
        mode = self.settings.setpoint_mode
        if verdict == "no echo" and mode is SetpointMode.ACCEL:
            cause = (
                "it does not echo them, so it is an ArduSub, and ArduSub drops acceleration-only "
                f"targets (type_mask 0x{TYPE_MASK_ACCEL:04X}) in GUIDED without an ACK: use "
                "--setpoint velocity (the default)"
            )
        elif self.vehicle is not None and self.vehicle.custom_mode not in _FLOWN_MODES:
            cause = f"it is in mode {self.vehicle.custom_mode}, not GUIDED (4)"
        else:
            cause = (
                "its velocity does not answer the velocity setpoints (wrong mode, a dropped "
                "mask, or no position estimate on the vehicle?)"
            )
        self.say(
            "error",
            f"the vehicle does not follow our {mode.value} setpoints after "
            f"{self.settings.follow_check_s:g} s of control: {cause}",
        )

    def _setpoint(self, t_ms: int, command: np.ndarray, record: Any) -> SetpointLocalNed:
        s = self.settings
        if s.setpoint_mode is SetpointMode.VELOCITY:
            v = velocity_setpoint(record.state_estimate, command, s.velocity_lead_s)
            return SetpointLocalNed(
                t_ms,
                s.target_system,
                s.target_component,
                MAV.MAV_FRAME_LOCAL_NED,
                TYPE_MASK_VELOCITY,
                velocity_m_s=(float(v[0]), float(v[1]), 0.0),
            )
        return SetpointLocalNed(
            t_ms,
            s.target_system,
            s.target_component,
            MAV.MAV_FRAME_LOCAL_NED,
            TYPE_MASK_ACCEL,
            accel_m_s2=(float(command[0]), float(command[1]), 0.0),
        )

    def _account(self, record: Any, latency_s: float) -> None:
        self.latency_s.append(latency_s)
        timing = getattr(record, "timing_s", None) or {}
        if "total" in timing:
            self.pilot_step_s.append(float(timing["total"]))
        wait_s = float(timing.get("update_wait", 0.0))
        if wait_s > 0.0:  # lockstep: the vehicle stood still for the update due now
            self.update_wait_s.append(wait_s)
        mpc = getattr(record, "mpc", None)
        if mpc is not None:
            self.mpc_solve_s.append(float(mpc.solve_time_s))
            if mpc.fallback_reason:
                self.fallbacks[mpc.fallback_reason] = self.fallbacks.get(mpc.fallback_reason, 0) + 1
        over = latency_s - wait_s > self.settings.time_budget_s
        if over or bool(getattr(record, "deadline_missed", 0)):
            self.deadline_misses += 1

    # ------------------------------------------------------------------ handshake and timers

    def _begin_handshake(self) -> None:
        s = self.settings
        ts, tc = s.target_system, s.target_component

        def cmd(command: int, *params: float) -> CommandLong:
            p = (tuple(float(x) for x in params) + (0.0,) * 7)[:7]
            return CommandLong(command, p, ts, tc)  # type: ignore[arg-type]

        self._steps = [
            _HandshakeStep(
                "the stream interval",
                cmd(
                    MAV.MAV_CMD_SET_MESSAGE_INTERVAL,
                    MAV.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
                    round(self.dt_s * 1e6),
                ),
            ),
            *self._report_steps(cmd),
            _HandshakeStep(
                "the SYSTEM_TIME request",
                cmd(MAV.MAV_CMD_REQUEST_MESSAGE, MAV.MAVLINK_MSG_ID_SYSTEM_TIME),
            ),
            _HandshakeStep(
                "GUIDED mode",
                cmd(MAV.MAV_CMD_DO_SET_MODE, MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MODE_GUIDED),
            ),
            _HandshakeStep(
                "arming", cmd(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1), gated=self.arm_gate is not None
            ),
        ]
        if self.vehicle is not None and self.vehicle.custom_mode == MODE_AUTO:
            # it flies its own mission: streams only, no GUIDED, no arming
            flying = (MAV.MAV_CMD_DO_SET_MODE, MAV.MAV_CMD_COMPONENT_ARM_DISARM)
            self._steps = [st for st in self._steps if st.command.command not in flying]
        self.state = RunnerState.HANDSHAKE
        self.handshakes += 1
        self._send_step(self.clock())

    def _send_step(self, now: float) -> None:
        """Send the first step (again), unless it waits for the arm gate (then the timers
        send it once the gate is ready)."""
        step = self._steps[0]
        if step.gated and not self._arm_gate_open():
            return
        c = step.command
        self.link.send(
            CommandLong(
                c.command, c.params, c.target_system, c.target_component, min(step.tries, 255)
            )
        )
        step.tries += 1
        step.sent_s = now

    def _arm_gate_open(self) -> bool:
        gate = self.arm_gate
        if gate is None or gate.ready():
            return True
        if not self._arm_held:
            self._arm_held = True
            gate.hold("handshake done up to arming")
        return False

    def _activate(self) -> None:
        if self.steps > 0:
            self._restart_pilot = True
        self._follow.restart()
        self._last_position_s = max(self._last_position_s, self.clock())
        self._blind_said = False
        self._last_t_ms = None
        self._cached_setpoint = None
        self.state = RunnerState.ACTIVE

    def _timers(self, now: float) -> None:
        s = self.settings
        if self.navigator is not None:
            self.link.send(*self.navigator.tick(now))
        if self.state is RunnerState.ACTIVE and now - self._last_position_s > s.follow_check_s:
            if not self._blind_said:  # telemetry comes, but no position: nothing to answer
                self._blind_said = True
                self.not_following += 1
                self.say(
                    "error",
                    f"no LOCAL_POSITION_NED for {s.follow_check_s:g} s while in control: the "
                    "vehicle has no position estimate (DVL bottom lock or GPS fix lost?); "
                    "sending nothing until it comes back",
                )
        elif self._blind_said and now - self._last_position_s <= s.follow_check_s:
            self._blind_said = False
        if now >= self._next_heartbeat_s:
            self.link.send(
                Heartbeat(
                    MAV.MAV_TYPE_ONBOARD_CONTROLLER,
                    MAV.MAV_AUTOPILOT_INVALID,
                    0,
                    0,
                    MAV.MAV_STATE_ACTIVE,
                )
            )
            self._next_heartbeat_s = now + s.heartbeat_period_s
        if self.state is not RunnerState.WAITING and now - self._last_rx_s > s.link_loss_timeout_s:
            self.link_losses += 1
            self.say(
                "warning",
                f"link lost: no telemetry from vehicle {s.target_system} for "
                f"{s.link_loss_timeout_s:.1f} s; setpoints stopped, waiting for it",
            )
            self.state = RunnerState.WAITING
            self._steps = []
            self._last_report_s = now
            return
        if self.state is RunnerState.HANDSHAKE and self._steps:
            step = self._steps[0]
            if step.tries == 0:  # held for the arm gate: sent once it is ready
                self._send_step(now)
            elif now - step.sent_s >= s.ack_timeout_s:
                if step.tries >= s.retries and step.optional_group is not None:
                    self._skip_group(step, f"not acknowledged after {step.tries} tries")
                elif step.tries >= s.retries:
                    self._handshake_failed(step, now)
                else:
                    self._send_step(now)
        if self.state is RunnerState.WAITING and now - self._last_report_s >= s.report_period_s:
            self.say("info", f"waiting for a heartbeat from vehicle {s.target_system}")
            self._last_report_s = now

    def _skip_group(self, step: _HandshakeStep, why: str) -> None:
        """An optional step failed: drop it and the rest of its group, say so, go on."""
        group = step.optional_group
        self._steps = [st for st in self._steps if st.optional_group != group]
        self.say("info", f"{step.name} {why}: going on without it")
        if self._steps:
            self._send_step(self.clock())

    def _handshake_refused(self, step: _HandshakeStep, result: int, now: float) -> None:
        """The vehicle said no (not a timeout): name the likely cause, count it, and try again
        ``refusal_retry_s`` later."""
        said = f" (vehicle says: {self._vehicle_text!r})" if self._vehicle_text else ""
        why = ""
        if step.command.command == MAV.MAV_CMD_DO_SET_MODE:
            why = (
                ": ArduSub takes GUIDED only with an absolute position estimate (a DVL, an "
                "underwater GPS or a GPS, and an EKF origin); check the vehicle's position source"
            )
        self.handshake_failures += 1
        self.state = RunnerState.WAITING
        self._steps = []
        self._last_report_s = now
        self._retry_at_s = now + self.settings.refusal_retry_s
        text = f"the vehicle refused {step.name} (MAV_RESULT {result}){why}{said}"
        limit = self.settings.max_handshake_failures
        if limit is not None and self.handshake_failures >= limit:
            raise HandshakeTimeout(f"{text}; giving up after {self.handshake_failures} attempts")
        self.say("error", f"{text}; trying again in {self.settings.refusal_retry_s:g} s")

    def _handshake_failed(self, step: _HandshakeStep, now: float) -> None:
        s = self.settings
        self.handshake_failures += 1
        text = (
            f"handshake timeout: no ACCEPTED COMMAND_ACK for {step.name} after {step.tries} "
            f"tries ({step.tries * s.ack_timeout_s:.1f} s)"
        )
        self.state = RunnerState.WAITING
        self._steps = []
        self._last_report_s = now
        limit = s.max_handshake_failures
        if limit is not None and self.handshake_failures >= limit:
            raise HandshakeTimeout(f"{text}; giving up after {self.handshake_failures} attempts")
        self.say("error", f"{text}; starting over at the next vehicle heartbeat")

    def _timeout_s(self) -> float:
        return max(0.0, min(0.05, self._next_heartbeat_s - self.clock()))

    def _disarm(self) -> None:
        s = self.settings
        disarm = CommandLong(
            MAV.MAV_CMD_COMPONENT_ARM_DISARM, (0.0,) * 7, s.target_system, s.target_component
        )
        for attempt in range(2):
            self.link.send(
                CommandLong(
                    disarm.command,
                    disarm.params,
                    disarm.target_system,
                    disarm.target_component,
                    attempt,
                )
            )
            deadline = self.clock() + s.ack_timeout_s
            while self.clock() < deadline:
                for item in self.link.recv(min(0.05, max(0.0, deadline - self.clock()))):
                    msg = item.message
                    if isinstance(msg, CommandAck) and msg.command == disarm.command:
                        self.say("info", "stopping: vehicle disarmed")
                        return
        self.say("warning", "stopping: the vehicle did not acknowledge the disarm command")

    # ------------------------------------------------------------------ logging

    def say(self, level: str, text: str) -> None:
        self._say(level, text)
        if self.recorder is not None:
            try:
                self.recorder.log_event(level, text, log_time_ns=self._log_time_ns(self._last_t_ms))
            except Exception as exc:  # noqa: BLE001 - logging must never stop control
                self._recorder_failed(exc)

    def _log_time_ns(self, t_ms: int | None) -> int:
        if self._epoch_us is None:
            return time.time_ns()
        return (self._epoch_us + (t_ms or 0) * 1000) * 1000

    def _record(self, record: Any, t_ms: int, latency_s: float) -> None:
        if self.recorder is None:
            return
        try:
            self.recorder.record_step(
                record,
                log_time_ns=self._log_time_ns(t_ms),
                extra={
                    "time_boot_ms": t_ms,
                    "latency_s": latency_s,
                    "setpoint_mode": self.settings.setpoint_mode.value,
                    **({} if self.navigator is None else {"mission": self.navigator.status()}),
                },
            )
        except Exception as exc:  # noqa: BLE001
            self._recorder_failed(exc)

    def _recorder_failed(self, exc: Exception) -> None:
        self.recorder = None
        self._say("error", f"recording stopped: {type(exc).__name__}: {exc}")

    def _close_recorder(self) -> None:
        if self.recorder is not None:
            try:
                self.recorder.close()
            except Exception as exc:  # noqa: BLE001
                self._say("error", f"closing the log failed: {exc}")
            self.recorder_stats = dict(getattr(self.recorder, "stats", {}) or {})
            self.recorder = None
