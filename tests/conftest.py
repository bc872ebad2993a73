"""Shared fixtures: worlds are loaded once per session; each test builds its own Sim."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from sim.world import World, load_world
from tng_studio.studio.browser import CHROMIUM, CHROMIUM_ARGS


@pytest.fixture(scope="session")
def office() -> World:
    return load_world("office")


@pytest.fixture(scope="session")
def loops() -> World:
    return load_world("loops")


# ---- the studio in a real browser (tests/test_studio_*.py) ------------------------------------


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


# ---- a taught and trained project, shared by the navigation tests -------------------------------


def run_cli(*args: str, projects: object, timeout: float = 1200) -> object:
    """``python -m tng_studio ARGS`` with ``TNG_PROJECTS=projects``, as a user runs it."""
    import os
    import subprocess
    import sys

    env = {**os.environ, "TNG_PROJECTS": str(projects)}
    return subprocess.run([sys.executable, "-m", "tng_studio", *args], env=env, capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="session")
def cli() -> object:
    """Runs the CLI in a subprocess: ``cli(*args, projects=folder)``."""
    return run_cli


@pytest.fixture(scope="session")
def office_session(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Project ``meet``: office trajectories T1 and T4 (they meet twice, straight on) taught in one
    session, one pass each (``record --continuous``). Returns the project folder; copy it to change it."""
    projects = tmp_path_factory.mktemp("session")
    done = run_cli("record", "--project", "meet", "--route", "T1", "--route", "T4", "--continuous", "--passes", "1", projects=projects)
    assert done.returncode == 0, done.stderr  # type: ignore[attr-defined]
    return Path(projects) / "meet"


@pytest.fixture(scope="session")
def taught_loops(tmp_path_factory: pytest.TempPathFactory) -> tuple[object, str]:
    """Project ``lp`` of the loops world: L1 taught three times, L2 twice, with regression
    controllers and the trajectory classifier trained. Returns (projects folder, project name)."""
    projects = tmp_path_factory.mktemp("taught")
    for route, passes in (("L1", "3"), ("L2", "2")):
        done = run_cli("record", "--project", "lp", "--world", "loops", "--route", route, "--passes", passes, projects=projects)
        assert done.returncode == 0, done.stderr  # type: ignore[attr-defined]
    for kind in ("regression", "classifier"):
        done = run_cli("train", "--project", "lp", "--kind", kind, projects=projects)
        assert done.returncode == 0, done.stdout + done.stderr  # type: ignore[attr-defined]
    return projects, "lp"


@pytest.fixture(scope="session")
def detection_loops(taught_loops: tuple[object, str], tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, int]:
    """A copy of ``taught_loops`` (feature cache included) with a detection controller per trajectory,
    trained by the job function: L1's with the default settings, its third pass held out (the
    subject of ``test_detection``), and L2's for one epoch only (the studio's detection test drives
    on L1; the navigator wants a controller for every vertex). Returns (project folder, L1's model id)."""
    from tng_studio.jobs import JobContext
    from tng_studio.learning.train_detection import job_detection
    from tng_studio.store import ProjectStore

    projects, name = taught_loops
    root = tmp_path_factory.mktemp("detection") / "l1"
    shutil.copytree(Path(str(projects)) / name, root)
    with ProjectStore.open(root) as store, open(root.parent / "job.log", "w") as log:
        model_id = job_detection(JobContext(store, store.add_job("detection", {"trajectory": "L1"}), log))
        job_detection(JobContext(store, store.add_job("detection", {"trajectory": "L2", "config": {"epochs": 1}}), log))
    assert model_id is not None
    return root, model_id


# ---- markers: `make check` runs the tests that are neither `browser` nor `slow` --------------

# A test that asks for one of these fixtures is slow by construction: they record and train projects,
# or build and check an int8 encoder.
SLOW_FIXTURES = {"office_session", "taught_loops", "detection_loops", "small_project", "int8_encoder", "int8_cache_dir"}


# ---- two workers (pytest-xdist, ``-n 2`` in pyproject): each group of tests runs on one worker --------

# Every test on the taught loops project (or a copy of it) is one group, so that the session
# fixture recording and training it is built once; every other file is a group of its own, so that
# its module fixtures (a project, a studio) are built once too.
SHARED_PROJECTS = {"taught_loops", "detection_loops"}


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Tests that drive Chromium are ``browser``; tests on the recorded-and-trained fixtures are
    ``slow``; each test's ``xdist_group`` is its shared project's or else its file's."""
    for item in items:
        names = set(getattr(item, "fixturenames", ()))
        if "chromium" in names:
            item.add_marker(pytest.mark.browser)
        if names & SLOW_FIXTURES:
            item.add_marker(pytest.mark.slow)
        group = "taught_loops" if names & SHARED_PROJECTS else item.nodeid.split("::")[0]
        item.add_marker(pytest.mark.xdist_group(group))


# ---- what the page showed when a browser test failed --------------------------------------------


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo[None]):  # type: ignore[no-untyped-def]
    """A failed studio test saves a screenshot of its page and reports what the page showed: the
    tabs, any open dialog, the connection state and the start of the page's text."""
    outcome = yield
    report = outcome.get_result()
    ui = getattr(item, "funcargs", {}).get("ui")
    if report.when != "call" or not report.failed or ui is None:
        return
    try:
        from studio_page import ARTIFACTS

        ARTIFACTS.mkdir(parents=True, exist_ok=True)
        shot = ARTIFACTS / f"FAILED-{item.name}.png"
        ui.page.screenshot(path=str(shot), timeout=10_000)
        seen = ui.page.evaluate(
            """() => ({
                tabs: [...document.querySelectorAll('[role=tab]')].map(t => t.textContent),
                dialogs: [...document.querySelectorAll('[role=dialog]')].map(d => d.innerText.slice(0, 200)),
                text: document.body.innerText.slice(0, 1500),
            })"""
        )
        report.sections.append(("the page when it failed", f"screenshot: {shot}\n{seen}"))
    except Exception as exc:  # the page itself may be gone: say so
        report.sections.append(("the page when it failed", f"could not be read: {exc!r}"))
