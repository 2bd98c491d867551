"""The fuzz targets: one function per parser of outside bytes, ``one_input(data: bytes)``.

Importable without atheris: ``python -m fuzz run`` drives these functions with libFuzzer's
coverage guidance (:mod:`fuzz.run`), ``tests/test_fuzz_harness.py`` runs them over the seed
corpus.  The invariant of every target: bad input may raise only our own documented exceptions
(:class:`~companion.errors.CompanionError`, :class:`~simbridge.errors.SimbridgeError`), which
``one_input`` swallows; the link may not raise at all (it counts bad input).  Any other
exception, a hang, or a broken counter invariant (:class:`Finding`) is a finding.

Targets (:data:`TARGETS`):

* ``link``: the companion's receive path (:meth:`MavlinkLink.recv` on a memory transport,
  sysid 1 / compid 191 accepting system 1, as the runner sets it), unsigned;
* ``link-signed``: the same with a signing key (timestamps pinned, :data:`fuzz.frames.KEY`);
* ``vehicle``: simbridge's vehicle receive path (``Vehicle.poll``: the link, then the vehicle's
  handling of commands, modes and setpoints), lockstep, unsigned or signed;
* ``scenario``, ``experiment``, ``companion-config``: the YAML file loaders
  (``load_scenario`` + ``resolve``, ``load_experiment`` + what a sweep asks of it,
  ``load_pilot_config``), reading the bytes from a file as the CLIs do.

The link inputs' layout (a flag byte, datagrams cut at a separator, the CRC / signature fix-up)
is in :mod:`fuzz.frames`.
"""

from __future__ import annotations

import json
import shutil
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import get_args

import numpy as np

from companion.errors import CompanionError
from companion.mavlink.link import LinkCounters, MavlinkLink
from companion.mavlink.messages import MAV, CommandLong, Message
from companion.mavlink.transport import MemoryTransport
from companion.nav.config import load_pilot_config
from fuzz.frames import (
    FLAG_ARMED,
    FLAG_FIXUP,
    FLAG_STREAM,
    KEY,
    SIGNING_TIMESTAMP,
    fix_frames,
    unpack_input,
)
from simbridge.errors import SimbridgeError
from simbridge.experiments.spec import load_experiment
from simbridge.sim.scenario import episode_streams, load_scenario, parse_scenario
from simbridge.vehicle.autopilot import (
    MODE_GUIDED,
    EpisodeStepper,
    Vehicle,
    VehicleSettings,
)

__all__ = [
    "Finding",
    "Target",
    "TARGETS",
    "CORPUS",
    "FLAG_SIGNED",
    "seed_inputs",
    "companion_link",
    "vehicle_link",
]

CORPUS = Path(__file__).resolve().parent / "corpus"
REPO = Path(__file__).resolve().parents[1]
#: Vehicle target only: the vehicle's link signs and checks signatures.
FLAG_SIGNED = 0x08
_OURS = (CompanionError, SimbridgeError)
_MESSAGE_TYPES = get_args(Message)
_COMPANION_ID = (1, 191)
_VEHICLE_ID = (1, 1)


class Finding(AssertionError):
    """An invariant of a target broke on an input (the message names the invariant)."""


@dataclass(frozen=True)
class Target:
    name: str
    one_input: Callable[[bytes], None]
    doc: str

    @property
    def corpus(self) -> Path:
        return CORPUS / self.name


def seed_inputs(target: str) -> list[tuple[str, bytes]]:
    """(file name, bytes) of the committed seed corpus of ``target``, sorted by name."""
    folder = CORPUS / target
    return [(p.name, p.read_bytes()) for p in sorted(folder.iterdir()) if p.is_file()]


# --------------------------------------------------------------------------- links


def _pin_signing(link: MavlinkLink) -> MavlinkLink:
    if link.signing_key is not None:  # the link's signing clock, fixed so that a run repeats
        link._mav.signing.timestamp = SIGNING_TIMESTAMP
    return link


