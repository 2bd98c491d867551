"""companion.argtypes: numeric flags refused before anything runs."""

from __future__ import annotations

import argparse

import pytest

from companion.argtypes import non_negative_float, non_negative_int, positive_float, positive_int


@pytest.mark.parametrize(
    ("parse", "good", "bad"),
    [
        (positive_int, {"1": 1, "12": 12}, ["0", "-2", "1.5", "x", ""]),
        (non_negative_int, {"0": 0, "7": 7}, ["-1", "2.0", "seven"]),
        (positive_float, {"0.5": 0.5, "3": 3.0, "1e-3": 1e-3}, ["0", "-1", "nan", "inf", "x"]),
        (non_negative_float, {"0": 0.0, "2.5": 2.5}, ["-0.1", "nan", "-inf", "abc"]),
    ],
)
def test_each_type_takes_its_range_and_names_what_it_refused(parse, good, bad):
    for text, value in good.items():
        assert parse(text) == value
    for text in bad:
        with pytest.raises(argparse.ArgumentTypeError, match="expected"):
            parse(text)


def test_argparse_names_the_flag():
    p = argparse.ArgumentParser(prog="simbridge bench-hold", exit_on_error=False)
    p.add_argument("--seeds", type=positive_int)
    with pytest.raises(argparse.ArgumentError, match="--seeds: expected a positive integer, got 0"):
        p.parse_args(["--seeds", "0"])
