"""The companion's MCAP recorder: schemas, content, threading/drops, crash safety."""

from __future__ import annotations

import json
import logging
import math
import os
import re
import signal
import subprocess
import sys
import threading
import time
from dataclasses import replace
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import MCAP0_MAGIC

from companion.log.inspect import read_log, summarize
from companion.log.recorder import (
    COMPANION_TOPICS,
    McapRecorder,
    RecorderError,
    companion_log_path,
    git_revision,
)
from companion.log.schemas import (
    FOXGLOVE_SCHEMAS,
    PROJECT_SCHEMAS,
    schema,
    strict_schema,
    validator,
)
from companion.nav.config import ModelKind, PilotConfig, StateEstimatorKind
from companion.nav.identification import LeastSquaresResult
from simbridge.sim.episode import run_episode
from simbridge.sim.scenario import episode_streams, load_scenario

EPOCH_NS = 1_750_000_000_000_000_000
DT_NS = 100_000_000
HELPER = Path(__file__).with_name("recorder_kill_helper.py")


def _episode(model=ModelKind.TFDE, estimator=StateEstimatorKind.KF, seed=3):
    # Total observation: the field is then identified, so the field arrows are not empty.
    scenario = load_scenario("swirl").resolve(episode_streams(seed), noise_std=0.0)
    cfg = PilotConfig(model=model, state_estimator=estimator)
    return run_episode(scenario, cfg, seed=seed, keep_records=True)


@pytest.fixture(scope="module")
def episode():
    return _episode()


