"""Checks shared by every component configuration.

Each component (world, robot, sensors, slam, environment) has one frozen dataclass whose
``__post_init__`` calls these helpers, so a bad setting fails at construction with a
``ValueError`` that names the setting and what is allowed, never later inside numpy.
"""

from __future__ import annotations

import dataclasses
import math
from numbers import Integral
from typing import Any, Iterable

import numpy as np

# What a numeric setting may be: Python and numpy ints and floats. Booleans (Python's and numpy's)
# are refused although Python counts them as integers, and so are Fractions and Decimals, which
# numpy turns into objects or floats silently.
_REALS = (int, float, np.integer, np.floating)
_BOOLS = (bool, np.bool_)


def choice(name: str, value: Any, allowed: Iterable[Any]) -> Any:
    allowed = tuple(allowed)
    if value not in allowed:
        raise ValueError(f"{name}={value!r} is not allowed; choose one of {allowed!r}")
    return value


def number(
    name: str,
    value: Any,
    low: float = -math.inf,
    high: float = math.inf,
    *,
    low_open: bool = False,
    high_open: bool = False,
) -> float:
    """A finite real in [low, high] (or open at either end): an int or a float, Python's or numpy's;
    booleans, Fractions and Decimals are rejected."""
    if isinstance(value, _BOOLS) or not isinstance(value, _REALS) or not _finite(value):
        raise ValueError(f"{name}={_shown(value)} must be a finite number")
    bad_low = value <= low if low_open else value < low
    bad_high = value >= high if high_open else value > high
    if bad_low or bad_high:
        lo = "(" if low_open else "["
        hi = ")" if high_open else "]"
        raise ValueError(f"{name}={_shown(value)} must lie in {lo}{low}, {high}{hi}")
    return float(value)


def _finite(value) -> bool:
    """Whether a real is finite as a float (an int beyond the float range is not)."""
    try:
        return math.isfinite(value)
    except OverflowError:
        return False


def _shown(value) -> str:
    """``repr(value)``, or the size of an int too long to show (beyond 4300 digits Python refuses
    to write it out)."""
    if isinstance(value, Integral) and not isinstance(value, _BOOLS) and abs(int(value)) >= 10**30:
        return f"<an int of {int(value).bit_length()} bits>"
    return repr(value)


def integer(name: str, value: Any, low: int | None = None, high: int | None = None, *,
            any_size: bool = False) -> int:
    """An int (Python's or numpy's) in [low, high], and a 64-bit one (numpy's arrays hold no
    other) unless ``any_size`` (a seed); booleans are rejected."""
    if isinstance(value, _BOOLS) or not isinstance(value, (Integral, np.integer)):
        raise ValueError(f"{name}={_shown(value)} must be an integer")
    if (low is not None and value < low) or (high is not None and value > high):
        raise ValueError(f"{name}={_shown(value)} must lie in [{low}, {high}]")
    if not any_size and not -(2**63) <= int(value) < 2**63:
        raise ValueError(f"{name}={_shown(value)} must be a 64-bit integer")
    return int(value)


def optional_integer(name: str, value: Any, low: int | None = None, *, any_size: bool = False) -> int | None:
    return None if value is None else integer(name, value, low, any_size=any_size)


def flag(name: str, value: Any) -> bool:
    if not isinstance(value, _BOOLS):
        raise ValueError(f"{name}={value!r} must be True or False")
    return value


def unknown_keys(kind: str, given: Iterable[str], allowed: Iterable[str]) -> None:
    allowed = sorted(allowed)
    bad = sorted(set(given) - set(allowed), key=repr)  # keys may be of any type: 1 among "a"
    if bad:
        raise ValueError(f"unknown {kind} {', '.join(map(repr, bad))}; allowed: {', '.join(allowed)}")


def std_triple(name: str, value: Any, *, positive: bool = False) -> tuple[float, float, float]:
    """Three finite standard deviations (x, y, theta), each >= 0 (> 0 with ``positive``) and at most
    1e6 (m or rad): beyond any start or relocation uncertainty, and far from the 1e154 whose
    square overflows a covariance."""
    if isinstance(value, (str, bytes)) or not isinstance(value, (tuple, list)) or len(value) != 3:
        raise ValueError(f"{name}={value!r} must be a tuple of 3 standard deviations (x, y, theta)")
    return tuple(number(f"{name}[{i}]", v, 0.0, 1e6, low_open=positive) for i, v in enumerate(value))


def component(name: str, value: Any, cls: type) -> Any:
    """A component configuration given as an instance of the frozen dataclass ``cls`` or as a dict
    of its fields (nested dicts for nested components); an unknown field raises ``ValueError``
    naming it and the allowed ones."""
    if isinstance(value, cls):
        return value
    if isinstance(value, dict):
        unknown_keys(f"{name} setting", value, [f.name for f in dataclasses.fields(cls) if f.init])
        return cls(**value)
    raise ValueError(f"{name}={value!r} must be a {cls.__name__} or a dict of its fields")


def plain(value: Any) -> Any:
    """``value`` with numpy scalars turned into Python ones (ints, floats, bools), inside tuples,
    lists and dicts too: settings stay JSON-serialisable and hashable whatever the caller passed."""
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating):
        return float(value)
    if isinstance(value, (tuple, list)):
        return type(value)(plain(v) for v in value)
    if isinstance(value, dict):
        return {k: plain(v) for k, v in value.items()}
    return value


def excerpt(raw: bytes | str, limit: int = 40) -> str:
    """At most ``limit`` characters (or bytes) of ``raw``, escaped, for an error message: a message
    about a bad file never echoes the file (``layout=/etc/passwd``)."""
    text = repr(raw[:limit])
    text = text[2:-1] if isinstance(raw, bytes) else text[1:-1]
    return text + ("..." if len(raw) > limit else "")


def json_native(value: Any) -> Any:
    """``value`` with tuples as lists, inside lists and dicts too: what a JSON round trip gives
    back, so that settings compare equal before and after one."""
    if isinstance(value, (tuple, list)):
        return [json_native(v) for v in value]
    if isinstance(value, dict):
        return {k: json_native(v) for k, v in value.items()}
    return value
