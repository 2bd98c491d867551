"""``simbridge sweep``: experiment files, common random numbers, backends, resume, report."""

from __future__ import annotations

import csv
import io
import json
import warnings
from pathlib import Path

import pytest
import yaml

from simbridge.cli import main as simbridge_main
from simbridge.errors import ExperimentError
from simbridge.experiments.progress import Progress
from simbridge.experiments.spec import load_experiment, parse_experiment
from simbridge.experiments.sweep import run_sweep
from simbridge.experiments.tasks import COLUMN_NAMES, TIMING_COLUMNS, expand, read_rows

REPO = Path(__file__).resolve().parents[2]
EXPERIMENTS = REPO / "config" / "experiments"

#: CI-sized grid: 2 initial states x 2 disturbances x 2 observation settings x 3 models.
SMALL = {
    "name": "ci",
    "episodes": 2,
    "disturbances": ["none", "constant"],
    "observations": [["total", "none"], ["partial", "kf"]],
    "models": ["K", "T", "TFDE"],
}


def _write(tmp_path: Path, data: dict, name: str = "exp.yaml") -> Path:
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data))
    return path


def _deterministic(rows):
    return [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in rows]


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep-1")
    exp = parse_experiment(SMALL, source="small.yaml")
    result = run_sweep(exp, out, workers=1)
    return exp, result, out


# --------------------------------------------------------------------------- experiment files


@pytest.mark.parametrize("path", sorted(EXPERIMENTS.glob("*.yaml")), ids=lambda p: p.stem)
def test_shipped_experiment_files_load(path):
    exp = load_experiment(path)
    assert exp.name == path.stem
    assert exp.episodes == (30 if path.stem.startswith("ablation-") else 100)
    assert expand(exp)  # the grid is not empty


def test_ablations_change_one_setting_of_the_file_they_extend():
    paper = load_experiment(EXPERIMENTS / "paper.yaml")
    for path in EXPERIMENTS.glob("ablation-*.yaml"):
        exp = load_experiment(path)
        parent = load_experiment(EXPERIMENTS / yaml.safe_load(path.read_text())["extends"])
        mine, base = exp.pilot_changes(), parent.pilot_changes()
        changed = {k for k in mine.keys() | base.keys() if mine.get(k) != base.get(k)}
        for key in ("burn_in_steps", "burn_in_source", "kf_covariance"):
            changed |= {key} if getattr(exp, key) != getattr(parent, key) else set()
        assert 1 <= len(changed) <= 2, (path.name, changed)  # min_samples goes with exploration
        assert exp.seed == paper.seed  # pairs with paper.yaml's episodes


def test_paper_yaml_is_the_papers_grid():
    exp = load_experiment(EXPERIMENTS / "paper.yaml")
    assert exp.n_episodes == 6000
    assert exp.disturbances == ("none", "swirl", "hcurrent", "vcurrent", "constant")
    assert [o.label for o in exp.observations] == ["T/N", "P/N", "P/KF"]
    assert [m.value for m in exp.models] == ["K", "T", "TCDE", "TFDE"]
    assert exp.burn_in_steps == 0 and exp.noise_std == 0.1


def test_authors_file_extends_paper_with_burn_in_and_kf():
    exp = load_experiment(EXPERIMENTS / "paper-authors.yaml")
    assert exp.burn_in_steps == 500 and exp.burn_in_source == "raw"
    assert exp.kf_covariance == "true_a"
    assert exp.pilot.kalman.initial_std == (3.0, 3.0, 2.0, 2.0)
    assert exp.pilot.kalman.observation_noise_std[0] ** 2 == pytest.approx(0.5)
    q = exp.pilot.kalman.process_noise_matrix()
    assert q[0, 0] == 0.1 and q[0, 2] == q[2, 0] == 0.05 and q[0, 1] == 0.0
    fde, ident = exp.pilot.fde, exp.pilot.identification
    assert (fde.tie_rule.value, fde.tie_tolerance, fde.warm_start.value) == (
        "constant_if_all",
        1e-3,
        "shared",
    )
    assert fde.max_samples == 1000 and ident.window == 1000
    assert ident.eq21_samples.value == "window" and ident.residual_model.value == "known"
    assert exp.n_episodes == 6000
    assert "kalman.initial_std" in exp.pilot_changes()
    # every authors' setting names its file in their repository
    text = (EXPERIMENTS / "paper-authors.yaml").read_text()
    for key in ("burn_in_steps", "burn_in_source", "kf_covariance", "process_noise_covariance",
                "eq21_samples", "tie_rule", "warm_start", "max_samples", "residual_model"):
        (line,) = [ln for ln in text.splitlines() if ln.strip().startswith(key + ":")]
        assert ".py" in line, line


