"""The simulator's errors. ``sim`` knows nothing of TNG, so it has its own small hierarchy;
TNG Studio's error hierarchy wraps these at its boundary."""

from __future__ import annotations


class SimError(Exception):
    """Base class of every error the simulator raises on purpose."""


class WorldError(SimError, ValueError):
    """A world file or a variation is invalid; the message names the field, the value and the fix."""
