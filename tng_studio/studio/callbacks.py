"""What every panel's viser callbacks share: a notification for the client who acted, a guard that
turns an error into one (its message names the value and the fix), and a typed value setter."""

from __future__ import annotations

import functools
import logging
from collections.abc import Callable
from typing import Any, Literal, TypeVar

import viser

from sim.errors import SimError
from tng_studio.errors import TngError

log = logging.getLogger("tng_studio.studio.server")
E = TypeVar("E")

NoteColor = Literal["red", "orange", "green", "gray", "blue"]


def notify(client: viser.ClientHandle | None, title: str, body: str, color: NoteColor = "red", seconds: float = 10.0) -> None:
    """A notification for one client (the one whose action failed)."""
    if client is None:
        return
    client.add_notification(title, body, color=color, auto_close_seconds=seconds)


def set_value(handle: Any, value: object) -> None:
    """Assign a GUI input's value (viser's typed property trips mypy: its setter takes T | ndarray)."""
    handle.value = value


def guarded(title: str) -> Callable[[Callable[[E], None]], Callable[[E], None]]:
    """Decorate a viser callback: a TngError/SimError becomes a notification to the client that
    acted (its message names the value and the fix); anything else is logged and reported too."""

    def wrap(fn: Callable[[E], None]) -> Callable[[E], None]:
        @functools.wraps(fn)
        def run(event: E) -> None:
            client = getattr(event, "client", None)
            try:
                fn(event)
            except (TngError, SimError) as exc:
                notify(client, title, str(exc))
            except Exception as exc:
                log.exception("%s failed", title)
                notify(client, title, f"internal error: {type(exc).__name__}: {exc} (see the server log)")

        return run

    return wrap
