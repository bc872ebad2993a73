"""The README's studio tour pictures, reproducible: each tab at 1280 × 800, in a real browser.

    .venv/bin/python docs/tour/make_tour.py --out docs/tour

It builds a small office project in a temporary folder (the expert drives four trajectories — T1,
T2, T5 and *Newcomer* along route T4 — one pass each, with a goal on T1; edges both ways where two
of them meet, each with a recorded frame as its snapshot, and one edge still without a snapshot),
starts a studio on it in this process (127.0.0.1, a free port), opens it in headless Debian
Chromium through Playwright and takes a picture of each tab: Teach while a pass is recorded (the
Record controls in view; the pass is discarded after), Graph, the graph map, Train, Navigate (the
goal gallery) and Evaluate. PNGs reduced to 256 colours.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import tempfile
import time
from pathlib import Path

from PIL import Image

from sim.expert import Expert
from sim.sim import Sim
from sim.world import load_world
from tng_studio.store import ProjectStore
from tng_studio.studio import Studio, StudioConfig
from tng_studio.studio.browser import CHROMIUM, CHROMIUM_ARGS, PageControls

VIEWPORT = {"width": 1280, "height": 800}
TRAJECTORIES = (("T1", "T1"), ("T2", "T2"), ("T5", "T5"), ("Newcomer", "T4"))  # (name, the route the expert drives)
STEPS = 450  # control steps (10 Hz) of each pass: about 29 m at the expert's speed (T1, T2 and Newcomer meet at the crossing)
MEET_M = 1.2  # two trajectories meet where their recorded positions come this close (metres)


def build_project(root: Path) -> None:
    office = load_world("office")
    from tng_studio.teach import TeachingService

    with ProjectStore.create(root, "office") as store, Sim(office) as sim:
        service = TeachingService(store, sim)
        for name, route in TRAJECTORIES:
            service.last_observation = sim.reset(1, route)
            expert = Expert(office.route(route))
            expert.reset(sim.pose)
            service.start_pass(name, driver="expert", route=route)
            for k in range(STEPS):
                service.step(expert.act(sim.pose, sim.dt), driver="expert")
                if name == "T1" and k == STEPS - 20:
                    service.mark_goal(label="by the kitchen door")
            service.stop_pass()
        frames = {t.name: store.frames(store.passes(t.id)[0].id) for t in store.trajectories()}
        names = list(frames)
        for a in names:
            for b in names:
                if a == b:
                    continue
                near = [
                    (math.dist((f.gt_x, f.gt_y), (g.gt_x, g.gt_y)), f)  # type: ignore[arg-type]
                    for f in frames[a][::2]
                    for g in frames[b][::2]
                    if f.gt_x is not None and g.gt_x is not None
                ]
                d, f = min(near, key=lambda x: x[0])
                if d < MEET_M:
                    store.add_snapshot("intersection", a, frames=[f], edge_to=b)
        store.add_edge("T5", "T2")  # an edge still to be marked: drawn dashed, and the warnings say so


class Tour(PageControls):
    def __init__(self, page, out: Path) -> None:  # type: ignore[no-untyped-def]
        self.page, self.out = page, out

    def shot(self, name: str) -> None:
        for close in self.page.locator("button.mantine-Notification-closeButton").all():  # notifications of earlier steps
            with contextlib.suppress(Exception):
                close.click(timeout=2_000)
        time.sleep(1.0)  # let the page draw what it was sent (pictures only: nothing is measured)
        path = self.out / f"{name}.png"
        self.page.screenshot(path=str(path), timeout=180_000)
        Image.open(path).convert("RGB").quantize(256).save(path, optimize=True)
        print(f"{path}: {path.stat().st_size // 1000} kB")

    def tab(self, name: str) -> None:
        self.page.get_by_role("tab", name=name, exact=True).click()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parent)
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    from playwright.sync_api import sync_playwright

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "tour"
        build_project(root)
        studio = Studio.start(StudioConfig(root=root, host="127.0.0.1", port=0))
        try:
            with sync_playwright() as p:
                browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
                try:
                    take_pictures(browser.new_page(viewport=VIEWPORT), studio.url, args.out)
                finally:
                    browser.close()
        finally:
            studio.close()


def take_pictures(page, url: str, out: Path) -> None:  # type: ignore[no-untyped-def]
    page.set_default_timeout(120_000)
    page.goto(url)
    tour = Tour(page, out)
    tour.button("Forward i").wait_for()
    with contextlib.suppress(Exception):  # the software-WebGL notice, top left
        page.locator("button.mantine-Notification-closeButton").first.click(timeout=5_000)

    tour.choose("Trajectory", "T5")  # another pass of T5, discarded after the picture
    tour.click("Start pass")
    page.mouse.click(700, 700)  # the 3D view has focus: keys drive
    for _ in range(25):
        page.keyboard.press("i")
        time.sleep(0.08)
    page.keyboard.press("k")
    tour.button("Mark intersection").scroll_into_view_if_needed()
    tour.shot("teach")
    tour.click("Discard pass…")
    tour.click("Discard")

    tour.tab("Graph")
    tour.shot("graph")
    tour.click("Open the graph map")
    page.locator("#tng-graph-map-svg g.vertex[data-name='T5'] circle").click()
    tour.shot("graph-map")
    tour.click("Close the map")

    tour.tab("Train")
    tour.shot("train")
    tour.tab("Navigate")
    page.locator("#tng-gallery").scroll_into_view_if_needed()
    tour.shot("navigate")
    tour.tab("Evaluate")
    tour.shot("evaluate")


if __name__ == "__main__":
    main()
