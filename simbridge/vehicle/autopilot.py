"""The MAVLink vehicle endpoint: the truth AUV of :mod:`simbridge.sim.physics` with an ArduSub face.

What the companion sees (docs/architecture.md §4): sysid 1 / compid 1, HEARTBEAT 1 Hz as a submarine
(type 12, autopilot 3), disarmed in MANUAL (19) at start, GUIDED is 4.  Per step: LOCAL_POSITION_NED
and ODOMETRY from the observation o_n (float32 on the wire, ``time_boot_ms = n·dt``) and SIM_STATE
with the truth s_n (the step streams); every ``telemetry_period_s`` (or the period
SET_MESSAGE_INTERVAL sets): SYS_STATUS, SYSTEM_TIME, ATTITUDE, GLOBAL_POSITION_INT (the wall
streams; by the wall clock in real time, by vehicle time in lockstep, below).  REQUEST_MESSAGE
answers at once.  COMMAND_LONG (and COMMAND_INT) always get a COMMAND_ACK.

The episode follows ``run_episode``'s loop through :class:`EpisodeStepper` (observe, step, cost,
reach/fail checks) and starts when the vehicle is first armed; before that time stands still at
n = 0 and the observation of s_0 is resent at 10 Hz.

* lockstep: step n is integrated only when the setpoint echoing ``time_boot_ms`` of state n
  arrives, so a run is deterministic and as fast as the companion.  While no answer comes the
  observation is resent every ``resend_period_s`` and time does not advance (also during a
  failsafe: thrust is zero because nothing is integrated).  While the episode runs the wall
  streams go by vehicle time: a stream of period P goes out on the first step at or past its
  due time, in that step's datagram before the step streams, built from state n (P <= dt:
  every step; 1 s: every 10th).  Before the start and after the end vehicle time stands
  still and they keep the wall clock; a resend carries the step streams only.
* real time: a wall-clock tick every dt integrates with the latest valid setpoint (zero thrust
  when there is none, when disarmed, outside GUIDED or in failsafe).  Steps without an answer to
  their own state count as ``missing_setpoints``, answers to an older state as ``late_setpoints``.

Setpoints (SET_POSITION_TARGET_LOCAL_NED, frame LOCAL_NED): acceleration (type mask 0x0C3F)
or velocity (0x0DC7, turned into an acceleration by a deadbeat loop ``(v_sp - v)/dt``); yaw bits
are ignored.  Non-finite or out-of-range values, other frames and masks are rejected and counted;
valid ones are applied only while armed in GUIDED, saturated at the actuator limit, and echoed in
POSITION_TARGET_LOCAL_NED.  Failsafes: no valid setpoint for ``setpoint_timeout_s`` -> zero
thrust, system_status CRITICAL, STATUSTEXT; no companion heartbeat for ``heartbeat_timeout_s``
-> disarm.

Missions (:mod:`simbridge.vehicle.mission` keeps them): the mission protocol with a ground
station, HOME_POSITION and GPS_GLOBAL_ORIGIN (the local origin) every telemetry period,
MISSION_CURRENT then and on every change.  MAV_CMD_MISSION_START (or AUTO, custom mode 3)
starts the mission; the companion, as the navigator, flies it with setpoints (accepted in AUTO
as in GUIDED) and reports each item with MISSION_ITEM_REACHED; the vehicle then broadcasts
MISSION_ITEM_REACHED and the next MISSION_CURRENT, as ArduSub does.  ``until=mission`` ends the
episode when the last item is reached.

Size: one module on purpose. The vehicle is one state machine (modes, arming, failsafes,
streams, lockstep and real-time stepping) over one set of fields; split up, each part would reach
into the others' state.
"""

from __future__ import annotations

import math
import threading
import time
from array import array
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from companion.mavlink.link import Inbound, MavlinkLink
from companion.mavlink.messages import (
    MAV,
    MODE_AUTO,
    MODE_GUIDED,
    MODE_MANUAL,
    SIM_ORIGIN_DEG,
    Attitude,
    AutopilotVersion,
    CommandAck,
    CommandLong,
    GlobalPositionInt,
    GpsGlobalOrigin,
    Heartbeat,
    HomePosition,
    LocalPositionNed,
    Message,
    MissionAck,
    MissionClearAll,
    MissionCount,
    MissionItemInt,
    MissionItemReached,
    MissionRequestInt,
    MissionRequestList,
    MissionSetCurrent,
    Odometry,
    PositionTargetLocalNed,
    SetMode,
    SetpointLocalNed,
    SimState,
    StatusText,
    SysStatus,
    SystemTime,
    local_to_global_deg,
)
from companion.nav.navigation import AreaConfig
from simbridge.errors import SimbridgeError
from simbridge.sim.episode import EpisodeStepper, percentiles_us
from simbridge.sim.physics import ACTUATOR_LIMIT_M_S2
from simbridge.sim.profiles import IdealProfile, SetpointKind
from simbridge.vehicle.mission import MissionState, MissionStore

__all__ = ["VehicleSettings", "EpisodeStepper", "Vehicle", "MODE_GUIDED", "MODE_MANUAL"]