def write_log(path, records, *, writer="process", events=(), extra_every=0, **kw):
    rec = McapRecorder(
        path,
        metadata={"scenario": "swirl", "reach_radius_m": "1.0"},
        attachments={
            "companion.yaml": b"model: TFDE\n",
            "scenario.yaml": b"disturbance: {type: swirl}\n",
        },
        writer=writer,
        **kw,
    )
    for i, r in enumerate(records):
        extra = (
            {
                "link_rx": i,
                "rtt_ms": 1.5,
                "mode": "GUIDED",
                # the navigator's status: logged on /companion/mission, not in /companion/extra
                "mission": {
                    "waypoints": [[1, 5.0, 5.0, 1.0], [2, -5.0, 6.0, 0.8]],
                    "current": 1 + (i // extra_every) % 2,
                    "goal_seq": 1,
                    "state": 3,
                },
            }
            if extra_every and i % extra_every == 0
            else None
        )
        rec.record_step(r, log_time_ns=EPOCH_NS + r.step * DT_NS, extra=extra)
    for level, text, step in events:
        rec.log_event(level, text, log_time_ns=EPOCH_NS + step * DT_NS)
    rec.close()
    return rec


def read_raw(path):
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        messages = [(s, c, m, json.loads(m.data)) for s, c, m in reader.iter_messages()]
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        attachments = {a.name: bytes(a.data) for a in reader.iter_attachments()}
    return summary, messages, metadata, attachments


@pytest.fixture(scope="module", params=["process", "thread"])
def logged(request, episode, tmp_path_factory):
    path = tmp_path_factory.mktemp(request.param) / "run.mcap"
    rec = write_log(
        path,
        episode.records,
        writer=request.param,
        events=[("info", "handshake complete", 0), ("warning", "failsafe: late", 3)],
        extra_every=7,
    )
    return path, rec, read_raw(path)


# ------------------------------------------------------------------------------ schemas


def test_every_message_validates_against_its_strict_schema(logged):
    _, _, (_, messages, _, _) = logged
    assert messages
    for schema_, channel, _, payload in messages:
        assert schema_.encoding == "jsonschema" and channel.message_encoding == "json"
        assert COMPANION_TOPICS[channel.topic] == schema_.name
        validator(schema_.name).validate(payload)
    topics = {c.topic for _, c, _, _ in messages}
    assert topics == set(COMPANION_TOPICS), set(COMPANION_TOPICS) - topics


def test_foxglove_topics_embed_the_vendored_schema_verbatim(logged):
    _, _, (_, messages, _, _) = logged
    seen = {}
    for schema_, _, _, _ in messages:
        seen[schema_.name] = json.loads(schema_.data)
    for name in FOXGLOVE_SCHEMAS:
        assert seen[name] == schema(name)
        assert seen[name]["title"] == name


def test_strict_schemas_reject_a_missing_field():
    pose_msg = {
        "timestamp": {"sec": 1, "nsec": 0},
        "frame_id": "ned",
        "pose": {
            "position": {"x": 0.0, "y": 0.0, "z": 0.0},
            "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
        },
    }
    validator("foxglove.PoseInFrame").validate(pose_msg)
    del pose_msg["timestamp"]["nsec"]  # Foxglove's own schema does not require it
    jsonschema.Draft202012Validator(schema("foxglove.PoseInFrame")).validate(pose_msg)
    with pytest.raises(jsonschema.ValidationError, match="nsec"):
        validator("foxglove.PoseInFrame").validate(pose_msg)
    with pytest.raises(jsonschema.ValidationError):
        validator("auv.Command.v1").validate({"step": 0, "phase": "mpc", "ax_m_s2": 0.0})


def test_every_property_of_every_schema_is_required_in_strict_form():
    def walk(node):
        if isinstance(node, dict):
            props = node.get("properties")
            if isinstance(props, dict) and props:
                assert set(node["required"]) == set(props)
                assert node["additionalProperties"] is False
            for v in node.values():
                walk(v)
        elif isinstance(node, list):
            for v in node:
                walk(v)

    for name in (*FOXGLOVE_SCHEMAS, *PROJECT_SCHEMAS):
        s = strict_schema(schema(name))
        jsonschema.Draft202012Validator.check_schema(s)
        walk(s)
    for name, s in PROJECT_SCHEMAS.items():
        assert "step" in s["properties"], name
        assert re.fullmatch(r"auv\.[A-Za-z]+\.v\d+", name)


# ------------------------------------------------------------------------------ content


def test_times_are_the_callers_time_base(logged, episode):
    _, _, (_, messages, _, _) = logged
    for _, channel, msg, payload in messages:
        assert msg.log_time == msg.publish_time
        if "timestamp" in payload:
            assert (
                payload["timestamp"]["sec"] * 10**9 + payload["timestamp"]["nsec"] == msg.log_time
            )
        if "step" in payload:
            assert msg.log_time == EPOCH_NS + payload["step"] * DT_NS, channel.topic


def test_step_content_round_trips(logged, episode):
    _, _, (_, messages, _, _) = logged
    by_topic: dict[str, dict[int, dict]] = {}
    for _, channel, _, payload in messages:
        if "step" in payload:
            by_topic.setdefault(channel.topic, {})[payload["step"]] = payload
    for r in episode.records:
        n = r.step
        est = by_topic["/companion/estimate"][n]
        assert [est["x_m"], est["y_m"], est["vx_m_s"], est["vy_m_s"]] == r.state_estimate.tolist()
        assert est["covariance"] == r.covariance.ravel().tolist()  # row-major
        obs = by_topic["/companion/observation"][n]
        assert [obs["x_m"], obs["y_m"], obs["vx_m_s"], obs["vy_m_s"]] == r.observation.tolist()
        model = by_topic["/companion/model"][n]
        if r.a is None:
            assert not model["has_model"] and model["a"] == []
        else:
            assert model["a"] == r.a.ravel().tolist() and model["b"] == r.b.ravel().tolist()
        cmd = by_topic["/companion/command"][n]
        assert [cmd["ax_m_s2"], cmd["ay_m_s2"]] == r.command.tolist()
        mpc = by_topic["/companion/mpc"][n]
        assert mpc["ran"] == (r.mpc is not None)
        if r.mpc is not None:
            assert mpc["solve_time_us"] == pytest.approx(r.mpc.solve_time_s * 1e6)
            assert mpc["status"] == r.mpc.status.value
            assert mpc["iterations"] == r.mpc.iterations
            assert mpc["u0"] == r.mpc.u0.tolist()
            np.testing.assert_allclose(np.reshape(mpc["plan_s"], (-1, 4)), r.mpc.plan_s, atol=1e-6)
            np.testing.assert_allclose(np.reshape(mpc["plan_u"], (-1, 2)), r.mpc.plan_u, atol=1e-6)
        timing = by_topic["/companion/timing"][n]
        assert timing["total_us"] == pytest.approx(r.timing_s["total"] * 1e6)
        dist = by_topic["/companion/disturbance"][n]
        if r.disturbance is None:
            assert dist["kind"] == "none"
        else:
            assert dist["kind"] == r.disturbance.kind.value
            assert dist["params"] == list(r.disturbance.params)
        if r.disturbance_update is not None:
            fit = by_topic["/companion/disturbance_fit"][n]
            assert [f["kind"] for f in fit["fits"]] == [
                f.kind.value for f in r.disturbance_update.fits
            ]
            assert [f["objective"] for f in fit["fits"]] == pytest.approx(
                [f.objective for f in r.disturbance_update.fits]
            )
            if r.disturbance_update.selected is not None:
                assert sum(f["selected"] for f in fit["fits"]) == 1
        assert (n in by_topic.get("/companion/identification", {})) == (
            r.identification is not None
        )
    assert len(by_topic["/companion/extra"]) == math.ceil(len(episode.records) / 7)
    assert by_topic["/companion/extra"][7]["values"] == {
        "link_rx": 7,
        "rtt_ms": 1.5,
        "mode": "GUIDED",
    }


def test_foxglove_scene_plan_and_events(logged, episode):
    _, _, (_, messages, _, _) = logged
    plans = [p for _, c, _, p in messages if c.topic == "/companion/plan"]
    assert len(plans) == len(episode.records)
    assert any(len(p["poses"]) == 21 for p in plans) and any(not p["poses"] for p in plans)
    fields = [p for _, c, _, p in messages if c.topic == "/companion/field"]
    assert fields and all(p["entities"][0]["id"] == "estimated_field" for p in fields)
    assert any(p["entities"][0]["arrows"] for p in fields)
    frames = {
        (p["parent_frame_id"], p["child_frame_id"]) for _, c, _, p in messages if c.topic == "/tf"
    }
    assert frames == {("map", "ned"), ("ned", "auv")}
    events = [p for _, c, _, p in messages if c.topic == "/events"]
    assert [(e["level"], e["message"], e["name"]) for e in events] == [
        (2, "handshake complete", "companion"),
        (3, "failsafe: late", "companion"),
    ]


def test_metadata_attachments_and_summary(logged, episode):
    path, rec, (summary, _, metadata, attachments) = logged
    assert summary is not None and summary.chunk_indexes and summary.statistics.message_count
    assert metadata["run"] == {"scenario": "swirl", "reach_radius_m": "1.0"}
    versions = metadata["versions"]
    for key in ("python", "numpy", "scipy", "piqp", "pymavlink", "mcap", "git_revision"):
        assert versions[key], key
    assert versions["git_revision"] == git_revision()
    assert metadata["recorder"]["dropped"] == "0"
    assert metadata["recorder"]["records"] == str(len(episode.records))
    assert metadata["recorder"]["ended"] == "closed"
    assert attachments == {
        "companion.yaml": b"model: TFDE\n",
        "scenario.yaml": b"disturbance: {type: swirl}\n",
    }
    assert rec.stats["records"] == len(episode.records)
    assert rec.stats["dropped"] == 0
    assert rec.stats["bytes"] == path.stat().st_size


def test_without_kf_and_with_non_finite_values(tmp_path):
    result = _episode(model=ModelKind.T, estimator=StateEstimatorKind.NONE, seed=1)
    records = list(result.records[:40])
    ident = LeastSquaresResult(False, None, None, 3, float("inf"), "ill-conditioned")
    records[5] = replace(records[5], identification=ident)
    with_mpc = next(i for i, r in enumerate(records) if r.mpc is not None)
    records[with_mpc] = replace(
        records[with_mpc], mpc=replace(records[with_mpc].mpc, max_slack=float("nan"))
    )
    path = tmp_path / "nokf.mcap"
    write_log(path, records, writer="thread")
    _, messages, _, _ = read_raw(path)
    for s, _, _, payload in messages:
        validator(s.name).validate(payload)
    est = [p for _, c, _, p in messages if c.topic == "/companion/estimate"]
    assert all(not p["has_covariance"] and p["covariance"] == [] for p in est)
    ident_msgs = {p["step"]: p for _, c, _, p in messages if c.topic == "/companion/identification"}
    assert ident_msgs[records[5].step]["condition"] is None
    mpc = {p["step"]: p for _, c, _, p in messages if c.topic == "/companion/mpc"}
    assert mpc[records[with_mpc].step]["max_slack"] is None


# ------------------------------------------------------------------------------ API details


def test_companion_log_path(tmp_path):
    folder = tmp_path / "logs" / "nested"
    a = companion_log_path(folder)
    assert folder.is_dir() and a.parent == folder
    assert re.fullmatch(r"companion-\d{8}T\d{6}\.\d{3}Z\.mcap", a.name)
    a.write_bytes(b"")
    b = companion_log_path(folder)
    assert b != a


def test_bad_arguments_raise(tmp_path):
    with pytest.raises(RecorderError, match="str -> str"):
        McapRecorder(tmp_path / "a.mcap", metadata={"x": 1}, attachments={})
    with pytest.raises(RecorderError, match="bytes"):
        McapRecorder(tmp_path / "a.mcap", metadata={}, attachments={"a": "text"})
    rec = McapRecorder(tmp_path / "b.mcap", metadata={}, attachments={}, writer="thread")
    with pytest.raises(RecorderError, match="level"):
        rec.log_event("loud", "x", log_time_ns=0)
    rec.close()


@pytest.mark.parametrize("writer", ["process", "thread"])
def test_an_unwritable_path_raises_at_construction(tmp_path, writer):
    with pytest.raises(RecorderError, match="did not start|cannot write"):
        McapRecorder(tmp_path, metadata={}, attachments={}, writer=writer)  # a directory


def test_close_is_idempotent_and_later_records_are_counted_drops(tmp_path, episode, caplog):
    rec = McapRecorder(tmp_path / "c.mcap", metadata={}, attachments={})
    rec.record_step(episode.records[0], log_time_ns=EPOCH_NS)
    rec.close()
    rec.close()
    with caplog.at_level(logging.WARNING, logger="companion.log.writer"):
        rec.record_step(episode.records[1], log_time_ns=EPOCH_NS + DT_NS)
    assert rec.stats["dropped"] == 1 and rec.stats["records"] == 1
    assert "dropped step 1 (closed)" in caplog.text
    assert summarize(read_log(tmp_path / "c.mcap"))["steps"] == 1


def test_a_full_queue_drops_counts_logs_and_records_it(tmp_path, episode, caplog):
    path = tmp_path / "drops.mcap"
    rec = McapRecorder(path, metadata={}, attachments={}, queue_size=1)
    with caplog.at_level(logging.WARNING, logger="companion.log.writer"):
        for k in range(600):  # far faster than the writer converts (~0.3 ms each)
            r = episode.records[k % len(episode.records)]
            rec.record_step(replace(r, step=k), log_time_ns=EPOCH_NS + k * DT_NS)
    rec.close()
    stats = rec.stats
    assert stats["dropped"] > 0
    assert stats["records"] + stats["dropped"] == 600
    assert "queue full" in caplog.text
    summary = summarize(read_log(path))
    assert summary["dropped"] == stats["dropped"]
    assert summary["steps"] == stats["records"]
    assert any("dropped" in text for text in summary["events"]["notable"])


def test_record_step_hands_every_record_over(tmp_path, episode):
    """At the loop's pace every record is accepted and written (its cost is a benchmark's
    figure, benchmarks/recorder_timing.py, not a test's)."""
    path = tmp_path / "paced.mcap"
    rec = McapRecorder(path, metadata={}, attachments={})
    for r in episode.records:
        rec.record_step(r, log_time_ns=EPOCH_NS + r.step * DT_NS)
        time.sleep(0.001)
    rec.close()
    assert rec.stats["records"] == len(episode.records) and rec.stats["dropped"] == 0
    assert summarize(read_log(path))["steps"] == len(episode.records)


def test_flushes_about_once_a_second_while_running(tmp_path, episode):
    path = tmp_path / "live.mcap"
    rec = McapRecorder(path, metadata={}, attachments={}, flush_interval_s=0.2)
    for r in episode.records[:30]:
        rec.record_step(r, log_time_ns=EPOCH_NS + r.step * DT_NS)
    # Wait on the file's content, not on a sleep: the writer child flushes on its own clock,
    # and on a loaded machine it gets the CPU late.  No close, no further records meanwhile.
    deadline = time.monotonic() + 30.0
    while True:
        live = read_log(path)  # the writer is still running: no summary yet
        if (live.recovered and summarize(live)["steps"] == 30) or time.monotonic() > deadline:
            break
        time.sleep(0.05)
    assert not live.finished and live.recovered
    assert summarize(live)["steps"] == 30
    rec.close()
    assert read_log(path).finished


# ------------------------------------------------------------------------------ crash safety


class _HelperRun:
    """A recorder_kill_helper.py process (own session) whose ``recorded N`` lines are followed
    by a reader thread."""

    def __init__(self, out: Path, *extra: str) -> None:
        env = dict(os.environ, OPENBLAS_NUM_THREADS="1", PYTHONUNBUFFERED="1")
        self.out = out
        self.proc = subprocess.Popen(
            [sys.executable, str(HELPER), str(out), *extra],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
            start_new_session=True,
        )
        self.last = -1
        self.lines: list[str] = []
        self._cond = threading.Condition()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            with self._cond:
                self.lines.append(line.strip())
                if line.startswith("recorded"):
                    self.last = int(line.split()[1])
                self._cond.notify_all()
        with self._cond:
            self.lines.append("<eof>")
            self._cond.notify_all()

    def wait_for_step(self, step: int, timeout_s: float = 300.0) -> int:
        """The helper's ``recorded N`` for some N >= ``step``.  ``timeout_s`` only bounds a
        helper that never gets there: four start at once, and under qemu's emulated
        Cortex-A72 (.ci/portability.sh aarch64) none had printed a line after 60 s."""
        with self._cond:
            ok = self._cond.wait_for(lambda: self.last >= step or "<eof>" in self.lines, timeout_s)
            if not ok or self.last < step:
                raise AssertionError(f"helper did not reach step {step}: {self.lines[-5:]}")
            return self.last

    def finish(self, timeout_s: float = 120.0) -> int:
        """Wait for the helper to end (its writer child runs at nice 10: on a loaded machine
        finishing the file can take long) and close its pipes whatever happens."""
        assert self.proc.stdout is not None and self.proc.stderr is not None
        try:
            self.proc.wait(timeout_s)
            self._reader.join(timeout_s)
            if not self.proc.stderr.closed:  # a second call, after a kill, only waits
                self.stderr = self.proc.stderr.read()
        finally:
            self.proc.stdout.close()
            self.proc.stderr.close()
        return self.proc.returncode


@pytest.fixture(scope="module")
def crash_runs(tmp_path_factory):
    """Four real-time (10 Hz) helper runs in parallel, ended four ways."""
    tmp = tmp_path_factory.mktemp("crash")
    runs = {
        "killpg": _HelperRun(tmp / "killpg.mcap"),
        "kill": _HelperRun(tmp / "kill.mcap", "--truth", str(tmp / "kill-truth.mcap")),
        "sigint": _HelperRun(tmp / "sigint.mcap"),
        "sigterm": _HelperRun(tmp / "sigterm.mcap", "--truth", str(tmp / "sigterm-truth.mcap")),
    }
    last = {}
    try:
        for name, sig, step in (
            ("sigint", signal.SIGINT, 8),
            ("sigterm", signal.SIGTERM, 8),
            ("kill", signal.SIGKILL, 15),
        ):
            last[name] = runs[name].wait_for_step(step)
            runs[name].proc.send_signal(sig)
        last["killpg"] = runs["killpg"].wait_for_step(25)
        os.killpg(runs["killpg"].proc.pid, signal.SIGKILL)  # the writer child too
        for run in runs.values():
            run.finish()
    finally:
        for run in runs.values():
            if run.proc.poll() is None:
                os.killpg(run.proc.pid, signal.SIGKILL)
                run.finish()
    return runs, last


@pytest.mark.e2e
def test_sigkill_of_the_whole_process_group_loses_at_most_about_a_second(crash_runs):
    """Writer child and producer both SIGKILLed 2.5 s into a 10 Hz run: the unfinished file
    keeps every step up to at most the last second (10 steps + the one in flight)."""
    runs, last = crash_runs
    log = read_log(runs["killpg"].out)
    s = summarize(log)
    assert not log.finished and log.recovered
    assert s["first_step"] == 0 and s["missing_steps"] == 0
    lost = last["killpg"] + 1 - s["steps"]
    assert 0 <= lost <= 11, (last["killpg"], s["steps"])


@pytest.mark.e2e
def test_sigkill_of_the_producer_alone_leaves_a_finished_file(crash_runs):
    """The writer child sees EOF on its input and finishes the file."""
    runs, last = crash_runs
    assert runs["kill"].proc.returncode == -signal.SIGKILL
    deadline = time.monotonic() + 10  # the orphaned writer finishes on its own
    while time.monotonic() < deadline and not read_log(runs["kill"].out).finished:
        time.sleep(0.05)
    log = read_log(runs["kill"].out)
    assert log.finished
    assert log.metadata["recorder"]["ended"].startswith("input closed")
    assert last["kill"] + 1 - summarize(log)["steps"] <= 1
    truth = read_log(runs["kill"].out.with_name("kill-truth.mcap"))
    assert truth.finished and len(truth.topic("/simbridge/truth")) >= last["kill"]


@pytest.mark.e2e
@pytest.mark.parametrize("name", ["sigint", "sigterm"])
def test_sigint_and_sigterm_leave_a_finished_indexed_file(crash_runs, name):
    runs, last = crash_runs
    run = runs[name]
    assert "closed" in run.lines
    with open(run.out, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.chunk_indexes
    log = read_log(run.out)
    assert log.finished and not log.recovered
    s = summarize(log)
    assert s["last_step"] >= last[name] and s["missing_steps"] == 0
    assert log.metadata["recorder"]["ended"] == "closed"
    if name == "sigterm":
        assert run.proc.returncode == 128 + signal.SIGTERM
        truth = read_log(run.out.with_name("sigterm-truth.mcap"))
        assert truth.finished and len(truth.topic("/simbridge/truth")) == s["steps"]


# ------------------------------------------------------------------------------ Foxglove layout


def test_foxglove_layout_references_logged_topics_and_fields():
    from simbridge.vehicle.truthlog import TRUTH_TOPICS

    layout = json.loads((Path(__file__).parents[2] / "config/foxglove/auv-run.json").read_text())
    configs = layout["configById"]

    def ids(node):
        if isinstance(node, str):
            yield node
        else:
            yield from ids(node["first"])
            yield from ids(node["second"])

    used = set(ids(layout["layout"]))
    for tab in configs["Tab!raw"]["tabs"]:
        used |= set(ids(tab["layout"]))
    assert used == set(configs)
    topics = {**COMPANION_TOPICS, **TRUTH_TOPICS}
    paths = [p["value"] for c in configs.values() for p in c.get("paths", [])]
    paths += [c["topicPath"] for c in configs.values() if "topicPath" in c]
    paths += list(configs["3D!scene"]["topics"])
    assert configs["RosOut!events"]["topicToRender"] in topics
    for path in paths:
        topic, _, field = path.partition(".")
        assert topic in topics, path
        if field:
            assert field in schema(topics[topic])["properties"], path


# ------------------------------------------------------------------------------ real SITL runs


def _sitl_env() -> dict[str, str]:
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1", PYTHONUNBUFFERED="1")
    root = str(Path(__file__).resolve().parents[2])
    env["PYTHONPATH"] = root + os.pathsep + env.get("PYTHONPATH", "")
    return env


class _Pair:
    """``simbridge run`` (real time, 10 Hz) and ``companion --udp`` as real processes, each in
    its own session (so a signal to the group reaches the writer children too)."""

    def __init__(self, folder: Path) -> None:
        import simbridge.vehicle.cli as vehicle_cli

        self.folder = folder
        folder.mkdir(parents=True, exist_ok=True)
        port = vehicle_cli.free_udp_port()
        scenario = folder / "hold.yaml"
        scenario.write_text(
            "disturbance: {type: none}\ninitial_state: [3.0, 2.0, 0.0, 0.0]\n"
            "observation: {noise_std: 0.05}\n"
            "episode: {reach_radius: 1.0e-6, max_steps: 100000}\n"
        )
        common = dict(
            env=_sitl_env(),
            cwd=folder,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            start_new_session=True,
        )
        self.vehicle = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "simbridge.cli",
                "run",
                "--scenario",
                str(scenario),
                "--out",
                f"udpout:127.0.0.1:{port}",
                "--log-dir",
                str(folder),
            ],
            **common,
        )
        self.companion = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "companion.cli",
                "--udp",
                f"127.0.0.1:{port}",
                "--log-dir",
                str(folder),
            ],
            **common,
        )

    def log(self, prefix: str) -> Path | None:
        found = sorted(self.folder.glob(f"{prefix}-*.mcap"))
        return found[0] if found else None

    def steps(self) -> int:
        path = self.log("companion")
        # The file exists from the moment the recorder opens it, before its writer child has
        # flushed the magic and header: an empty file is a log that has not started yet.
        if path is None or path.stat().st_size < len(MCAP0_MAGIC):
            return 0
        return summarize(read_log(path))["steps"]

    def cleanup(self) -> None:
        for proc in (self.companion, self.vehicle):
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGCONT)
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def _wait_until(predicate, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.2)
    raise AssertionError(f"timed out waiting for {what}")


