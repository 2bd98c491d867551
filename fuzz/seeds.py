"""The seed corpus: real frames from our encoder and pymavlink, and the shipped YAML files.

``python -m fuzz seeds`` rewrites ``fuzz/corpus/<target>/`` from this module (the files are
committed; regenerate them when the messages change).  Frames come from :class:`MavlinkLink`'s
encoder (what simbridge and the companion really send), signed with :data:`fuzz.frames.KEY` at
the pinned signing clock, plus a few pymavlink-built ones we do not send ourselves (MAVLink 1,
COMMAND_INT, PARAM_REQUEST_LIST, an unknown message id).
"""

from __future__ import annotations

import shutil
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as dialect

from companion.mavlink.link import MavlinkLink
from companion.mavlink.messages import (
    MAV,
    Attitude,
    AutopilotVersion,
    CommandAck,
    CommandLong,
    GlobalPositionInt,
    Heartbeat,
    LocalPositionNed,
    Odometry,
    PositionTargetLocalNed,
    SetMode,
    SetpointLocalNed,
    SimState,
    StatusText,
    SysStatus,
    SystemTime,
)
from companion.mavlink.transport import MemoryTransport
from fuzz.frames import (
    FLAG_ARMED,
    FLAG_FIXUP,
    FLAG_STREAM,
    KEY,
    SIGNING_TIMESTAMP,
    pack_input,
)
from fuzz.harness import CORPUS, FLAG_SIGNED, REPO

__all__ = ["write_corpus", "write_yaml_dict", "YAML_DICT"]

#: libFuzzer dictionary of the YAML targets (``-dict=``): YAML syntax and every key we read.
YAML_DICT = CORPUS.parent / "yaml.dict"
_YAML_TOKENS = (
    ": ", "- ", "[", "]", "{", "}", ", ", "\n", "\n  ", "#", "&a ", "*a", "? ", "|\n", ">\n",
    "---\n", "...\n", "%YAML 1.1\n", "!!binary ", "!!set ", "!!omap ", "!!str ", "!!int ",
    "!!float ", "!!timestamp ", "!!python/object:", "2001-12-14", "2001-12-14t21:59:43.10-05:00",
    ".inf", "-.inf", ".nan", "~", "null", "true", "false", "yes", "0x1F", "0o17", "1_000",
    "1e400", "-0.0", "1e-320", "123456789012345678901234567890", "'", "\"", "\\x00", "\t",
    "<<: ", "=", "!", "!!", "%", "@", "`", "\xef\xbb\xbf", "\xff",
)

_ACCEL, _VELOCITY = 0x0C3F, 0x0DC7
_GUIDED = 4


def _link(system_id: int, component_id: int, key: bytes | None) -> MavlinkLink:
    link = MavlinkLink(MemoryTransport(), system_id, component_id, signing_key=key)
    if key is not None:
        link._mav.signing.timestamp = SIGNING_TIMESTAMP + 1000
    return link


def _vehicle_messages() -> dict[str, list]:
    caps = MAV.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | MAV.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    return {
        "heartbeat": [
            Heartbeat(MAV.MAV_TYPE_SUBMARINE, MAV.MAV_AUTOPILOT_ARDUPILOTMEGA, 209, 4, 4)
        ],
        "observation": [
            LocalPositionNed(100, 3.0, 2.0, 0.0, 0.5, 0.0, 0.0),
            Odometry(100_000, (3.0, 2.0, 0.0), (0.5, 0.0, 0.0)),
            SimState(3.0, 2.0, 0.5, 0.0, 0.1, -0.2),
        ],
        "sys_status": [SysStatus()],
        "system_time": [SystemTime(1_700_000_000_000_000, 100)],
        "attitude": [Attitude(100, 0.0, 0.0, 0.3)],
        "global_position_int": [GlobalPositionInt(100, 27, 18, 0, 0, 50, 0, 0)],
        "command_ack": [CommandAck(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 191)],
        "statustext": [StatusText(MAV.MAV_SEVERITY_INFO, "simbridge: armed")],
        "position_target": [PositionTargetLocalNed(100, 1, _ACCEL, accel_m_s2=(0.5, -0.2, 0.0))],
        "autopilot_version": [AutopilotVersion(caps)],
    }


