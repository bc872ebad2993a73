"""Navigation: planning with recorded distances, the navigator's inputs, the safety driver's
accounting, and an end-to-end episode on a taught loop (record, train, navigate to a goal image)."""

from __future__ import annotations

import dataclasses
import inspect
import itertools
import json
import math
import re
import subprocess
import sys
import typing
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
import torch

from sim.geometry import Polyline, wrap_angle
from sim.robot import CameraSpec, Command, Observation, Odometry
from sim.sim import GroundTruth, Sim, SimConfig
from sim.world import Pose2D, World
from tng_studio.learning.people import Person
from tng_studio.learning.recogniser import Decision, FeatureSettings, RecogniserSettings, describe
from tng_studio.navigation.bundle import Goal, Memory, NavigationError, check_goal_image, wrapped_gap
from tng_studio.navigation.episode import LAP_START_LATERAL_M, LAP_START_YAW_DEG, lap_start, one_thread, pickable_goal
from tng_studio.navigation.goal_stop import GoalStopSettings, zero_crossing
from tng_studio.navigation.localiser import Localiser, LocaliserSettings, PlaceIndex
from tng_studio.navigation.navigator import Navigator
from tng_studio.navigation.needs import Drives, Encodes, FindsPeople, RecognisesPlaces, Spreads
from tng_studio.navigation.perception import PerceptionSettings, ViewMotion
from tng_studio.navigation.planner import GraphEdge, Leg, Plan, PlanError, along, plan
from tng_studio.navigation.safety import CAUSES, SafetyDriver, SafetySettings, percentage_autonomy
from tng_studio.navigation.settings import NavigatorSettings
from tng_studio.navigation.states import TRANSITIONS, State


def test_distance_along_a_closed_trajectory_wraps() -> None:
    assert along(10.0, 30.0, 100.0) == 20.0
    assert along(90.0, 10.0, 100.0) == 20.0


def test_gaps_along_a_closed_trajectory_fold_around_its_start() -> None:
    # A goal 0.2 m after the start of a 60 m loop is 0.3 m after a frame recorded at 59.9 m.
    assert wrapped_gap(0.2 - 59.9, 60.0) == pytest.approx(0.3)
    assert wrapped_gap(59.9 - 0.2, 60.0) == pytest.approx(-0.3)
    assert wrapped_gap(10.0, 60.0) == pytest.approx(10.0) and wrapped_gap(-29.0, 60.0) == pytest.approx(-29.0)


def test_plan_takes_the_shorter_way_by_recorded_distances() -> None:
    lengths = {"A": 100.0, "B": 50.0, "C": 80.0}
    edges = [
        GraphEdge("A", "B", at_m=20.0, entry_m=5.0, turn=0.0),
        GraphEdge("A", "C", at_m=70.0, entry_m=0.0, turn=math.pi / 2),
        GraphEdge("B", "C", at_m=15.0, entry_m=60.0, turn=0.0),
    ]
    # From A at 10 m to C at 70 m: via B (10 + 10 + 10 m) beats A->C directly (60 + 70 m).
    p = plan(edges, lengths, ("A", 10.0), ("C", 70.0))
    assert p.vertices == ["A", "B", "C"]
    assert [round(leg.distance_m, 1) for leg in p.legs] == [10.0, 10.0, 10.0]
    assert p.legs[-1].edge is None
    # Same vertex: straight along it, even if that wraps around.
    assert plan(edges, lengths, ("A", 90.0), ("A", 5.0)).distance_m == pytest.approx(15.0)


def test_no_path_names_the_unreachable_vertices() -> None:
    lengths = {"A": 100.0, "B": 50.0, "C": 80.0}
    with pytest.raises(PlanError, match=r"no path from A to C: .*reaches A, B; unreachable: C"):
        plan([GraphEdge("A", "B", 20.0, 5.0, 0.0)], lengths, ("A", 0.0), ("C", 1.0))
    with pytest.raises(PlanError, match="'D' is not a trajectory"):
        plan([], lengths, ("D", 0.0), ("A", 1.0))


def test_the_navigator_takes_camera_and_odometry_only() -> None:
    hints = typing.get_type_hints(Navigator.step)
    assert hints["observation"] is Observation
    fields = set(inspect.signature(Observation).parameters)
    assert fields == {"image", "odometry", "t", "step"}  # no pose, no ground truth
    nav = Navigator.__new__(Navigator)
    with pytest.raises(TypeError, match=r"takes a sim\.robot\.Observation"):
        nav.step(GroundTruth(Pose2D(0, 0, 0), 0.0, False, 1.0, 0.0))  # type: ignore[arg-type]  # what this test passes on purpose


def test_a_bad_goal_image_is_refused_saying_what_it_got() -> None:
    import numpy as np

    check_goal_image(np.zeros((120, 160, 3), np.uint8), (120, 160))  # the camera's size: fine
    for image, says in (
        ("goal.png", "got a str"),
        (np.zeros((120, 160), np.uint8), "got shape (120, 160) of uint8"),
        (np.zeros((120, 160, 3), np.float32), "of float32"),
        (np.zeros((480, 640, 3), np.uint8), "640×480 pixels, but the robot's camera takes 160×120; crop it to 160:120"),
    ):
        with pytest.raises(NavigationError, match="goal image: ") as info:
            check_goal_image(image, (120, 160))
        assert says in str(info.value)


def test_percentage_autonomy() -> None:
    assert percentage_autonomy(0.0, 100.0) == 100.0
    assert percentage_autonomy(3.0, 100.0) == pytest.approx(97.0)


def test_laps_start_at_seeded_places_on_straight_stretches(loops: World) -> None:
    """Table 1's laps: each seed its own start, near the route, clear of obstacles, never at a corner
    (where the route's heading is undefined and a start would count as a take-over)."""
    with Sim(loops, SimConfig()) as sim:
        for name in ("L1", "L2"):
            line = Polyline.of(loops.route(name).waypoints, True)
            starts = [lap_start(sim, name, seed) for seed in range(8)]
            assert len({round(s, 2) for s, _ in starts}) == 8
            for s, pose in starts:
                on = line.pose_at(s)
                assert math.dist(pose.xy, on.xy) <= LAP_START_LATERAL_M + 1e-9
                assert abs(math.degrees(wrap_angle(pose.theta - on.theta))) <= LAP_START_YAW_DEG + 1e-9
                assert sim.clearance(pose) >= 0.3
                for k in (-1.0, 1.0):
                    assert abs(wrap_angle(line.heading_at(s + k) - on.theta)) <= math.radians(10.0)


def test_a_goal_view_with_keypoints_only_on_the_floor_is_not_one_an_operator_would_pick(office: World) -> None:
    """Experiment navigation draws goal pictures an operator could pick. Office T1 at 56 m faces a
    plain wall: all its keypoints are on the floor tiles and the skirting, below the horizon, which
    look alike along every corridor. Counted all together they were enough, and such a goal was
    refused by the recognisers. At 10 m the view shows the corridor's doors and posters."""
    need = RecogniserSettings().min_inliers
    line = Polyline.of(office.route("T1").waypoints, True)
    with Sim(office, SimConfig()) as sim:
        sim.reset(0)
        blank, shown = (sim.render(line.pose_at(m), people=False) for m in (56.0, 10.0))
        assert describe(blank).count >= 2 * need, "the plain wall's view has keypoints enough, on the floor"
        assert not pickable_goal(blank, sim.camera, need)
        assert pickable_goal(shown, sim.camera, need)


def test_a_robot_that_went_past_its_goal_is_driven_round_again_not_left_standing(office: World) -> None:
    """The path ends 8 m past the goal. A robot there (it missed its goal) and off the path: the
    safety driver drives it on along the path back round to the goal, instead of stopping."""
    route = office.route("T1")
    line = Polyline.of(route.waypoints, route.closed)
    goal = line.pose_at(20.0)
    plans = []

    def back_to_goal(pose: Pose2D) -> Plan:
        plans.append(pose)
        s0, _ = line.project(pose.xy)
        return Plan((Leg("T1", s0, 20.0 + line.length, 20.0 + line.length - s0, None),))

    driver = SafetyDriver(office, Plan((Leg("T1", 10.0, 20.0, 10.0, None),)), line.pose_at(10.0), SafetySettings(), replan=back_to_goal)
    for k in range(int(18.5 / 0.1)):  # the expert's place runs along to the path's end, 8 m past the goal
        driver.update(GroundTruth(line.pose_at(10.0 + 0.1 * k), 0.0, False, 1.0, 0.1 * k), 0.1)
    p = line.pose_at(28.4)
    off = Pose2D(p.x - 0.6 * math.sin(p.theta), p.y + 0.6 * math.cos(p.theta), p.theta)
    command = driver.update(GroundTruth(off, 0.0, False, 1.0, 19.0), 0.1)
    assert command is not None and command.v > 0.1, command  # driving, not standing
    assert len(plans) == 1 and driver.plan.legs[0].to_m == pytest.approx(20.0 + line.length)
    assert math.dist(goal.xy, line.pose_at(driver.plan.legs[0].to_m).xy) < 1e-6


