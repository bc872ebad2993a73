"""The README's walkthrough, reproducible: a new user's session in the studio, in a real browser.

    .venv/bin/python docs/walkthrough/walkthrough.py --out docs/walkthrough

It starts a studio in this process on 127.0.0.1 and a free port, with a fresh project (office
world) in a temporary folder, opens it in headless Debian Chromium through Playwright, and then
does what the README tells a person to do — every action goes through the page:

1. teach three short open trajectories through the office's central four-way crossing (three
   passes of the first, two of the others): *Northbound* (up the central north–south corridor), *Eastbound* and *Westbound* (along
   the central east–west corridor, one lane each), holding the drive keys ``i j l u o k``;
2. while driving, mark the intersections where they cross (Teach → "Intersection toward" +
   "Turn onto it" + "Mark intersection") and a goal on Westbound ("Mark goal");
3. Train tab: a regression controller per trajectory, the trajectory classifier and the
   intersection recognisers ("Train this model"), waiting for each job to reach 100 %;
4. Graph tab: the graph with its edges;
5. Navigate tab: put the robot back at the start of Northbound, click the goal image and watch
   until the navigator says it arrived (or why not).

**The person's hands are Playwright** (held keys, clicks, typed fields, chosen options). **Their
eyes are approximated**: a scripted operator chooses which key to hold next from the robot's pose,
read from the in-process studio (``studio.loop.state.pose``), as a person would by looking at the
camera and the 3D view. Nothing else is read from or done to the studio in Python: no teaching,
training or navigation API is called. Ground truth is read once more at the end, only to report
how far from the goal frame's place the robot stopped.

Screenshots (PNG, 1200×850 viewport, reduced to 256 colours) and ``run.json`` (stage timings and
outcome) are written to ``--out``.
"""

from __future__ import annotations

import argparse
import contextlib
import itertools
import json
import math
import re
import shutil
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from PIL import Image

from tng_studio.studio import Studio, StudioConfig
from tng_studio.studio.browser import CHROMIUM, CHROMIUM_ARGS, PageControls

VIEWPORT = {"width": 1200, "height": 850}
CANVAS_SPOT = (560, 760)  # a click here (right of the camera window) focuses the 3D view (drive keys are ignored while a field has focus)

# The office's central corridors (sim/worlds/office.json): north–south around x = 22 m, east–west
# around y = 17 m, each 3 m wide, crossing at (22, 17). Keep-right lanes.
NORTH_X = 22.4  # Northbound's lane (the route T2 starts here, at (22.35, 10) heading north)
EAST_Y = 16.5  # Eastbound's lane
WEST_Y = 17.5  # Westbound's lane
NORTHBOUND = [(NORTH_X, 10.0), (NORTH_X, 26.0)]  # 16 m
EASTBOUND = [(13.0, EAST_Y), (31.0, EAST_Y)]  # 18 m
WESTBOUND = [(31.0, WEST_Y), (13.0, WEST_Y)]  # 18 m
GOAL_X = 16.5  # the goal is marked on Westbound here (5.9 m past the crossing)

Point = tuple[float, float]


def wrap(a: float) -> float:
    return math.remainder(a, 2 * math.pi)


