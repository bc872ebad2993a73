"""TNG Studio's error hierarchy. Messages name the bad value and the fix; the CLI prints them
and the studio shows them as notifications."""

from __future__ import annotations


class TngError(Exception):
    """Base class of every error TNG Studio raises on purpose."""


class UsageError(TngError):
    """A command-line argument or a request is invalid."""


class StoreError(TngError):
    """A project cannot be created, opened, read or written; the message names the path and the fix."""
