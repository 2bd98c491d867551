"""Config files: defaults are the paper's, bad keys/types/values are rejected by name."""

from __future__ import annotations

from pathlib import Path

import pytest

from companion.errors import ConfigError
from companion.nav.config import (
    ModelKind,
    PilotConfig,
    StateEstimatorKind,
    load_mapping,
    load_pilot_config,
    read_yaml,
)

REPO = Path(__file__).resolve().parents[2]


def test_defaults_are_the_papers_section_4_1():
    cfg = PilotConfig()
    assert cfg.dt_s == 0.1 and cfg.known_friction_per_s == 0.5
    assert cfg.mpc.horizon == 20
    assert tuple(cfg.mpc.q_diag) == (100, 100, 1, 1) and tuple(cfg.mpc.r_diag) == (0.1, 0.1)
    assert tuple(cfg.mpc.state_bound) == (10, 10, 2, 2) and tuple(cfg.mpc.input_bound) == (2, 2)
    assert cfg.identification.every == 5 and cfg.identification.zero_threshold == 0.01


def test_shipped_companion_yaml_loads_and_matches_defaults():
    cfg = load_pilot_config(REPO / "config" / "companion.yaml")
    assert cfg.model is ModelKind.TFDE and cfg.state_estimator is StateEstimatorKind.KF
    assert cfg == PilotConfig(model=ModelKind.TFDE, state_estimator=StateEstimatorKind.KF)


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("modle: TFDE\n", "modle: unknown key"),
        ("model: TXDE\n", "model: expected one of"),
        ("dt_s: fast\n", "dt_s: expected a number"),
        ("dt_s: -0.1\n", "dt_s: expected a positive"),
        ("identification: {every: 0}\n", "identification.every: expected an integer >= 1"),
        ("identification: {evry: 5}\n", "identification.evry: unknown key"),
        ("identification: {every: 2.5}\n", "identification.every: expected an integer"),
        ("mpc: {horizon: 0}\n", "horizon"),
        ("kalman: {initial_std: [1, 1, 1]}\n", "kalman.initial_std: expected 4 positive"),
        ("exploration: 5\n", "exploration: expected a mapping"),
        ("exploration: {hold_steps: 0}\n", "exploration.hold_steps: expected an integer >= 1"),
        ("exploration: {dither_steps: -1}\n", "exploration.dither_steps: expected an integer"),
        ("exploration: {dither_amplitude: 0}\n", "exploration.dither_amplitude: expected 0 <"),
        ("exploration: {dither_amplitude: 1.5}\n", "exploration.dither_amplitude: expected 0 <"),
        ("exploration: {dither_hold_steps: 0}\n", "exploration.dither_hold_steps: expected"),
        ("exploration: {mode: hold}\n", "exploration.mode: unknown key"),
        ("exploration: {orbit_steps: -2}\n", "exploration.orbit_steps: expected an integer"),
        ("exploration: {orbit_radius_m: 0}\n", "exploration.orbit_radius_m: expected a positive"),
        ("exploration: {orbit_period_s: -1}\n", "exploration.orbit_period_s: expected a positive"),
        ("exploration: {orbit_lead_deg: 90}\n", "exploration.orbit_lead_deg: expected -90 <"),
        ("- a\n- b\n", "expected a mapping at the top level"),
        ("model: [unclosed\n", "invalid YAML"),
    ],
)
def test_bad_config_names_file_and_key(tmp_path, text, needle):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError) as exc:
        load_pilot_config(path)
    assert str(path) in str(exc.value)
    assert needle in str(exc.value)


def test_missing_file_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match="cannot read"):
        load_pilot_config(tmp_path / "nope.yaml")


def test_config_is_frozen():
    cfg = PilotConfig()
    with pytest.raises(AttributeError):
        cfg.dt_s = 0.2  # type: ignore[misc]


def test_full_process_noise_covariance_replaces_the_diagonal():
    import numpy as np

    from companion.nav.config import KalmanConfig

    default = KalmanConfig()
    np.testing.assert_array_equal(
        default.process_noise_matrix(), np.diag(np.square(default.process_noise_std))
    )
    q = [[0.1, 0, 0.05, 0], [0, 0.1, 0, 0.05], [0.05, 0, 0.1, 0], [0, 0.05, 0, 0.1]]
    cfg = load_mapping(PilotConfig, {"kalman": {"process_noise_covariance": q}}, source="c.yaml")
    np.testing.assert_array_equal(cfg.kalman.process_noise_matrix(), np.array(q))
    with pytest.raises(ConfigError, match="c.yaml: kalman.process_noise_covariance: expected a"):
        load_mapping(
            PilotConfig,
            {"kalman": {"process_noise_covariance": [[1, 0, 0, 0]] * 4}},
            source="c.yaml",
        )


