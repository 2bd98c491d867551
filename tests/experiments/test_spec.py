"""simbridge.experiments.spec: inputs found by fuzzing the experiment loader (docs/fuzzing.md)
that used to raise a bare TypeError / ValueError or hang; each is now an ExperimentError naming
the file and the key."""

from __future__ import annotations

from pathlib import Path

import pytest

from simbridge.errors import ExperimentError
from simbridge.experiments.spec import load_experiment


@pytest.mark.parametrize(
    ("data", "needle"),
    [
        (b"name: caf\xe9\n", "not UTF-8 text"),
        (b"seed: 1\n  !!float   steps: 7\n", "invalid YAML"),
        (b"seed: !!int many\n", "invalid YAML: invalid literal for int()"),
        (b"disturbances: [[1]]\n", "disturbances[0]: expected one of none, swirl"),
        (b"disturbances: &a [*a]\n", "disturbances[0]: expected one of"),
        (b"observations: &a [*a]\n", "observations[0]: expected [total|partial, none|kf]"),
        (b"models: [2001-01-01, 2002-01-01]\n", "models[0]: expected one of K, T"),
        (b"models: [K, K]\n", "models: duplicate entries in ['K', 'K']"),
        (b"pilot: {1: 2, a: 3}\n", "pilot.1: expected a key name (text), got int 1"),
        (b"distributions: {k_range: [1]}\n", "distributions.k_range: expected [low, high]"),
        (
            b"episode: {reach_radius: 100, fail_distance: 200}\n",
            "episode.reach_radius: 100.0 m covers every initial position",
        ),
        (b"distributions: {position_range: 0}\n", "(distributions.position_range)"),
        (b"pilot: {dt_s: 0.05}\n", "pilot.dt_s: the Pilot steps once per plant step"),
        (b"", "the file is empty"),
        (b"# only a comment\n", "the file is empty"),
        (b"pilot: {navigation: {goal: [5, 5]}}\n", "pilot.navigation.goal: each episode's goal"),
    ],
)
def test_fuzz_findings_are_experiment_errors(tmp_path, data, needle):
    path = tmp_path / "exp.yaml"
    path.write_bytes(data)
    with pytest.raises(ExperimentError) as exc:
        load_experiment(path)
    assert str(path) in str(exc.value)
    assert needle in str(exc.value)


def test_overrides_merge_over_the_file_as_an_extending_file_would(tmp_path):
    base = load_experiment("config/experiments/ours.yaml")
    dev = load_experiment(
        "config/experiments/ours.yaml",
        overrides={"seed": 920000, "models": ["TFDE"], "episodes": 2, "episode": {"max_steps": 50}},
    )
    child = tmp_path / "dev.yaml"
    child.write_text(
        "extends: " + str(Path("config/experiments/ours.yaml").resolve()) + "\n"
        "seed: 920000\nmodels: [TFDE]\nepisodes: 2\nepisode: {max_steps: 50}\n"
    )
    extended = load_experiment(child)
    assert (dev.seed, dev.episodes, dev.max_steps) == (920000, 2, 50)
    assert [m.value for m in dev.models] == ["TFDE"]
    assert dev.reach_radius_m == base.reach_radius_m  # merged, not replaced
    assert dev.fingerprint() == extended.fingerprint()


def test_a_bad_override_is_named():
    with pytest.raises(ExperimentError, match="seed"):
        load_experiment("config/experiments/ours.yaml", overrides={"seed": -1})


def test_a_scenario_key_error_names_the_file_once(tmp_path):
    path = tmp_path / "ap.yaml"
    path.write_text("autopilot: bogus\n", encoding="utf-8")
    with pytest.raises(ExperimentError) as exc:
        load_experiment(path)
    text = str(exc.value)
    assert text.count(str(path)) == 1 and "autopilot: expected one of" in text


def test_the_grid_s_own_period_and_goal_may_be_written_in_pilot(tmp_path):
    """config/companion.yaml's dt_s and navigation block pasted in: the values each episode
    takes anyway are accepted; only another period or goal is refused."""
    path = tmp_path / "pasted.yaml"
    path.write_text(
        "pilot: {dt_s: 0.1, navigation: {goal: [0.0, 0.0], area: {north: [-10, 10]}}}\n",
        encoding="utf-8",
    )
    assert load_experiment(path).pilot.dt_s == 0.1


def test_a_folder_where_a_file_is_expected_is_named_as_one(tmp_path):
    from simbridge.errors import ScenarioError
    from simbridge.sim.scenario import load_scenario

    (tmp_path / "adir").mkdir()
    with pytest.raises(ScenarioError, match="is a folder, not a scenario file"):
        load_scenario(str(tmp_path / "adir"))
    child = tmp_path / "child.yaml"
    child.write_text("extends: adir\n", encoding="utf-8")
    with pytest.raises(ExperimentError, match="extends: is a folder, not a file"):
        load_experiment(child)
