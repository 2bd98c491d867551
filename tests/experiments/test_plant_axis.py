"""The plant axis of experiment files (``plants:``): validation, the grid, a tiny sweep end to
end with its report broken down by plant, and config/experiments/mismatch.yaml."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml

from simbridge.cli import main as simbridge_main
from simbridge.errors import ExperimentError
from simbridge.experiments.report import plant_cells
from simbridge.experiments.spec import SEED_STRIDE, load_experiment, parse_experiment
from simbridge.experiments.sweep import run_sweep
from simbridge.experiments.tasks import (
    COLUMN_NAMES,
    TIMING_COLUMNS,
    episode_seed,
    expand,
    read_rows,
)

REPO = Path(__file__).resolve().parents[2]
EXACT = {"name": "exact", "plant": "paper"}
LAG = {"name": "lag-0.2", "plant": {"model": "paper", "actuator_lag_s": 0.2}}
#: 1 initial state x 2 fields x P/KF x 3 models x 2 plants, 60 steps (the 20-step exploration
#: and the first identifications run; nothing reaches the target so soon, which is not tested)
TINY = {
    "name": "tiny",
    "episodes": 1,
    "disturbances": ["none", "constant"],
    "observations": [["partial", "kf"]],
    "models": ["T", "TFDE", "TFDE+D"],
    "episode": {"max_steps": 60},
    "plants": [EXACT, LAG],
}


def _deterministic(rows, drop=("plant",)):
    return [{k: v for k, v in r.items() if k not in TIMING_COLUMNS + drop} for r in rows]


# --------------------------------------------------------------------------- validation


@pytest.mark.parametrize(
    ("plants", "needle"),
    [
        ("exact", "plants: expected a non-empty list"),
        ([], "plants: expected a non-empty list"),
        (["paper"], "plants[0]: expected a mapping {name: ..., plant: ...}"),
        ([{"name": "a"}], "plants[0].plant: missing"),
        ([EXACT, {"plant": "paper"}], "plants[1].name: missing"),
        ([{**EXACT, "sensors": {}}], "plants[0].sensors: unknown key (expected one of: name"),
        ([{"name": "a b", "plant": "paper"}], "plants[0].name: expected a name of letters"),
        ([{"name": "../x", "plant": "paper"}], "plants[0].name: expected a name"),
        ([{"name": 3, "plant": "paper"}], "plants[0].name: expected a name"),
        ([{"name": "a", "plant": "boat"}], "plants[0].plant: expected paper or bluerov2"),
        ([{"name": "a", "plant": {"model": "paper", "drag": [1, -1]}}], r"plants[0].plant.drag[1]"),
        ([{"name": "a", "plant": {"model": "paper", "lag": 0.1}}], "plants[0].plant.lag: unknown"),
        ([{"name": "a", "plant": {"model": "ship"}}], "plants[0].plant.model: expected paper"),
        ([EXACT, LAG, {**LAG, "plant": "paper"}], "plants: duplicate names 'lag-0.2'"),
    ],
)
def test_bad_plant_variants_name_the_entry_and_the_key(plants, needle):
    with pytest.raises(ExperimentError) as exc:
        parse_experiment({"episodes": 1, "plants": plants}, source="x.yaml")
    assert str(exc.value).startswith("x.yaml: ")
    assert needle in str(exc.value)


def test_plant_and_plants_exclude_each_other_and_sensors_apply_to_each_variant():
    with pytest.raises(ExperimentError, match="plant, plants: exclude each other"):
        parse_experiment({"plant": "paper", "plants": [EXACT]}, source="x.yaml")
    with pytest.raises(ExperimentError, match=r"plants \(exact\): .*sensors: only with plant: "):
        parse_experiment({"plants": [EXACT], "sensors": {"fix": {}}}, source="x.yaml")
    blue = parse_experiment(
        {"plants": [{"name": "rov", "plant": "bluerov2"}], "sensors": {"fix": {}}}, source="x"
    )
    assert expand(blue.with_episodes(1))[0].spec.sensors is not None


# --------------------------------------------------------------------------- the grid


def test_every_variant_runs_the_whole_grid_with_the_same_seeds():
    exp = parse_experiment({**TINY, "episodes": 3}, source="t")
    tasks = expand(exp)
    assert len(tasks) == exp.n_episodes == 2 * 3 * 2 * 3
    assert len({t.key for t in tasks}) == len(tasks)
    by_plant = {name: [t for t in tasks if t.plant == name] for name in ("exact", "lag-0.2")}
    exact, lag = by_plant["exact"], by_plant["lag-0.2"]
    assert [t.key[:-1] for t in exact] == [t.key[:-1] for t in lag]
    assert [t.seed for t in exact] == [t.seed for t in lag]
    assert all(t.spec.plant.actuator_lag_s == 0.2 for t in lag)
    assert all(t.spec.plant.is_default for t in exact)
    # a variant is the one-plant file with that plant: same settings, same fingerprint
    one = {k: v for k, v in TINY.items() if k != "plants"} | {"plant": LAG["plant"]}
    assert exp.variant("lag-0.2").fingerprint() == parse_experiment(one, source="o").fingerprint()
    assert exp.variant("lag-0.2").resolved()["plant"] == LAG["plant"]
    assert exp.resolved()["plants"] == [EXACT, LAG] and "plant" not in exp.resolved()
    with pytest.raises(ExperimentError, match="no plant variant 'lag' .plants: exact, lag-0.2"):
        exp.variant("lag")
    with pytest.raises(ExperimentError, match="use Experiment.variant"):
        exp.scenario_spec("none", "partial")


def test_files_without_the_axis_do_not_mention_it():
    for path in sorted((REPO / "config" / "experiments").glob("*.yaml")):
        exp = load_experiment(path)
        if path.stem == "mismatch":
            continue
        assert not exp.plants and "plants" not in exp.resolved(), path.name
        assert {t.plant for t in expand(exp.with_episodes(1))} == {None}


# --------------------------------------------------------------------------- end to end


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """The tiny grid through the CLI (figures on), and the same grid without the axis on the
    exact plant (plant key absent), both run in this test session."""
    tmp = tmp_path_factory.mktemp("plants")
    path = tmp / "tiny.yaml"
    path.write_text(yaml.safe_dump(TINY, sort_keys=False))
    out = tmp / "out"
    code = simbridge_main(["sweep", str(path), "--out", str(out), "--workers", "1"])
    plain = {k: v for k, v in TINY.items() if k != "plants"}
    reference = run_sweep(
        parse_experiment(plain, source="plain"), tmp / "plain", workers=1, report=False
    )
    return code, out, reference


def test_tiny_sweep_writes_the_plant_column_and_the_exact_variant_is_the_paper_plant(tiny_run):
    code, out, reference = tiny_run
    assert code == 0
    header = (out / "episodes.csv").read_text().splitlines()[0].split(",")
    assert header == ["plant", *COLUMN_NAMES]
    rows = read_rows(out / "episodes.csv")
    assert [r["plant"] for r in rows] == ["exact"] * 6 + ["lag-0.2"] * 6
    exact = [r for r in rows if r["plant"] == "exact"]
    lag = [r for r in rows if r["plant"] == "lag-0.2"]
    # plant: paper is eq. 32-34 exactly: the same rows as the file without a plant key
    assert all(r["plant"] is None for r in reference.rows)
    assert _deterministic(exact) == _deterministic(reference.rows)
    # the lag variant shares every seed and initial state, and its episodes differ
    assert [(r["seed"], r["init_x"]) for r in lag] == [(r["seed"], r["init_x"]) for r in exact]
    assert all(a["cost"] != b["cost"] for a, b in zip(lag, exact, strict=True))
    # seeds are the experiment's: base 0 here
    assert {r["seed"] for r in rows} == {episode_seed(0, d, 0) for d in ("none", "constant")}


def test_tiny_sweep_report_breaks_every_table_down_by_plant(tiny_run, capsys):
    _code, out, _reference = tiny_run
    summary = json.loads((out / "summary.json").read_text())
    assert [v["name"] for v in summary["plants"]] == ["exact", "lag-0.2"]
    assert summary["episodes"] == 12 and set(summary["by_plant"]) == {"exact", "lag-0.2"}
    for name, one in summary["by_plant"].items():
        assert one["episodes"] == 6, name
        assert {(r["disturbance"]) for r in one["table1"]} == {"none", "constant"}
        assert {c["comparison"] for c in one["comparisons"]} == {"TFDE/T"}
        assert one["outcomes"]["TFDE"]["episodes"] == 2
        assert one["experiment"]["plant"] == {"exact": "paper", "lag-0.2": LAG["plant"]}[name]
        assert all(f.startswith(f"figures/{name}/") for f in one["figures"])
        assert (out / "figures" / name / "trajectories_constant.png").exists()
    cells = summary["plant_cells"]
    assert [(c["plant"], c["disturbance"]) for c in cells] == [
        ("exact", "none"),
        ("exact", "constant"),
        ("lag-0.2", "none"),
        ("lag-0.2", "constant"),
    ]
    for c in cells:
        ident = c["identification"]
        assert ident["episodes"] == 1 and len(ident["ci"]) == 2
        measures = "false_fields" if c["disturbance"] == "none" else "true_family"
        assert ident["measures"] == measures
        assert set(c["gains"]) == {"TFDE/T", "TFDE+D/T"}
        assert c["gains"]["TFDE+D/T"]["episodes"] == 1
    tables = (out / "tables.md").read_text()
    for needle in (
        "## Plant variants: identification and cost gains",
        "### TFDE's identification, P/KF",
        "| Plant | None (false fields) | Constant |",
        "### Cost gain TFDE/T, P/KF (%)",
        "### Cost gain TFDE+D/T, P/KF (%)",
        "## Plant `exact`: `paper`",
        "## Plant `lag-0.2`: `{model: paper, actuator_lag_s: 0.2}`",
        "![trajectories_none](figures/lag-0.2/trajectories_none.png)",
    ):
        assert needle in tables, needle
    assert tables.count("### Table 1 — FDE (TFDE against T)") == 2
    assert tables.count("### Mean total cost per model") == 2
    assert "(7.51)" in tables.split("## Plant `lag-0.2`")[0]  # the paper's values: exact only
    assert "(7.51)" not in tables.split("## Plant `lag-0.2`")[1]


def test_the_cli_prints_the_plant_tables_and_a_resume_reuses_every_row(tiny_run, capsys):
    _code, out, _reference = tiny_run
    before = read_rows(out / "episodes.csv")
    path = out.parent / "tiny.yaml"
    code = simbridge_main(["sweep", str(path), "--out", str(out), "--resume", "--no-figures"])
    assert code == 0
    printed = capsys.readouterr().out
    assert "12 episodes (0 run now, 12 resumed)" in printed
    assert "### TFDE's identification, P/KF" in printed and "| lag-0.2 |" in printed
    assert read_rows(out / "episodes.csv") == before
    # another plant set is another grid: the fingerprint refuses it
    other = {**TINY, "plants": [EXACT, {**LAG, "plant": {"model": "paper", "actuator_lag_s": 0.3}}]}
    path.write_text(yaml.safe_dump(other, sort_keys=False))
    assert simbridge_main(["sweep", str(path), "--out", str(out), "--resume"]) == 2
    assert "different settings" in capsys.readouterr().err


# --------------------------------------------------------------------------- report cells


def _row(plant, disturbance, index, model, detected="none", cost=10.0, reached=True):
    return {
        "plant": plant,
        "disturbance": disturbance,
        "index": index,
        "obs": "P",
        "state": "KF",
        "model": model,
        "detected": detected,
        "cost": cost,
        "mpc_cost": cost,
        "reached": reached,
    }


def test_plant_cells_shares_targets_and_paired_gains():
    rows = []
    for i in range(10):  # 2 false fields in 10: 0.2 > 0.10
        rows.append(_row("a", "none", i, "TFDE", "constant" if i < 2 else "none", cost=10.5))
        rows.append(_row("a", "none", i, "T", cost=10.0))
        # the swirl found in 9 of 10: 0.9 >= 0.8; TFDE 20 % cheaper than T
        rows.append(_row("a", "swirl", i, "TFDE", "swirl" if i < 9 else "constant", cost=8.0))
        rows.append(_row("a", "swirl", i, "T", cost=10.0 + i % 2))
        rows.append(_row("b", "none", i, "TFDE", cost=10.0))
        rows.append(_row("b", "none", i, "T", cost=10.0))
    cells = {(c["plant"], c["disturbance"]): c for c in plant_cells(rows, ["a", "b"])}
    assert set(cells) == {("a", "none"), ("a", "swirl"), ("b", "none")}
    none_a = cells[("a", "none")]
    assert none_a["identification"]["share"] == pytest.approx(0.2)
    assert none_a["identification"]["meets_target"] is False
    lo, hi = none_a["identification"]["ci"]
    assert lo < 0.2 < hi
    assert none_a["gains"]["TFDE/T"]["gain"] == pytest.approx(-5.0)
    assert none_a["gains"]["TFDE/T"]["meets_target"] is False  # below -1 % with no field
    assert "TFDE+D/T" not in none_a["gains"]
    swirl = cells[("a", "swirl")]
    assert swirl["identification"]["share"] == pytest.approx(0.9)
    assert swirl["identification"]["meets_target"] is True
    g = swirl["gains"]["TFDE/T"]
    assert g["gain"] == pytest.approx(100 * (10.5 - 8.0) / 10.5) and g["gain_significant"]
    assert "meets_target" not in g  # the -1 % target is the no-field cells'
    none_b = cells[("b", "none")]
    assert none_b["identification"]["share"] == 0.0 and none_b["identification"]["meets_target"]
    assert none_b["gains"]["TFDE/T"]["meets_target"] is True


# --------------------------------------------------------------------------- mismatch.yaml


def _seeds(exp, episodes=None):
    n = exp.episodes if episodes is None else episodes
    return {episode_seed(exp.seed, d, i) for d in exp.disturbances for i in range(n)}


def test_mismatch_yaml_is_issue_21s_grid_on_held_out_seeds():
    exp = load_experiment(REPO / "config" / "experiments" / "mismatch.yaml")
    assert [m.value for m in exp.models] == ["T", "TFDE", "TFDE+D"]
    assert [o.label for o in exp.observations] == ["P/KF"]
    assert exp.disturbances == ("none", "swirl", "hcurrent", "vcurrent", "constant")
    plants = {v.name: v.plant for v in exp.plants}
    assert plants["exact"] == "paper"
    knobs = {
        ("process_noise_std", 0.05),
        ("process_noise_std", 0.1),
        ("drag", (0.3, 0.6)),
        ("actuator_lag_s", 0.15),
        ("actuator_lag_s", 0.25),
    }
    found = set()
    for name in plants:
        spec = expand(exp.variant(name).with_episodes(1))[0].spec.plant
        changed = [
            (k, getattr(spec, k))
            for k, default in (("drag", None), ("process_noise_std", 0.0), ("actuator_lag_s", 0.0))
            if getattr(spec, k) != default
        ]
        assert len(changed) <= 1, (name, changed)  # one knob at a time
        found |= set(changed)
    assert found == knobs
    # disjoint from every grid the project reports or calibrates on (the yaml's comment)
    mine = _seeds(exp)
    others = set()
    for folder in ("config/experiments", "benchmarks/experiments"):
        for path in sorted((REPO / folder).glob("*.yaml")):
            if path.stem != "mismatch":
                others |= _seeds(load_experiment(path))
    others |= {episode_seed(0, d, 5000 + i) for d in exp.disturbances for i in range(1000)}
    others |= set(range(900_000, 900_000 + SEED_STRIDE))  # calibration --mismatch
    others |= set(range(100))  # the bench commands' --seeds N
    assert mine and not mine & others