def test_oracle_model_is_known_kinematics_given_the_true_field():
    exp = parse_experiment({**SMALL, "models": ["K", "K+D"]}, source="o.yaml")
    oracle = exp.model("K+D")
    assert oracle.oracle and oracle.kind.value == "K"
    assert exp.pilot_for(oracle, exp.observations[0]).model.value == "K"
    assert exp.truth_for(oracle).field_in_prediction
    assert not exp.truth_for(exp.model("K")).field_in_prediction
    tasks = expand(exp)
    assert {t.model for t in tasks} == {"K", "K+D"}
    assert all(t.truth.field_in_prediction == (t.model == "K+D") for t in tasks)


@pytest.mark.parametrize(
    ("data", "needle"),
    [
        ({"episdoes": 3}, "episdoes: unknown key"),
        ({"episodes": 0}, "episodes: expected an integer"),
        ({"disturbances": ["swril"]}, "disturbances[0]: expected one of"),
        ({"observations": [["total"]]}, "observations[0]: expected"),
        ({"observations": [["partial", "ukf"]]}, "observations[0][1]: expected none or kf"),
        ({"models": ["K", "XX"]}, "models[1]: expected one of"),
        ({"models": ["K", "K"]}, "models: duplicate"),
        ({"pilot": {"model": "T"}}, "pilot.model: set by the grid"),
        ({"pilot": {"mpc": {"horizn": 3}}}, "pilot.mpc.horizn: unknown key"),
        ({"pilot": {"exploration": {"steps": -1}}}, "pilot.exploration.steps"),
        ({"distributions": {"k_rnge": [0, 1]}}, "distributions.k_rnge: unknown key"),
        ({"distributions": {"k_range": [2, 1]}}, "k_range"),
        ({"episode": {"max_step": 3}}, "episode.max_step: unknown key"),
        ({"noise_std": 0.0}, "noise_std: partial observation needs"),
        ({"burn_in_steps": 2.5}, "burn_in_steps: expected an integer"),
        ({"burn_in_source": "filtered"}, "burn_in_source: expected one of pilot, raw"),
        ({"kf_covariance": True}, "kf_covariance: expected one of model, true_a"),
        ({"models": ["K", "T+D"]}, "models[1]: expected one of"),
        ({"pilot": {"fde": {"tie_rule": "lowest"}}}, "pilot.fde.tie_rule: expected one of"),
        ({"pilot": {"fde": {"warm_start": "global"}}}, "pilot.fde.warm_start: expected one of"),
        ({"pilot": {"fde": {"tie_tolerance": 2.0}}}, "tie_tolerance must be in [0, 1)"),
        ({"pilot": {"identification": {"eq21_samples": "all"}}}, "pilot.identification.eq21"),
        (
            {"pilot": {"kalman": {"process_noise_covariance": [[1.0, 2.0], [2.0, 1.0]]}}},
            "pilot.kalman.process_noise_covariance: expected 4 rows of 4 numbers",
        ),
        (
            {"pilot": {"kalman": {"process_noise_covariance": [[0.1, 0, 0, 0]] * 3
                                  + [[0.2, 0, 0, 0.1]]}}},
            "pilot.kalman.process_noise_covariance: expected a symmetric matrix",
        ),
        (
            {"pilot": {"kalman": {"process_noise_covariance": [[1.0, 2.0, 0, 0], [2.0, 1.0, 0, 0],
                                                               [0, 0, 1.0, 0], [0, 0, 0, 1.0]]}}},
            "expected a positive definite matrix",
        ),
    ],
)
def test_bad_experiment_names_file_and_key(tmp_path, data, needle):
    path = _write(tmp_path, data, "bad.yaml")
    with pytest.raises(ExperimentError) as exc:
        load_experiment(path)
    assert str(path) in str(exc.value)
    assert needle in str(exc.value)