class Person(PageControls):
    """One operator at one browser page: hands (Playwright) and approximate eyes (the pose)."""

    def __init__(self, page: Any, studio: Studio, out: Path) -> None:
        self.page, self.studio, self.out = page, studio, out
        self.held: str | None = None
        self.shots: list[str] = []

    # ---- eyes ----------------------------------------------------------------------------

    def pose(self) -> tuple[float, float, float]:
        p = self.studio.loop.state.pose
        return p.x, p.y, p.theta

    # ---- hands: the page -----------------------------------------------------------------

    def tab(self, name: str) -> None:
        self.page.get_by_role("tab", name=name, exact=True).click()

    def open_folder(self, title: str) -> None:
        self.page.get_by_text(title, exact=True).first.click()

    def focus_view(self) -> None:
        self.page.mouse.click(*CANVAS_SPOT)

    def notification(self, contains: str, act: Callable[[], None], timeout: float = 15.0) -> str:
        """Do ``act`` and return the text of the new notification containing ``contains``."""
        loc = self.page.locator(".mantine-Notification-root", has_text=contains)
        before = loc.count()
        act()
        deadline = time.monotonic() + timeout
        while loc.count() <= before:
            if time.monotonic() > deadline:
                raise TimeoutError(f"no notification {contains!r} within {timeout} s")
            time.sleep(0.05)
        return " ".join(str(loc.last.inner_text()).split())

    def close_notifications(self) -> None:
        for b in self.page.locator("button.mantine-Notification-closeButton").all():
            with contextlib.suppress(Exception):
                b.click(timeout=20_000)

    def shot(self, name: str, what: str, show: str | None = "#tng-status") -> None:
        """A screenshot of the page, with ``show`` (default: the live status above the tabs) scrolled into view."""
        if show:
            with contextlib.suppress(Exception):
                self.page.locator(show).first.evaluate("el => el.scrollIntoView({block: 'start'})", timeout=30_000)
            time.sleep(0.5)
        path = self.out / f"{name}.png"
        self.page.screenshot(path=str(path), timeout=180_000)
        Image.open(path).convert("RGB").quantize(256).save(path, optimize=True)  # a third of the bytes
        self.shots.append(f"{name}.png")
        print(f"  screenshot {name}.png: {what}", flush=True)

    # ---- hands: the keys -----------------------------------------------------------------

    def hold(self, key: str | None) -> None:
        """Keep ``key`` held (a repeated key-down, as the OS repeats a held key); None releases it."""
        if key != self.held and self.held is not None:
            self.page.keyboard.up(self.held)
        self.held = key
        if key is not None:
            self.page.keyboard.down(key)

    def stop(self) -> None:
        self.hold(None)
        self.page.keyboard.press("k")
        deadline = time.monotonic() + 3
        while abs(self.studio.loop.state.command.v) > 0.01 and time.monotonic() < deadline:
            time.sleep(0.05)

    def turn_to(self, heading: float, tolerance_deg: float = 6.0) -> None:
        """Turn in place (keys j / l) until facing ``heading`` (radians)."""
        self.focus_view()
        while True:
            err = wrap(heading - self.pose()[2])
            if abs(err) < math.radians(tolerance_deg):
                break
            self.hold("j" if err > 0 else "l")
            time.sleep(0.1)
        self.stop()

    def drive(self, path: Sequence[Point], actions: Sequence[tuple[float, Callable[[], None]]] = (), lookahead: float = 1.2) -> None:
        """Follow ``path`` (a polyline, metres) by holding i / u / o / j / l, chosen every 0.1 s
        from where the robot is and where it heads. ``actions`` are (metres along the path, a page
        action) done once when that far along (e.g. a mark), after which the keys go on."""
        segs = [(a, b, math.dist(a, b)) for a, b in itertools.pairwise(path)]
        total = sum(s[2] for s in segs)
        todo = sorted(actions, key=lambda a: a[0])
        self.focus_view()
        while True:
            x, y, th = self.pose()
            along, best, base = 0.0, 1e9, 0.0
            for a, b, n in segs:  # where on the path the robot is
                t = max(0.0, min(1.0, ((x - a[0]) * (b[0] - a[0]) + (y - a[1]) * (b[1] - a[1])) / (n * n)))
                d = math.dist((x, y), (a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])))
                if d < best:
                    best, along = d, base + t * n
                base += n
            if along >= total - 0.15:
                break
            if todo and along >= todo[0][0]:
                self.hold(None)  # the robot rolls on for the key watchdog's 0.6 s meanwhile
                todo.pop(0)[1]()
                self.focus_view()
                continue
            want = min(along + lookahead, total)
            base = 0.0
            for a, b, n in segs:  # the point to steer at, `lookahead` ahead on the path
                if want <= base + n or (a, b, n) == segs[-1]:
                    t = (want - base) / n
                    tx, ty = a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])
                    break
                base += n
            err = wrap(math.atan2(ty - y, tx - x) - th)
            if abs(err) > math.radians(40):
                key = "j" if err > 0 else "l"
            elif abs(err) > math.radians(8):
                key = "u" if err > 0 else "o"
            else:
                key = "i"
            t = time.monotonic()
            self.hold(key)  # a key-down takes 0.05 s on an idle machine, 0.5 s when the browser is starved
            time.sleep(max(0.0, 0.1 - (time.monotonic() - t)))
        self.stop()

    def go_to(self, xy: Point) -> None:
        """Unrecorded driving: face ``xy``, drive there."""
        x, y, _ = self.pose()
        self.turn_to(math.atan2(xy[1] - y, xy[0] - x), 10)
        self.drive([(x, y), xy])

    # ---- composite page actions -------------------------------------------------------------

    def put_robot(self, start: str) -> None:
        self.choose("Start pose", start)
        self.click("Put the robot there")
        time.sleep(0.5)

    def start_pass(self, trajectory: str, new: bool) -> None:
        if new:
            self.choose("Trajectory", "(new trajectory)")
            self.fill("New trajectory name", trajectory)
        else:
            self.choose("Trajectory", trajectory)
        self.notification("Recording", lambda: self.click("Start pass"))

    def stop_pass(self) -> str:
        return self.notification("Pass saved", lambda: self.click("Stop pass"))

    def mark(self, toward: str, turn: str, shot: str | None = None) -> Callable[[], None]:
        def act() -> None:
            self.choose("Intersection toward", toward)
            self.choose("Turn onto it", turn)
            text = self.notification("Intersection marked", lambda: self.click("Mark intersection"))
            print(f"    {text}", flush=True)
            if shot:
                self.shot(shot, f"an intersection marked toward {toward}")

        return act

    def mark_goal(self, label: str) -> Callable[[], None]:
        def act() -> None:
            self.fill("Goal label", label)
            print(f"    {self.notification('Goal marked', lambda: self.click('Mark goal'))}", flush=True)

        return act


