"""fuzz.harness without atheris: every target's one-input function over its committed seed
corpus (CI exercises the harness cheaply), and the harness reports what it must report."""

from __future__ import annotations

import logging

import pytest

from companion.mavlink import link as link_module
from companion.mavlink.transport import MemoryTransport
from fuzz.frames import FLAG_FIXUP, KEY, SEP, fix_frames, pack_input, unpack_input
from fuzz.harness import TARGETS, Finding, companion_link, seed_inputs


@pytest.mark.parametrize("name", sorted(TARGETS))
def test_every_seed_passes_its_target(name):
    seeds = seed_inputs(name)
    assert seeds, f"fuzz/corpus/{name} is empty (python -m fuzz seeds)"
    for file_name, data in seeds:
        try:
            TARGETS[name].one_input(data)
        except Exception as exc:  # noqa: BLE001 - name the seed in the failure
            pytest.fail(f"fuzz/corpus/{name}/{file_name}: {type(exc).__name__}: {exc}")


def test_garbage_and_empty_inputs_pass_every_target():
    for target in TARGETS.values():
        for data in (b"", b"\x00", b"\xfd" * 300, b"\xff\xfe\x00" * 50, b"\x03" + SEP * 3):
            target.one_input(data)


def test_a_bug_in_the_links_frame_handling_is_a_finding(monkeypatch, caplog):
    def broken(m):
        raise KeyError("injected")

    monkeypatch.setattr(link_module, "decode", broken)
    _, heartbeat = seed_inputs("link")[[n for n, _ in seed_inputs("link")].index("heartbeat.bin")]
    with caplog.at_level(logging.CRITICAL, logger="companion.mavlink.link"):
        with pytest.raises(Finding, match="handler_errors = 1"):
            TARGETS["link"].one_input(heartbeat)


def test_a_loader_raising_outside_our_roots_is_not_swallowed(monkeypatch):
    import fuzz.harness as harness

    def broken(path):
        raise TypeError("injected")

    monkeypatch.setattr(harness, "load_pilot_config", broken)
    with pytest.raises(TypeError, match="injected"):
        TARGETS["companion-config"].one_input(b"model: TFDE\n")


def test_fixup_repairs_a_corrupted_crc_and_input_layout_round_trips():
    seeds = dict(seed_inputs("link-signed"))
    flags, chunks = unpack_input(seeds["attitude.bin"])
    frame = bytearray(chunks[0])
    frame[12] ^= 0x55  # a payload byte: the CRC and the signature no longer match
    assert unpack_input(pack_input(FLAG_FIXUP, chunks)) == (FLAG_FIXUP, chunks)
    for data, expect in ((bytes(frame), "bad_data"), (fix_frames(bytes(frame), KEY), "received")):
        transport = MemoryTransport("fuzz")
        link = companion_link(transport, KEY)
        transport.inject(data)
        link.recv(0.0)
        assert link.counters.as_dict()[expect] == 1, link.counters
