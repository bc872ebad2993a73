"""Helpers for the real-browser studio tests: start a studio on a free loopback port, open it in
a page, and act through the page as a person would (hold buttons, press keys, fill fields)."""

from __future__ import annotations

import contextlib
import math
import os
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
from playwright.sync_api import Error as PlaywrightError

from tng_studio.studio import Studio, StudioConfig
from tng_studio.studio.browser import PageControls

ARTIFACTS = Path(__file__).resolve().parents[1] / "artifacts" / "studio"
VIEWPORT = {"width": 1200, "height": 850}
ACTION_TIMEOUT_MS = 120_000
# viser runs a page's websocket in a Worker. This keeps the one that reports "connected", so a test
# can post it the retry that viser's reconnect timer posts (StudioPage.retry_socket).
SOCKET_WORKER_JS = """
(() => {
  const Native = window.Worker;
  window.Worker = class extends Native {
    constructor(...args) {
      super(...args);
      this.addEventListener("message", (e) => {
        if (e.data && e.data.type === "connected") window.__tngSocketWorker = this;
      });
    }
  };
})();
"""


def start_studio(root: Path) -> Studio:
    return Studio.start(StudioConfig(root=root, host="127.0.0.1", port=0))


@contextlib.contextmanager
def running_studio(root: Path) -> Iterator[Studio]:
    """A studio on ``root`` (created if empty), on a free loopback port, closed on exit."""
    studio = start_studio(root)
    try:
        yield studio
    finally:
        studio.close()


@contextlib.contextmanager
def open_page(browser, studio: Studio, tab: str | None = None, viewport: dict[str, int] | None = None) -> Iterator[StudioPage]:  # type: ignore[no-untyped-def]
    """A fresh page (own browser context) on ``studio``, showing ``tab``; closed on exit."""
    page = StudioPage.open(browser, studio, viewport)
    try:
        if tab:
            page.tab(tab)
        yield page
    finally:
        page.close()


# Every cap on waiting is stretched by this factor: a cap only delays a failure, never a success, and
# on a busy machine (two cores shared with other work) the page and the simulator lag several-fold.
# No test here measures speed; the benchmarks do.
PATIENCE = 4.0


def wait_for(predicate: Callable[[], bool], timeout: float, what: str, every: float = 0.02) -> float:
    """Poll until ``predicate()``; returns the seconds waited or fails naming ``what`` once
    ``timeout`` × :data:`PATIENCE` seconds have passed."""
    start = time.monotonic()
    cap = timeout * PATIENCE
    while not predicate():
        if time.monotonic() - start > cap:
            raise AssertionError(f"timed out after {cap:.0f} s waiting for {what}")
        time.sleep(every)
    return time.monotonic() - start


