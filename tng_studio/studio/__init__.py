"""TNG Studio in the browser: a viser server with Teach, Graph and Train tabs over one simulated
robot (``tng-studio serve``). See :mod:`tng_studio.studio.server`."""

from __future__ import annotations

from tng_studio.studio.server import Studio, StudioConfig, host_warning
from tng_studio.studio.tabs import TabSpec

__all__ = ["Studio", "StudioConfig", "TabSpec", "host_warning"]