def test_a_robot_that_backing_out_does_not_free_is_steered_back_to_the_path(office: World) -> None:
    """Pressed against a wall the safety driver backs out; a robot still touching it after
    BACK_OUT_S (backing along the wall it touches) is steered back towards the path for a while,
    then backed out again (measured: a robot backed along a wall for 100 s, to the time limit)."""
    from tng_studio.navigation.safety import BACK_OUT_S, REVERSE_MPS, STEER_OUT_S

    route = office.route("T1")
    line = Polyline.of(route.waypoints, route.closed)
    driver = SafetyDriver(office, Plan((Leg("T1", 0.0, 20.0, 20.0, None),)), line.pose_at(2.0), SafetySettings())
    p = line.pose_at(3.0)
    against = Pose2D(p.x - 0.6 * math.sin(p.theta), p.y + 0.6 * math.cos(p.theta), p.theta + 0.3)  # off the path, turned away
    dt = 0.1
    commands = [driver.update(GroundTruth(against, 0.0, True, 0.0, k * dt), dt) for k in range(int(2 * (BACK_OUT_S + STEER_OUT_S) / dt))]
    assert all(c is not None for c in commands)
    backing = [c.v == REVERSE_MPS and c.w == 0.0 for c in commands if c is not None]
    n_back, n_steer = round(BACK_OUT_S / dt), round(STEER_OUT_S / dt)
    assert backing == ([True] * n_back + [False] * n_steer) * 2, backing
    steering = [c for c in commands[n_back : n_back + n_steer] if c is not None]
    assert all(c.w < 0 for c in steering), steering  # turning back towards the path, on its right
    # Free of the wall, the count starts again: the next touch backs out first.
    driver.update(GroundTruth(against, 0.0, False, 0.3, 10.0), dt)
    again = driver.update(GroundTruth(against, 0.0, True, 0.0, 10.1), dt)
    assert again is not None and again.v == REVERSE_MPS


def test_a_robot_that_steering_moves_along_a_wall_goes_on_steering(office: World) -> None:
    """Touching a wall side-on, the expert's steering slides the robot along it: the safety driver
    goes on steering rather than backing out again, which undid it (measured: a robot crept along
    a wall for 160 s, to the time limit). A robot that steering does not move is backed out."""
    from tng_studio.navigation.safety import BACK_OUT_S, REVERSE_MPS, STEER_OUT_S

    route = office.route("T1")
    line = Polyline.of(route.waypoints, route.closed)
    dt = 0.1
    for slides, backs_again in ((0.2, False), (0.0, True)):  # metres a second while steering
        driver = SafetyDriver(office, Plan((Leg("T1", 0.0, 20.0, 20.0, None),)), line.pose_at(2.0), SafetySettings())
        p = line.pose_at(3.0)
        x, y = p.x - 0.6 * math.sin(p.theta), p.y + 0.6 * math.cos(p.theta)
        commands = []
        for k in range(int((BACK_OUT_S + 3 * STEER_OUT_S) / dt)):
            c = driver.update(GroundTruth(Pose2D(x, y, p.theta), 0.0, True, 0.0, k * dt), dt)
            assert c is not None
            commands.append(c)
            if c.v > 0:  # steering: it slides along the wall, at this speed
                x, y = x + slides * dt * math.cos(p.theta), y + slides * dt * math.sin(p.theta)
        after_first_steer = commands[round((BACK_OUT_S + STEER_OUT_S) / dt) :]
        assert any(c.v == REVERSE_MPS for c in after_first_steer) == backs_again, (slides, commands)


def test_safety_driver_takes_over_off_the_path_and_hands_back_on_it(office: World) -> None:
    route = office.route("T1")
    line = Polyline.of(route.waypoints, route.closed)
    lap = Plan((Leg("T1", 0.0, 20.0, 20.0, None),))
    start = line.pose_at(2.0)
    driver = SafetyDriver(office, lap, start, SafetySettings())

    def truth(pose: Pose2D, t: float) -> GroundTruth:
        return GroundTruth(pose, 0.0, False, 1.0, t)

    assert driver.update(truth(start, 0.0), 0.1) is None  # on the path: nobody intervenes
    p = line.pose_at(3.0)
    off = Pose2D(p.x - 0.6 * math.sin(p.theta), p.y + 0.6 * math.cos(p.theta), p.theta)
    assert driver.update(truth(off, 0.1), 0.1) is not None  # 0.6 m off: the safety driver drives
    assert driver.takeovers[0].reason.startswith("0.60 m from the path")
    assert driver.update(truth(line.pose_at(3.1), 0.2), 0.1) is None  # back on the path: handed back
    turned = Pose2D(p.x, p.y, p.theta + math.radians(60))
    assert driver.update(truth(turned, 0.3), 0.1) is not None and "heading" in driver.takeovers[1].reason
    assert driver.human_s == pytest.approx(0.2)
    assert [k.cause for k in driver.takeovers] == ["path", "heading"]


@pytest.mark.parametrize(
    ("nearest", "moving", "in_view", "reason", "cause"),
    [
        ("person", True, True, "0.10 m from a person", "person"),
        ("person", True, False, "0.10 m from a person out of the camera's view", "person out of view"),
        ("person", False, False, "0.10 m from a person, the robot standing", "person, the robot standing"),
        ("furniture", False, True, "0.10 m from furniture", "furniture"),
        ("wall", True, True, "0.10 m from a wall", "wall"),
        ("", True, True, "0.10 m from an obstacle", "obstacle"),
    ],
)
def test_a_take_over_near_an_obstacle_says_what_it_was(
    office: World, nearest: str, moving: bool, in_view: bool, reason: str, cause: str
) -> None:
    line = Polyline.of(office.route("T1").waypoints, office.route("T1").closed)
    start = line.pose_at(2.0)
    driver = SafetyDriver(office, Plan((Leg("T1", 0.0, 20.0, 20.0, None),)), start, SafetySettings())
    assert driver.update(GroundTruth(start, 0.0, False, 0.10, 0.0, nearest, in_view, moving), 0.1) is not None
    assert driver.takeovers[0].to_dict() == {"t": 0.0, "reason": reason, "cause": cause}
    assert cause in CAUSES


def test_navigate_to_a_goal_image_on_a_taught_loop(taught_loops: tuple[Path, str], cli: Any, tmp_path: Path) -> None:
    """As a user: teach two loops, train, and send the robot to a picture taken on one of them."""
    projects, name = taught_loops
    log = str(tmp_path / "events.jsonl")
    nav = cli("navigate", "--project", name, "--start", "L1:3", "--goal", "L1:30", "--log", log, projects=projects)
    assert nav.returncode == 0 and nav.stdout.splitlines()[-1].startswith("SUCCESS"), nav.stdout + nav.stderr
    states = {line.split()[2] for line in nav.stdout.splitlines() if " s " in line and not line.startswith(("SUCCESS", "FAILED"))}
    assert {"localise", "follow", "arrived"} <= states, nav.stdout
    # The goal is placed on the likely trajectories by keypoints: L1's passes show it.
    placed = next(line for line in nav.stdout.splitlines() if line.startswith("  goal placed on "))
    assert placed.startswith("  goal placed on L1 at ") and re.search(r"seen on [123]/3 passes", placed), placed
    assert (tmp_path / "events.jsonl").stat().st_size > 0


