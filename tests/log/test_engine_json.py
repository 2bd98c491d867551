"""companion.log.engine.dumps: the log's JSON (orjson, the standard library as the fallback)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from companion.log.engine import dumps


def test_compact_and_parsed_back_to_the_same_values():
    payload = {"step": 3, "x_m": 1.25, "v": [0.1, -2.5e-7, 3.0], "ok": True, "s": "é", "n": None}
    out = dumps(payload)
    assert b" " not in out  # compact
    assert json.loads(out) == payload


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_floats_become_null(bad):
    assert json.loads(dumps({"a": bad, "b": [1.0, bad]})) == {"a": None, "b": [1.0, None]}


def test_numpy_values_and_int_keys_as_the_standard_library_writes_them():
    out = json.loads(dumps({1: np.float64(2.5), "arr": np.arange(3), "f32": np.float32(0.5)}))
    assert out == {"1": 2.5, "arr": [0, 1, 2], "f32": 0.5}


def test_what_orjson_refuses_goes_through_the_standard_library():
    class Metres(float):
        pass

    big = 2**70  # over orjson's 64 bits
    assert json.loads(dumps({"big": big, "m": Metres(1.5), "bad": math.nan})) == {
        "big": big,
        "m": 1.5,
        "bad": None,
    }


def test_an_unwritable_value_is_named():
    with pytest.raises(TypeError, match="object"):
        dumps({"x": object()})