def companion_link(transport: MemoryTransport, key: bytes | None) -> MavlinkLink:
    """The companion's link as the runner configures it (1/191, accepting system 1)."""
    link = MavlinkLink(
        transport,
        *_COMPANION_ID,
        signing_key=key,
        signing_link_id=1,
        accept_system_ids={1},
        clock=lambda: 0.0,
    )
    return _pin_signing(link)


def vehicle_link(transport: MemoryTransport, key: bytes | None, clock: Callable[[], float]):
    """simbridge's vehicle link (1/1; the Vehicle sets which systems it accepts)."""
    return _pin_signing(MavlinkLink(transport, *_VEHICLE_ID, signing_key=key, clock=clock))


def _check_counters(c: LinkCounters, *, chunks: list[bytes], received: int, signed: bool) -> None:
    if c.handler_errors:
        raise Finding(f"handler_errors = {c.handler_errors}: our code raised on a parsed frame")
    if c.received != received:
        raise Finding(f"received = {c.received} but {received} messages were handed out")
    if c.datagrams != len(chunks):
        raise Finding(f"datagrams = {c.datagrams} for {len(chunks)} reads")
    if not signed and c.rejected_signature:
        raise Finding(f"an unsigned link rejected {c.rejected_signature} signatures")
    events = (
        c.received + c.bad_data + c.unknown_id + c.rejected_signature + c.ignored_foreign
    )
    if events > sum(map(len, chunks)) + len(chunks):
        raise Finding(f"{events} frames counted in {sum(map(len, chunks))} bytes")


def _link_input(data: bytes, key: bytes | None) -> None:
    flags, chunks = unpack_input(data)
    transport = MemoryTransport("fuzz")
    transport.datagram = not flags & FLAG_STREAM
    link = companion_link(transport, key)
    received = []
    for chunk in chunks:
        transport.inject(fix_frames(chunk, key) if flags & FLAG_FIXUP else chunk)
        received.extend(link.recv(0.0))  # never raises on input: any exception is a finding
    _check_counters(link.counters, chunks=chunks, received=len(received), signed=key is not None)
    for item in received:
        if not isinstance(item.message, _MESSAGE_TYPES):
            raise Finding(f"handed out {type(item.message).__name__}, not one of our messages")
        if key is not None and not item.signed:
            raise Finding(f"a signed link handed out an unsigned {type(item.message).__name__}")
        if item.system_id != 1 or (item.system_id, item.component_id) == _COMPANION_ID:
            raise Finding(f"handed out a frame of {item.system_id}/{item.component_id}")


def link_input(data: bytes) -> None:
    _link_input(data, None)


def link_signed_input(data: bytes) -> None:
    _link_input(data, KEY)


# --------------------------------------------------------------------------- the vehicle

_SCENARIO = parse_scenario(
    {
        "disturbance": {"type": "swirl", "k": 1.2, "x0": 2.0, "y0": -3.0},
        "initial_state": [3.0, 2.0, 0.5, 0.0],
        "observation": {"noise_std": 0.1},
        "episode": {"max_steps": 20},
    },
    source="fuzz",
).resolve(episode_streams(0))
_ARM_FRAMES: dict[bool, bytes] = {}


def _arm_frames(signed: bool) -> bytes:
    """DO_SET_MODE GUIDED and ARM from the companion, as genuine (signed) frames."""
    if signed not in _ARM_FRAMES:
        link = companion_link(MemoryTransport(), KEY if signed else None)
        link._mav.signing.timestamp = SIGNING_TIMESTAMP - 1000  # before the seeds' frames
        _ARM_FRAMES[signed] = link.encode(
            CommandLong(
                MAV.MAV_CMD_DO_SET_MODE,
                (MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MODE_GUIDED, 0, 0, 0, 0, 0),
                1,
                1,
            ),
            CommandLong(MAV.MAV_CMD_COMPONENT_ARM_DISARM, (1, 0, 0, 0, 0, 0, 0), 1, 1),
        )
    return _ARM_FRAMES[signed]