_MODE_NAMES = {MODE_AUTO: "AUTO", MODE_GUIDED: "GUIDED", MODE_MANUAL: "MANUAL"}
#: Modes in which the companion's setpoints drive the vehicle (AUTO: it is the navigator).
_CONTROL_MODES = (MODE_GUIDED, MODE_AUTO)
_MISSION_MESSAGES = (
    MissionCount,
    MissionItemInt,
    MissionRequestList,
    MissionRequestInt,
    MissionClearAll,
    MissionAck,
    MissionSetCurrent,
)
_STEP_STREAMS = (
    MAV.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    MAV.MAVLINK_MSG_ID_ODOMETRY,
    MAV.MAVLINK_MSG_ID_SIM_STATE,
)
#: Messages a datagram carries at most, keeping it under a typical MTU (1500 bytes): in lockstep
#: a step's datagram, never split, is at most 11 (its due wall streams and its step streams, 772
#: bytes signed), with room for what a poll queues around it.
_DATAGRAM_MESSAGES = 16
_WALL_STREAMS = (
    MAV.MAVLINK_MSG_ID_SYS_STATUS,
    MAV.MAVLINK_MSG_ID_SYSTEM_TIME,
    MAV.MAVLINK_MSG_ID_ATTITUDE,
    MAV.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    MAV.MAVLINK_MSG_ID_HOME_POSITION,
    MAV.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN,
    MAV.MAVLINK_MSG_ID_MISSION_CURRENT,
)


