"""Field checks shared by the fit wing's configs (:class:`~escherkit.fit.optimize.OptimizeConfig`,
:class:`~escherkit.fit.escherize.FitConfig`).

Each check returns the value (normalised where that is said) or raises one ValueError in
the package's one phrasing, ``"name: expected ..., got ..."``.  A bool is never taken for
a number (``True`` is an ``int`` in Python, never a step count or a rate in a config).
"""

from __future__ import annotations

import dataclasses
import math

from ..tile.tutte import weight_range_bounds

__all__ = ["check_bool", "check_choice", "check_int", "check_number", "check_weight_range",
           "config_dict"]


def _is_int(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def check_int(name: str, value, low: int = 0, high: int | None = None,
              what: str | None = None) -> int:
    """``value`` if it is an int in ``[low, high]`` (``high`` None: no upper limit).

    ``what`` replaces the phrase for the lower bound ("a positive int", "a non-negative
    int", "an int >= low"); above ``high`` the message is "expected at most high".
    """
    if not _is_int(value) or value < low:
        phrase = what or {1: "a positive int", 0: "a non-negative int"}.get(low,
                                                                            f"an int >= {low}")
        raise ValueError(f"{name}: expected {phrase}, got {value!r}")
    if high is not None and value > high:
        raise ValueError(f"{name}: expected at most {high}, got {value!r}")
    return value


def check_number(name: str, value, low: float | None = None, high: float | None = None,
                 low_open: bool = False) -> float:
    """``value`` as a float if it is a finite number in the interval from ``low`` to ``high``
    (closed, or open at ``low`` when ``low_open``; None: unbounded on that side)."""
    ok = _is_number(value) and math.isfinite(value)
    if ok and low is not None:
        ok = value > low if low_open else value >= low
    if ok and high is not None:
        ok = value <= high
    if not ok:
        if low is not None and high is not None:
            phrase = f"a number in {'(' if low_open else '['}{low:g}, {high:g}]"
        elif low is not None:
            phrase = f"a finite number {'>' if low_open else '>='} {low:g}"
        elif high is not None:
            phrase = f"a finite number <= {high:g}"
        else:
            phrase = "a finite number"
        raise ValueError(f"{name}: expected {phrase}, got {value!r}")
    return float(value)


def check_bool(name: str, value) -> bool:
    """``value`` if it is True or False (not 0, 1 or "yes")."""
    if not isinstance(value, bool):
        raise ValueError(f"{name}: expected True or False, got {value!r}")
    return value


def check_choice(name: str, value, choices) -> object:
    """``value`` if it is one of ``choices``."""
    if value not in choices:
        raise ValueError(f"{name}: expected one of {tuple(choices)}, got {value!r}")
    return value


def check_weight_range(value, name: str = "weight_range") -> tuple[float, float]:
    """``(lo, hi)`` as a tuple of floats, ``0 < lo < hi`` finite, from any pair (a JSON
    list included): the one type both configs hold."""
    if isinstance(value, (str, bytes)) or not hasattr(value, "__len__") or len(value) != 2:
        raise ValueError(f"{name}: expected two numbers (lo, hi), got {value!r}")
    if not all(_is_number(x) for x in value):
        raise ValueError(f"{name}: expected two numbers (lo, hi), got {value!r}")
    weight_range_bounds(value)  # 0 < lo < hi, finite
    return tuple(float(x) for x in value)


def config_dict(config) -> dict:
    """A config dataclass as a JSON-ready dict: its fields, tuples written as lists."""
    return {k: list(v) if isinstance(v, tuple) else v
            for k, v in dataclasses.asdict(config).items()}
