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

from sim.geometry import Polyline
from sim.robot import CameraSpec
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
    found, errors, false, views = 0, [], 0, 0
    with Sim(_with_bodies(world), SimConfig()) as sim:
        for s in np.arange(2.0, line.length, 3.0):
            if not line.straight_at(float(s), 4.0):
                continue  # at a corner "ahead in the lane" is not a straight line
            robot = line.pose_at(float(s))
            empty = sim.render_people(robot, [])
            nobody = head.detect(encoder.encode(empty[None]))[0]
            false += sum(1 for p in nobody if p.distance_m < 4.0)
            for metres in (1.5, 2.0, 3.0):  # a person this far ahead of the camera, in the lane, facing it
                ahead = line.pose_at(float(s) + cam.forward + metres)
                image = sim.render_people(robot, [(FIRST_BODY, Pose2D(ahead.x, ahead.y, ahead.theta + math.pi))])
                people = [p for p in head.detect(encoder.encode(image[None]))[0] if abs(p.lateral_m) < 0.7]
                views += 1
                if people:
                    found += 1
                    errors.append(abs(min(people, key=lambda p: abs(p.distance_m - metres)).distance_m - metres))
    assert views >= 9, views
    # Per frame (about 0.56 measured on this world: docs/results/people.md): a person walking up is
    # seen on many frames, and one in two is enough to slow and stop in time (the test below).
    assert found / views >= 0.5, f"found on {found} of {views} frames"
    assert float(np.median(errors)) <= 0.6, errors
    assert false <= views // 9, f"{false} people found in {views // 3} empty corridors"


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
        states, messages, times = [], [], []

        def seen(event, human) -> None:  # type: ignore[no-untyped-def]
            states.append(event.state)
            messages.append(event.message)
            times.append(event.t)

        with Sim(world, SimConfig()) as sim:
            result = run_episode(sim, models, EpisodeSpec("L1", start, "L1", goal, 0), on_event=seen)
    waits = [m for s, m in zip(states, messages, strict=True) if s == "wait"]
    assert waits and waits[0].startswith("waiting for a person"), sorted(set(states))
    first = states.index("wait")
    went_on = next((k for k in range(first, len(states)) if states[k] in ("follow", "approach")), None)
    assert went_on is not None, "it never went on after waiting"
    # Until it has passed them no take-over for the person (the person, who walks their path to and
    # fro, may later come up from behind, out of the camera's view: not this test's subject).
    passed = times[went_on] + 10.0
    assert not [k for k in result.takeovers if "obstacle" in k["reason"] and k["t"] <= passed], result.takeovers
    assert result.success, result.reason