def test_a_goal_picture_the_classifier_is_unsure_of_is_placed_by_its_keypoints(taught_loops: tuple[Path, str]) -> None:
    """g says where to look for a goal; the keypoints place it. A picture of a taught place that g
    gives no trajectory half its belief (a place two routes share, a view unlike its neighbours) is
    still sent, to where its recorded frames match it; a picture with nothing to match is refused."""
    from sim.world import load_world
    from tng_studio.navigation.bundle import NavigationModels
    from tng_studio.store import ProjectStore

    projects, name = taught_loops
    with ProjectStore.open(Path(str(projects)) / name) as store:
        models = NavigationModels.load(store)
        world = load_world(store.world)
    route = world.route("L1")
    with Sim(world, SimConfig()) as sim:
        sim.reset(0)
        picture = sim.render(Polyline.of(route.waypoints, route.closed).pose_at(30.0), people=False)
    sure = models.probabilities(models.encoder.encode(picture[None]))
    assert max(sure, key=sure.__getitem__) == "L1", sure
    # g's output held unsure (two trajectories, so the real g always gives one at least half).
    models.probabilities = lambda encoded: {"L1": 0.4, "L2": 0.35}  # type: ignore[method-assign]
    goal = models.place_goal(picture)
    assert goal.vertex == "L1" and abs(wrapped_gap(goal.at_m - 30.0, models.lengths["L1"])) < 1.5, (goal.vertex, goal.at_m)
    with pytest.raises(NavigationError, match=r"no recorded frame of any trajectory matches it by keypoints \(g's candidates: L1 0.40"):
        models.place_goal(cv2.GaussianBlur(np.random.default_rng(0).integers(0, 255, picture.shape, np.uint8), (0, 0), 1.0))


def test_experiments_write_their_reports(taught_loops: tuple[Path, str], cli: Any) -> None:
    """Both experiment commands, quick, on the taught loops: JSON, Markdown and PNGs in a run folder."""
    projects, name = taught_loops
    ctl = cli("experiment", "controllers", "--project", name, "--quick", "--controllers", "regression", projects=projects)
    assert ctl.returncode == 0, ctl.stdout + ctl.stderr
    assert "L1 regression none: PA" in ctl.stdout and "four-weeks-later: PA" in ctl.stdout, ctl.stdout
    nav = cli("experiment", "navigation", "--project", name, "--pairs", "L2-L2", "--variation", "none", projects=projects)
    assert nav.returncode == 0, nav.stdout + nav.stderr
    for out in (ctl.stdout, nav.stdout):
        folder = Path(out.strip().splitlines()[-1].removeprefix("report: ")).parent
        assert {"results.json", "report.md", "pa.png", "map.png"} <= {p.name for p in folder.iterdir()}
        data = json.loads((folder / "results.json").read_text())
        assert data["seed"] == 0 and data["code_version"] and data["settings"]["safety"]["max_offset_m"] == 0.5
    assert "| mean PA |" in (folder / "report.md").read_text() and "| take-overs by cause |" in (folder / "report.md").read_text()
    assert all(k["cause"] in CAUSES for e in data["episodes"] for k in e["takeovers"])
    assert sum(data["summary"]["takeovers"].values()) == sum(len(e["takeovers"]) for e in data["episodes"])
    assert "take-overs: " in nav.stdout
    bad = cli("experiment", "navigation", "--project", name, "--pairs", "L1-X9", projects=projects)
    assert bad.returncode != 0 and "X9" in bad.stderr and "known: L1, L2" in bad.stderr


D = 32  # the stand-in encoder's feature size


def _embedding(seed: int, length: float) -> Callable[[float], np.ndarray]:
    """A trajectory's look: random features at every metre, blended in between (neighbouring places
    look alike, places metres apart do not), as pooled CNN features along a corridor."""
    knots = np.random.default_rng(seed).normal(size=(int(length) + 2, D))

    def at(m: float) -> np.ndarray:
        m = m % length
        k = int(m)
        f = knots[k] * (1 - (m - k)) + knots[k + 1] * (m - k)
        return (f / np.linalg.norm(f)).astype(np.float32)

    return at


class _NoSpread:
    """A match too weak to say how far the place is."""

    def spread_if(self, min_inliers: int, hfov_deg: float | None = None) -> float | None:
        return None


class _Place:
    """A stand-in recogniser (:class:`~tng_studio.navigation.needs.RecognisesPlaces`) that never
    sees its place: each test's stand-in says where it does, by ``screen`` or ``check``."""

    settings: Any = type("Settings", (), {"min_inliers": 15, "features": FeatureSettings()})()

    def screen(self, pooled: Any) -> Decision:
        return Decision(False, 0, 40, 0, 0.0, "not seen")

    def check(self, image: Any) -> Decision:
        return self.screen(None)

    def check_features(self, features: Any) -> Decision:
        return self.screen(None)

    def match(self, features: Any, snapshot: int = 0) -> Spreads:
        return _NoSpread()


class _Scripted:
    """Stand-ins for the learned parts, so a test can say exactly where a crossing is recognised and
    what g says; the navigator, its localiser, the planner and the odometry arithmetic are real.
    A runs east from the origin; the crossing A -> B (+90°) is at 8 m on A, where B begins and runs
    north. The stand-in camera sees the place the robot is at (A by x while it faces east, B by y
    once it faces north), with the recorded passes' look; g says B once the robot faces more than
    45° left."""

    def __init__(self, alongside: bool = False) -> None:
        self.odometry = Odometry(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        self.alongside = alongside
        outer = self
        look_a = _embedding(1, 30.0)
        look_b = (lambda m: look_a(8.0 + m)) if alongside else _embedding(2, 30.0)
        self.looks = {"A": look_a, "B": look_b}

        class Encoder:
            def encode(self, images: Any) -> Any:
                vertex, at = outer.where()
                return type("Encoded", (), {"pooled": outer.looks[vertex](at)[None]})()

        class Controller:  # straight on along its corridor
            def act(self, encoded: Any) -> Command:
                return Command(0.5, 0.0)

        class Recogniser(_Place):
            def __init__(self, at_m: float) -> None:
                self.at_m = at_m

            def screen(self, pooled: Any) -> Decision:
                vertex, at = outer.where()
                fired = vertex == "A" and at >= self.at_m
                return Decision(fired, 30 if fired else 0, 40, 0, 0.75, "fired" if fired else "not yet")

        self.encoder: Encodes = Encoder()
        self.classes = ["A", "B"]
        self.controllers: dict[str, Drives] = {"A": Controller(), "B": Controller()}
        self.people: FindsPeople | None = None
        self.edges = [GraphEdge("A", "B", at_m=8.0, entry_m=0.0, turn=0.0 if alongside else math.pi / 2, approach_m=0.0)]
        self.lengths = {"A": 30.0, "B": 30.0}
        self.crossing = Recogniser(8.0)
        self.recognisers: dict[tuple[str, str], RecognisesPlaces] = {("A", "B"): self.crossing}
        self.goal = Goal("B", 20.0, {"A": 0.0, "B": 1.0}, Recogniser(1e9), np.zeros((1, 1, 3), np.uint8))
        at = np.arange(0.0, 30.0, 0.1)
        rng = np.random.default_rng(0)
        self.memory = {}
        for v in ("A", "B"):
            f = np.concatenate([np.stack([self.looks[v](m) for m in at]) + rng.normal(0, 0.02, (len(at), D)) for _ in range(3)])
            f /= np.linalg.norm(f, axis=1, keepdims=True)
            self.memory[v] = Memory(f.astype(np.float32), np.tile(at, 3), np.repeat([1, 2, 3], len(at)), ("",) * (3 * len(at)), 30.0)

    def where(self) -> tuple[str, float]:
        """Where the robot truly is (the stand-in camera's view): B once it faces north, else A."""
        o = self.odometry
        if self.alongside:
            return ("A", o.x) if o.x < 8.0 else ("B", o.x - 8.0)
        return ("B", o.y) if o.theta > math.radians(45) else ("A", o.x)

    def frame(self) -> np.ndarray:
        """The camera image: a textured view that pans as the robot moves (the stuck check
        watches it)."""
        o = self.odometry
        return _view(7, shift=round(20 * (o.x + o.y)) % 160)

    def place_index(self, bin_m: float) -> PlaceIndex:
        return PlaceIndex(self.memory, bin_m)

    def probabilities(self, encoded: Any) -> dict[str, float]:
        b = 1.0 if self.where()[0] == "B" else 0.0
        return {"A": 1.0 - b, "B": b}

    def drive(self, nav: Navigator, until: Callable[[Any], bool], steps: int = 400, each: Callable[[Any], None] | None = None) -> Any:
        """Step the navigator with exact kinematics until ``until(event)``; returns that event
        (``each`` sees every event, that one included)."""
        o = self.odometry
        for step in range(steps):
            command, event = nav.step(Observation(self.frame(), o, self.t + step * 0.1, step))
            if each is not None:
                each(event)
            if until(event):
                self.t += step * 0.1 + 0.1
                return event
            theta = wrap_angle(o.theta + command.w * 0.1)
            o = Odometry(
                o.x + command.v * 0.1 * math.cos(o.theta),
                o.y + command.v * 0.1 * math.sin(o.theta),
                theta,
                o.distance + abs(command.v) * 0.1,
                command.v,
                command.w,
            )
            self.odometry = o
        raise AssertionError(f"not reached in {steps} steps: {event.state} {event.message}")

    t = 0.0


def test_the_navigator_reads_angles_with_the_robots_own_camera() -> None:
    """A goal's spread is measured in degrees of the camera's view: the navigator takes the robot's
    camera, not the default one."""
    models = _Scripted()
    assert Navigator(models, models.goal).perception.hfov_deg == CameraSpec().hfov_deg
    assert Navigator(models, models.goal, camera=CameraSpec(hfov_deg=90.0)).perception.hfov_deg == 90.0


def test_an_episode_computes_on_one_thread_and_gives_the_threads_back() -> None:
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        with one_thread():
            assert torch.get_num_threads() == 1 and cv2.getNumThreads() == 1
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)