@dataclass(frozen=True)
class VehicleSettings:
    """Behaviour of the MAVLink vehicle (times in seconds, wall clock)."""

    lockstep: bool = False
    setpoint_timeout_s: float = 1.0
    heartbeat_timeout_s: float = 5.0
    heartbeat_period_s: float = 1.0
    telemetry_period_s: float = 1.0
    resend_period_s: float = 0.1
    linger_s: float = 0.3  # after the episode: keep answering so the companion sees the end
    system_id: int = 1
    component_id: int = 1
    gcs_system_id: int = 255
    actuator_limit_m_s2: float = ACTUATOR_LIMIT_M_S2
    max_accel_setpoint_m_s2: float = 20.0  # beyond: rejected; up to it: saturated
    max_velocity_setpoint_m_s: float = 10.0
    #: lockstep, in the modes the vehicle flies itself (ArduSub's AUTO and POSHOLD), where no
    #: setpoint paces it: a step every dt / speedup of wall time (1: real time).  ArduPilot's
    #: SITL has the same option for all of its simulated time (``--speedup SPEEDUP``,
    #: ``libraries/AP_HAL_SITL/SITL_cmdline.cpp``, handed to ``sitl_model->set_speedup``);
    #: here it acts in those modes only, and vehicle time, ``time_boot_ms``, is unchanged
    speedup: float = 1.0

    def __post_init__(self) -> None:
        for name in (
            "speedup",
            "setpoint_timeout_s",
            "heartbeat_timeout_s",
            "heartbeat_period_s",
            "telemetry_period_s",
            "resend_period_s",
            "actuator_limit_m_s2",
            "max_accel_setpoint_m_s2",
            "max_velocity_setpoint_m_s",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise SimbridgeError(f"{name}: expected a positive number, got {value!r}")
        if not (math.isfinite(self.linger_s) and self.linger_s >= 0):
            raise SimbridgeError(f"linger_s: expected a number >= 0, got {self.linger_s!r}")
        for name in ("system_id", "component_id", "gcs_system_id"):
            if not 1 <= getattr(self, name) <= 255:
                raise SimbridgeError(f"{name}: expected 1..255, got {getattr(self, name)}")


@dataclass(frozen=True)
class _Setpoint:
    t_ms: int
    velocity: bool  # False: acceleration
    values: tuple[float, float]
    received_s: float


def _stdout(level: str, text: str) -> None:
    print(f"simbridge: {text}" if level == "info" else f"simbridge: {level}: {text}", flush=True)


class Vehicle:
    """The vehicle loop on ``link``; ``poll`` once per wake-up, ``run`` until the episode ends
    (or :meth:`request_stop`).  ``recorder`` (None: none) gets ``record(step, log_time_ns=,
    state=, field_accel=, command=, noise=)`` and ``close()``."""

    def __init__(
        self,
        link: MavlinkLink,
        stepper: EpisodeStepper,
        *,
        settings: VehicleSettings | None = None,
        recorder: Any = None,
        clock: Callable[[], float] = time.monotonic,
        say: Callable[[str, str], None] = _stdout,
        epoch_unix_us: int | None = None,
        mission: MissionStore | None = None,
    ) -> None:
        self.link = link
        self.stepper = stepper
        self.mission = mission or MissionStore(home_deg=SIM_ORIGIN_DEG, area=AreaConfig())
        self.settings = s = settings or VehicleSettings()
        self.recorder = recorder
        self.clock = clock
        self._say = say
        self.dt_s = stepper.scenario.dt_s
        self._ideal = IdealProfile(self.dt_s, accel_limit_m_s2=s.actuator_limit_m_s2)
        link.accept_system_ids = {s.system_id, s.gcs_system_id}
        self.epoch_unix_us = (
            epoch_unix_us if epoch_unix_us is not None else int(time.time() * 1000) * 1000
        )
        self.armed = False
        self.mode = MODE_MANUAL
        self.started = False
        self.stop_reason: str | None = None
        self.failsafe = False
        now = clock()
        self._started_s: float | None = None
        self._ended_s: float | None = None
        self._linger_until_s: float | None = None
        self._log_closer: threading.Thread | None = None  # the truth log's close, after the end
        self._control_since_s = now  # entered armed + GUIDED (failsafe timers start here)
        self._armed_since_s = now
        self._last_setpoint_s = -math.inf
        self._last_companion_hb_s = -math.inf
        self._latest: _Setpoint | None = None
        self._next_step_s = math.inf
        self._next_heartbeat_s = now
        self._next_resend_s = now
        self._wall_next_s = {mid: now for mid in _WALL_STREAMS}
        self._wall_period_s: dict[int, float | None] = dict.fromkeys(
            _WALL_STREAMS, s.telemetry_period_s
        )
        #: lockstep: the vehicle time (µs) each wall stream is next due at
        self._wall_due_us: dict[int, int] = dict.fromkeys(_WALL_STREAMS, 0)
        self._step_every: dict[int, int] = dict.fromkeys(_STEP_STREAMS, 1)
        self._out: list[Message | tuple[Message, ...]] = []  # a tuple: one step's datagram
        self._new_observation = False  # o_n is in _out for the first time
        self._observation_sent_s: float | None = None
        self.answer_s = array("d")  # o_n first sent -> its setpoint received (8 bytes a step)
        self._rejections_said: set[str] = set()
        # counters
        self.setpoints_applied = 0
        self.late_setpoints = 0
        self.missing_setpoints = 0
        self.setpoints_ignored = 0
        self.companion_reached: list[int] = []  # items the companion reported in GUIDED
        self.failsafe_counts = {"setpoint": 0, "heartbeat": 0}
        self.handler_errors = 0
        self.stepper.observe()

    # ------------------------------------------------------------------ public

    @property
    def t_ms(self) -> int:
        return int(round(self.stepper.n * self.dt_s * 1000))

    @property
    def finished(self) -> bool:
        """True once the episode is over and the linger time has passed, or stop was asked."""
        if self.stop_reason is not None:
            return True
        return self._linger_until_s is not None and self.clock() >= self._linger_until_s

    def request_stop(self, reason: str = "signal") -> None:
        if self.stop_reason is None:
            self.stop_reason = reason

    def run(self) -> dict[str, Any]:
        """Poll until the episode ended (plus linger) or a stop request; returns the summary."""
        try:
            while not self.finished:
                self.poll(self._timeout_s())
        finally:
            self.close()
        return self.summary()

    def close(self) -> None:
        if self._log_closer is not None:
            self._log_closer.join()
        recorder, self.recorder = self.recorder, None
        self._close_log(recorder)
        self.link.close()

    def _close_log(self, recorder: Any) -> None:
        if recorder is not None:
            try:
                recorder.close()
            except Exception as exc:  # noqa: BLE001 - the summary must still be written
                self._say("error", f"closing the truth log failed: {exc}")

    def poll(self, timeout_s: float = 0.0) -> None:
        for item in self.link.recv(timeout_s):
            try:
                self._handle(item)
            except Exception as exc:  # noqa: BLE001 - one bad packet never stops the vehicle
                self.handler_errors += 1
                self._say("error", f"handling {type(item.message).__name__} failed: {exc!r}")
        if self._new_observation:
            self._flush()  # o_n first: the companion steps while we run the timers
        self._timers(self.clock())
        self._flush()
        if self._ended_s is not None and self.recorder is not None:
            # The episode is over and its end is sent: the truth log is complete (the terminal
            # state, the "episode over" event), so it is finished now, during the linger,
            # not after it (``simbridge demo`` waits for this process's exit); in a thread,
            # so that the linger goes on answering (a companion's disarm gets its ACK).
            recorder, self.recorder = self.recorder, None
            self._log_closer = threading.Thread(
                target=self._close_log, args=(recorder,), name="truth-log-close", daemon=True
            )
            self._log_closer.start()

    def summary(self) -> dict[str, Any]:
        st = self.stepper
        end = self._ended_s if self._ended_s is not None else self.clock()
        wall = (end - self._started_s) if self._started_s is not None else 0.0
        return {
            "scenario": st.scenario.name,
            "mode": "lockstep" if self.settings.lockstep else "realtime",
            "reached": st.reached,
            "failed": st.failed,
            "end_reason": st.end_reason or self.stop_reason or "stopped",
            "steps": st.n,
            "cost": st.cost,
            "setpoints_applied": self.setpoints_applied,
            "late_setpoints": self.late_setpoints,
            "missing_setpoints": self.missing_setpoints,
            "setpoints_ignored": self.setpoints_ignored,
            "failsafes": sum(self.failsafe_counts.values()),
            "failsafe_counts": dict(self.failsafe_counts),
            "handler_errors": self.handler_errors,
            "link": self.link.counters.as_dict(),
            "box_violation_steps": st.box_violation_steps,
            "until": st.until.value,
            "mission": self.mission.summary(),
            "answer_latency_us": percentiles_us(self.answer_s),
            "wall_s": wall,
            "steps_per_s": st.n / wall if wall > 0 else None,
            "epoch_unix_us": self.epoch_unix_us,
            "initial_state": list(st.scenario.initial_state),
            "states": [list(map(float, s)) for s in st.states],
            "commands": [list(map(float, u)) for u in st.commands],
        }

    # ------------------------------------------------------------------ inbound

    def _handle(self, item: Inbound) -> None:
        msg = item.message
        now = item.received_s
        if isinstance(msg, Heartbeat):
            if item.system_id == self.settings.system_id:
                self._last_companion_hb_s = now
        elif isinstance(msg, SetpointLocalNed):
            self._on_setpoint(msg, now)
        elif isinstance(msg, CommandLong):
            self._on_command(msg, item)
        elif isinstance(msg, SetMode):
            result = self._set_mode(msg.base_mode, msg.custom_mode, now)
            self._ack(item, MAV.MAVLINK_MSG_ID_SET_MODE, result)
        elif isinstance(msg, _MISSION_MESSAGES):
            sender = (item.system_id, item.component_id)
            self._out.extend(self.mission.handle(msg, sender, now, auto=self.mode == MODE_AUTO))
        elif isinstance(msg, MissionItemReached) and item.system_id == self.settings.system_id:
            if self.mode == MODE_AUTO:
                self._on_item_reached(msg.seq, now)  # our companion, the navigator, got there
            else:
                self._observe_reached(msg.seq, now)

    def _ack(self, item: Inbound, command: int, result: int) -> None:
        self._out.append(CommandAck(command, result, item.system_id, item.component_id))

    def _on_command(self, cmd: CommandLong, item: Inbound) -> None:
        p = cmd.params
        now = item.received_s
        c = cmd.command
        if c == MAV.MAV_CMD_DO_SET_MODE:
            base, custom = _as_int(p[0]), _as_int(p[1])
            result = (
                self._set_mode(base, custom, now)
                if base is not None and custom is not None
                else MAV.MAV_RESULT_DENIED
            )
        elif c == MAV.MAV_CMD_COMPONENT_ARM_DISARM:
            result = self._arm_disarm(p[0], now)
        elif c == MAV.MAV_CMD_SET_MESSAGE_INTERVAL:
            result = self._set_interval(_as_int(p[0]), p[1])
        elif c == MAV.MAV_CMD_REQUEST_MESSAGE:
            self._ack(
                item,
                c,
                MAV.MAV_RESULT_ACCEPTED if self._can_send(_as_int(p[0])) else MAV.MAV_RESULT_DENIED,
            )
            self._send_requested(_as_int(p[0]))
            return
        elif c == MAV.MAV_CMD_MISSION_START:
            result = self._start_mission(_as_int(p[0]), now)
        elif c == MAV.MAV_CMD_DO_SET_MISSION_CURRENT:
            seq = _as_int(p[0])
            out = self.mission.set_current(-1 if seq is None else seq, auto=self.mode == MODE_AUTO)
            self._out.extend(out)
            ok = out and not isinstance(out[0], StatusText)
            # GCS_Common.cpp handle_command_do_set_mission_current: set_current_cmd failing is
            # MAV_RESULT_FAILED (docs/ardusub-behaviour.md section 4)
            result = MAV.MAV_RESULT_ACCEPTED if ok else MAV.MAV_RESULT_FAILED
        elif c == MAV.MAV_CMD_GET_HOME_POSITION:
            self._ack(item, c, MAV.MAV_RESULT_ACCEPTED)
            self._send_requested(MAV.MAVLINK_MSG_ID_HOME_POSITION)
            return
        elif c == MAV.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self._ack(item, c, MAV.MAV_RESULT_ACCEPTED)
            self._send_requested(MAV.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
            return
        else:
            result = MAV.MAV_RESULT_UNSUPPORTED
        self._ack(item, c, result)

    def _set_mode(self, base_mode: int | None, custom_mode: int | None, now: float) -> int:
        if base_mode is None or not base_mode & MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return MAV.MAV_RESULT_DENIED
        if custom_mode not in _MODE_NAMES:
            self.event("warning", f"mode {custom_mode} not supported (MANUAL 19, GUIDED 4, AUTO 3)")
            return MAV.MAV_RESULT_DENIED
        if custom_mode == MODE_AUTO and self.mode != MODE_AUTO:
            ok, text = self.mission.start()  # entering AUTO starts (or resumes) the mission
            self.event("info" if ok else "warning", text if ok else f"AUTO refused: {text}")
            if not ok:
                return MAV.MAV_RESULT_DENIED
            self._out.append(self.mission.current_message(auto=True))
        elif custom_mode != MODE_AUTO and self.mode == MODE_AUTO:
            self.mission.leave_auto()
        if custom_mode != self.mode:
            self.mode = custom_mode
            self._control_since_s = now
            self.event("info", f"mode {_MODE_NAMES[custom_mode]}")
            self._next_heartbeat_s = now
        return MAV.MAV_RESULT_ACCEPTED

    def _arm_disarm(self, param1: float, now: float) -> int:
        if param1 == 1.0:
            if self.stepper.done:
                self.event("warning", "arming refused: the episode is over")
                return MAV.MAV_RESULT_DENIED
            if not self.armed:
                self.armed = True
                self.failsafe = False
                self._armed_since_s = self._control_since_s = now
                self._latest = None
                self.event("info", "armed")
                self._next_heartbeat_s = now
                if not self.started:
                    self._start(now)
            return MAV.MAV_RESULT_ACCEPTED
        if param1 == 0.0:
            self._disarm(now, "disarmed")
            return MAV.MAV_RESULT_ACCEPTED
        return MAV.MAV_RESULT_DENIED

    def _start_mission(self, first: int | None, now: float) -> int:
        """MAV_CMD_MISSION_START: (re)start at ``first`` (0: the first item) and switch to
        AUTO, as ArduSub does."""
        if self.stepper.done:
            self.event("warning", "mission start refused: the episode is over")
            return MAV.MAV_RESULT_DENIED
        if self.mode == MODE_AUTO:
            self.mission.leave_auto()
        ok, text = self.mission.start(first or 0)
        self.event("info" if ok else "warning", text if ok else f"mission start refused: {text}")
        if not ok:
            return MAV.MAV_RESULT_DENIED
        if self.mode != MODE_AUTO:
            self.mode = MODE_AUTO
            self._control_since_s = now
            self.event("info", "mode AUTO")
            self._next_heartbeat_s = now
        self._out.append(self.mission.current_message(auto=True))
        return MAV.MAV_RESULT_ACCEPTED

    def _on_item_reached(self, seq: int, now: float) -> None:
        out = self.mission.item_reached(seq, auto=self.mode == MODE_AUTO)
        if not out:
            return
        self._out.extend(out)
        wp = self.mission.waypoint(seq)
        s = self.stepper.truth.state
        if wp is not None:
            miss = math.hypot(s[0] - wp.north_m, s[1] - wp.east_m)
            self.event("info", f"Reached item #{seq} ({miss:.2f} m off)")
        if self.mission.state is MissionState.COMPLETE and not self.stepper.done:
            self.stepper.complete_mission()
            if self.stepper.done:
                self._finish(now)

    def _observe_reached(self, seq: int, now: float) -> None:
        """The companion flew item ``seq`` of the stored mission in GUIDED (it sequences the
        items itself, moving the current item with DO_SET_MISSION_CURRENT): the vehicle's
        mission does not change, but ``--until mission`` ends once the last item is reported."""
        if seq in self.companion_reached or not 1 <= seq <= self.mission.total:
            return
        self.companion_reached.append(seq)
        if seq == self.mission.last_nav() and not self.stepper.done:
            self.event("info", f"companion reports the last item #{seq} reached")
            self.stepper.complete_mission()
            if self.stepper.done:
                self._finish(now)

    def _set_interval(self, msg_id: int | None, interval_us: float) -> int:
        if msg_id is None or not math.isfinite(interval_us):
            return MAV.MAV_RESULT_DENIED
        if msg_id in self._step_every:
            if interval_us < 0:
                self._step_every[msg_id] = 0
            elif interval_us == 0:
                self._step_every[msg_id] = 1
            else:
                self._step_every[msg_id] = max(1, round(interval_us * 1e-6 / self.dt_s))
            return MAV.MAV_RESULT_ACCEPTED
        if msg_id in self._wall_period_s:
            if interval_us < 0:
                self._wall_period_s[msg_id] = None
            else:
                period = interval_us * 1e-6 if interval_us > 0 else self.settings.telemetry_period_s
                self._wall_period_s[msg_id] = max(period, 0.01)
            self._wall_due_us[msg_id] = self._next_observation_us()  # lockstep: from the next step
            return MAV.MAV_RESULT_ACCEPTED
        return MAV.MAV_RESULT_DENIED

    def _on_setpoint(self, sp: SetpointLocalNed, now: float) -> None:
        parsed = self._validate(sp, now)
        if parsed is None:
            self.link.counters.rejected_setpoint += 1
            return
        if not (self.armed and self.mode in _CONTROL_MODES) or self.stepper.done:
            self.setpoints_ignored += 1
            return
        if self.settings.lockstep and sp.time_boot_ms > self.t_ms:
            self._reject_once(
                "time_boot_ms",
                f"setpoint for a future state ({sp.time_boot_ms} ms > {self.t_ms} ms)",
            )
            self.link.counters.rejected_setpoint += 1
            return
        self._out.append(
            PositionTargetLocalNed(
                sp.time_boot_ms,
                sp.frame,
                sp.type_mask,
                sp.position_m,
                sp.velocity_m_s,
                sp.accel_m_s2,
            )
        )
        self._last_setpoint_s = now
        if self.failsafe:
            self.failsafe = False
            self.event("info", "setpoints are back: failsafe cleared")
        if sp.time_boot_ms < self.t_ms:
            self.late_setpoints += 1
            if self.settings.lockstep:
                return
        self._latest = parsed
        if sp.time_boot_ms == self.t_ms and self._observation_sent_s is not None:
            self.answer_s.append(now - self._observation_sent_s)
            self._observation_sent_s = None
        if self.settings.lockstep and sp.time_boot_ms == self.t_ms:
            self._advance(now, parsed)

    def _validate(self, sp: SetpointLocalNed, now: float) -> _Setpoint | None:
        s = self.settings
        if sp.frame != MAV.MAV_FRAME_LOCAL_NED:
            return self._reject_once("frame", f"setpoint frame {sp.frame} (only LOCAL_NED, 1)")
        kind = self._ideal.accepts(sp.type_mask, sp.frame)  # the masks, yaw bits ignored
        if kind is SetpointKind.ACCEL:
            values, limit, velocity = sp.accel_m_s2, s.max_accel_setpoint_m_s2, False
        elif kind is SetpointKind.VELOCITY:
            values, limit, velocity = sp.velocity_m_s, s.max_velocity_setpoint_m_s, True
        else:
            return self._reject_once(
                "mask",
                f"setpoint type_mask 0x{sp.type_mask:04X} (0x0C3F acceleration or 0x0DC7 velocity)",
            )
        if not all(math.isfinite(v) for v in values):
            return self._reject_once("finite", f"non-finite setpoint {values}")
        if max(abs(values[0]), abs(values[1])) > limit:
            return self._reject_once("range", f"setpoint {values[:2]} beyond +-{limit}")
        return _Setpoint(int(sp.time_boot_ms), velocity, (values[0], values[1]), now)

    def _reject_once(self, key: str, text: str) -> None:
        if key not in self._rejections_said:
            self._rejections_said.add(key)
            self._say("warning", f"rejected {text} (counted; said once)")
        return None

    def _can_send(self, msg_id: int | None) -> bool:
        return msg_id in (
            MAV.MAVLINK_MSG_ID_HEARTBEAT,
            MAV.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
            *_STEP_STREAMS,
            *self._wall_period_s,
        )

    def _send_requested(self, msg_id: int | None) -> None:
        if msg_id == MAV.MAVLINK_MSG_ID_HEARTBEAT:
            self._out.append(self._heartbeat())
        elif msg_id == MAV.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            caps = (
                MAV.MAV_PROTOCOL_CAPABILITY_MAVLINK2
                | MAV.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | MAV.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | MAV.MAV_PROTOCOL_CAPABILITY_MISSION_INT  # MISSION_ITEM_INT (as ArduSub)
            )
            self._out.append(AutopilotVersion(caps))
        elif msg_id in _STEP_STREAMS:
            self._out.extend(self._step_messages(only=msg_id))
        elif msg_id in self._wall_period_s:
            self._out.append(self._wall_message(msg_id))

    # ------------------------------------------------------------------ time and the episode

    def _start(self, now: float) -> None:
        self.started = True
        self._started_s = now
        self._next_step_s = math.inf if self.settings.lockstep else now + self.dt_s
        mode = "lockstep" if self.settings.lockstep else "real time"
        self.event("info", f"episode starts ({mode})")
        self._queue_observation()
        self._new_observation = True
        self._next_resend_s = now + self.settings.resend_period_s

    def _command(self, sp: _Setpoint) -> np.ndarray:
        return self._ideal.command_values(sp.values, sp.velocity, self.stepper.truth.state)

    def _integrate(self, sp: _Setpoint | None) -> None:
        """Step n of the plant with the setpoint that applies (None: zero thrust)."""
        if sp is not None:
            u = self._command(sp)
            self.setpoints_applied += 1
        else:
            u = np.zeros(2)
        self.stepper.advance(u)

    def _advance(self, now: float, sp: _Setpoint | None) -> None:
        st = self.stepper
        n, t_ms = st.n, self.t_ms
        state, noise = st.truth.state.copy(), st.truth.last_noise.copy()
        self._integrate(sp)
        self._record(n, t_ms, state, st.truth.last_field.copy(), st.commands[-1], noise)
        if st.done:
            self._finish(now)
            return
        st.observe()
        self._queue_observation()
        self._new_observation = True
        self._next_resend_s = now + self.settings.resend_period_s

    def _finish(self, now: float) -> None:
        # the terminal state s_N (no command follows): with it the truth log's cost is the
        # episode's and `companion inspect --truth` sees the target reached
        st = self.stepper
        s_end = st.truth.state.copy()
        self._record(st.n, self.t_ms, s_end, st.truth.field_at(s_end), np.zeros(2), np.zeros(4))
        self._end(now)

    def _end(self, now: float) -> None:
        st = self.stepper
        self._ended_s = now
        what = {
            "reached": "reached the target",
            "failed": "FAILED (too far)",
            "step_cap": "hit the step cap",
            "mission_complete": "completed the mission",
        }[st.end_reason or "step_cap"]
        self.event("info", f"episode over: {what} after {st.n} steps, cost {st.cost:.0f}")
        if self.armed:
            self._disarm(now, "disarmed: episode over")
        self._linger_until_s = now + self.settings.linger_s

    def _disarm(self, now: float, text: str) -> None:
        if self.armed:
            self.armed = False
            self.event("info" if "Failsafe" not in text else "critical", text)
            self._next_heartbeat_s = now

    def _timers(self, now: float) -> None:
        s = self.settings
        self._failsafes(now)
        if self.started and not s.lockstep and not self.stepper.done and now >= self._next_step_s:
            self._tick(now)
        self._out.extend(self.mission.tick(now))
        if now >= self._next_heartbeat_s:
            self._out.append(self._heartbeat())
            self._next_heartbeat_s = now + s.heartbeat_period_s
        if not self._vehicle_timed:
            for mid, period in self._wall_period_s.items():
                if period is not None and now >= self._wall_next_s[mid]:
                    self._out.append(self._wall_message(mid))
                    self._wall_next_s[mid] = now + period
        if self._waiting and now >= self._next_resend_s:
            self._out.extend(self._step_messages())
            self._next_resend_s = now + s.resend_period_s

    def _failsafes(self, now: float) -> None:
        """simbridge's own failsafes (the ideal profile): no setpoint for
        ``setpoint_timeout_s`` -> zero thrust; no companion heartbeat -> disarm."""
        s = self.settings
        controlling = self.armed and self.mode in _CONTROL_MODES and not self.stepper.done
        if controlling and not self.failsafe:
            since = max(self._last_setpoint_s, self._control_since_s)
            if now - since > s.setpoint_timeout_s:
                self.failsafe = True
                self.failsafe_counts["setpoint"] += 1
                self._latest = None
                self.event(
                    "critical",
                    f"Failsafe: no setpoint for {s.setpoint_timeout_s:.1f} s, zero thrust",
                )
                self._next_heartbeat_s = now
        if self.armed and now - max(self._last_companion_hb_s, self._armed_since_s) > (
            s.heartbeat_timeout_s
        ):
            self.failsafe_counts["heartbeat"] += 1
            self.failsafe = True
            self._disarm(
                now, f"Failsafe: no companion heartbeat for {s.heartbeat_timeout_s:.1f} s, disarmed"
            )

    def _tick(self, now: float) -> None:
        """Real time: integrate one step with whatever applies now."""
        controlling = self.armed and self.mode in _CONTROL_MODES and not self.failsafe
        sp = self._latest if controlling else None
        if controlling and (sp is None or sp.t_ms != self.t_ms):
            self.missing_setpoints += 1
        self._advance(now, sp)
        self._next_step_s += self.dt_s
        if now - self._next_step_s > self.dt_s:  # we fell behind (suspended?): do not race
            self._next_step_s = now + self.dt_s

    @property
    def _vehicle_timed(self) -> bool:
        """Lockstep while the episode runs: the wall streams go by vehicle time, in the steps'
        datagrams (before the start and after the end vehicle time stands still: wall clock)."""
        return self.settings.lockstep and self.started and not self.stepper.done

    @property
    def _waiting(self) -> bool:
        """Not started yet, or lockstep waiting for the setpoint of state n: o_n is resent."""
        return not self.started or (self.settings.lockstep and not self.stepper.done)

    def _timeout_s(self) -> float:
        now = self.clock()
        wall = {} if self._vehicle_timed else self._wall_next_s  # lockstep: in the steps' datagrams
        nxt = min(
            self._next_heartbeat_s,
            self._next_step_s,
            self._next_resend_s if self._waiting else math.inf,  # resends only while waiting
            *(t for mid, t in wall.items() if self._wall_period_s[mid]),
        )
        return min(0.05, max(0.0, nxt - now))

    # ------------------------------------------------------------------ outbound

    def _flush(self) -> None:
        if self._new_observation:  # stamped before the send: the answer can come before it returns
            self._new_observation = False
            self._observation_sent_s = self.clock()
        if self._out:
            out, self._out = self._out, []
            for datagram in _datagrams(out):
                self.link.send(*datagram)

    def event(self, level: str, text: str) -> None:
        """A STATUSTEXT for the ground station and a line on stdout."""
        severity = {
            "critical": MAV.MAV_SEVERITY_CRITICAL,
            "warning": MAV.MAV_SEVERITY_WARNING,
            "error": MAV.MAV_SEVERITY_ERROR,
        }.get(level, MAV.MAV_SEVERITY_INFO)
        self._out.append(StatusText(severity, text[:50]))
        self._say(level, f"[t={self.t_ms / 1000:.1f} s] {text}")
        if self.recorder is not None:  # the truth log's /events (foxglove.Log)
            try:
                t_ns = (self.epoch_unix_us + self.t_ms * 1000) * 1000
                self.recorder.log_event(level, text, log_time_ns=t_ns)
            except Exception as exc:  # noqa: BLE001 - logging never stops the simulation
                self.recorder = None
                self._say("error", f"truth logging stopped: {type(exc).__name__}: {exc}")

    def _system_status(self) -> int:
        if self.failsafe:
            return MAV.MAV_STATE_CRITICAL
        return MAV.MAV_STATE_ACTIVE if self.armed else MAV.MAV_STATE_STANDBY

    def _heartbeat(self) -> Heartbeat:
        base = (
            MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            | MAV.MAV_MODE_FLAG_STABILIZE_ENABLED
            | MAV.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        )
        if self.mode in _CONTROL_MODES:
            base |= MAV.MAV_MODE_FLAG_GUIDED_ENABLED
        if self.armed:
            base |= MAV.MAV_MODE_FLAG_SAFETY_ARMED
        return Heartbeat(
            MAV.MAV_TYPE_SUBMARINE,
            MAV.MAV_AUTOPILOT_ARDUPILOTMEGA,
            base,
            self.mode,
            self._system_status(),
        )

    def _step_messages(self, only: int | None = None) -> list[Message]:
        """The per-step telemetry of the current state n (the same draw of o_n every time)."""
        st = self.stepper
        obs = st.last_observation()
        s = st.truth.state
        t_ms = self.t_ms
        out: list[Message] = []
        var = float(st.scenario.noise_std) ** 2
        for mid in _STEP_STREAMS:
            every = self._step_every[mid]
            if only is not None:
                if mid != only:
                    continue
            elif every == 0 or st.n % every:
                continue
            if mid == MAV.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
                out.append(LocalPositionNed(t_ms, obs[0], obs[1], 0.0, obs[2], obs[3], 0.0))
            elif mid == MAV.MAVLINK_MSG_ID_ODOMETRY:
                cov = (var, 0.0, 0.0, 0.0, 0.0, 0.0, var) + (0.0,) * 14
                out.append(
                    Odometry(t_ms * 1000, (obs[0], obs[1], 0.0), (obs[2], obs[3], 0.0), cov, cov)
                )
            else:
                acc = st.commands[-1] if st.commands else np.zeros(2)
                out.append(SimState(s[0], s[1], s[2], s[3], acc[0], acc[1]))
        return out

    def _queue_observation(self) -> None:
        """Queue state n's telemetry: the step streams, and in lockstep (one datagram) first
        the wall streams due at n's vehicle time."""
        if self._vehicle_timed:
            self._out.append((*self._due_wall_messages(), *self._step_messages()))
        else:
            self._out.extend(self._step_messages())

    def _due_wall_messages(self) -> list[Message]:
        """Lockstep: the wall streams due at step n's vehicle time, built from state n.  A
        stream of period P is next due P (µs) after it was due, or P after n when that is
        already past (a period under dt: every step)."""
        now_us = self.t_ms * 1000
        out: list[Message] = []
        for mid, period in self._wall_period_s.items():
            if period is None or now_us < self._wall_due_us[mid]:
                continue
            out.append(self._wall_message(mid))
            period_us = round(period * 1e6)
            due_us = self._wall_due_us[mid] + period_us
            self._wall_due_us[mid] = due_us if due_us > now_us else now_us + period_us
        return out

    def _next_observation_us(self) -> int:
        """The vehicle time (µs) of the next step's datagram: state 0's before the start, then
        state n + 1's (state n's is sent)."""
        n = self.stepper.n + (1 if self.started else 0)
        return int(round(n * self.dt_s * 1000)) * 1000

    def _add_wall_stream(self, msg_id: int) -> None:
        """One more stream sent every ``telemetry_period_s`` (and by SET_MESSAGE_INTERVAL and
        REQUEST_MESSAGE), built by :meth:`_wall_message`."""
        self._wall_next_s[msg_id] = self.clock()
        self._wall_due_us[msg_id] = self._next_observation_us()
        self._wall_period_s[msg_id] = self.settings.telemetry_period_s

    def _wall_message(self, mid: int) -> Message:
        t_ms = self.t_ms
        obs = self.stepper.last_observation()
        if mid == MAV.MAVLINK_MSG_ID_SYSTEM_TIME:
            return SystemTime(self.epoch_unix_us + t_ms * 1000, t_ms)
        if mid == MAV.MAVLINK_MSG_ID_SYS_STATUS:
            c = self.link.counters
            sensors = (
                MAV.MAV_SYS_STATUS_AHRS
                | MAV.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
                | MAV.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
            )
            health = sensors | MAV.MAV_SYS_STATUS_GEOFENCE  # no fence, nothing breached
            if self.failsafe:
                health &= ~MAV.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
            return SysStatus(
                sensors, sensors, health, errors_comm=c.bad_data + c.rejected_signature
            )
        if mid == MAV.MAVLINK_MSG_ID_ATTITUDE:
            return Attitude(t_ms, 0.0, 0.0, math.atan2(obs[3], obs[2]))
        if mid == MAV.MAVLINK_MSG_ID_MISSION_CURRENT:
            return self.mission.current_message(auto=self.mode == MODE_AUTO)
        if mid in (MAV.MAVLINK_MSG_ID_HOME_POSITION, MAV.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN):
            lat, lon = (round(v * 1e7) for v in self.mission.home_deg)
            if mid == MAV.MAVLINK_MSG_ID_HOME_POSITION:
                return HomePosition(lat, lon)
            return GpsGlobalOrigin(lat, lon)
        lat, lon = local_to_global_deg(obs[0], obs[1])
        heading = round(math.degrees(math.atan2(obs[3], obs[2])) % 360 * 100) % 36000
        return GlobalPositionInt(
            t_ms,
            round(lat * 1e7),
            round(lon * 1e7),
            0,
            0,
            round(obs[2] * 100),
            round(obs[3] * 100),
            heading,
        )

    def _record(
        self,
        n: int,
        t_ms: int,
        state: np.ndarray,
        field: np.ndarray,
        command: np.ndarray,
        noise: np.ndarray,
    ) -> None:
        if self.recorder is None:
            return
        try:
            self.recorder.record(
                n,
                log_time_ns=(self.epoch_unix_us + t_ms * 1000) * 1000,
                state=state,
                field_accel=field,
                command=command,
                noise=noise,
            )
        except Exception as exc:  # noqa: BLE001 - logging never stops the simulation
            self.recorder = None
            self._say("error", f"truth logging stopped: {type(exc).__name__}: {exc}")


def _datagrams(queued: list[Message | tuple[Message, ...]]) -> list[list[Message]]:
    """The queued messages in their order, in datagrams of at most ``_DATAGRAM_MESSAGES``; a
    step's datagram (a tuple) is never split.  In order, because what a poll queues after a
    step (a command's answer, a MISSION_CURRENT that changed) describes a later state than the
    step's; packed, because a companion handles a datagram whole (the arming's COMMAND_ACK
    queued after the first observation still reaches it with that observation)."""
    out: list[list[Message]] = [[]]
    for item in queued:
        group = list(item) if isinstance(item, tuple) else [item]
        if out[-1] and len(out[-1]) + len(group) > _DATAGRAM_MESSAGES:
            out.append([])
        out[-1].extend(group)
    return [d for d in out if d]


def _as_int(value: float) -> int | None:
    """A command parameter as an integer, None when it is not a finite whole number."""
    if not math.isfinite(value) or value != int(value):
        return None
    return int(value)
