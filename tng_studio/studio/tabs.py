"""The studio's tabs, in order. A tab is a :class:`~tng_studio.studio.server.TabSpec`: a label, an
icon and a panel class built as ``Panel(studio)`` inside the tab.

To add a tab, add a ``TabSpec`` here (e.g. ``TabSpec("Navigate", viser.Icon.MAP_PIN, NavigatePanel)``);
a panel gets the studio
(``studio.loop.call`` to run on the simulator thread, ``studio.loop.drive`` to drive,
``studio.scene`` for the 3D view, ``studio.lock`` for the drive lock, ``guarded``/``notify`` for
per-client errors) and implements ``tick()`` and ``refresh(select)``.
"""

from __future__ import annotations

import viser

from tng_studio.studio.server import TabSpec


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
