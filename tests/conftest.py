"""Shared fixtures: worlds are loaded once per session; each test builds its own Sim."""

from __future__ import annotations

import pytest

from sim.world import World, load_world


@pytest.fixture(scope="session")
def office() -> World:
    return load_world("office")


@pytest.fixture(scope="session")
def loops() -> World:
    return load_world("loops")
