"""Checks of single input values, shared by every path that writes user input into a project.

Each check returns the value in its stored type or raises :class:`StoreError` whose message names
the field path, the value and what is expected, e.g.
``edges[2].at_m: expected a finite number of metres ≥ 0, got "abc"``. Checks never mutate
anything, so a caller can check a whole input before its first write.
"""

from __future__ import annotations

import json
import math
import numbers
import re
from typing import Any

from tng_studio.errors import StoreError

# No route is longer than this; a larger distance is a typo or an overflow, not a measurement.
MAX_METRES = 100_000.0
# Patterns are matched with fullmatch: `$` in re.match also matches before a final "\n".
PROJECT_NAME_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9_-]{0,63}")
TRAJECTORY_NAME_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9 _.-]{0,39}")
COLOR_RE = re.compile(r"#[0-9a-fA-F]{6}")
SHOW_CHARS = 60


def show(value: Any) -> str:
    """A short JSON-like rendering of ``value`` for error messages (bounded in length; deeply
    nested values are named by type, since rendering them would itself exhaust the stack)."""
    if isinstance(value, float | int) and not isinstance(value, bool):
        text = repr(value) if not isinstance(value, int) or abs(value) < 10**30 else f"an integer of {len(str(abs(value)))} digits"
    else:
        try:
            text = json.dumps(value, allow_nan=True, default=lambda v: f"<{type(v).__name__}>")
        except (RecursionError, ValueError, TypeError):
            text = f"a deeply nested {type(value).__name__}"
    return text if len(text) <= SHOW_CHARS else text[: SHOW_CHARS - 3] + "..."


def fail(path: str, expected: str, value: Any) -> StoreError:
    return StoreError(f"{path}: expected {expected}, got {show(value)}")


def is_number(value: Any) -> bool:
    """A real number (numpy's included); bool is not a number, though Python counts it as an int."""
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def metres(value: Any, path: str, optional: bool = True, positive: bool = False) -> float | None:
    """A finite distance in metres, 0 (or, ``positive``, just above 0) to :data:`MAX_METRES`."""
    if value is None and optional:
        return None
    what = f"a finite number of metres {'> 0' if positive else '≥ 0'} and ≤ {MAX_METRES:g}" + (" (or null)" if optional else "")
    if not is_number(value) or not _finite(value):
        raise fail(path, what, value)
    v = float(value)
    if v < 0 or (positive and v == 0) or v > MAX_METRES:
        raise fail(path, what, value)
    return v


def radians(value: Any, path: str) -> float | None:
    """An optional turn in radians, wrapped to [-π, π] (as the teach tools write it)."""
    if value is None:
        return None
    if not is_number(value) or not _finite(value) or abs(float(value)) > math.pi + 1e-9:
        raise fail(path, "a number of radians between -π and π (or null)", value)
    return float(value)


def fraction(value: Any, path: str) -> float:
    """A position across the map: 0 (west / south edge) to 1 (east / north edge)."""
    if not is_number(value) or not _finite(value) or not 0.0 <= float(value) <= 1.0:
        raise fail(path, "a number between 0 and 1 (a fraction of the map)", value)
    return float(value)


def display(value: Any, path: str) -> tuple[float, float] | None:
    """An optional marker position [x, y], each a fraction of the map."""
    if value is None:
        return None
    if not isinstance(value, list | tuple) or len(value) != 2:
        raise fail(path, "[x, y], each a number between 0 and 1 (or null)", value)
    return (fraction(value[0], f"{path}[0]"), fraction(value[1], f"{path}[1]"))


def text(value: Any, path: str, max_len: int = 200) -> str:
    if not isinstance(value, str) or len(value) > max_len:
        raise fail(path, f"a string of at most {max_len} characters", value)
    return value


def project_name(name: Any) -> str:
    if not isinstance(name, str) or not PROJECT_NAME_RE.fullmatch(name):
        raise StoreError(
            f"project name {_name(name)}: use 1-64 letters, digits, '-' or '_', starting with a letter or digit "
            "(no path separators, no '..', no hidden names, no line breaks)"
        )
    return name


def trajectory_name(name: Any, path: str = "trajectory name") -> str:
    if not isinstance(name, str) or not TRAJECTORY_NAME_RE.fullmatch(name):
        raise StoreError(f"{path} {_name(name)}: use 1-40 letters, digits, spaces, '.', '-' or '_', starting with a letter or digit")
    return name


def color(value: Any, path: str = "colour") -> str:
    if not isinstance(value, str) or not COLOR_RE.fullmatch(value):
        raise StoreError(f'{path} {_name(value)}: expected "#rrggbb"')
    return value


def _name(value: Any) -> str:
    """A name as Python writes it (quotes, and escapes such as \\n that show a line break), or :func:`show` of a non-string."""
    return repr(value) if isinstance(value, str) and len(value) <= SHOW_CHARS else show(value)


def _finite(value: Any) -> bool:
    try:
        return math.isfinite(value)
    except OverflowError:  # an int too large for a float (JSON allows 10**400)
        return False