def vehicle_input(data: bytes) -> None:
    flags, chunks = unpack_input(data)
    key = KEY if flags & FLAG_SIGNED else None
    t = [1000.0]

    def clock() -> float:
        return t[0]

    transport = MemoryTransport("fuzz")
    transport.datagram = not flags & FLAG_STREAM
    link = vehicle_link(transport, key, clock)
    vehicle = Vehicle(
        link,
        EpisodeStepper(_SCENARIO, noise_rng=np.random.default_rng(0)),
        settings=VehicleSettings(lockstep=True),
        clock=clock,
        say=lambda level, text: None,
        epoch_unix_us=0,
    )
    if flags & FLAG_ARMED:
        transport.inject(_arm_frames(key is not None), "companion")
        vehicle.poll(0.0)
        if not (vehicle.armed and vehicle.mode == MODE_GUIDED):  # the harness itself is wrong
            raise RuntimeError("fuzz harness: the genuine arming frames did not arm the vehicle")
    for chunk in chunks:
        transport.inject(fix_frames(chunk, key) if flags & FLAG_FIXUP else chunk, "companion")
        vehicle.poll(0.0)  # never raises on input: any exception is a finding
        t[0] += 0.05
    if vehicle.handler_errors:
        raise Finding(f"vehicle handler_errors = {vehicle.handler_errors}")
    c = link.counters
    if c.handler_errors:
        raise Finding(f"handler_errors = {c.handler_errors}: our code raised on a parsed frame")
    reads = len(chunks) + (1 if flags & FLAG_ARMED else 0)  # the arming datagram is one
    if c.datagrams != reads:
        raise Finding(f"datagrams = {c.datagrams} for {reads} reads")
    json.dumps(vehicle.summary())  # what --summary-json writes


# --------------------------------------------------------------------------- YAML files

_WORKDIR: list[Path] = []


def _input_file(data: bytes) -> Path:
    """``data`` in a file next to copies of the shipped experiment files (for ``extends``)."""
    if not _WORKDIR:
        shm = Path("/dev/shm")
        folder = Path(tempfile.mkdtemp(prefix="fuzz-yaml-", dir=shm if shm.is_dir() else None))
        for p in (REPO / "config" / "experiments").glob("*.yaml"):
            shutil.copy(p, folder / p.name)
        _WORKDIR.append(folder)
    path = _WORKDIR[0] / "fuzz-input.yaml"
    path.write_bytes(data)
    return path


def scenario_input(data: bytes) -> None:
    try:
        spec = load_scenario(str(_input_file(data)))
        spec.resolve(episode_streams(0))
    except _OURS:
        pass


def experiment_input(data: bytes) -> None:
    try:
        exp = load_experiment(_input_file(data))
        exp.fingerprint()
        json.dumps(exp.resolved())  # summary.json
        exp.pilot_changes()
        for one in [exp.variant(name) for name in exp.plant_names] or [exp]:  # plant axis
            for dist in one.disturbances:
                for setting in one.observations:
                    spec = one.scenario_spec(dist, setting.observation)
                    spec.resolve(episode_streams(one.seed))
                    for model in one.models:
                        one.pilot_for(model, setting)
    except _OURS:
        pass


def companion_config_input(data: bytes) -> None:
    try:
        load_pilot_config(_input_file(data))
    except _OURS:
        pass


TARGETS: dict[str, Target] = {
    t.name: t
    for t in (
        Target("link", link_input, "companion MAVLink receive path, unsigned"),
        Target("link-signed", link_signed_input, "companion MAVLink receive path, signed"),
        Target("vehicle", vehicle_input, "simbridge vehicle receive path (Vehicle.poll)"),
        Target("scenario", scenario_input, "scenario YAML (load_scenario + resolve)"),
        Target("experiment", experiment_input, "experiment YAML (load_experiment + sweep use)"),
        Target("companion-config", companion_config_input, "companion YAML (load_pilot_config)"),
    )
}