# Found by fuzzing the companion YAML loader (python -m fuzz run, docs/fuzzing.md): inputs that
# used to raise a bare UnicodeDecodeError, ValueError, RecursionError or TypeError.
@pytest.mark.parametrize(
    ("data", "needle"),
    [
        (b"model: TFDE\n# caf\xe9\n", "not UTF-8 text (byte 17"),
        (b"dt_s: !!float fast\n", "invalid YAML: could not convert string to float"),
        (b"dt_s: !!timestamp soon\n", "invalid YAML: 'NoneType' object has no attribute"),
        (b"[" * 2000 + b"]" * 2000, "invalid YAML: nested too deeply"),
        (b"1: 2\nmodel: TFDE\n", "1: expected a key name (text), got int 1"),
        (b"mpc: {null: 1, horizon: 3}\n", "mpc.None: expected a key name (text), got NoneType"),
    ],
)
def test_fuzz_findings_are_config_errors_naming_file_and_key(tmp_path, data, needle):
    path = tmp_path / "bad.yaml"
    path.write_bytes(data)
    with pytest.raises(ConfigError) as exc:
        load_pilot_config(path)
    assert str(path) in str(exc.value)
    assert needle in str(exc.value)


@pytest.mark.parametrize(
    ("text", "value"),
    [("1e-2", 0.01), ("-2E+4", -20000.0), ("1.5e3", 1500.0), ("12", 12), ("0.5", 0.5),
     ("1e", "1e"), ("e5", "e5")],
)  # fmt: skip
def test_read_yaml_reads_an_exponent_without_a_dot_as_a_number(tmp_path, text, value):
    """YAML 1.1 (PyYAML) reads ``1e-2`` as a string, so ``noise_std: 1e-2`` was refused as
    "expected a finite number, got '1e-2'"; YAML 1.2 and Python read a number."""
    path = tmp_path / "c.yaml"
    path.write_text(f"x: {text}\n", encoding="utf-8")
    got = read_yaml(path)["x"]
    assert got == value and type(got) is type(value)


def test_a_number_in_exponent_form_reaches_the_config(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text("mpc: {time_budget_s: 5e-2}\n", encoding="utf-8")
    assert load_pilot_config(path).mpc.time_budget_s == 0.05


def test_read_yaml_refuses_a_key_given_twice_and_names_it(tmp_path):
    path = tmp_path / "twice.yaml"
    path.write_text("model: TFDE\nmpc:\n  horizon: 20\n  horizon: 12\n", encoding="utf-8")
    pattern = r"(?s)twice.yaml: .*the key 'horizon' twice \(first on line 3\)"
    with pytest.raises(ConfigError, match=pattern):
        read_yaml(path)


def test_a_horizon_beyond_the_cap_is_refused_naming_it(tmp_path):
    path = tmp_path / "long.yaml"
    path.write_text("mpc: {horizon: 100000}\n", encoding="utf-8")  # it hung building the QP
    with pytest.raises(ConfigError, match=r"horizon must be at most 500 steps, got 100000"):
        load_pilot_config(path)
    path.write_text("mpc: {horizon: 500}\n", encoding="utf-8")
    assert load_pilot_config(path).mpc.horizon == 500


def test_a_fit_window_shorter_than_its_minimum_is_refused(tmp_path):
    path = tmp_path / "short.yaml"
    path.write_text("trajectory: {max_samples: 5}\n", encoding="utf-8")  # no update ever fits
    with pytest.raises(ConfigError, match=r"max_samples: expected >= min_samples \(10\), got 5"):
        load_pilot_config(path)


def test_read_yaml_still_merges_anchors_and_lets_keys_override_them(tmp_path):
    path = tmp_path / "merge.yaml"
    path.write_text(
        "base: &b {horizon: 20, time_budget_s: 0.05}\n"
        "other: &o {r_diag: [0.2, 0.2]}\n"
        "mpc: {<<: *b, horizon: 12}\n"
        "mpc2: {<<: [*b, *o]}\n",
        encoding="utf-8",
    )
    data = read_yaml(path)
    assert data["mpc"] == {"horizon": 12, "time_budget_s": 0.05}
    assert data["mpc2"] == {"horizon": 20, "time_budget_s": 0.05, "r_diag": [0.2, 0.2]}
