"""The MAVLink vehicle as ArduSub 4.5 behaves (``simbridge run --autopilot ardusub``, the default).

:class:`ArduSubVehicle` is :class:`~simbridge.vehicle.autopilot.Vehicle` with ArduSub's rules in
place of simbridge's own; the control arithmetic is :class:`simbridge.sim.profiles.ArduSubProfile`
(pure, shared with ``simbridge episode``).  Each rule names the ArduSub source file it follows;
``docs/ardusub-behaviour.md`` quotes the lines.

* Commands from any system id (``ArduSub/Parameters.cpp``: no SYSID_ENFORCE in Sub; the
  library default is 0).
* SET_POSITION_TARGET_LOCAL_NED (``ArduSub/GCS_MAVLink_Sub.cpp``): only in GUIDED, or in AUTO
  during a NAV_GUIDED_ENABLE item; only position, velocity or position + velocity, each with
  every acceleration bit ignored; other masks and frames are dropped with no ACK and no echo
  (Sub has no ``send_position_target_local_ned``).  Dropped ones are counted in
  ``setpoints_ignored``.
* Modes (``ArduSub/mode.cpp``, ``mode.h``): GUIDED, AUTO, POSHOLD and CIRCLE need a position
  estimate; without one (scenario ``position_source: none``) DO_SET_MODE gets
  MAV_RESULT_FAILED and ``Mode change failed: GUIDED requires position``, and no
  LOCAL_POSITION_NED or ODOMETRY is sent (``GCS_Common.cpp send_local_position``).
* GUIDED velocity targets time out after 3 s (``mode_guided.cpp`` GUIDED_VEL_TIMEOUT_MS): the
  vehicle stops.  POSHOLD holds where it was entered (``mode_poshold.cpp``).
* AUTO (``mode_auto.cpp``, ``commands_logic.cpp``): the vehicle's own waypoint navigation flies
  NAV_WAYPOINT items (WPNAV speed, radius, acceleration), holds each for its param1, reports
  MISSION_ITEM_REACHED and moves on; after the last it holds there (``exit_mission`` ->
  ``auto_loiter_start``).  A NAV_GUIDED_ENABLE item (param1 > 0) hands control to companion
  setpoints.  MISSION_START needs the vehicle armed (``handle_MAV_CMD_MISSION_START``).
  MISSION_ITEM_REACHED from a companion never moves the mission.
* FS_GCS (``ArduSub/failsafe.cpp``, ``Parameters.cpp``): FS_GCS_ENABLE 2 (disarm) after
  FS_GCS_TIMEOUT 5 s without a heartbeat from MAV_GCS_SYSID (255), once one was seen.
  FS_PILOT_INPUT is compiled out of ArduSub's SITL (``#if CONFIG_HAL_BOARD != HAL_BOARD_SITL``
  in ``failsafe.cpp``), so it is not simulated either.
* Attitude (``libraries/GCS_MAVLink/GCS_Common.cpp`` ``send_attitude``,
  ``send_global_position_int``): ATTITUDE carries the AHRS's yaw and gyro rates, and
  GLOBAL_POSITION_INT's ``hdg`` the yaw in centidegrees (``ahrs.yaw_sensor``): the vehicle's
  heading (the BlueROV2's; the paper plant points north), not its direction of travel.
* Motor outputs (``GCS_Common.cpp`` ``send_servo_output_raw``; ``AP_Motors6DOF.cpp``
  ``calc_thrust_to_pwm``, ``output_min``): on a plant with thrusters (bluerov2),
  SERVO_OUTPUT_RAW every ``telemetry_period_s`` (ArduSub's RC_CHANNELS stream group; a wall
  stream of :class:`~simbridge.vehicle.autopilot.Vehicle`: by vehicle time in lockstep) and on
  request. Motors 1-4 (the horizontal T200s) at ``1500 + 400 * output`` µs, truncated and
  constrained to MOT_PWM_MIN/MAX 1100-1900, 1500 while disarmed; motors 5-8 (the vertical
  thrusters: depth is not modelled) at 1500; outputs 9-16 at 0 (unused). Every MOT_n_DIRECTION
  is taken as 1 (the plant's thrust sign).
* Routing (``libraries/GCS_MAVLink/MAVLink_routing.cpp``): the companion's broadcast HEARTBEAT,
  STATUSTEXT and MISSION_ITEM_REACHED are forwarded to the other outputs (the ground station),
  as ArduPilot forwards between its links; messages addressed to the vehicle are not.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import numpy as np

from companion.mavlink.link import Inbound
from companion.mavlink.messages import (
    MAV,
    MODE_AUTO,
    Attitude,
    CommandLong,
    GlobalPositionInt,
    Heartbeat,
    Message,
    MissionItemReached,
    ServoOutputRaw,
    SetpointLocalNed,
    StatusText,
)
from simbridge.sim.ardusub import modes
from simbridge.sim.ardusub.modes import ModeNumber
from simbridge.sim.ardusub.motors import motors_pwm_us
from simbridge.sim.plants.truth import BlueROV2Truth
from simbridge.sim.profiles import ArduSubProfile, Setpoint
from simbridge.sim.scenario import POSITION_SOURCES
from simbridge.vehicle.autopilot import Vehicle, _Setpoint
from simbridge.vehicle.mission import MissionState

__all__ = ["ArduSubVehicle", "POSITION_SOURCES"]

#: Modes this simulator flies (ArduSub's others are refused: see the README's table).
_SIMULATED = (
    ModeNumber.MANUAL,
    ModeNumber.STABILIZE,
    ModeNumber.ACRO,
    ModeNumber.ALT_HOLD,
    ModeNumber.GUIDED,
    ModeNumber.AUTO,
    ModeNumber.POSHOLD,
    ModeNumber.SURFACE,
)
#: Modes in which the vehicle flies itself (lockstep does not wait for setpoints there).
_SELF_FLOWN = (ModeNumber.AUTO, ModeNumber.POSHOLD)
_FORWARDED = (Heartbeat, StatusText, MissionItemReached)
_GCS_LOST_REPEAT_S = 30.0  # failsafe.cpp: "heartbeat lost" is said again every 30 s


class ArduSubVehicle(Vehicle):
    """See the module docstring; ``position_source`` is the scenario's (dvl, gps or none)."""

    def __init__(
        self,
        link: Any,
        stepper: Any,
        *,
        profile: ArduSubProfile,
        position_source: str = "dvl",
        **kwargs: Any,
    ) -> None:
        if position_source not in POSITION_SOURCES:
            raise ValueError(
                f"position_source: expected one of {', '.join(POSITION_SOURCES)}, "
                f"got {position_source!r}"
            )
        self.profile = profile
        self.position_source = position_source
        super().__init__(link, stepper, **kwargs)
        link.accept_system_ids = None  # any system id (no SYSID_ENFORCE)
        self.failsafe_counts = {"gcs": 0}
        self._gcs_seen_s: float | None = None
        self._gcs_lost_said_s = -math.inf
        self._latest_t_ms: int | None = None
        self._hold_since_s: float | None = None  # AUTO: at the waypoint since (vehicle time)
        if isinstance(stepper.truth, BlueROV2Truth):  # a plant with thrusters
            self._add_wall_stream(MAV.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW)

    # ------------------------------------------------------------------ what it knows

    @property
    def position_ok(self) -> bool:
        """``Sub::position_ok`` (system.cpp): an absolute position estimate."""
        return self.position_source != "none"

    def _estimate(self) -> np.ndarray:
        """The vehicle's own estimate of its state: a perfect EKF on the paper plant; on bluerov2
        the fused sensors' estimate when they are on (``truth.nav_state()``)."""
        return self.stepper.truth.nav_state()

    def _yaw_rad(self) -> float:
        """The vehicle's heading (its AHRS's, taken as exact): the BlueROV2's yaw; the paper
        plant has none and points north."""
        truth = self.stepper.truth
        return truth.psi_rad if isinstance(truth, BlueROV2Truth) else 0.0

    def _yaw_rate_rad_s(self) -> float:
        """The heading's rate (the BlueROV2's r; 0 on the paper plant)."""
        truth = self.stepper.truth
        return float(truth.plant.nu[2]) if isinstance(truth, BlueROV2Truth) else 0.0

    def _wall_message(self, mid: int) -> Message:
        if mid == MAV.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW:
            return self._servo_output_raw()
        msg = super()._wall_message(mid)
        yaw = self._yaw_rad()
        if isinstance(msg, Attitude):  # send_attitude: ahrs.yaw and the gyro's rates
            return replace(msg, yaw_rad=yaw, yawspeed_rad_s=self._yaw_rate_rad_s())
        if isinstance(msg, GlobalPositionInt):  # send_global_position_int: ahrs.yaw_sensor
            return replace(msg, heading_cdeg=round(math.degrees(yaw) % 360 * 100) % 36000)
        return msg

    def _servo_output_raw(self) -> ServoOutputRaw:
        """The outputs as ``hal.rcout`` holds them (module docstring)."""
        motors = [1500] * 8
        if self.armed:
            motors[:4] = motors_pwm_us(self.stepper.truth.plant.motor_output)
        return ServoOutputRaw(self.t_ms * 1000, tuple(motors) + (0,) * 8)

    @property
    def _t_s(self) -> float:
        return self.t_ms / 1000.0

    # ------------------------------------------------------------------ inbound

    def _handle(self, item: Inbound) -> None:
        msg = item.message
        own = item.system_id == self.settings.system_id
        if own and item.component_id != self.settings.component_id:
            if isinstance(msg, _FORWARDED):
                self.link.forward(item)
        if isinstance(msg, Heartbeat):
            if item.system_id == self.settings.gcs_system_id:
                self._gcs_seen_s = item.received_s  # GCS_Common.cpp: sysid_mygcs_seen
            return
        if isinstance(msg, MissionItemReached):
            if own:
                self._observe_reached(msg.seq, item.received_s)
            return
        super()._handle(item)

    def _on_command(self, cmd: CommandLong, item: Inbound) -> None:
        c = cmd.command
        if c == MAV.MAV_CMD_MISSION_START:
            p = cmd.params
            if p[0] != 0 or p[1] != 0:  # first/last item not supported (GCS_MAVLink_Sub.cpp)
                self._ack(item, c, MAV.MAV_RESULT_DENIED)
                return
            ok = self.armed and self._change_mode(ModeNumber.AUTO, item.received_s)
            self._ack(item, c, MAV.MAV_RESULT_ACCEPTED if ok else MAV.MAV_RESULT_FAILED)
            return
        super()._on_command(cmd, item)
        if c == MAV.MAV_CMD_DO_SET_MISSION_CURRENT and self.mode == MODE_AUTO:
            self._start_item(self.mission.current)
        if c == MAV.MAV_CMD_COMPONENT_ARM_DISARM:
            self.profile.armed = self.armed

    def _set_mode(self, base_mode: int | None, custom_mode: int | None, now: float) -> int:
        """GCS_Common.cpp ``_set_mode_common``: ACCEPTED, or FAILED when set_mode refuses."""
        if base_mode is None or not base_mode & MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return MAV.MAV_RESULT_DENIED
        ok = self._change_mode(custom_mode, now)
        return MAV.MAV_RESULT_ACCEPTED if ok else MAV.MAV_RESULT_FAILED

    def _change_mode(self, mode: int | None, now: float) -> bool:
        """``Sub::set_mode`` (mode.cpp), with its refusals' texts."""
        if mode == self.mode:
            return True
        if mode is None or not modes.is_valid_mode(mode):
            self.event("warning", f"No such mode {mode}")  # notify_no_such_mode
            return False
        name = modes.mode_name(mode)
        if mode not in _SIMULATED:
            self.event("warning", f"mode {name} not simulated by simbridge")
            return False
        if modes.mode_requires_position(mode) and not self.position_ok:
            self.event("warning", modes.mode_refused_text(name))
            return False
        if mode == MODE_AUTO:
            # ModeAuto::init needs a mission; AP_Mission::start_or_resume (MIS_RESTART 0)
            # resumes at the current item (a ground station's or companion's set-current), and
            # a completed mission starts again from item 1
            m = self.mission
            resume = m.current if m.state is not MissionState.COMPLETE and m.current >= 1 else 0
            ok, text = m.start(resume)
            if not ok:
                self.event("warning", f"Flight mode change failed {name}")
                return False
        elif self.mode == MODE_AUTO:
            self.mission.leave_auto()
        self.mode = mode
        self.profile.enter_mode(mode, self._estimate(), self._t_s)
        self._control_since_s = now
        self._next_heartbeat_s = now
        self.event("info", f"mode {name}")
        if mode == MODE_AUTO:
            self._out.append(self.mission.current_message(auto=True))
            self._start_item(self.mission.current)
        if self.settings.lockstep and self.started and mode in _SELF_FLOWN:
            self._next_step_s = now + self._tick_s  # the vehicle flies itself: time runs
        elif self.settings.lockstep:
            self._next_step_s = math.inf
        return True

    def _arm_disarm(self, param1: float, now: float) -> int:
        result = super()._arm_disarm(param1, now)
        self.profile.armed = self.armed
        return result

    def _disarm(self, now: float, text: str) -> None:
        super()._disarm(now, text)
        self.profile.armed = self.armed

    # ------------------------------------------------------------------ setpoints

    def _on_setpoint(self, sp: SetpointLocalNed, now: float) -> None:
        kind = self.profile.accepts(sp.type_mask, sp.frame)
        if kind is None:  # GCS_MAVLink_Sub.cpp: no branch takes it; nothing is said
            self.setpoints_ignored += 1
            self._reject_once(
                "mask",
                f"setpoint type_mask 0x{sp.type_mask:04X} frame {sp.frame}: ArduSub takes only "
                "position, velocity or position+velocity with the acceleration bits ignored",
            )
            self._pace(sp, now)
            return
        values = (*sp.position_m[:2], *sp.velocity_m_s[:2])
        if not all(math.isfinite(v) for v in values):
            self.link.counters.rejected_setpoint += 1
            self._reject_once("finite", f"non-finite setpoint {values}")
            return
        if not self.profile.takes_setpoints() or self.stepper.done:
            self.setpoints_ignored += 1  # "exit if vehicle is not in Guided mode"
            self._pace(sp, now)
            return
        t_ms = int(sp.time_boot_ms)
        if self.settings.lockstep and t_ms > self.t_ms:
            self._reject_once("time_boot_ms", f"setpoint for a future state ({t_ms} ms)")
            self.link.counters.rejected_setpoint += 1
            return
        self._last_setpoint_s = now
        if t_ms < self.t_ms:
            self.late_setpoints += 1
            if self.settings.lockstep:
                return
        if t_ms == self.t_ms and self._observation_sent_s is not None:
            self.answer_s.append(now - self._observation_sent_s)
            self._observation_sent_s = None
        estimate = self._estimate()
        position, velocity = modes.setpoint_in_local_ned(  # body and offset frames
            int(sp.frame),
            (sp.position_m[0], sp.position_m[1]),
            (sp.velocity_m_s[0], sp.velocity_m_s[1]),
            (float(estimate[0]), float(estimate[1])),
            self._yaw_rad(),
        )
        self.profile.guided(
            Setpoint(t_ms, kind, position_m=position, velocity_m_s=velocity),
            estimate,
            self._t_s,
        )
        self.setpoints_applied += 1
        self._latest_t_ms = t_ms
        if self.settings.lockstep and t_ms == self.t_ms:
            self._advance(now, None)

    def _pace(self, sp: SetpointLocalNed, now: float) -> None:
        """Lockstep: the companion's answer to state n paces the vehicle even when ArduSub
        drops it (ArduSub's own loop runs regardless: it holds, or flies its mode)."""
        st = self.stepper
        if self.settings.lockstep and self.started and not st.done and self.armed:
            if int(sp.time_boot_ms) == self.t_ms and self.mode not in _SELF_FLOWN:
                self._advance(now, None)

    def _integrate(self, sp: _Setpoint | None) -> None:
        self.stepper.advance_autopilot(self.profile)
        if self.mode == MODE_AUTO:
            self._auto_progress()

    def _tick(self, now: float) -> None:
        if self.profile.takes_setpoints() and self._latest_t_ms != self.t_ms:
            self.missing_setpoints += 1
        self._advance(now, None)
        period = self._tick_s
        self._next_step_s += period
        if now - self._next_step_s > period:
            self._next_step_s = now + period

    @property
    def _tick_s(self) -> float:
        """Wall seconds between the steps this vehicle times itself: dt in real time, and in
        lockstep's self-flown modes dt / ``settings.speedup``."""
        return self.dt_s / self.settings.speedup if self.settings.lockstep else self.dt_s

    def _timers(self, now: float) -> None:
        super()._timers(now)
        st = self.stepper
        if self.settings.lockstep and self.started and not st.done and self.mode in _SELF_FLOWN:
            if now >= self._next_step_s:
                self._tick(now)

    # ------------------------------------------------------------------ AUTO

    def _start_item(self, seq: int) -> None:
        """Start mission item ``seq`` (commands_logic.cpp ``start_command``)."""
        self._hold_since_s = None
        item = self.mission.items[seq] if 0 < seq < len(self.mission.items) else None
        if item is None or self.mission.state is not MissionState.ACTIVE:
            return
        if item.command == MAV.MAV_CMD_NAV_GUIDED_ENABLE:
            if item.params[0] > 0:
                self.profile.start_nav_guided(self._estimate())
            return
        wp = self.mission.waypoint(seq)
        if wp is not None:
            self.profile.start_leg(
                self._estimate()[:2].copy(), np.array([wp.north_m, wp.east_m]),
                speed_m_s=self.mission.speed_m_s,
            )  # fmt: skip

    def _auto_progress(self) -> None:
        """verify_nav_wp (commands_logic.cpp): at the destination, hold param1 s, report."""
        m = self.mission
        if m.state is not MissionState.ACTIVE:
            return
        seq = m.current
        item = m.items[seq] if 0 < seq < len(m.items) else None
        if item is None:
            return
        if item.command == MAV.MAV_CMD_NAV_GUIDED_ENABLE:
            if item.params[0] > 0:
                return  # verify_nav_guided_enable: only DO_GUIDED_LIMITS end it (none here)
        else:
            if not self.profile.leg_reached(self._estimate()[:2]):
                return
            if self._hold_since_s is None:
                self._hold_since_s = self._t_s
            wp = m.waypoint(seq)
            if wp is not None and self._t_s - self._hold_since_s + 1e-9 < wp.hold_s:
                return
            self.event("info", f"Reached command #{seq}")
        out = m.item_reached(seq, auto=True)
        self._out.extend(out)
        if m.state is MissionState.COMPLETE:
            self.profile.enter_mode(ModeNumber.AUTO, self._estimate(), self._t_s)  # loiter
            self.stepper.complete_mission()
        else:
            self._start_item(m.current)

    # ------------------------------------------------------------------ failsafes, telemetry

    def _failsafes(self, now: float) -> None:
        """Sub::failsafe_gcs_check (failsafe.cpp) with FS_GCS_ENABLE 2, FS_GCS_TIMEOUT 5 s."""
        seen = self._gcs_seen_s
        if seen is None:
            return
        if now - seen < modes.FS_GCS_TIMEOUT_S_DEFAULT:
            if self.failsafe:
                self.failsafe = False
            return
        if now - self._gcs_lost_said_s >= _GCS_LOST_REPEAT_S:
            self._gcs_lost_said_s = now
            self.event("warning", modes.gcs_heartbeat_lost_text(self.settings.gcs_system_id))
        if self.armed and not self.failsafe:
            self.failsafe = True
            self.failsafe_counts["gcs"] += 1
            self._disarm(now, "Failsafe: GCS heartbeat lost, disarmed")

    def _step_messages(self, only: int | None = None) -> list[Message]:
        out = super()._step_messages(only)
        if self.position_ok:
            return out
        hidden = ("LocalPositionNed", "Odometry")  # send_local_position: nothing to send
        return [m for m in out if type(m).__name__ not in hidden]

    def _heartbeat(self) -> Heartbeat:
        hb = super()._heartbeat()
        if self.mode == ModeNumber.POSHOLD:  # GCS_MAVLink_Sub.cpp base_mode()
            return Heartbeat(
                hb.type,
                hb.autopilot,
                hb.base_mode | MAV.MAV_MODE_FLAG_GUIDED_ENABLED,
                hb.custom_mode,
                hb.system_status,
            )
        return hb

    def summary(self) -> dict[str, Any]:
        return super().summary() | {
            "autopilot": "ardusub",
            "position_source": self.position_source,
            "velocity_timeouts": self.profile.velocity_timeouts,
            "companion_reached": list(self.companion_reached),
        }
