"""simbridge.experiments.spec: inputs found by fuzzing the experiment loader (docs/fuzzing.md)
that used to raise a bare TypeError / ValueError or hang; each is now an ExperimentError naming
the file and the key."""

from __future__ import annotations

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
    ],
)
def test_fuzz_findings_are_experiment_errors(tmp_path, data, needle):
    path = tmp_path / "exp.yaml"
    path.write_bytes(data)
    with pytest.raises(ExperimentError) as exc:
        load_experiment(path)
    assert str(path) in str(exc.value)
    assert needle in str(exc.value)