class StudioPage(PageControls):
    """One browser page on the studio."""

    def __init__(self, page, studio: Studio, client_id: int | None = None) -> None:  # type: ignore[no-untyped-def]
        self.page, self.studio, self.client_id = page, studio, client_id

    @classmethod
    def open(cls, browser, studio: Studio, viewport: dict[str, int] | None = None) -> StudioPage:  # type: ignore[no-untyped-def]
        context = browser.new_context(viewport=viewport or VIEWPORT)
        # Actions wait for their element to be ready; on a busy machine the page can lag by tens of
        # seconds, so the cap is wide (a cap on waiting for a state, never a pause).
        context.set_default_timeout(ACTION_TIMEOUT_MS)
        context.add_init_script(SOCKET_WORKER_JS)
        page = context.new_page()
        before = set(studio.server.get_clients())
        page.goto(studio.url)
        page.get_by_role("button", name="Forward i").wait_for()
        wait_for(lambda: bool(set(studio.server.get_clients()) - before), 10, "the page to connect")
        client_id = max(set(studio.server.get_clients()) - before)
        # The software-WebGL notice (top left) is closed if it shows; it covers none of the controls.
        notice = page.get_by_text("Software WebGL rendering detected")
        if notice.count():
            close = page.locator("button.mantine-Notification-closeButton").first
            if close.count():
                # A page busy rendering (software WebGL) may not take the click; the notice covers nothing.
                with contextlib.suppress(Exception):
                    close.click()
        return cls(page, studio, client_id)

    def close(self) -> None:
        self.page.context.close()

    def retry_socket(self) -> None:
        """Post viser's retry to the page's websocket worker, as its reconnect timer does every second
        while the page is disconnected: the worker closes its socket and opens another. Posted to a
        connected page (as a retry queued just before a socket opened reaches it), the new socket is
        one viser never registers: the page's state stays "connected", so it never sends the camera
        message viser registers a client on."""
        self.page.evaluate(
            """() => {
                const worker = window.__tngSocketWorker;
                if (!worker) throw new Error("no viser websocket worker has reported 'connected' on this page");
                worker.postMessage({type: "retry"});
            }"""
        )

    def tab(self, name: str) -> None:
        self.page.get_by_role("tab", name=name, exact=True).click()

    def hold(self, name: str, seconds: float) -> float:
        """Hold the mouse on a button for ``seconds``; returns time.monotonic() right after release.
        The button is scrolled into view first, as a person scrolls the sidebar to reach it."""
        button, boxes = self.button(name), []

        def shown() -> bool:  # a page that reconnects rebuilds its controls: for seconds on a busy machine
            button.wait_for(state="visible")
            try:
                button.scroll_into_view_if_needed()
                boxes.append(button.bounding_box())
            except PlaywrightError as e:  # the button found was replaced while it was scrolled to
                if "not attached" not in str(e):
                    raise
                return False
            return boxes[-1] is not None

        wait_for(shown, 30, f"button {name!r} to be shown")
        box = boxes[-1]
        assert box is not None
        self.page.mouse.move(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
        self.page.mouse.down()
        time.sleep(seconds)
        self.page.mouse.up()
        return time.monotonic()

    def press(self, name: str) -> None:
        """A person's click on the button ``name`` where it is now, as soon as it is there: scrolled
        to by the page itself, then a mouse click at its centre. Playwright's ``click`` (and its
        ``scroll_into_view_if_needed``) first wait for two animation frames with the button still,
        which a page starved of CPU (software WebGL) can withhold for a minute while the studio goes on."""
        button = self.button(name)
        button.evaluate("el => el.scrollIntoView({block: 'center'})")
        box = button.bounding_box()
        assert box is not None, f"button {name!r} is not shown"
        self.page.mouse.click(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)

    def press_until(self, name: str, done: Callable[[], bool], what: str, timeout: float = 60.0, settle: float = 5.0) -> int:
        """:meth:`press` ``name`` whenever the page shows it enabled, until ``done()``; each press is
        given ``settle`` × PATIENCE s to take effect before the next, and all of them ``timeout`` ×
        PATIENCE s. Returns the number of presses (0: ``done`` held before the page offered the
        button). For buttons that stop something the studio is doing: it may end by itself
        meanwhile, so the caller's ``done`` says what counts."""
        button, presses = self.button(name), [0]

        def pressed() -> bool:
            if done():
                return True
            if not button.is_enabled():  # the page has not yet shown what the button acts on
                return False
            self.press(name)
            presses[0] += 1
            with contextlib.suppress(AssertionError):
                wait_for(done, settle, what)
            return done()

        wait_for(pressed, timeout, f"{what} (pressing {name!r})")
        return presses[0]

    def tick(self, label: str, checked: bool = True, timeout: float = 10.0) -> None:
        """Click the checkbox ``label`` until the page shows it ``checked``. A click on it can be
        lost: seen in a CI run and in one of three reruns, right after its folder was opened."""
        box = self.page.get_by_role("checkbox", name=label, exact=True)
        start = time.monotonic()
        while box.is_checked() != checked:
            if time.monotonic() - start > timeout:
                raise AssertionError(f"checkbox {label!r} is still {'un' if checked else ''}checked after {timeout} s of clicking")
            self.page.get_by_text(label, exact=True).click()
            with contextlib.suppress(AssertionError):
                wait_for(lambda: box.is_checked() == checked, 1.0, f"checkbox {label!r}")

    def click_until(self, name: str, done: Callable[[], bool], what: str, tries: int = 3, wait: float = 10.0) -> None:
        """Click ``name`` until ``done()``, at most ``tries`` times, waiting ``wait`` × PATIENCE s after
        each. For buttons whose second click does nothing the first has not: a click can be lost when
        the page re-renders the button's folder between mouse-down and mouse-up (seen in CI just after
        the folder's HTML changed)."""
        for _ in range(tries):
            self.click(name)
            with contextlib.suppress(AssertionError):
                wait_for(done, wait, what, every=0.1)
                return
        raise AssertionError(f"{what}: not seen after {tries} clicks on {name!r}")

    def notification(self, contains: str, timeout: float = 10.0) -> str:
        loc = self.page.locator(".mantine-Notification-root", has_text=contains).first
        loc.wait_for(timeout=timeout * PATIENCE * 1000)
        return str(loc.inner_text())

    def nav(self, attr: str) -> str:
        """One of the Navigate readout's data attributes (state, states, pa, human, total, taken)."""
        return self.page.locator("#tng-nav").get_attribute(f"data-{attr}") or ""

    def shown(self, selector: str) -> float:
        """The share of the first element matching ``selector`` that a person sees: inside the window and
        every box that clips it (the controls' scrolled area). Found and measured in one step in the
        page: the readout is redrawn several times a second, and a handle taken before would be stale."""
        return float(
            self.page.evaluate(
                """sel => {
                    const el = document.querySelector(sel);
                    if (!el) return 0;
                    const r = el.getBoundingClientRect();
                    if (r.width * r.height <= 0) return 0;
                    let [top, bottom] = [Math.max(r.top, 0), Math.min(r.bottom, innerHeight)];
                    let [left, right] = [Math.max(r.left, 0), Math.min(r.right, innerWidth)];
                    for (let a = el.parentElement; a; a = a.parentElement) {
                        const s = getComputedStyle(a);
                        if (s.overflowX === 'visible' && s.overflowY === 'visible') continue;
                        const q = a.getBoundingClientRect();
                        [top, bottom] = [Math.max(top, q.top), Math.min(bottom, q.bottom)];
                        [left, right] = [Math.max(left, q.left), Math.min(right, q.right)];
                    }
                    return Math.max(0, bottom - top) * Math.max(0, right - left) / (r.width * r.height);
                }""",
                selector,
            )
        )

    def status(self) -> dict[str, str]:
        el = self.page.locator("#tng-status")
        return {k: el.get_attribute(f"data-{k}") or "" for k in ("holder", "driver", "frames", "x", "y")}

    def camera_pixels(self) -> np.ndarray:
        """The camera image as the page shows it (a screenshot of the element), as an RGB array."""
        import cv2

        png = self.camera().screenshot()
        data = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
        return np.asarray(data[:, :, ::-1])

    def camera(self):  # type: ignore[no-untyped-def]
        return self.page.locator("xpath=//*[normalize-space(text())='Robot camera']/following::img[1]")

    def camera_fps(self, seconds: float = 3.0) -> float:
        """Distinct camera images the page received per second (counted in the page)."""
        n = self.camera().evaluate(
            """(img, ms) => new Promise(done => {
                let n = 0; const seen = new Set();
                const obs = new MutationObserver(() => { if (!seen.has(img.src)) { seen.add(img.src); n++; } });
                obs.observe(img, {attributes: true, attributeFilter: ["src"]});
                setTimeout(() => { obs.disconnect(); done(n); }, ms);
            })""",
            seconds * 1000,
        )
        return float(n) / seconds

    def click_floor(self, x: float, y: float, z: float = 0.0) -> None:
        """Click the 3D view at (x, y, z) metres (z = 0: the floor), as a person clicks a spot on the
        map: the view is first turned to look at that spot (server-side, as the studio does on
        connect), and the click lands on the middle of the 3D canvas, where the camera looks."""
        client = self.studio.server.get_clients()[self.client_id]
        if math.dist(client.camera.look_at, (x, y, z)) > 0.05:  # (else the browser reported it already looks there)
            reported: list[tuple[float, ...]] = []  # what the browser says its camera looks at
            client.camera.on_update(lambda cam: reported.append(tuple(float(c) for c in cam.look_at)))
            client.camera.position = (x, y - 8.0, z + 14.0)
            client.camera.look_at = (x, y, z)
            wait_for(lambda: any(math.dist(r, (x, y, z)) < 0.05 for r in reported), 10, "the browser's 3D view to look at the spot")
        canvas = max(self.page.locator("canvas").all(), key=lambda c: (lambda b: b["width"] * b["height"] if b else 0)(c.bounding_box()))
        box = canvas.bounding_box()
        assert box is not None, "the 3D view is not visible"
        self.page.mouse.click(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)

    def screenshot(self, name: str) -> Path:
        ARTIFACTS.mkdir(parents=True, exist_ok=True)
        path = ARTIFACTS / f"{name}.png"
        self.page.screenshot(path=str(path))
        return path

    def tour(self, name: str) -> Path:
        """A screenshot of a step of the README's tour: to ``artifacts/studio/`` as any other, and,
        when ``$TNG_TOUR_DIR`` names a folder (``docs/tour/newcomer`` remakes the README's), there too,
        reduced to 256 colours."""
        path = self.screenshot(name)
        out = os.environ.get("TNG_TOUR_DIR")
        if out:
            from PIL import Image

            Path(out).mkdir(parents=True, exist_ok=True)
            Image.open(path).convert("RGB").quantize(256).save(Path(out) / path.name, optimize=True)
        return path