def along(path: Sequence[Point], xy: Point) -> float:
    """Metres along a straight two-point path to the point nearest ``xy``."""
    (ax, ay), (bx, by) = path[0], path[-1]
    n = math.dist(path[0], path[-1])
    return ((xy[0] - ax) * (bx - ax) + (xy[1] - ay) * (by - ay)) / n


def run(out: Path, keep: Path | None = None) -> dict[str, Any]:
    from playwright.sync_api import sync_playwright

    out.mkdir(parents=True, exist_ok=True)
    for old in out.glob("*.png"):
        old.unlink()
    tmp = Path(tempfile.mkdtemp(prefix="tng-walkthrough-"))
    stages: dict[str, float] = {}
    result: dict[str, Any] = {"stages_s": stages}
    t_stage = time.monotonic()

    def stage(name: str) -> None:
        nonlocal t_stage
        now = time.monotonic()
        stages[name] = round(now - t_stage, 1)
        print(f"[{name}: {stages[name]:.1f} s]", flush=True)
        t_stage = now

    studio = Studio.start(StudioConfig(root=tmp / "walkthrough", world="office", host="127.0.0.1", port=0))
    try:
        with sync_playwright() as p:
            # A fresh profile (--user-data-dir) in the temporary folder.
            browser = p.chromium.launch_persistent_context(
                str(tmp / "profile"),
                executable_path=CHROMIUM,
                args=CHROMIUM_ARGS,
                viewport=VIEWPORT,  # type: ignore[arg-type]
            )
            page = browser.pages[0] if browser.pages else browser.new_page()
            page.set_default_timeout(180_000)  # a starved browser (2 shared cores) can take many seconds per action
            page.goto(studio.url)
            page.get_by_role("button", name="Forward i").wait_for(timeout=60_000)
            me = Person(page, studio, out)
            notice = page.get_by_text("Software WebGL rendering detected")  # covers the top left of the 3D view
            with contextlib.suppress(Exception):
                notice.wait_for(timeout=10_000)
            me.close_notifications()
            stage("launch")
            me.shot("01-launch", "the studio just opened on an empty project")

            # ---- teach ------------------------------------------------------------------------
            print("teach: Northbound pass 1", flush=True)
            me.open_folder("Robot")
            me.put_robot("route T2")  # the start of T2 is the south end of the central north-south corridor
            me.start_pass("Northbound", new=True)
            me.drive(NORTHBOUND, [(7.0, lambda: me.shot("02-recording", "recording Northbound, frame and metre counters"))])
            print(f"  {me.stop_pass()}", flush=True)

            print("teach: to Eastbound's start (not recorded)", flush=True)
            me.put_robot("crossing")
            me.go_to((13.0, EAST_Y))
            me.turn_to(0.0)
            me.shot("03-driving", "driven by keys to the start of Eastbound, not recording")
            print("teach: Eastbound pass 1", flush=True)
            me.start_pass("Eastbound", new=True)
            me.drive(EASTBOUND, [(along(EASTBOUND, (NORTH_X, EAST_Y)), me.mark("Northbound", "left (90°)", "04-mark-intersection"))])
            print(f"  {me.stop_pass()}", flush=True)

            print("teach: turn round, Westbound pass 1", flush=True)
            me.go_to((31.0, WEST_Y))
            me.turn_to(math.pi)
            me.start_pass("Westbound", new=True)
            me.drive(
                WESTBOUND,
                [
                    (along(WESTBOUND, (NORTH_X, WEST_Y)), me.mark("Northbound", "right (90°)")),
                    (along(WESTBOUND, (GOAL_X, WEST_Y)), me.mark_goal("west corridor")),
                ],
            )
            print(f"  {me.stop_pass()}", flush=True)

            northbound_marks = [
                (along(NORTHBOUND, (NORTH_X, EAST_Y)), me.mark("Eastbound", "right (90°)")),
                (along(NORTHBOUND, (NORTH_X, WEST_Y)), me.mark("Westbound", "left (90°)")),
            ]
            # Northbound's first pass could not be marked (the others did not exist yet) and each
            # trajectory's last pass is held out, so Northbound is driven three times: the
            # recognisers calibrate on a marked pass that is not held out.
            for k in (2, 3):
                print(f"teach: Northbound pass {k}", flush=True)
                me.put_robot("route T2")
                me.start_pass("Northbound", new=False)
                me.drive(NORTHBOUND, northbound_marks)
                print(f"  {me.stop_pass()}", flush=True)
            print("teach: Eastbound pass 2", flush=True)
            me.put_robot("crossing")
            me.go_to((13.0, EAST_Y))
            me.turn_to(0.0)
            me.start_pass("Eastbound", new=False)
            me.drive(EASTBOUND, [(along(EASTBOUND, (NORTH_X, EAST_Y)), me.mark("Northbound", "left (90°)"))])
            print(f"  {me.stop_pass()}", flush=True)
            print("teach: Westbound pass 2", flush=True)
            me.go_to((31.0, WEST_Y))
            me.turn_to(math.pi)
            me.start_pass("Westbound", new=False)
            me.drive(WESTBOUND, [(along(WESTBOUND, (NORTH_X, WEST_Y)), me.mark("Northbound", "right (90°)"))])
            print(f"  {me.stop_pass()}", flush=True)
            me.shot("05-taught", "three trajectories (3, 2 and 2 passes), their paths in 3D", show="#tng-counts")
            stage("teach")

            # ---- graph ----------------------------------------------------------------------------
            me.tab("Graph")
            page.locator("#tng-graph-svg path.edge").nth(3).wait_for(timeout=20_000)
            page.locator("#tng-edge-info img").first.wait_for(timeout=10_000)
            me.shot("06-graph", "the graph: three vertices, four edges with snapshots", show="#tng-graph-svg")

            # ---- train ----------------------------------------------------------------------------
            me.tab("Train")
            jobs = [("regression", t) for t in ("Northbound", "Eastbound", "Westbound")] + [("classifier", ""), ("recogniser", "")]
            for kind, trajectory in jobs:
                me.choose("Model kind", kind)
                if trajectory:
                    me.choose("Trajectory to train", trajectory)
                print(f"  {me.notification('queued', lambda: me.click('Train this model'))}", flush=True)
            rows = page.locator("#tng-jobs tr[data-job]")
            rows.nth(len(jobs) - 1).wait_for(timeout=20_000)
            plotted = False
            while True:
                status = [rows.nth(k).get_attribute("data-status") for k in range(rows.count())]
                if not plotted and "running" in status:
                    running = rows.nth(status.index("running"))
                    if int(running.get_attribute("data-progress") or 0) >= 40:
                        job = running.get_attribute("data-job")  # pick it under "Job" to see its loss plot
                        page.get_by_role("combobox", name="Job", exact=True).click()
                        page.get_by_role("option", name=re.compile(rf"^job {job}:")).click()
                        time.sleep(3.0)
                        me.shot("07-training", "a job running: its progress bar and live loss plot", show="#tng-job")
                        plotted = True
                if all(s in ("done", "failed", "cancelled") for s in status):
                    break
                time.sleep(1.0)
            result["jobs"] = [" ".join(rows.nth(k).inner_text().split()) for k in range(rows.count())]
            failed = [k for k, s in enumerate(status) if s != "done"]
            me.shot("08-trained", "every job done at 100 %, the models with their held-out metrics", show="#tng-models")
            stage("train")
            if failed:
                result["outcome"] = f"training failed: {page.locator('#tng-job-error').all_inner_texts()}"
                return result

            # ---- navigate --------------------------------------------------------------------------
            me.tab("Teach")
            me.put_robot("route T2")  # back at the start of Northbound
            me.tab("Navigate")
            goal = page.locator("#tng-gallery button.tng-goal[data-goal^='goal:']").first
            goal.wait_for(timeout=20_000)
            me.shot("09-goal-gallery", "the goal gallery: the marked goal and a strip of frames per trajectory", show="#tng-gallery")
            t_nav = time.monotonic()
            goal.click()
            nav = page.locator("#tng-nav")
            seen: list[str] = []
            shots = {"follow": "10-navigating", "turn": "11-turning"}
            while time.monotonic() - t_nav < 240:
                state = nav.get_attribute("data-state") or ""
                if state and (not seen or seen[-1] != state):
                    seen.append(state)
                    print(f"  [{time.monotonic() - t_nav:5.1f} s] {state}: {' '.join(page.locator('#tng-nav-say').all_inner_texts())}")
                if state in shots and page.locator("#tng-nav-graph g.vertex.active").count():
                    me.shot(shots.pop(state), f"navigating: {state}, the active vertex highlighted", show="#tng-nav")
                if state in ("arrived", "stopped"):
                    break
                if not state or state == "idle":
                    refused = page.locator(".mantine-Notification-root", has_text="goal refused")
                    if refused.count():
                        result["outcome"] = "refused: " + " ".join(refused.first.inner_text().split())
                        break
                time.sleep(0.25)
            else:
                me.click("Stop navigating")
                result["outcome"] = "not arrived within 240 s: stopped"
            time.sleep(1.0)
            me.shot(
                "12-arrived" if nav.get_attribute("data-state") == "arrived" else "12-ended", "where the navigation ended", show="#tng-nav"
            )
            stage("navigate")
            x, y, _ = me.pose()
            result.update(
                states=seen,
                final_state=nav.get_attribute("data-state"),
                pa=nav.get_attribute("data-pa"),
                total_s=nav.get_attribute("data-total"),
                said=" ".join(page.locator("#tng-nav-say").all_inner_texts()),
                stopped_at=(round(x, 2), round(y, 2)),
                from_goal_m=round(math.dist((x, y), (GOAL_X, WEST_Y)), 2),
            )
            result.setdefault("outcome", result["final_state"])
            browser.close()
    finally:
        studio.close()
        if keep is not None:  # the project the walkthrough taught, to look at afterwards
            shutil.rmtree(keep, ignore_errors=True)
            shutil.copytree(tmp / "walkthrough", keep)
        shutil.rmtree(tmp, ignore_errors=True)
    return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parent)
    parser.add_argument("--keep", type=Path, help="copy the taught project here when done (it is deleted otherwise)")
    args = parser.parse_args(argv)
    t0 = time.monotonic()
    result = run(args.out, args.keep)
    result["total_s"] = round(time.monotonic() - t0, 1)
    (args.out / "run.json").write_text(json.dumps(result, indent=2, ensure_ascii=False) + "\n")
    print(json.dumps(result, indent=2, ensure_ascii=False))
    return 0 if result.get("outcome") == "arrived" else 1


if __name__ == "__main__":
    sys.exit(main())
