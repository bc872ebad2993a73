"""The studio's tabs, in order. A tab is a :class:`TabSpec`: a label, an
icon and a panel class built as ``Panel(studio)`` inside the tab.

To add a tab, add a ``TabSpec`` here (e.g. ``TabSpec("Navigate", viser.Icon.MAP_PIN, NavigatePanel)``);
a panel gets the studio
(``studio.loop.call`` to run on the simulator thread, ``studio.loop.drive`` to drive,
``studio.scene`` for the 3D view, ``studio.lock`` for the drive lock, ``guarded``/``notify`` of
:mod:`~tng_studio.studio.callbacks` for per-client errors) and implements ``tick()`` and ``refresh(select)``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

import viser

if TYPE_CHECKING:
    from tng_studio.studio.server import Studio


class Panel(Protocol):
    def tick(self) -> None:
        """Refresh what changes over time (called ``TICK_HZ`` times a second on the UI ticker)."""

    def refresh(self, select: str | None = None) -> None:
        """Re-read the project after it changed (``select``: a trajectory name to show)."""


@dataclass(frozen=True)
class TabSpec:
    """A tab of the studio: its label, icon and the panel class built inside it (``build(studio)``)."""

    label: str
    icon: Any
    build: Callable[[Studio], Panel]


def default_tabs() -> list[TabSpec]:
    from tng_studio.studio.evaluate_panel import EvaluatePanel
    from tng_studio.studio.graph_panel import GraphPanel
    from tng_studio.studio.navigate_panel import NavigatePanel
    from tng_studio.studio.teach_panel import TeachPanel
    from tng_studio.studio.train_panel import TrainPanel

    return [
        TabSpec("Teach", viser.Icon.STEERING_WHEEL, TeachPanel),
        TabSpec("Graph", viser.Icon.TOPOLOGY_STAR_3, GraphPanel),
        TabSpec("Train", viser.Icon.SCHOOL, TrainPanel),
        TabSpec("Navigate", viser.Icon.MAP_PIN, NavigatePanel),
        TabSpec("Evaluate", viser.Icon.CHART_BAR, EvaluatePanel),
    ]