def test_extends_merges_deeply_and_rejects_cycles(tmp_path):
    _write(
        tmp_path,
        {"episodes": 7, "pilot": {"exploration": {"steps": 30}, "mpc": {"horizon": 15}}},
        "base.yaml",
    )
    child = _write(
        tmp_path, {"extends": "base.yaml", "pilot": {"mpc": {"horizon": 10}}}, "child.yaml"
    )
    exp = load_experiment(child)
    assert exp.episodes == 7 and exp.pilot.exploration.steps == 30 and exp.pilot.mpc.horizon == 10
    _write(tmp_path, {"extends": "b.yaml"}, "a.yaml")
    _write(tmp_path, {"extends": "a.yaml"}, "b.yaml")
    with pytest.raises(ExperimentError, match="cycle"):
        load_experiment(tmp_path / "a.yaml")


# --------------------------------------------------------------------------- grid and CRN


def test_grid_shares_common_random_numbers_across_models_and_observations():
    exp = parse_experiment(SMALL, source="small.yaml")
    tasks = expand(exp)
    assert len(tasks) == exp.n_episodes == 24
    assert len({t.key for t in tasks}) == len(tasks)
    by_cell: dict = {}
    for t in tasks:
        by_cell.setdefault((t.disturbance, t.index), set()).add(t.seed)
    assert all(len(seeds) == 1 for seeds in by_cell.values())
    assert len({next(iter(s)) for s in by_cell.values()}) == len(by_cell)
    # a smaller grid reproduces the same seeds (they do not depend on the grid's shape)
    small = parse_experiment(
        {**SMALL, "disturbances": ["constant"], "models": ["TFDE"]}, source="s"
    )
    seeds = {(t.disturbance, t.index): t.seed for t in expand(small)}
    assert seeds.items() <= {(t.disturbance, t.index): t.seed for t in tasks}.items()


def test_rows_share_initial_state_and_parameters(small_run):
    _exp, result, _out = small_run
    groups: dict = {}
    for r in result.rows:
        sig = (r["init_x"], r["init_y"], r["init_vx"], r["init_vy"], r["true_k"], r["true_alpha"])
        groups.setdefault((r["disturbance"], r["index"]), set()).add(sig)
    assert all(len(s) == 1 for s in groups.values())
    assert len(groups) == 4


# --------------------------------------------------------------------------- end to end


