"""People are waited for: the people head, trained on simulator views with people placed at known
places, finds a person in the robot's lane and how far they stand; the navigator slows, stands
while someone is in its way, says so, and goes on once they have stepped aside."""

from __future__ import annotations

import dataclasses
import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from sim.bullet import CameraSpec
from sim.geometry import Polyline
from sim.sim import Sim, SimConfig
from sim.world import Pedestrian, Pose2D, load_world
from tng_studio.jobs import JobContext
from tng_studio.learning.encoder import load_encoder
from tng_studio.learning.people import load_people
from tng_studio.learning.people_data import FIRST_BODY, _with_bodies, job_people
from tng_studio.navigation.bundle import NavigationModels
from tng_studio.navigation.episode import EpisodeSpec, run_episode
from tng_studio.store import ProjectStore


@pytest.fixture(scope="module")
def people_loops(taught_loops: tuple[object, str], tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A copy of ``taught_loops`` with a people head trained by its job, with its defaults."""
    projects, name = taught_loops
    root = tmp_path_factory.mktemp("people") / "lp"
    shutil.copytree(Path(str(projects)) / name, root)
    with ProjectStore.open(root) as store, open(root.parent / "job.log", "w") as log:
        assert job_people(JobContext(store, store.add_job("people", {}), log)) is not None
    return root


def test_the_people_head_finds_a_person_ahead_and_how_far_and_nobody_in_an_empty_corridor(people_loops: Path) -> None:
    with ProjectStore.open(people_loops) as store:
        record = store.current_model("people")
        assert record is not None
        held = record.meta["metrics"]["held_out"]
        # Per frame, of the people in the robot's way on held-out poses (a person walking up is seen
        # on many frames), and few people where there are none.
        assert held["recall_in_the_way"] >= 0.7 and held["false_per_empty_image"] <= 0.1, held
        encoder = load_encoder()
        head = load_people(store, record, encoder.id, encoder.input_size)
        world = load_world(store.world)
    line = Polyline.of(world.route("L1").waypoints, world.route("L1").closed)
    cam = CameraSpec()
    found_at = []
    with Sim(_with_bodies(world), SimConfig()) as sim:
        for s in (6.0, 18.0, 30.0):
            robot = line.pose_at(s)
            if not line.straight_at(s, 3.0):
                continue
            ahead = line.pose_at(s + cam.forward + 2.0)  # a person 2 m ahead of the camera, in the lane
            person = Pose2D(ahead.x, ahead.y, ahead.theta + math.pi)
            image = sim.render_people(robot, [(FIRST_BODY, person)])
            empty = sim.render_people(robot, [])
            people, nobody = head.detect(encoder.encode(np.stack([image, empty])))
            assert not [p for p in nobody if p.distance_m < 4.0], nobody
            assert people, f"nobody found 2 m ahead at L1:{s}"
            nearest = min(people, key=lambda p: p.distance_m)
            assert abs(nearest.distance_m - 2.0) < 0.6 and abs(nearest.lateral_m) < 0.4, nearest
            found_at.append(s)
    assert found_at


def test_the_navigator_waits_for_a_person_in_its_way_and_goes_on_once_they_step_aside(people_loops: Path) -> None:
    """A person walks down L1's lane towards the robot. The robot slows, stands ("waiting for a
    person"), the person steps round it, and it goes on to its goal, with no take-over for them."""
    with ProjectStore.open(people_loops) as store:
        models = NavigationModels.load(store)
        assert models.people is not None
        world = load_world(store.world)
        line = Polyline.of(world.route("L1").waypoints, world.route("L1").closed)
        start, goal = 3.0, 30.0
        walk = [tuple(line.point_at(s)) for s in np.arange(goal + 2.0, start + 4.0, -0.5)]  # in the robot's lane, towards it
        person = Pedestrian("coming-the-other-way", tuple((float(x), float(y)) for x, y in walk), 1.0, False)
        world = dataclasses.replace(world, pedestrians=(person,))
        states, messages = [], []

        def seen(event, human) -> None:  # type: ignore[no-untyped-def]
            states.append(event.state)
            messages.append(event.message)

        with Sim(world, SimConfig()) as sim:
            result = run_episode(sim, models, EpisodeSpec("L1", start, "L1", goal, 0), on_event=seen)
    waits = [m for s, m in zip(states, messages, strict=True) if s == "wait"]
    assert waits and waits[0].startswith("waiting for a person"), sorted(set(states))
    after = states[states.index("wait") :]
    assert "follow" in after or "approach" in after, "it never went on after waiting"
    assert not [k for k in result.takeovers if "obstacle" in k["reason"]], result.takeovers
    assert result.success, result.reason
