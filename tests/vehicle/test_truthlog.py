"""simbridge's truth log: schemas, content, time base and API."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
from mcap.reader import make_reader

from companion.log.inspect import read_log
from companion.log.schemas import validator
from companion.nav.model import Disturbance, DisturbanceKind
from simbridge.vehicle.truthlog import TRUTH_TOPICS, TruthLogError, TruthRecorder, truth_log_path

EPOCH_NS = 1_750_000_000_000_000_000
DT_NS = 100_000_000


def _write(path, n=25, *, writer="process", disturbance=None):
    rng = np.random.default_rng(0)
    rows = []
    rec = TruthRecorder(path, metadata={"scenario": "swirl", "epoch_unix_us": "1"},
                        attachments={"scenario.yaml": b"disturbance: {type: swirl}\n"},
                        disturbance=disturbance, writer=writer)
    for k in range(n):
        state, field = rng.normal(size=4), rng.normal(size=2)
        command, noise = rng.uniform(-2, 2, size=2), rng.normal(0, 0.1, size=4)
        rows.append((state, field, command, noise))
        rec.record(k, log_time_ns=EPOCH_NS + k * DT_NS, state=state, field_accel=field,
                   command=command, noise=noise)
    rec.log_event("warning", "failsafe: no setpoint for 1 s", log_time_ns=EPOCH_NS + 3 * DT_NS)
    rec.close()
    return rec, rows


@pytest.mark.parametrize("writer", ["process", "thread"])
def test_every_message_validates_and_the_truth_round_trips(tmp_path, writer):
    path = tmp_path / "truth.mcap"
    swirl = Disturbance(DisturbanceKind.SWIRL, (1.2, 2.0, -3.0))
    rec, rows = _write(path, writer=writer, disturbance=swirl)
    with open(path, "rb") as f:
        reader = make_reader(f)
        assert reader.get_summary().chunk_indexes
        messages = [(s, c, m, json.loads(m.data)) for s, c, m in reader.iter_messages()]
        attachments = {a.name: a.data for a in reader.iter_attachments()}
    topics = set()
    truth = {}
    for s, c, m, payload in messages:
        assert TRUTH_TOPICS[c.topic] == s.name
        validator(s.name).validate(payload)
        assert m.log_time == m.publish_time
        topics.add(c.topic)
        if c.topic == "/simbridge/truth":
            truth[payload["step"]] = payload
            assert m.log_time == EPOCH_NS + payload["step"] * DT_NS
    assert topics == set(TRUTH_TOPICS)
    assert attachments == {"scenario.yaml": b"disturbance: {type: swirl}\n"}
    for k, (state, field, command, noise) in enumerate(rows):
        t = truth[k]
        assert [t["x_m"], t["y_m"], t["vx_m_s"], t["vy_m_s"]] == state.tolist()
        assert [t["field_ax_m_s2"], t["field_ay_m_s2"]] == field.tolist()
        assert [t["command_ax_m_s2"], t["command_ay_m_s2"]] == command.tolist()
        assert t["noise"] == noise.tolist()
    field_msgs = [p for _, c, _, p in messages if c.topic == "/simbridge/field"]
    assert len(field_msgs) == 1 and field_msgs[0]["entities"][0]["id"] == "true_field"
    frames = {(p["parent_frame_id"], p["child_frame_id"])
              for _, c, _, p in messages if c.topic == "/tf"}
    assert frames == {("map", "ned"), ("ned", "auv_truth")}
    events = [p for _, c, _, p in messages if c.topic == "/events"]
    assert [(e["name"], e["level"]) for e in events] == [("simbridge", 3)]
    assert rec.stats["records"] == 25 and rec.stats["dropped"] == 0


def test_no_field_without_a_disturbance_and_inspect_reads_it(tmp_path):
    path = tmp_path / "truth.mcap"
    _write(path, n=5, writer="thread")
    log = read_log(path)
    assert log.finished and "/simbridge/field" not in log.messages
    assert len(log.topic("/simbridge/truth")) == 5
    assert log.metadata["run"]["scenario"] == "swirl"


def test_shapes_are_checked(tmp_path):
    rec = TruthRecorder(tmp_path / "t.mcap", metadata={}, attachments={}, writer="thread")
    with pytest.raises(TruthLogError, match="state must have shape"):
        rec.record(0, log_time_ns=0, state=np.zeros(3), field_accel=np.zeros(2),
                   command=np.zeros(2), noise=np.zeros(4))
    with pytest.raises(TruthLogError, match="noise"):
        rec.record(0, log_time_ns=0, state=np.zeros(4), field_accel=np.zeros(2),
                   command=np.zeros(2), noise=np.zeros(2))
    rec.close()


def test_truth_log_path(tmp_path):
    p = truth_log_path(tmp_path / "logs")
    assert p.parent.is_dir()
    assert re.fullmatch(r"simbridge-\d{8}T\d{6}\.\d{3}Z\.mcap", p.name)