def test_small_sweep_writes_every_output(small_run):
    exp, result, out = small_run
    assert result.ran == exp.n_episodes and result.skipped == 0
    with (out / "episodes.csv").open() as fh:
        reader = csv.reader(fh)
        header = next(reader)
        body = list(reader)
    assert tuple(header) == COLUMN_NAMES and len(body) == exp.n_episodes
    summary = json.loads((out / "summary.json").read_text())
    assert summary["episodes"] == exp.n_episodes and summary["wall_s"] > 0
    assert set(summary["reached_fraction"]) == {"K", "T", "TFDE"}
    (t1,) = [
        r
        for r in summary["table1"]
        if (r["obs"], r["state"], r["disturbance"]) == ("T", "N", "constant")
    ]
    assert set(t1) == {
        "obs",
        "state",
        "disturbance",
        "detected",
        "true_family",
        "true_family_ci",
        "p_error",
        "p_error_ci",
        "error_gain",
        "time_gain",
        "steps_gain",
        "error_gain_ci",
        "time_gain_ci",
        "steps_gain_ci",
        "steps_gain_both_reached",
        "steps_gain_both_reached_ci",
        "not_reached",
    }
    assert len(t1["true_family_ci"]) == 2 and len(t1["p_error_ci"]) == 2
    assert set(t1["not_reached"]) == {"T", "TFDE"} and len(t1["steps_gain_ci"]) == 2
    assert summary["velocity_violations"] and "K" in summary["velocity_violations"][0]
    assert len(t1["detected"]) == 4
    t3 = summary["table3"][0]
    gains = {"gain_T_K", "gain_TCDE_K", "gain_TFDE_K", "gain_TCDE_T", "gain_TFDE_T"}
    present = {"gain_T_K", "gain_TFDE_K", "gain_TFDE_T"}  # no TCDE in this grid
    assert set(t3) == {"obs", "state", "disturbance"} | gains | {
        f"{k}{suffix}" for k in present for suffix in ("_ci", "_significant")
    }
    comparisons = summary["comparisons"]
    assert {c["comparison"] for c in comparisons} == {"T/K", "TFDE/K", "TFDE/T"}
    c = comparisons[0]
    assert set(c["not_reached"]) == {c["first"], c["second"]}
    assert c["episodes"] == 2 and 0 <= c["both_reached"] <= 2
    assert len(c["gain_ci"]) == 2 and "gain_mpc" in c and "gain_both_reached_ci" in c
    assert summary["position_violations"] and "K" in summary["position_violations"][0]
    assert summary["table2"] == []  # no TCDE in this grid
    tables = (out / "tables.md").read_text()
    assert "## Table 1" in tables and "## Table 3" in tables
    assert "95 % paired bootstrap intervals" in tables and "paired comparisons" in tables
    assert "True velocity above its bound" in tables and "True position outside" in tables
    assert "(93.31)" in tables  # the paper's value beside ours (T/N constant error gain)
    assert f"{exp.n_episodes} episodes, wall time" in tables
    assert "burn-in" in tables
    figures = sorted(p.name for p in (out / "figures").glob("*.png"))
    assert "trajectories_constant.png" in figures and "cost_none.png" in figures


def test_one_and_two_workers_give_identical_rows(small_run, tmp_path):
    exp, result, out = small_run
    run_sweep(exp, tmp_path, workers=2, figures=False)
    one = _deterministic(read_rows(out / "episodes.csv"))
    two = _deterministic(read_rows(tmp_path / "episodes.csv"))
    assert one == two


def test_resume_skips_done_episodes_and_extends_the_grid(small_run, tmp_path):
    exp, result, out = small_run
    first = run_sweep(exp.with_episodes(1), tmp_path, workers=1, report=False)
    assert first.ran == exp.n_episodes // 2
    with pytest.raises(ExperimentError, match="--resume"):
        run_sweep(exp, tmp_path, workers=1, report=False)
    # simulate a writer killed mid-line: the partial row is dropped and re-run
    csv_path = tmp_path / "episodes.csv"
    text = csv_path.read_text()
    csv_path.write_text(text + text.splitlines()[1][:25])
    second = run_sweep(exp, tmp_path, workers=1, resume=True, report=False)
    assert second.skipped == exp.n_episodes // 2 and second.ran == exp.n_episodes // 2
    assert _deterministic(read_rows(csv_path)) == _deterministic(result.rows)
    third = run_sweep(exp, tmp_path, workers=1, resume=True, figures=False)
    assert third.ran == 0 and (tmp_path / "tables.md").exists()
    state = json.loads((tmp_path / "sweep.json").read_text())
    assert len(state["runs"]) == 3


def test_resume_refuses_different_settings(tmp_path):
    exp = parse_experiment(
        {**SMALL, "episodes": 1, "disturbances": ["none"], "models": ["K"]}, source="a"
    )
    run_sweep(exp, tmp_path, workers=1, report=False)
    other = parse_experiment(
        {**SMALL, "episodes": 1, "disturbances": ["none"], "models": ["K"], "burn_in_steps": 5},
        source="b",
    )
    with pytest.raises(ExperimentError, match="different settings"):
        run_sweep(other, tmp_path, workers=1, resume=True, report=False)


