"""argparse types for the numeric flags of ``companion`` and ``simbridge``: a bad value is
refused with the flag named (argparse adds it) before anything runs, instead of a run that
prints ``nan`` or a table of zeros and exits 0."""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable

__all__ = ["positive_int", "non_negative_int", "positive_float", "non_negative_float"]


def _number(kind: type, lowest: float, inclusive: bool, what: str) -> Callable[[str], float]:
    def parse(text: str):  # noqa: ANN202 - int or float, as ``kind``
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
        if not math.isfinite(value) or value < lowest or (value == lowest and not inclusive):
            raise argparse.ArgumentTypeError(f"expected {what}, got {text}")
        return value

    parse.__name__ = what.replace(" ", "_")  # argparse names the type in some messages
    return parse


positive_int = _number(int, 1, True, "a positive integer")
non_negative_int = _number(int, 0, True, "an integer >= 0")
positive_float = _number(float, 0.0, False, "a number > 0")
non_negative_float = _number(float, 0.0, True, "a number >= 0")
