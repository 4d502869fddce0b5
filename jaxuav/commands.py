"""Argument types shared by the commands: a bad value is refused by argparse before anything
runs or is written (exit 2), with a message that names the argument and what is allowed."""

from __future__ import annotations

import argparse
import math


def _int_at_least(low: int):
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer >= {low}, got {text!r}")
        if value < low:
            raise argparse.ArgumentTypeError(f"must be an integer >= {low}, got {value}")
        return value

    parse.__name__ = f"integer >= {low}"
    return parse


positive_int = _int_at_least(1)
non_negative_int = _int_at_least(0)


def _number_at_least(low: float, strict: bool):
    word = ">" if strict else ">="

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number {word} {low:g}, got {text!r}")
        if not math.isfinite(value) or (value <= low if strict else value < low):
            raise argparse.ArgumentTypeError(f"must be a finite number {word} {low:g}, "
                                             f"got {text}")
        return value

    parse.__name__ = f"number {word} {low:g}"
    return parse


positive_float = _number_at_least(0.0, strict=True)
non_negative_float = _number_at_least(0.0, strict=False)