def test_dask_local_cluster_gives_the_same_rows(small_run, tmp_path):
    distributed = pytest.importorskip("distributed")
    exp, result, _out = small_run
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # dask's own start-up chatter is not under test
        with distributed.LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
        ) as cluster:
            dask_result = run_sweep(
                exp, tmp_path, scheduler=cluster.scheduler_address, figures=False
            )
    assert _deterministic(dask_result.rows) == _deterministic(result.rows)


def test_unreachable_scheduler_is_an_experiment_error(tmp_path):
    pytest.importorskip("distributed")
    exp = parse_experiment(
        {**SMALL, "episodes": 1, "disturbances": ["none"], "models": ["K"]}, source="a"
    )
    with pytest.raises(ExperimentError, match="cannot connect"):
        run_sweep(exp, tmp_path, scheduler="tcp://127.0.0.1:9", report=False)


def test_cli_sweep_prints_wall_time(tmp_path, capsys):
    path = _write(
        tmp_path,
        {
            **SMALL,
            "disturbances": ["constant"],
            "models": ["K", "TFDE"],
            "observations": [["total", "none"]],
        },
    )
    code = simbridge_main(
        [
            "sweep",
            str(path),
            "--out",
            str(tmp_path / "out"),
            "--episodes",
            "1",
            "--workers",
            "1",
            "--no-figures",
        ]
    )
    assert code == 0
    captured = capsys.readouterr()
    assert "2 episodes" in captured.out and "s wall" in captured.out
    assert "sweep: 2/2 episodes (100.0%)" in captured.err  # plain progress lines off a terminal
    code = simbridge_main(["sweep", str(tmp_path / "missing.yaml"), "--out", str(tmp_path)])
    assert code == 2
    assert "missing.yaml" in capsys.readouterr().err


def test_progress_bar_on_a_terminal_and_lines_otherwise():
    now = [0.0]
    stream = io.StringIO()
    p = Progress(4, stream=stream, tty=False, interval_s=10.0, clock=lambda: now[0])
    now[0] = 1.0
    p.update()
    now[0] = 2.0
    p.update()  # within the interval: no line
    now[0] = 4.0
    p.update(2)  # the last one always prints
    lines = stream.getvalue().splitlines()
    assert len(lines) == 2
    assert lines[0].startswith("sweep: 1/4 episodes (25.0%), 1.0 ep/s")
    assert "ETA 3s" in lines[0] and "4/4" in lines[1]
    tty = io.StringIO()
    p = Progress(2, stream=tty, tty=True, clock=lambda: now[0])
    p.update()
    p.update()
    p.close()
    assert tty.getvalue().count("\r") == 2 and "[" + "#" * 30 + "]" in tty.getvalue()


def test_mpc_box_columns_count_only_mpc_steps(small_run):
    _exp, result, out = small_run
    for r in result.rows:
        assert r["mpc_box_violation_steps"] is not None
        assert r["mpc_box_violation_steps"] <= r["box_violation_steps"]
        assert r["mpc_max_box_excess"] <= r["max_box_excess"] + 1e-12
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["box_violations_mpc"]) == {"K", "T", "TFDE"}


def test_read_rows_accepts_a_file_without_the_newer_optional_columns(small_run, tmp_path):
    _exp, result, out = small_run
    with (out / "episodes.csv").open() as fh:
        lines = list(csv.reader(fh))
    drop = [COLUMN_NAMES.index("mpc_box_violation_steps"), COLUMN_NAMES.index("mpc_max_box_excess")]
    old = tmp_path / "old.csv"
    with old.open("w", newline="") as fh:
        w = csv.writer(fh, lineterminator="\n")
        for cells in lines:
            w.writerow([c for i, c in enumerate(cells) if i not in drop])
    rows = read_rows(old)
    assert len(rows) == len(result.rows)
    assert all(r["mpc_box_violation_steps"] is None for r in rows)
    assert rows[0]["cost"] == result.rows[0]["cost"]


