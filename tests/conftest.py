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


# ---- the studio in a real browser (tests/test_studio_*.py) ------------------------------------

CHROMIUM = "/usr/bin/chromium"  # Debian's package (`apt-get install -y chromium`); never `playwright install`
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]


@pytest.fixture(scope="session")
def chromium():  # type: ignore[no-untyped-def]
    """A headless Chromium driven by Playwright (each launch uses a fresh temporary profile)."""
    import os

    from playwright.sync_api import sync_playwright

    if not os.path.exists(CHROMIUM):
        pytest.fail(f"{CHROMIUM} is missing: install it with `apt-get install -y chromium` (make test does)")
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        yield browser
        browser.close()