def _companion_messages() -> dict[str, list]:
    def cmd(command: int, *params: float) -> CommandLong:
        return CommandLong(command, (*params, *(0.0,) * (7 - len(params))), 1, 1)  # type: ignore[arg-type]

    flag = MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    return {
        "heartbeat": [Heartbeat(MAV.MAV_TYPE_ONBOARD_CONTROLLER, MAV.MAV_AUTOPILOT_INVALID)],
        "set_mode_guided": [cmd(MAV.MAV_CMD_DO_SET_MODE, flag, _GUIDED)],
        "set_mode_msg": [SetMode(1, flag, _GUIDED)],
        "arm": [cmd(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1)],
        "disarm": [cmd(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 0)],
        "interval": [cmd(MAV.MAV_CMD_SET_MESSAGE_INTERVAL, MAV.MAVLINK_MSG_ID_ODOMETRY, 200_000)],
        "request_message": [cmd(MAV.MAV_CMD_REQUEST_MESSAGE, MAV.MAVLINK_MSG_ID_SYSTEM_TIME)],
        "capabilities": [cmd(MAV.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1)],
        "setpoint_accel": [SetpointLocalNed(0, 1, 1, 1, _ACCEL, accel_m_s2=(0.5, -0.25, 0.0))],
        "setpoint_velocity": [SetpointLocalNed(0, 1, 1, 1, _VELOCITY, velocity_m_s=(0.4, 0, 0))],
        "setpoint_future": [SetpointLocalNed(900, 1, 1, 1, _ACCEL, accel_m_s2=(0.5, 0.5, 0.0))],
        "heartbeat_and_setpoint": [
            Heartbeat(MAV.MAV_TYPE_ONBOARD_CONTROLLER, MAV.MAV_AUTOPILOT_INVALID),
            SetpointLocalNed(0, 1, 1, 1, _ACCEL, accel_m_s2=(-1.0, 2.5, 0.0)),
        ],
    }


def _pymavlink_frames(key: bytes | None) -> dict[str, bytes]:
    """Frames we never send ourselves, from pymavlink's own encoder (system 1)."""
    mav = dialect.MAVLink(None, srcSystem=1, srcComponent=1)
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.timestamp = SIGNING_TIMESTAMP + 2000
    hb = mav.heartbeat_encode(MAV.MAV_TYPE_SUBMARINE, MAV.MAV_AUTOPILOT_ARDUPILOTMEGA, 81, 19, 3)
    out = {
        "param_request_list": mav.param_request_list_encode(1, 191).pack(mav),
        "command_int": mav.command_int_encode(
            1, 191, MAV.MAV_FRAME_LOCAL_NED, MAV.MAV_CMD_DO_SET_MODE, 0, 0, 1, 4, 0, 0, 10, 20, 0.5
        ).pack(mav),
    }
    if key is None:
        out["mavlink1_heartbeat"] = hb.pack(mav, force_mavlink1=True)
    # an id no dialect knows (0x0ABCDE): the fix-up flag gives it a CRC
    out["unknown_id"] = bytes([0xFD, 4, 0, 0, 7, 1, 1, 0xDE, 0xBC, 0x0A]) + b"\x01\x02\x03\x04\0\0"
    return out


def _link_inputs(key: bytes | None) -> dict[str, bytes]:
    vehicle = _link(1, 1, key)
    frames = {name: vehicle.encode(*msgs) for name, msgs in _vehicle_messages().items()}
    inputs = {f"{name}.bin": pack_input(0, [data]) for name, data in frames.items()}
    extra = _pymavlink_frames(key)
    inputs |= {f"{name}.bin": pack_input(FLAG_FIXUP, [data]) for name, data in extra.items()}
    obs = frames["observation"]
    inputs["observation_stream.bin"] = pack_input(FLAG_STREAM, [obs[:37], obs[37:90], obs[90:]])
    later = vehicle.encode(*_vehicle_messages()["heartbeat"])  # signed after obs: not a replay
    inputs["truncated_then_good.bin"] = pack_input(0, [obs[:-5], later])
    inputs["two_datagrams.bin"] = pack_input(0, [frames["heartbeat"], obs])
    other = _link(2, 1, key)  # a foreign system: ignored
    inputs["foreign_system.bin"] = pack_input(0, [other.encode(*_vehicle_messages()["heartbeat"])])
    if key is not None:
        inputs["replayed.bin"] = pack_input(0, [frames["heartbeat"], frames["heartbeat"]])
        unsigned = _link(1, 1, None).encode(*_vehicle_messages()["heartbeat"])
        inputs["unsigned_on_signed.bin"] = pack_input(0, [unsigned])
        wrong = _link(1, 1, bytes(32)).encode(*_vehicle_messages()["heartbeat"])
        inputs["wrong_key.bin"] = pack_input(0, [wrong])
    return inputs