def test_sweep_all_runs_every_file_with_one_code_fingerprint(tmp_path, capsys):
    from simbridge.experiments.sweep import code_fingerprint

    exps = tmp_path / "exps"
    exps.mkdir()
    base = {
        **SMALL,
        "disturbances": ["constant"],
        "models": ["K", "T"],
        "observations": [["total", "none"]],
    }
    _write(exps, {**base, "name": "a"}, "a.yaml")
    # same per-episode settings, one more model: starts from a's rows
    _write(exps, {"extends": "a.yaml", "name": "b", "models": ["K", "T", "K+D"]}, "b.yaml")
    out = tmp_path / "runs"
    args = ["sweep", "--all", str(exps), "--out", str(out), "--episodes", "1", "--workers", "1"]
    assert simbridge_main([*args, "--no-figures"]) == 0
    assert "one code fingerprint for all 2 runs" in capsys.readouterr().out
    index = json.loads((out / "regenerate.json").read_text())
    assert index["code"] == code_fingerprint() and index["complete"]
    assert [e["name"] for e in index["experiments"]] == ["a", "b"]
    a, b = index["experiments"]
    assert (a["ran"], a["reused"]) == (2, 0) and (b["ran"], b["reused"]) == (1, 2)
    rows_a = _deterministic(read_rows(out / "a" / "episodes.csv"))
    rows_b = _deterministic(read_rows(out / "b" / "episodes.csv"))
    assert [r for r in rows_b if r["model"] != "K+D"] == rows_a
    for name in ("a", "b"):
        assert json.loads((out / name / "sweep.json").read_text())["code"] == index["code"]
        assert (out / name / "tables.md").exists()
    # a second --all without --resume refuses to overwrite
    assert simbridge_main([*args, "--no-figures"]) == 2
    assert "--resume" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["sweep", "--out", "x"], "either EXPERIMENT.yaml or --all DIR"),
        (["sweep", "a.yaml", "--all", ".", "--out", "x"], "either EXPERIMENT.yaml or --all"),
        (["sweep", "--all", "no-such-dir", "--out", "x"], "no-such-dir is not a directory"),
    ],
)
def test_sweep_all_bad_arguments(argv, needle, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert simbridge_main(argv) == 2
    assert needle in capsys.readouterr().err


def test_the_code_fingerprint_covers_the_whole_simulation():
    """Every module an episode's row depends on is hashed: the companion, each file of the
    simulation (plants, water, sensors, ArduSub's controllers, profiles) and the row's making."""
    from pathlib import Path

    from simbridge.experiments.sweep import code_files

    root = Path(__file__).resolve().parents[2]
    hashed = {f.relative_to(root).as_posix() for f in code_files()}
    for tree in ("companion", "simbridge/sim"):
        for f in (root / tree).rglob("*.py"):
            assert f.relative_to(root).as_posix() in hashed
    for name in ("plants/bluerov2.py", "water.py", "sensors.py", "ardusub/poscontrol.py"):
        assert f"simbridge/sim/{name}" in hashed
    assert "simbridge/experiments/tasks.py" in hashed


def test_the_code_fingerprint_changes_with_a_simulation_module(tmp_path):
    from simbridge.experiments.sweep import code_fingerprint

    for rel in ("companion/nav/pilot.py", "simbridge/sim/water.py", "simbridge/sim/plants/b.py"):
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_text("x = 1\n")
    before = code_fingerprint(tmp_path)
    assert code_fingerprint(tmp_path) == before
    (tmp_path / "simbridge/sim/plants/b.py").write_text("x = 2\n")
    assert code_fingerprint(tmp_path) != before


def test_an_out_that_is_a_file_is_refused_naming_it(tmp_path):
    from simbridge.errors import ExperimentError
    from simbridge.experiments.sweep import make_out_dir

    blocker = tmp_path / "afile"
    blocker.write_text("")
    with pytest.raises(ExperimentError, match=r"--out .*afile: is a file, not a folder"):
        make_out_dir(blocker)
    with pytest.raises(ExperimentError, match=r"--out .*cannot be made"):
        make_out_dir(blocker / "below")
    make_out_dir(tmp_path / "new" / "deeper")
    assert (tmp_path / "new" / "deeper").is_dir()