@pytest.fixture(scope="module")
def real_runs(tmp_path_factory):
    """In parallel: ``simbridge demo`` (lockstep, both sides real processes over UDP) and two
    real-time pairs, whose companions get SIGKILL and SIGINT a few seconds in."""
    pytest.importorskip("companion.runner")
    pytest.importorskip("simbridge.vehicle.cli")
    tmp = tmp_path_factory.mktemp("real")
    demo_dir = tmp / "demo"
    demo_dir.mkdir()
    demo = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "simbridge.cli",
            "demo",
            "--scenario",
            "swirl",
            "--seed",
            "3",
            "--log-dir",
            str(demo_dir),
            "--json",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=_sitl_env(),
        cwd=demo_dir,
        start_new_session=True,  # its vehicle and companion children go with it on cleanup
    )
    killed, interrupted = _Pair(tmp / "sigkill"), _Pair(tmp / "sigint")
    out: dict = {}
    try:
        _wait_until(
            lambda: killed.steps() >= 30 and interrupted.steps() >= 20,
            60,
            "30 logged steps from both real-time companions",
        )
        # SIGKILL: freeze the vehicle (no new observations), then kill the companion and its
        # writer child; the vehicle's truth log (its writer keeps flushing) is the reference.
        os.kill(killed.vehicle.pid, signal.SIGSTOP)
        os.kill(interrupted.companion.pid, signal.SIGINT)  # Ctrl-C, as from a terminal
        time.sleep(0.3)
        os.killpg(killed.companion.pid, signal.SIGKILL)
        killed.companion.wait()
        out["sigint_rc"] = interrupted.companion.wait(20)
        time.sleep(1.5)
        out["killed_truth"] = read_log(killed.log("simbridge"))
        out["killed_log"] = read_log(killed.log("companion"))
        out["sigint_log"] = read_log(interrupted.log("companion"))
        stdout, stderr = demo.communicate(timeout=120)
        assert demo.returncode in (0, 1), stderr[-3000:]
        out["demo"] = json.loads(stdout.strip().splitlines()[-1])
        out["demo_companion"] = sorted(demo_dir.glob("companion-*.mcap"))
        out["demo_truth"] = sorted(demo_dir.glob("simbridge-*.mcap"))
    finally:
        killed.cleanup()
        interrupted.cleanup()
        # the whole process group: a failed fixture must not leave the demo's companion and
        # vehicle running (they would load the machine for every later test and benchmark)
        try:
            os.killpg(demo.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        demo.communicate()
    return out


@pytest.mark.e2e
def test_every_message_of_a_real_sitl_run_validates(real_runs):
    from simbridge.vehicle.truthlog import TRUTH_TOPICS

    (companion,), (truth,) = real_runs["demo_companion"], real_runs["demo_truth"]
    for path, topics in ((companion, COMPANION_TOPICS), (truth, TRUTH_TOPICS)):
        summary, messages, metadata, _ = read_raw(path)
        assert summary is not None and summary.chunk_indexes
        assert messages and metadata["versions"]["git_revision"]
        for s, c, m, payload in messages:
            assert topics[c.topic] == s.name
            validator(s.name).validate(payload)
            assert m.log_time == m.publish_time
    s = summarize(read_log(companion), read_log(truth))
    assert s["steps"] == real_runs["demo"]["steps"] and s["missing_steps"] == 0
    # one time base: every companion step has the truth record of the same time
    assert s["truth"]["matched_estimates"] == s["steps"]
    assert s["events"]["count"] > 0


@pytest.mark.e2e
def test_sigkill_of_the_real_companion_loses_at_most_about_a_second(real_runs):
    log, truth = real_runs["killed_log"], real_runs["killed_truth"]
    s = summarize(log)
    assert not log.finished and log.recovered
    assert s["first_step"] == 0 and s["missing_steps"] == 0
    seen = len(truth.topic("/simbridge/truth"))  # steps the vehicle applied before SIGSTOP
    lost = seen - s["steps"]
    assert -1 <= lost <= 12, (seen, s["steps"])


@pytest.mark.e2e
def test_sigint_of_the_real_companion_leaves_a_finished_indexed_file(real_runs):
    assert real_runs["sigint_rc"] == 0
    log = real_runs["sigint_log"]
    assert log.finished and not log.recovered
    assert log.metadata["recorder"]["ended"] == "closed"
    assert summarize(log)["steps"] >= 20


def test_goal_and_mission_are_logged_as_foxglove_scenes(logged):
    _, _, (_, messages, _, _) = logged
    goals = [p for _, c, _, p in messages if c.topic == "/companion/goal"]
    assert goals and all(p["frame_id"] == "ned" for p in goals)
    assert goals[0]["pose"]["position"] == {"x": 0.0, "y": 0.0, "z": 0.0}  # the paper's goal
    scenes = [p for _, c, _, p in messages if c.topic == "/companion/mission"]
    assert len(scenes) >= 2  # one per change of the current item, not per step
    (entity,) = scenes[0]["entities"]
    circles = [ln for ln in entity["lines"] if ln["type"] == 1]
    assert [(c["pose"]["position"]["x"], c["pose"]["position"]["y"]) for c in circles] == [
        (5.0, 5.0),
        (-5.0, 6.0),
    ]
    assert circles[0]["color"]["b"] < 0.5 < circles[1]["color"]["b"]  # current item 1: yellow
    extras = [p for _, c, _, p in messages if c.topic == "/companion/extra"]
    assert extras and all("mission" not in p["values"] for p in extras)


def test_a_lockstep_log_waits_for_room_instead_of_dropping(tmp_path, episode):
    """full_wait_s > 0 (the companion's --lockstep): a one-slot queue fed as fast as the loop
    can push still ends with every step written and none dropped."""
    path = tmp_path / "lockstep.mcap"
    rec = McapRecorder(path, metadata={}, attachments={}, queue_size=1, full_wait_s=10.0)
    for r in episode.records:
        rec.record_step(r, log_time_ns=EPOCH_NS + r.step * DT_NS)
    rec.close()
    assert rec.stats["dropped"] == 0 and rec.stats["records"] == len(episode.records)
    assert summarize(read_log(path))["steps"] == len(episode.records)


@pytest.mark.parametrize("bad", [-1.0, math.nan, math.inf])
def test_a_bad_full_wait_is_refused(tmp_path, bad):
    with pytest.raises(RecorderError, match="full_wait_s"):
        McapRecorder(tmp_path / "x.mcap", metadata={}, attachments={}, full_wait_s=bad)


def test_the_writer_thread_drains_a_half_full_queue_before_its_flush_period(tmp_path, episode):
    """The writer thread wakes once a flush period, or when half its queue is taken: a burst
    larger than the queue is not dropped while the flush period has a long way to go."""
    path = tmp_path / "burst.mcap"
    rec = McapRecorder(
        path, metadata={}, attachments={}, writer="thread", queue_size=32, flush_interval_s=60.0,
        full_wait_s=30.0,
    )
    n = 200  # six queues' worth: only the half-full wake-ups can make room for them
    t0 = time.monotonic()
    for k in range(n):
        r = episode.records[k % len(episode.records)]
        rec.record_step(replace(r, step=k), log_time_ns=EPOCH_NS + k * DT_NS)
    assert time.monotonic() - t0 < 30.0  # never waited for the 60 s flush period
    rec.close()
    assert rec.stats["records"] == n and rec.stats["dropped"] == 0
    assert summarize(read_log(path))["steps"] == n


def test_closing_a_thread_writer_does_not_wait_for_its_flush_period(tmp_path, episode):
    path = tmp_path / "close.mcap"
    rec = McapRecorder(path, metadata={}, attachments={}, writer="thread", flush_interval_s=60.0)
    for r in episode.records[:10]:
        rec.record_step(r, log_time_ns=EPOCH_NS + r.step * DT_NS)
    t0 = time.monotonic()
    rec.close()
    assert time.monotonic() - t0 < 30.0
    assert summarize(read_log(path))["steps"] == 10


@pytest.mark.parametrize("writer", ["thread", "process"])
def test_the_companion_writes_its_log_with_the_writer_asked_for(tmp_path, episode, writer):
    from companion.cli import _recorder

    path = tmp_path / f"{writer}.mcap"
    rec = _recorder(path, metadata={}, attachments={}, lockstep=False, writer=writer)
    assert (rec.writer_pid is None) is (writer == "thread")
    for r in episode.records[:5]:
        rec.record_step(r, log_time_ns=EPOCH_NS + r.step * DT_NS)
    rec.close()
    assert summarize(read_log(path))["steps"] == 5


def test_the_companion_cli_writes_its_log_with_a_thread_by_default():
    from companion.cli import build_parser

    assert build_parser().parse_args(["--udp", "127.0.0.1:14550"]).log_writer == "thread"