def test_the_driving_code_loads_without_the_simulator() -> None:
    """The navigator, its session, the model bundle and the controllers it loads import the robot
    (sim.robot) and never the simulator: on a real robot pybullet is not there."""
    code = (
        "import sys\n"
        "import tng_studio.navigation.session, tng_studio.navigation.bundle, tng_studio.navigation.navigator\n"
        "import tng_studio.learning.controllers, tng_studio.learning.detection, tng_studio.learning.people\n"
        "print(sorted(m for m in sys.modules if m == 'pybullet' or m in ('sim.sim', 'sim.bullet', 'sim.expert')))\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120)
    assert done.stdout.strip() == "[]", done.stdout


def test_every_state_change_is_in_the_transition_table() -> None:
    """States are :class:`State` values and every change the navigator makes is one of
    TRANSITIONS (``_go`` refuses any other): an episode from the start to a crossing, a turn and
    the next leg, with each state seen."""
    models = _Scripted()
    nav = Navigator(models, models.goal)
    seen: list[str] = []
    models.drive(nav, lambda e: e.state == "follow" and e.vertex == "B" and e.leg_travelled_m > 2.0, each=lambda e: seen.append(e.state))
    runs = [s for k, s in enumerate(seen) if k == 0 or seen[k - 1] != s]
    assert runs == ["localise", "follow", "turn", "follow"], runs
    assert all(isinstance(nav.state, State) for _ in [0]) and set(TRANSITIONS) == set(State)
    for a, b in itertools.pairwise(runs):
        assert State(b) in TRANSITIONS[State(a)]


class _Compass(_Scripted):
    """The stand-in camera also sees which way the robot faces (as a real one sees the corridor's
    walls swing across the image): its features blend the place's look with a look of the absolute
    heading, and B's passes were recorded facing north."""

    def __init__(self) -> None:
        super().__init__()
        self.heading_look = _embedding(9, 12.0)  # one knot per 30 degrees
        outer = self

        class Encoder:
            def encode(self, images: Any) -> Any:
                vertex, at = outer.where()
                f = outer.looks[vertex](at) + outer.heading_look(math.degrees(outer.odometry.theta) / 30.0)
                return type("Encoded", (), {"pooled": (f / np.linalg.norm(f))[None]})()

        self.encoder = Encoder()
        for v, facing in (("A", 0.0), ("B", 90.0)):
            m = self.memory[v]
            f = np.stack([self.looks[v](a) + self.heading_look(facing / 30.0) for a in m.at_m])
            self.memory[v] = Memory(
                (f / np.linalg.norm(f, axis=1, keepdims=True)).astype(np.float32), m.at_m, m.pass_ids, m.images, m.length_m
            )


def test_a_turn_ends_where_the_view_looks_like_the_target_trajectory_not_at_the_stored_angle() -> None:
    """The robot reaches the crossing facing 18° right of A's recorded heading. Turned by the
    edge's stored 90° it would face 18° off B; the compass turns on to where the view looks like
    B's recorded frames at the entry, facing north."""
    models = _Compass()
    models.odometry = Odometry(0.0, 0.0, math.radians(-18.0), 0.0, 0.0, 0.0)
    nav = Navigator(models, models.goal)
    event = models.drive(nav, lambda e: e.state == "follow" and e.vertex == "B")
    assert math.degrees(models.odometry.theta) == pytest.approx(90.0, abs=7.0), event.message
    assert "the edge: 90" in event.message and "alike" in event.message, event.message


def test_a_turn_whose_views_all_look_alike_ends_at_the_stored_angle() -> None:
    """The stand-in camera sees B alike from 45° on (a plain wall): no view is clearly more like
    B's, so the turn ends at the edge's stored 90°, after searching the arc past it."""
    models = _Scripted()
    nav = Navigator(models, models.goal)
    most = [0.0]

    def until(e: Any) -> bool:
        most[0] = max(most[0], models.odometry.theta)
        return e.state == "follow" and e.vertex == "B"

    event = models.drive(nav, until)
    assert math.degrees(models.odometry.theta) == pytest.approx(90.0, abs=6.0), event.message
    assert math.degrees(most[0]) >= 100.0  # it looked on past the stored turn before settling


def test_a_robot_sure_of_its_trajectory_but_not_of_the_place_along_it_starts_and_finds_the_place_driving() -> None:
    """A's first 12 m are a plain corridor (every recorded frame alike). Started in it, no view
    can say where along A the robot is, but all the belief is on A: it follows A (its controller
    needs only the trajectory) instead of waiting to be driven, and the belief finds the place once
    the views differ, so the crossing is still turned at 8 m. Requiring a sure place, it is lost."""
    models = _Scripted()
    plain = models.looks["A"](3.0)
    look_a = models.looks["A"]
    models.looks["A"] = lambda m: plain if (m % 30.0) < 12.0 else look_a(m)
    m = models.memory["A"]
    f = m.features.copy()
    f[m.at_m < 12.0] = plain
    models.memory["A"] = Memory(f, m.at_m, m.pass_ids, m.images, m.length_m)
    models.looks["A"] = lambda m: plain if (m % 30.0) < 12.0 else look_a(m)
    models.odometry = Odometry(2.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    strict = Navigator(models, models.goal, NavigatorSettings(trajectory_confidence=1.01))
    assert models.drive(strict, lambda e: e.state in ("lost", "follow")).state == "lost"
    models.odometry, models.t = Odometry(2.0, 0.0, 0.0, 0.0, 0.0, 0.0), 0.0
    nav = Navigator(models, models.goal)
    event = models.drive(nav, lambda e: e.state in ("lost", "follow"))
    assert event.state == "follow" and event.vertex == "A" and "place along it unsure" in event.message, event.message
    models.drive(nav, lambda e: e.state == "turn")
    assert models.odometry.x == pytest.approx(8.0, abs=1.0), nav.message


def test_the_robot_starts_where_its_camera_says_and_plans_from_there() -> None:
    """Started 5 m along A (odometry reads 0), the belief puts it at 5 m: the plan's first leg is
    the 3 m to the crossing, and the crossing is turned at 8 m."""
    models = _Scripted()
    models.odometry = Odometry(5.0, 0.0, 0.0, 0.0, 0.0, 0.0)  # the camera sees A at 5 m; odometry counts from here
    nav = Navigator(models, models.goal)
    event = models.drive(nav, lambda e: e.state == "follow")
    assert event.estimate["vertex"] == "A" and abs(event.estimate["at_m"] - 5.0) <= 0.3, event.estimate
    assert event.plan == ("A", "B") and event.leg_expected_m == pytest.approx(3.0, abs=0.3), event.message
    models.drive(nav, lambda e: e.state == "turn")
    assert models.odometry.x == pytest.approx(8.0, abs=0.3)


def test_the_belief_corrects_odometry_that_over_counts() -> None:
    """Wheels that slip count 20 % more metres than the robot drives: the leg's progress follows the
    camera, and the crossing is still turned at its place, not 20 % early."""
    models = _Scripted()
    nav = Navigator(models, models.goal)
    o = models.odometry
    for step in range(400):
        command, event = nav.step(Observation(models.frame(), o, step * 0.1, step))
        if event.state == "turn":
            break
        o = Odometry(o.x + command.v * 0.1, o.y, o.theta, o.distance + 1.2 * command.v * 0.1, command.v, command.w)
        models.odometry = Odometry(o.x, o.y, o.theta, o.distance, o.v, o.w)
    assert models.odometry.x == pytest.approx(8.0, abs=0.5), (models.odometry, event.message)


def test_an_approach_a_person_interrupted_goes_on_counting_the_way_the_robot_was_going() -> None:
    """The crossing is recognised 2 m before it; a person backs the robot 0.4 m out of someone's way
    and hands back: the approach goes on, and the turn begins 2 m along from where it was
    recognised (counting driven metres, 0.8 m early). Left turned round the corner, it replans."""
    models = _Scripted()
    models.edges = [dataclasses.replace(models.edges[0], approach_m=2.0)]
    models.crossing.at_m = 6.0
    nav = Navigator(models, models.goal)
    models.drive(nav, lambda e: e.state == "approach")
    x0 = models.odometry.x
    nav.take_over()
    o = models.odometry
    models.odometry = Odometry(o.x - 0.4, o.y, o.theta, o.distance + 0.4, -0.3, 0.0)  # the person's reversing
    nav.step(Observation(np.zeros((1, 1, 3), np.uint8), models.odometry, 99.0, 990))
    nav.hand_back()
    assert nav.state == "approach" and nav.relocalisations == 0 and "2.4 m to go" in nav.message, nav.message
    models.drive(nav, lambda e: e.state == "turn")
    assert models.odometry.x - x0 == pytest.approx(2.0, abs=0.1)

    models = _Scripted()
    models.edges = [dataclasses.replace(models.edges[0], approach_m=2.0)]
    models.crossing.at_m = 6.0
    nav = Navigator(models, models.goal)
    models.drive(nav, lambda e: e.state == "approach")
    nav.take_over()
    _person_drives(models, nav, [(0.05, 0.0)] * 40 + [(0.0, 9.0)] * 10 + [(0.05, 0.0)] * 30)  # round the corner and on
    nav.hand_back()
    # the approach ended while they drove (the place was reached: the turn began), so the turn is what they interrupted
    assert nav.relocalisations == 1 and "handed back during the turn" in nav.message, nav.message
    assert nav.state == "follow" and nav.vertex == "B", nav.message  # replanned from where the belief followed the person


def test_the_estimate_alone_never_says_the_robot_has_arrived() -> None:
    """The robot starts sure it is on B 1 m before the goal, and drives past where the goal should
    be; the goal's picture never matches (it is not here): the robot does not say it has arrived,
    it goes on (and replans once clearly past)."""
    models = _Scripted()
    models.odometry = Odometry(0.0, 19.0, math.pi / 2, 0.0, 0.0, 0.0)  # on B at 19 m, facing north
    nav = Navigator(models, models.goal)
    states: list[str] = []
    models.drive(nav, lambda e: models.odometry.y > 22.0, each=lambda e: states.append(e.state))
    assert "arrived" not in states and "follow" in states, states[:5]


def test_approaching_a_crossing_the_robot_keeps_its_heading_while_the_source_controller_turns_away() -> None:
    """A's controller begins A's own right-hand turn past 6.3 m (where A, taught, goes on round its
    corner). The crossing is recognised 2 m before its place: the robot drives those 2 m keeping
    the heading it recognised the place at, so it turns in place at the crossing, not off to the
    right of it."""
    models = _Scripted()
    models.edges = [dataclasses.replace(models.edges[0], approach_m=2.0)]
    models.crossing.at_m = 6.0
    outer = models

    class CornerController:
        def act(self, encoded: Any) -> Command:
            return Command(0.5, -0.6 if outer.odometry.x > 6.3 else 0.0)

    models.controllers["A"] = CornerController()
    nav = Navigator(models, models.goal)
    models.drive(nav, lambda e: e.state == "turn")
    o = models.odometry
    assert o.x == pytest.approx(8.0, abs=0.2) and abs(o.y) < 0.1 and abs(math.degrees(o.theta)) < 5.0, o


def test_entering_a_trajectory_at_its_own_corner_the_robot_drives_on_straight_until_the_recording_is_straight() -> None:
    """B's recording turns right through its first 1.5 m (its corner is at the entry); the robot,
    turned in place to B's heading, drives those metres straight on, and only then does B's
    controller (which, shown the corner's views, makes the corner's turn) steer."""
    models = _Scripted()
    m = models.memory["B"]
    theta = np.where(m.at_m < 1.5, math.radians(45.0) * (1.5 - m.at_m) / 1.5, 0.0)  # 45° of right turn over 1.5 m, then straight
    models.memory["B"] = dataclasses.replace(m, theta=theta)
    outer = models

    class CornerController:
        def act(self, encoded: Any) -> Command:
            return Command(0.5, -0.6 if outer.where() == ("B", outer.odometry.y) and outer.odometry.y < 1.2 else 0.0)

    models.controllers["B"] = CornerController()
    nav = Navigator(models, models.goal)
    event = models.drive(nav, lambda e: e.state == "follow" and e.vertex == "B")
    assert nav.current is not None and nav.current.hold_m == pytest.approx(1.25, abs=0.3), event.message
    heading = models.odometry.theta
    models.drive(nav, lambda e: models.odometry.y > 2.0)
    assert abs(math.degrees(wrap_angle(models.odometry.theta - heading))) < 5.0, models.odometry


class _GoalMatch(_Place):
    """A goal recogniser whose match peaks where the goal is (odometry x = ``at``), with a frame
    that drops out now and then, as real matching does; with ``spread`` its goal image also says
    how far the goal still is (PairMatch.spread: about 0.1 a metre, noisy)."""

    def __init__(self, models: _Scripted, at: float, spread: bool) -> None:
        self.models, self.at, self.spread, self.calls = models, at, spread, 0

    def _inliers(self) -> int:
        return 0 if self.calls % 4 == 0 else max(0, round(30 - 8 * abs(self.models.odometry.x - self.at)))

    def screen(self, pooled: Any) -> Decision:
        self.calls += 1
        n = self._inliers()
        return Decision(n >= 15, n, 40, 0, 0.75, f"{n} inliers")

    def check_features(self, features: Any) -> Decision:
        return self.screen(None)

    def match(self, features: Any, snapshot: int = 0) -> Any:
        togo = self.at - self.models.odometry.x
        value = 0.1 * togo + (0.02 if self.calls % 2 else -0.02) if self.spread and self._inliers() >= 12 else None
        return type("Match", (), {"spread_if": lambda _self, n, hfov_deg=None: value})()


def test_the_goal_images_line_is_held_to_the_metres_a_spread_can_mean() -> None:
    """Readings of a real approach (metres approached, spread) taken while the robot still turned
    into the goal's corridor fall three times faster than the metres: the free line put the goal
    0.6 m on, where it was 1.77 m on. Held to spread_depth_m, the same readings say 0.87 m. A goal
    first seen behind the robot (a person drove it past; the readings rise) is behind it."""
    readings = [(0.06, 0.209), (0.11, 0.128), (0.17, 0.176), (0.24, 0.192), (0.30, 0.176), (0.36, 0.117)]
    readings += [(0.42, 0.156), (0.47, 0.092), (0.53, -0.006), (0.59, -0.026), (0.65, -0.007)]
    x, y = np.array(readings).T
    i, j = np.triu_indices(len(x), 1)
    far = x[j] - x[i] > 0.2
    free = float(np.median((y[j] - y[i])[far] / (x[j] - x[i])[far]))
    assert -1.0 / free < GoalStopSettings().spread_depth_m[0], "the free line is steeper than the calibration allows"
    at = zero_crossing(readings)
    assert at is not None and 0.8 < at < 1.0, at
    behind = zero_crossing([(0.1, -0.32), (0.3, -0.13), (0.7, -0.25), (1.1, -0.21), (1.2, -0.2), (1.3, -0.22)])
    assert behind is not None and behind < 0.1, behind


def test_the_goal_images_line_places_the_goal_only_when_its_readings_agree_with_it() -> None:
    """A real approach looking down a long corridor: the first six readings scatter 0.1-0.15 about
    their line, which puts the goal 0.5 m behind the robot where it is 1.67 m ahead. The line waits
    for readings that agree with it; with the next ones it puts the goal within 0.3 m of where it is."""
    readings = [(0.14, -0.88), (0.21, 0.158), (0.29, -0.03), (1.21, -0.147), (1.29, 0.156), (1.36, 0.119)]
    assert zero_crossing(readings) is None
    truth = 1.36 + 1.67
    readings += [(1.43, 0.278), (1.57, -0.037), (1.64, 0.154), (1.71, -0.016), (1.78, 0.178), (1.85, 0.178), (1.93, 0.195)]
    readings += [(2.01, 0.181), (2.08, 0.166), (2.15, 0.153), (2.22, 0.111), (2.30, 0.126)]
    at = zero_crossing(readings)
    assert at is not None and abs(at - truth) < 0.3, (at, truth)


@pytest.mark.parametrize("spread", [True, False], ids=["goal image spread", "plain wall"])
@pytest.mark.parametrize("replayed", [0.3, 1.2, 2.5])
def test_the_robot_stops_at_the_goal_by_its_image(replayed: float, spread: bool) -> None:
    """The goal's match first fires 1.9 m before it; where the recording said it fires (``approach_m``)
    is 0.3, 1.2 or 2.5 m. Where the goal image's inliers say how far it is, the robot stops a little
    before it; where they do not, it drives on while the match improves and stops just past it."""
    models = _Scripted()
    match = _GoalMatch(models, at=10.0, spread=spread)
    models.goal = Goal("A", 10.0, {"A": 1.0, "B": 0.0}, match, np.zeros((1, 1, 3), np.uint8), approach_m=replayed)
    nav = Navigator(models, models.goal)
    event = models.drive(nav, lambda e: e.state == "arrived")
    lo, hi = (9.6, 10.3) if spread else (10.0, 10.5)
    assert lo <= models.odometry.x <= hi, (models.odometry.x, event.message)


def test_a_goal_just_past_a_corner_is_approached_round_it() -> None:
    """The goal lies 0.4 m past a corner of its trajectory and is recognised 2 m before it: the
    metres approached follow the robot round the corner (counted along its heading they stopped
    growing there, and the robot drove on past the goal)."""

    class Cornering:  # straight on, a quarter circle of 1 m radius from 9 m on, then straight again
        def act(self, encoded: Any) -> Command:
            d = models.odometry.distance
            return Command(0.5, 0.5 if 9.0 <= d < 9.0 + math.pi / 2 else 0.0)

    class GoalAlong(_GoalMatch):  # the match peaks where the goal is along the path driven
        def _inliers(self) -> int:
            return 0 if self.calls % 4 == 0 else max(0, round(30 - 8 * abs(self.models.odometry.distance - self.at)))

    models = _Scripted()
    models.controllers = {"A": Cornering(), "B": Cornering()}
    at = 9.0 + math.pi / 2 + 0.4
    models.goal = Goal("A", at, {"A": 1.0, "B": 0.0}, GoalAlong(models, at=at, spread=False), np.zeros((1, 1, 3), np.uint8), approach_m=1.2)
    nav = Navigator(models, models.goal)
    event = models.drive(nav, lambda e: e.state == "arrived")
    assert at <= models.odometry.distance <= at + 0.7, (models.odometry.distance, event.message)  # plain wall: stops past the peak


@pytest.mark.parametrize("recorded_turn_deg", [-80.0, 0.0, 80.0], ids=["right", "straight on", "left"])
def test_a_goal_just_before_a_corner_stops_the_robot_once_it_turns_into_the_corner(recorded_turn_deg: float) -> None:
    """The goal is recognised only at its place, and its match goes on improving as the robot
    turns left into a corner that begins 0.4 m past it. Where the recording turns left past the
    goal (``Goal.turn_after``), the robot stops once it has turned turned_deg into the corner,
    within 0.75 m of the goal; where the recording runs straight on or turns the other way, the
    turn is not the corner past the goal and the robot drives on."""

    class Cornering:  # straight on, a left quarter circle of 0.5 m radius from 0.4 m past the goal
        def act(self, encoded: Any) -> Command:
            d = models.odometry.distance - at
            return Command(0.5, 1.0 if 0.4 <= d < 0.4 + math.pi / 4 else 0.0)

    class SeenFromItsPlace(_GoalMatch):  # recognised from the goal on, better and better into the corner
        def _inliers(self) -> int:
            d = self.models.odometry.distance - self.at
            return 0 if d < 0 or self.calls % 4 == 0 else min(15 + round(8 * d), 40)

    at = 10.0
    models = _Scripted()
    models.controllers = {"A": Cornering(), "B": Cornering()}
    match = SeenFromItsPlace(models, at=at, spread=False)
    image = np.zeros((1, 1, 3), np.uint8)
    models.goal = Goal("A", at, {"A": 1.0, "B": 0.0}, match, image, approach_m=0.5, turn_after=math.radians(recorded_turn_deg))
    nav = Navigator(models, models.goal)
    event = models.drive(nav, lambda e: e.state == "arrived")
    off = math.hypot(models.odometry.x - at, models.odometry.y)
    if recorded_turn_deg > 0:
        assert off < 0.75, (off, event.message)
    else:
        assert off > 0.9, (off, event.message)


def test_a_robot_localised_just_past_its_goal_with_the_goal_in_view_has_arrived() -> None:
    """A person drove the robot a little past the goal, or its approach ran on: localised on the
    goal's trajectory up to goal_behind_m past it, with the goal in view, it has arrived (a plan
    from there is a lap of the building). Without the goal in view it plans as before."""
    behind = NavigatorSettings().goal_behind_m

    class InView(_Place):
        def __init__(self, seen: bool) -> None:
            self.seen = seen

        def check(self, image: Any) -> Decision:
            return Decision(self.seen, 30 if self.seen else 3, 40, 0, 0.75, "in view" if self.seen else "not in view")

    for past, seen, arrived in ((0.3, True, True), (0.3, False, False), (behind + 0.5, True, False)):
        models = _Scripted()
        models.goal = Goal("A", 20.0, {"A": 1.0, "B": 0.0}, InView(seen), np.zeros((1, 1, 3), np.uint8))
        models.odometry = Odometry(20.0 + past, 0.0, 0.0, 0.0, 0.0, 0.0)
        nav = Navigator(models, models.goal)
        event = models.drive(nav, lambda e: e.state != "localise")
        assert (event.state == "arrived") == arrived, (past, seen, event.state, event.message)
        if arrived:
            assert "past the goal" in event.message and event.command == (0.0, 0.0)


def test_a_meeting_recognised_before_its_place_switches_controllers_just_before_it() -> None:
    """Alongside (no turn: B runs on along A's corridor from A's 8 m), recognised 2 m before the
    place (the replay's approach_m): the robot drives on with the source's controller and the
    target's takes over alongside_lead_m before the place, without stopping; the belief stays on
    A until the place and moves onto B there, and the robot does not replan."""
    lead = NavigatorSettings().alongside_lead_m
    models = _Scripted(alongside=True)
    models.edges = [dataclasses.replace(models.edges[0], approach_m=2.0)]
    models.crossing.at_m = 6.0
    nav = Navigator(models, models.goal)
    commands = []
    event = models.drive(nav, lambda e: e.vertex == "B", each=lambda e: commands.append((e.state, e.command[0])))
    assert models.odometry.distance == pytest.approx(8.0 - lead, abs=0.15), (models.odometry.distance, event.message)
    states = [state for state, _ in commands]
    assert "approach" in states
    assert all(v > 0 for _, v in commands[states.index("approach") :]), "it stops"
    event = models.drive(nav, lambda e: models.odometry.x > 12.0)
    assert event.estimate["vertex"] == "B" and abs(event.estimate["at_m"] - 4.0) <= 0.5, event.estimate
    assert nav.relocalisations == 0 and nav.vertex == "B", event.message


def _person_drives(models: _Scripted, nav: Navigator, moves: list[tuple[float, float]], t0: float = 50.0) -> None:
    """A person drives: each ``(metres, degrees)`` is one 0.1 s step forward by that much, then
    turned by that much; the navigator sees every step (its commands are not used)."""
    o = models.odometry
    for k, (metres, degrees) in enumerate(moves):
        theta = wrap_angle(o.theta + math.radians(degrees))
        o = Odometry(o.x + metres * math.cos(o.theta), o.y + metres * math.sin(o.theta), theta, o.distance + abs(metres), metres / 0.1, 0.0)
        models.odometry = o
        nav.step(Observation(models.frame(), o, t0 + 0.1 * k, 500 + k))


def test_a_person_who_drives_the_robot_through_the_next_turn_is_followed_by_the_belief() -> None:
    """A person takes over before a crossing, drives the robot round it into the next corridor and
    on past the place. While they drive the leg neither runs out nor replans; the belief follows
    their driving onto B. Handed back turned 90 degrees, the robot plans from where the belief
    says it is, on B, without standing still to localise."""
    models = _Scripted()
    cross = models.crossing

    class FacingA(_Place):  # the crossing is seen only looking down A: a robot already round it never sees it
        def screen(self, pooled: Any) -> Decision:
            return cross.screen(pooled) if abs(models.odometry.theta) < math.radians(30) else Decision(False, 0, 40, 0, 0.0, "not seen")

    models.recognisers[("A", "B")] = FacingA()
    nav = Navigator(models, models.goal)
    models.drive(nav, lambda e: e.state == "follow" and models.odometry.distance > 5.0)
    nav.take_over()
    x = models.odometry.x
    _person_drives(
        models, nav, [(0.05, 0.0)] * round((8.0 - x) / 0.05) + [(0.0, 9.0)] * 10 + [(0.05, 0.0)] * 150
    )  # round the corner, 7.5 m on
    assert nav.state == "follow" and nav.vertex == "A" and nav.relocalisations == 0, nav.message
    nav.hand_back()
    assert nav.state == "follow" and nav.relocalisations == 1 and "turned 90 degrees" in nav.message, nav.message
    assert nav.vertex == "B" and nav.plan is not None and nav.plan.vertices == ["B"], nav.message
    assert nav.plan.legs[0].distance_m == pytest.approx(20.0 - 7.5, abs=0.5), nav.message


def test_a_person_who_only_steers_round_something_hands_back_the_leg_and_localising_waits_for_them() -> None:
    """A take-over that leaves the robot heading as it was (round a person, back onto its path)
    keeps the leg; a localisation a person interrupts starts again once they hand back, from
    frames of a standing robot."""
    models = _Scripted()
    nav = Navigator(models, models.goal)
    models.drive(nav, lambda e: e.state == "follow" and models.odometry.distance > 3.0)
    nav.take_over()
    _person_drives(models, nav, [(0.05, 5.0)] * 6 + [(0.05, 0.0)] * 10 + [(0.05, -5.0)] * 6)
    nav.hand_back()
    assert nav.state == "follow" and nav.vertex == "A" and nav.relocalisations == 0, nav.message
    event = models.drive(nav, lambda e: e.state == "turn")
    assert models.odometry.x == pytest.approx(8.0, abs=0.4), event.message

    models = _Scripted()
    nav = Navigator(models, models.goal)
    nav.take_over()
    _person_drives(models, nav, [(0.05, 0.0)] * 20)
    assert nav.state == "localise" and nav.plan is None and "once the person hands back" in nav.message, nav.message
    nav.hand_back()
    frames: list[str] = []
    models.drive(nav, lambda e: e.state == "follow", each=lambda e: frames.append(e.state))
    assert frames.count("localise") == NavigatorSettings().localise_frames - 1


def test_a_hand_back_during_a_turn_replans_from_the_belief() -> None:
    models = _Scripted()
    nav = Navigator(models, models.goal)
    models.drive(nav, lambda e: e.state == "turn" and models.odometry.theta > math.radians(20))
    nav.take_over()
    nav.hand_back()  # a person took over mid-turn and hands back
    assert nav.relocalisations == 1 and "handed back during the turn" in nav.message, nav.message
    state = nav.state
    nav.hand_back()  # outside a turn or an approach a hand-back changes nothing
    assert nav.state == state and nav.relocalisations == 1


# ---- the localiser --------------------------------------------------------------------------------


def _corridor(seed: int = 3, length: float = 60.0, passes: int = 3) -> tuple[dict[str, Memory], Callable[[float], np.ndarray]]:
    look = _embedding(seed, length)
    at = np.arange(0.0, length, 0.1)
    rng = np.random.default_rng(seed)
    f = np.concatenate([np.stack([look(m) for m in at]) + rng.normal(0, 0.05, (len(at), D)) for _ in range(passes)])
    f /= np.linalg.norm(f, axis=1, keepdims=True)
    memory = Memory(f.astype(np.float32), np.tile(at, passes), np.repeat(np.arange(passes), len(at)), ("",) * (passes * len(at)), length)
    return {"C": memory}, look


def test_the_localiser_finds_the_place_from_nothing_and_keeps_it_through_a_blank_stretch() -> None:
    """From an even belief, one frame puts the robot within a bin or two of where it is. The
    recording's 13-22 m all look the same (a plain wall): driving through it odometry carries the
    belief, which spreads as the metres add up and narrows again once views differ."""
    memory, look = _corridor()
    m = memory["C"]
    blank = np.ones(D, np.float32) / math.sqrt(D)
    plain = (m.at_m >= 13.0) & (m.at_m < 22.0)
    f = m.features.copy()
    f[plain] = blank
    memory = {"C": Memory(f, m.at_m, m.pass_ids, m.images, m.length_m)}
    loc = Localiser(PlaceIndex(memory, 0.25))
    loc.weigh(look(12.3), {"C": 1.0}, 0.0)
    e = loc.estimate()
    assert e.vertex == "C" and abs(e.at_m - 12.3) <= 0.3 and e.confidence > 0.9, e
    for k in range(90):  # 9 m at 0.1 m a step, past the plain wall
        loc.move(0.1)
        loc.weigh(blank if 13.0 <= 12.3 + 0.1 * (k + 1) < 22.0 else look(12.3 + 0.1 * (k + 1)), {"C": 1.0}, 0.1 * (k + 1))
    e = loc.estimate()
    assert abs(e.at_m - 21.3) <= 0.5 and e.sigma_m > 0.2, e
    for k in range(20):
        loc.move(0.1)
        loc.weigh(look(22.3 + 0.1 * (k + 1)), {"C": 1.0}, 10.0 + 0.1 * (k + 1))
    e2 = loc.estimate()
    assert abs(e2.at_m - 24.3) <= 0.3 and e2.sigma_m < e.sigma_m, (e, e2)
    assert loc.index.temperature > 0  # calibrated from the passes' spread at one place


def test_a_look_alike_far_away_does_not_capture_a_belief_that_has_been_tracking() -> None:
    """The recorded frames at 40 m look exactly like the view at 10 m (two identical doors): a
    robot tracked from 5 m to 10 m stays at 10 m; a robot that has just started (an even belief)
    cannot tell the two apart and says so with a low confidence."""
    memory, look = _corridor()
    m = memory["C"]
    twin = np.abs(m.at_m - 40.0) < 1.0
    f = m.features.copy()
    f[twin] = np.stack([look(10.0 + (a - 40.0)) for a in m.at_m[twin]])
    memory = {"C": Memory(f, m.at_m, m.pass_ids, m.images, m.length_m)}
    loc = Localiser(PlaceIndex(memory, 0.25))
    loc.weigh(look(5.0), {"C": 1.0}, 0.0)
    for k in range(50):
        loc.move(0.1)
        loc.weigh(look(5.0 + 0.1 * (k + 1)), {"C": 1.0}, 0.1 * (k + 1))
    assert abs(loc.estimate().at_m - 10.0) <= 0.3, loc.estimate()
    fresh = Localiser(PlaceIndex(memory, 0.25))
    fresh.weigh(look(10.0), {"C": 1.0}, 0.0)
    assert fresh.near("C", 40.0, 1.0).mass > 0.2 and fresh.near("C", 10.0, 1.0).mass > 0.2
    assert fresh.estimate().confidence < 0.8


def test_taking_an_edge_moves_the_belief_onto_the_trajectory_it_enters() -> None:
    """``transfer``: the belief near the edge on the source moves to the entry of the target, each
    place as far from the entry as it was from the edge; the rest stays."""
    a, _ = _corridor(seed=4, length=30.0)
    b, _ = _corridor(seed=5, length=30.0)
    loc = Localiser(PlaceIndex({"A": a["C"], "B": b["C"]}, 0.25), LocaliserSettings(floor=0.0))
    loc.enter("A", 7.6, sigma_m=0.3, keep=0.0)
    loc.transfer("A", 8.0, "B", 2.0)
    e = loc.estimate()
    assert e.vertex == "B" and abs(e.at_m - 1.6) <= 0.25 and e.vertex_mass["B"] == pytest.approx(0.9, abs=0.01), e


# ---- stuck ----------------------------------------------------------------------------------------


def _view(seed: int, shift: int = 0) -> np.ndarray:
    """A camera frame of a textured corridor, panned ``shift`` pixels (the view moving past)."""
    rng = np.random.default_rng(seed)
    base = cv2.resize(rng.integers(0, 255, (30, 60, 3), dtype=np.uint8), (320, 120), interpolation=cv2.INTER_LINEAR)
    return np.ascontiguousarray(np.roll(base, shift, axis=1)[:, :160])


def test_wheels_that_turn_while_the_view_stands_still_are_stuck() -> None:
    """Commanded 0.12 m/s against a wall: the wheels slip (odometry counts the metres) but the
    camera's view does not change: stuck once they have turned wheels_turned_m and the view stayed
    unchanged for still_confirm_s, saying so. A person walking across a fifth of the view does not
    hide it; driving (the view pans) is never stuck; nor is standing still on purpose (commanded 0)."""
    s = PerceptionSettings()
    wall = _view(1)
    for person in (False, True):
        motion = ViewMotion(s)
        said = None
        for k in range(100):
            image = wall.copy()
            if person:
                image[:, (k * 3) % 120 : (k * 3) % 120 + 30] = 40  # someone walks across a fifth of the view
            said = motion.update(0.1 * k, 0.012 * k, image, 0.12)
            if said:
                break
        assert said is not None and "the camera's view did not change" in said, (person, k, said)
        assert 0.1 * k <= max(s.stuck_s, s.wheels_turned_m / 0.12) + s.still_confirm_s + 0.5, (person, k, said)
    motion = ViewMotion(s)
    assert all(motion.update(0.1 * k, 0.05 * k, _view(1, shift=2 * k), 0.5) is None for k in range(80))
    motion = ViewMotion(s)
    assert all(motion.update(0.1 * k, 0.0, wall, 0.0) is None for k in range(80))
    motion = ViewMotion(s)  # motors that stall: commanded forward, the wheels do not turn
    said = next((m for k in range(80) if (m := motion.update(0.1 * k, 0.0, wall, 0.2))), None)
    assert said is not None and "the wheels moved 0.00 m" in said


def test_a_stuck_robot_stops_and_asks_for_a_person() -> None:
    """The navigator's controller drives into a wall (the stand-in camera's view stops changing,
    odometry counts on): the navigator stops in state stuck with the reason; handed back it
    replans from the belief."""
    models = _Scripted()
    nav = Navigator(models, models.goal)
    models.drive(nav, lambda e: e.state == "follow" and models.odometry.distance > 2.0)
    wall = _view(2)
    o = models.odometry
    event = None
    for k in range(60):
        o = Odometry(o.x, o.y, o.theta, o.distance + 0.05, 0.5, 0.0)  # wheels slip: distance counts, x does not
        _, event = nav.step(Observation(wall, o, models.t + 0.1 * k, 900 + k))
        if event.state == "stuck":
            break
    assert event is not None and event.state == "stuck" and event.command == (0.0, 0.0), event
    assert event.message.startswith("stuck: commanded 0.50 m/s, the wheels turned") and "take over" in event.message
    nav.take_over()
    nav.hand_back()
    assert nav.state in ("follow", "localise") and nav.relocalisations == 1, nav.message
    event = models.drive(nav, lambda e: e.state == "follow" and e.command[0] > 0)
    assert event.estimate["vertex"] == "A" and abs(event.estimate["at_m"] - models.odometry.x) <= 0.5, event.estimate


def test_the_goal_knows_how_its_recording_turns_just_past_it() -> None:
    """``Goal.turn_after``: per pass, the largest heading change (odometry) within
    GOAL_CORNER_M past the goal's place, the median over passes. Two passes turn right a quarter
    turn 0.6 m past the place (one across the +-180 degree seam), a third a little later; a goal
    on a straight reads about 0; a recording without headings reads 0."""
    from tng_studio.navigation.bundle import GOAL_CORNER_M, Memory, _turn_after

    at = np.arange(0.0, 20.0, 0.1)

    def heading(start: float, corner_m: float) -> np.ndarray:
        return np.array([wrap_angle(start - (math.pi / 2) * min(max((d - corner_m) / 0.8, 0.0), 1.0)) for d in at])

    theta = np.concatenate([heading(0.0, 10.6), heading(-3.0, 10.6), heading(1.0, 10.9)])
    pass_ids = np.repeat([1, 2, 3], len(at))
    memory = Memory(np.zeros((3 * len(at), 4), np.float32), np.tile(at, 3), pass_ids, ("",) * (3 * len(at)), 20.0, theta)
    before_corner = _turn_after(memory, {1: 10.0, 2: 10.0, 3: 10.0})
    assert math.degrees(before_corner) == pytest.approx(-90.0, abs=1.0), math.degrees(before_corner)
    assert abs(_turn_after(memory, {1: 3.0, 2: 3.0, 3: 3.0})) < 1e-9  # a straight stretch
    assert abs(math.degrees(_turn_after(memory, {1: 10.6 - GOAL_CORNER_M - 0.3, 2: 4.0}))) < 1.0  # the corner is further on
    bare = Memory(memory.features, memory.at_m, pass_ids, memory.images, 20.0)
    assert _turn_after(bare, {1: 10.0}) == 0.0


class _PeopleHead:
    """A stand-in people head: a person straight ahead at ``ahead_m`` on the frames ``seen``
    (counted from the head's first call) says yes to, nobody on the others."""

    def __init__(self, ahead_m: float, seen: Callable[[int], bool]) -> None:
        self.ahead_m, self.seen, self.calls = ahead_m, seen, 0

    def detect(self, encoded: Any) -> tuple[list[Person]]:
        k, self.calls = self.calls, self.calls + 1
        return ([Person((60.0, 40.0, 100.0, 120.0), 0.9, self.ahead_m, 0.0)] if self.seen(k) else [],)


@pytest.mark.parametrize("run", [1, 2])
def test_a_person_seen_on_fewer_frames_running_than_confirm_frames_does_not_stop_the_robot(run: int) -> None:
    """A person in the lane on ``run`` frames in a row, then gone, then again, over and over: the
    people head's one-frame mistakes. Under ``confirm_frames`` (3) the robot slows for them and
    never stands to wait."""
    models = _Scripted()
    nav = Navigator(models, models.goal)
    models.drive(nav, lambda e: e.state == "follow" and models.odometry.distance > 1.0)
    models.people = _PeopleHead(1.0, lambda k: k % 5 < run)
    event = models.drive(nav, lambda e: e.state != "follow" or models.odometry.x > 7.0)
    assert event.state == "follow" and nav.settings.people.confirm_frames > run, (event.state, event.message)


def test_a_person_in_the_lane_on_confirm_frames_running_stops_the_robot_until_they_step_aside() -> None:
    """A person stands 1 m ahead in the lane: on the third frame running the robot stands
    ("waiting for a person"), and a second after they are gone it follows again."""
    models = _Scripted()
    nav = Navigator(models, models.goal)
    models.drive(nav, lambda e: e.state == "follow" and models.odometry.distance > 1.0)
    head = _PeopleHead(1.0, lambda k: k < 40)
    models.people = head
    event = models.drive(nav, lambda e: e.state == "wait")
    assert head.calls == nav.settings.people.confirm_frames and event.command == (0.0, 0.0), head.calls
    assert event.message.startswith("waiting for a person 1.0 m ahead"), event.message
    x = models.odometry.x
    event = models.drive(nav, lambda e: e.state == "follow")
    assert event.message.startswith("the way is clear") and head.calls >= 40 + 10, (head.calls, event.message)
    assert models.odometry.x == pytest.approx(x, abs=1e-6)  # it stood while it waited
