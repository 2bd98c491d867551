"""``companion inspect``: write → inspect round trip, truth alignment, unfinished files, CLI."""

from __future__ import annotations

import json
from collections import Counter

import numpy as np
import pytest

from companion.log.inspect import PLOT_FIELDS, SUMMARY_FIELDS, main, read_log, summarize
from companion.log.recorder import McapRecorder
from companion.nav.config import ModelKind, PilotConfig, StateEstimatorKind
from simbridge.sim.episode import run_episode
from simbridge.sim.physics import stage_cost
from simbridge.sim.scenario import episode_streams, load_scenario
from simbridge.vehicle.truthlog import TruthRecorder

EPOCH_NS = 1_750_000_000_000_000_000
DT_NS = 100_000_000


def _record_both(rec, truth, result, scenario) -> int:
    """Every step of ``result`` into both logs, then the terminal state into the truth log as
    the vehicle records it; returns the number of steps."""
    for n, r in enumerate(result.records):
        t_ns = EPOCH_NS + n * DT_NS
        rec.record_step(r, log_time_ns=t_ns)
        truth.record(n, log_time_ns=t_ns, state=result.states[n],
                     field_accel=scenario.disturbance.accel(result.states[n][:2]),
                     command=result.commands[n], noise=result.observations[n] - result.states[n])
    n = len(result.records)
    truth.record(n, log_time_ns=EPOCH_NS + n * DT_NS, state=result.states[n],
                 field_accel=np.zeros(2), command=np.zeros(2), noise=np.zeros(4))
    return n


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A real in-process episode logged by both recorders, as the MAVLink run would."""
    scenario = load_scenario("swirl").resolve(episode_streams(3))
    result = run_episode(scenario, PilotConfig(model=ModelKind.TFDE,
                                               state_estimator=StateEstimatorKind.KF),
                         seed=3, keep_records=True)
    folder = tmp_path_factory.mktemp("run")
    log_path, truth_path = folder / "companion.mcap", folder / "simbridge.mcap"
    rec = McapRecorder(log_path, metadata={"reach_radius_m": "1.0"}, attachments={},
                       writer="thread")
    truth = TruthRecorder(truth_path, metadata={}, attachments={},
                          disturbance=scenario.disturbance, writer="thread")
    n = _record_both(rec, truth, result, scenario)
    rec.log_event("info", "vehicle: episode over: reached the target after 154 steps",
                  log_time_ns=EPOCH_NS + n * DT_NS)
    rec.close()
    truth.close()
    return result, log_path, truth_path


def test_round_trip_summary_matches_the_records(run):
    result, log_path, _ = run
    records = result.records
    s = summarize(read_log(log_path))
    assert s["finished"] and not s["recovered_by_linear_scan"]
    assert s["steps"] == len(records) and s["missing_steps"] == 0
    assert s["duration_s"] == pytest.approx((len(records) - 1) * 0.1)
    solves = [r.mpc.solve_time_s * 1e6 for r in records if r.mpc is not None]
    assert s["mpc_solves"] == len(solves)
    assert s["mpc_solve_us"]["p50"] == pytest.approx(np.percentile(solves, 50))
    assert s["mpc_solve_us"]["p99"] == pytest.approx(np.percentile(solves, 99))
    assert s["mpc_solve_us"]["max"] == pytest.approx(max(solves))
    reasons = Counter(r.mpc.fallback_reason.value for r in records
                      if r.mpc is not None and r.mpc.fallback_reason)
    assert s["fallback_reasons"] == dict(reasons) and s["fallbacks"] == sum(reasons.values())
    assert s["deadline_misses"] == sum(r.deadline_missed for r in records)
    assert s["phases"] == dict(Counter(r.phase for r in records))
    # cost on the estimate: consecutive pairs (s_hat_{n+1}, u_n)
    expected = sum(stage_cost(records[k + 1].state_estimate, records[k].command)
                   for k in range(len(records) - 1))
    assert s["cost_source"] == "estimate" and s["cost"] == pytest.approx(expected)
    kinds = []
    for r in records:
        kind = "none" if r.disturbance is None else r.disturbance.kind.value
        if not kinds or kinds[-1] != kind:
            kinds.append(kind)
    assert [t["kind"] for t in s["disturbance_family"]] == kinds
    assert s["reached"] is True and s["reached_source"] == "event"
    assert s["dropped"] == 0


def test_with_truth_the_cost_and_outcome_are_the_episodes(run):
    result, log_path, truth_path = run
    s = summarize(read_log(log_path), read_log(truth_path))
    assert s["cost_source"] == "truth"
    assert s["cost"] == pytest.approx(result.cost, rel=1e-12)
    assert s["reached"] == result.reached and s["reached_source"] == "truth"
    t = s["truth"]
    assert t["steps"] == len(result.records) + 1
    assert t["matched_estimates"] == len(result.records)
    errors = [np.hypot(*(r.state_estimate[:2] - result.states[k][:2]))
              for k, r in enumerate(result.records)]
    assert t["estimate_error_rms_m"] == pytest.approx(float(np.sqrt(np.mean(np.square(errors)))))


def test_cli_json_text_and_plot(run, capsys, tmp_path):
    _, log_path, truth_path = run
    out_png = tmp_path / "plot.png"
    assert main([str(log_path), "--json", "--truth", str(truth_path),
                 "--plot", str(out_png)]) == 0
    s = json.loads(capsys.readouterr().out)
    for key in ("steps", "mpc_solve_us", "fallbacks", "deadline_misses", "duration_s",
                "reached", "cost", "disturbance_family", "dropped", "fallback_reasons"):
        assert key in s
    assert set(s["mpc_solve_us"]) >= {"p50", "p99"}
    assert out_png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert main([str(log_path)]) == 0
    text = capsys.readouterr().out
    for word in ("steps", "duration", "reached", "cost", "MPC solve", "p99", "deadline misses",
                 "fallbacks", "disturbance", "dropped records", "on the state estimate"):
        assert word in text


@pytest.mark.parametrize("cut", [None, 0.6], ids=["finished", "cut"])
def test_the_summary_of_the_fields_it_reads_equals_the_full_reads(run, tmp_path, cut):
    """``companion inspect`` decodes only SUMMARY_FIELDS (bounded memory on long runs): the
    same summary, every other message counted and none of its payload kept."""
    _, log_path, truth_path = run
    if cut is not None:
        data = log_path.read_bytes()
        log_path = tmp_path / "cut.mcap"
        log_path.write_bytes(data[: int(len(data) * cut)])
    full, full_truth = read_log(log_path), read_log(truth_path)
    slim, slim_truth = read_log(log_path, SUMMARY_FIELDS), read_log(truth_path, SUMMARY_FIELDS)
    assert summarize(slim, slim_truth) == summarize(full, full_truth)
    assert slim.counts == full.counts == Counter(
        {topic: len(items) for topic, items in full.messages.items()})
    assert set(slim.messages) <= set(SUMMARY_FIELDS)
    assert "/companion/trajectory" in full.messages  # a display topic: counted only
    for topic, items in slim.messages.items():
        keys = SUMMARY_FIELDS[topic]
        assert all(keys is None or set(m) <= set(keys) for _, m in items)
    assert set(read_log(log_path, PLOT_FIELDS).messages) == set(slim.messages) | {
        "/companion/observation"}


def test_unfinished_files_are_read_up_to_the_last_complete_chunk(run, tmp_path):
    result, log_path, _ = run
    data = log_path.read_bytes()
    full = summarize(read_log(log_path))["steps"]
    previous = -1
    for fraction in (0.05, 0.3, 0.6, 0.9, 0.999):
        cut = tmp_path / f"cut{fraction}.mcap"
        cut.write_bytes(data[: int(len(data) * fraction)])
        log = read_log(cut)
        s = summarize(log)
        assert not log.finished and log.recovered and log.read_error
        assert s["missing_steps"] == 0 and previous <= s["steps"] <= full
        previous = s["steps"]
    assert previous == full  # only the summary section was cut


def test_a_live_file_with_small_chunks(run, tmp_path):
    result, _, _ = run
    path = tmp_path / "chunks.mcap"
    rec = McapRecorder(path, metadata={}, attachments={}, writer="thread", chunk_size=8192)
    for n, r in enumerate(result.records):
        rec.record_step(r, log_time_ns=EPOCH_NS + n * DT_NS)
    rec.close()
    data = path.read_bytes()
    cut = tmp_path / "half.mcap"
    cut.write_bytes(data[: len(data) // 2])
    s = summarize(read_log(cut))
    assert 0 < s["steps"] < len(result.records) and s["missing_steps"] == 0
    assert s["first_step"] == 0


def test_errors(tmp_path, capsys):
    assert main([str(tmp_path / "missing.mcap")]) == 1
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file at all")
    assert main([str(bad)]) == 1
    assert "not an MCAP file" in capsys.readouterr().err


@pytest.fixture(scope="module")
def target_run(tmp_path_factory):
    """The same, to a target off the origin: the truth log records it (``target_ne_m``), the
    companion log its goal (``goal_ne_m``)."""
    import dataclasses

    base = load_scenario("swirl").resolve(episode_streams(4))
    scenario = dataclasses.replace(base, target_ne_m=(2.5, -1.5))
    result = run_episode(scenario, PilotConfig(model=ModelKind.T), seed=4, keep_records=True)
    folder = tmp_path_factory.mktemp("target")
    log_path, truth_path = folder / "companion.mcap", folder / "simbridge.mcap"
    rec = McapRecorder(log_path, metadata={"reach_radius_m": "1.0", "goal_ne_m": "2.5,-1.5"},
                       attachments={}, writer="thread")
    truth = TruthRecorder(truth_path, metadata={"role": "simbridge", "target_ne_m": "2.5,-1.5"},
                          attachments={}, disturbance=scenario.disturbance,
                          target_ne_m=(2.5, -1.5), writer="thread")
    _record_both(rec, truth, result, scenario)
    rec.close()
    truth.close()
    return result, log_path, truth_path


def test_a_target_off_the_origin_is_the_reference_of_the_cost_and_the_distance(target_run):
    result, log_path, truth_path = target_run
    assert result.reached
    s = summarize(read_log(log_path), read_log(truth_path))
    assert s["target_ne_m"] == [2.5, -1.5]
    assert s["cost"] == pytest.approx(result.cost, rel=1e-12)  # the episode's, to the target
    final = result.states[-1]
    assert s["truth"]["final_distance_m"] == pytest.approx(np.hypot(final[0] - 2.5, final[1] + 1.5))
    assert s["reached"] is True
    # without the truth: the estimate's cost, to the companion's goal
    alone = summarize(read_log(log_path))
    records, goal_state = result.records, np.array([2.5, -1.5, 0.0, 0.0])
    expected = sum(
        stage_cost(records[k + 1].state_estimate, records[k].command, goal_state)
        for k in range(len(records) - 1)
    )
    assert alone["cost"] == pytest.approx(expected)


def test_the_logs_given_the_wrong_way_round_are_refused(run, capsys, tmp_path):
    _, log_path, truth_path = run
    truth_named = tmp_path / "simbridge.mcap"  # the fixture's truth log has no role metadata
    truth_named.write_bytes(truth_path.read_bytes())
    assert main([str(truth_named)]) == 1
    assert "simbridge's truth log" in capsys.readouterr().err
    assert main([str(log_path), "--truth", str(log_path)]) == 1
    assert "is a companion log" in capsys.readouterr().err


def test_a_plot_that_cannot_be_written_is_an_error_naming_it(run, capsys, tmp_path):
    _, log_path, _ = run
    blocker = tmp_path / "afile"
    blocker.write_text("")
    assert main([str(log_path), "--plot", str(blocker / "x.png")]) == 1
    assert "--plot" in capsys.readouterr().err
    assert main([str(log_path), "--plot", str(tmp_path / "out.txt")]) == 1
    assert "cannot write the plot" in capsys.readouterr().err


def test_a_truth_log_without_records_reports_no_distance(run, capsys, tmp_path):
    """A truth log cut before its first record: the summary says so instead of failing."""
    _, log_path, truth_path = run
    empty = tmp_path / "empty-truth.mcap"
    TruthRecorder(empty, metadata={"role": "simbridge"}, attachments={}, writer="thread").close()
    assert main([str(log_path), "--truth", str(empty)]) == 0
    assert "no truth records" in capsys.readouterr().out