def _vehicle_inputs() -> dict[str, bytes]:
    inputs: dict[str, bytes] = {}
    for key, tag, flag in ((None, "", 0), (KEY, "signed_", FLAG_SIGNED)):
        comp = _link(1, 191, key)
        frames = {name: comp.encode(*msgs) for name, msgs in _companion_messages().items()}
        for name, data in frames.items():
            armed = FLAG_ARMED if name.startswith("setpoint") or name == "disarm" else 0
            inputs[f"{tag}{name}.bin"] = pack_input(flag | armed, [data])
        inputs[f"{tag}handshake.bin"] = pack_input(
            flag, [frames["heartbeat"], frames["set_mode_guided"], frames["arm"]]
        )
        comp2 = _link(1, 191, key)
        steps = [
            comp2.encode(SetpointLocalNed(t, 1, 1, 1, _ACCEL, accel_m_s2=(0.5, -0.5, 0)))
            for t in (0, 100, 200, 300)
        ]
        inputs[f"{tag}lockstep_steps.bin"] = pack_input(flag | FLAG_ARMED, steps)
    command_int = _pymavlink_frames(None)["command_int"]
    inputs["command_int.bin"] = pack_input(FLAG_FIXUP, [command_int])
    return inputs


def _yaml_keys() -> set[str]:
    """Every key of the three file shapes (dataclass fields, scenario and experiment keys)."""
    import dataclasses

    from companion.nav.config import PilotConfig
    from simbridge.experiments.spec import _EPISODE_KEYS, _TOP_KEYS, DISTURBANCE_CODES
    from simbridge.sim.scenario import Distributions

    keys: set[str] = set(_TOP_KEYS) | set(_EPISODE_KEYS) | set(DISTURBANCE_CODES)
    keys |= {"disturbance", "type", "k", "alpha", "x0", "y0", "width", "initial_state"}
    keys |= {"observation", "noise_std", "dynamics", "dt", "friction", "total", "partial", "kf"}
    stack = [PilotConfig, Distributions]
    while stack:
        cls = stack.pop()
        for f in dataclasses.fields(cls):
            keys.add(f.name)
            default = f.default_factory() if callable(f.default_factory) else f.default
            if dataclasses.is_dataclass(default):
                stack.append(type(default))
    from companion.nav.config import ModelKind

    return keys | {m.value for m in ModelKind}


def _dict_escape(token: str) -> str:
    """libFuzzer's dictionary syntax: printable ASCII as is, everything else as \\xHH."""
    return "".join(
        chr(b) if 32 <= b < 127 and b not in b'"\\' else f"\\x{b:02X}"
        for b in token.encode("latin-1")
    )


def write_yaml_dict(path: Path = YAML_DICT) -> int:
    """Write the YAML targets' libFuzzer dictionary; returns its number of entries."""
    tokens = [*_YAML_TOKENS, *sorted(_yaml_keys())]
    path.write_text("".join(f'"{_dict_escape(t)}"\n' for t in tokens))
    return len(tokens)


def write_corpus(root: Path = CORPUS) -> dict[str, int]:
    """Rewrite ``root/<target>/``; returns the number of files per target."""
    corpora: dict[str, dict[str, bytes]] = {
        "link": _link_inputs(None),
        "link-signed": _link_inputs(KEY),
        "vehicle": _vehicle_inputs(),
        "scenario": {
            p.name: p.read_bytes() for p in sorted((REPO / "config/scenarios").glob("*.yaml"))
        },
        "experiment": {
            p.name: p.read_bytes() for p in sorted((REPO / "config/experiments").glob("*.yaml"))
        },
        "companion-config": {"companion.yaml": (REPO / "config/companion.yaml").read_bytes()},
    }
    corpora["scenario"]["full.yaml"] = (
        b"disturbance: {type: hcurrent, k: -0.8, y0: 1.5, width: 4.0}\n"
        b"initial_state: [7.0, 6.0, 0.0, -0.5]\nobservation: {noise_std: 0.0}\n"
        b"dynamics: {dt: 0.1, friction: 0.5}\n"
        b"episode: {reach_radius: 1.0, fail_distance: 20.0, max_steps: 500}\n"
    )
    corpora["companion-config"]["partial.yaml"] = (
        b"model: TCDE+D\nstate_estimator: none\nidentification: {every: 2, max_standard_error: 0.2}"
        b"\nmpc: {horizon: 10, q_diag: [1, 1, 0, 0]}\nfde: {families: [swirl, constant]}\n"
    )
    counts = {}
    for target, files in corpora.items():
        folder = root / target
        if folder.exists():
            shutil.rmtree(folder)
        folder.mkdir(parents=True)
        for name, data in files.items():
            (folder / name).write_bytes(data)
        counts[target] = len(files)
    return counts
