"""The simulator: real renders and real physics, deterministic for a seed, with ground truth kept
apart from what the robot senses."""

from __future__ import annotations

import dataclasses
import itertools
import math
import subprocess
import sys

import numpy as np
import pytest

from sim.expert import Expert, HumanNoise
from sim.geometry import Polyline
from sim.robot import ROBOT_WIDTH, CameraSpec, Command, Observation, Robot
from sim.sim import Sim, SimConfig
from sim.variations import apply_variation
from sim.world import Pose2D, World, parse_world


def drive(sim: Sim, expert: Expert, steps: int) -> list[Observation]:
    out = []
    for _ in range(steps):
        out.append(sim.step(expert.act(sim.pose, sim.dt)))
    return out


def test_observation_is_image_odometry_and_time_only(office: World) -> None:
    with Sim(office) as sim:
        obs = sim.reset(0, "T1")
        assert {f.name for f in dataclasses.fields(obs)} == {"image", "odometry", "t", "step"}
        assert obs.image.shape == (120, 160, 3) and obs.image.dtype == np.uint8
        obs = sim.step(Command(0.5, 0.0))
        assert obs.t == pytest.approx(0.1) and obs.step == 1


def test_the_simulator_is_a_robot_the_framework_drives_through_its_camera(office: World) -> None:
    camera = CameraSpec(width=96, height=72, hfov_deg=90.0)
    with Sim(office, SimConfig(camera=camera)) as sim:
        robot: Robot = sim  # the protocol the navigator's side is written against
        assert isinstance(sim, Robot) and robot.camera == camera and robot.dt == pytest.approx(0.1)
        sim.reset(0, "T1")
        obs = robot.step(Command(0.5, 0.0))
        assert obs.image.shape == (camera.height, camera.width, 3)


@pytest.mark.slow
def test_same_seed_gives_the_same_trajectory_and_images_bit_for_bit(office: World) -> None:
    runs = []
    for _ in range(2):
        with Sim(office) as sim:
            sim.reset(7, "T2")
            expert = Expert(office.route("T2"), noise=HumanNoise(), seed=7)
            obs = drive(sim, expert, 60)
            runs.append(([o.image for o in obs], [sim.pose]))
    (images_a, pose_a), (images_b, pose_b) = runs
    assert pose_a == pose_b
    assert all(np.array_equal(a, b) for a, b in zip(images_a, images_b, strict=True))


def test_reset_replays_the_same_episode_on_one_sim(office: World) -> None:
    with Sim(office) as sim:
        trajectories = []
        for _ in range(2):
            sim.reset(3, "T3")
            expert = Expert(office.route("T3"), noise=HumanNoise(), seed=3)
            drive(sim, expert, 40)
            trajectories.append(sim.pose)
        a, b = trajectories
        assert math.dist(a.xy, b.xy) < 1e-3 and abs(a.theta - b.theta) < 1e-3


def test_odometry_tracks_ground_truth_on_a_straight_run(office: World) -> None:
    with Sim(office, SimConfig(render=False)) as sim:
        sim.reset(0, Pose2D(8.0, 3.25, 0.0))
        for _ in range(50):
            obs = sim.step(Command(0.8, 0.0))
        truth = sim.truth
        assert truth.distance == pytest.approx(obs.odometry.distance, rel=0.03)
        assert obs.odometry.x == pytest.approx(truth.pose.x - 8.0, abs=0.15)
        assert not truth.collision


def test_speed_and_acceleration_limits(office: World) -> None:
    with Sim(office, SimConfig(render=False)) as sim:
        sim.reset(0, Pose2D(8.0, 3.25, 0.0))
        sim.step(Command(5.0, 0.0))
        assert sim.command.v == pytest.approx(sim.config.limits.max_accel * sim.dt)
        for _ in range(20):
            sim.step(Command(5.0, 9.0))
        assert sim.command.v == sim.config.limits.max_v and sim.command.w == sim.config.limits.max_w


def test_turning_in_place_follows_the_command(office: World) -> None:
    with Sim(office, SimConfig(render=False)) as sim:
        sim.reset(0, Pose2D(12.0, 3.25, 0.0))
        for _ in range(5):
            sim.step(Command(0.0, 1.0))
        turned, prev = 0.0, sim.pose.theta
        for _ in range(20):
            sim.step(Command(0.0, 1.0))
            turned += math.remainder(sim.pose.theta - prev, math.tau)
            prev = sim.pose.theta
        assert turned / 2.0 == pytest.approx(1.0, rel=0.15)
        assert sim.truth.distance < 0.6  # skid steering drifts a little while turning in place


def test_walls_are_solid(office: World) -> None:
    with Sim(office, SimConfig(render=False)) as sim:
        sim.reset(0, Pose2D(12.0, 3.25, math.pi / 2))  # facing the wing wall 1 m away
        hit = False
        for _ in range(40):
            sim.step(Command(0.8, 0.0))
            hit |= sim.truth.collision
        assert hit
        assert sim.pose.y < 4.2 - 0.075 - 0.99 / 2 + 0.05  # stopped by the wall, not through it
        assert sim.truth.clearance < 0.05


def _fov_world(angle_deg: float) -> World:
    """Two thin tall posts 6 m ahead at +-angle from the camera axis."""
    cam_x = 2.0 + CameraSpec().forward
    props = []
    for sign in (1, -1):
        y = 5.0 + sign * 6.0 * math.tan(math.radians(angle_deg))
        props.append({"kind": "box", "pose": [cam_x + 6.0, y, 0], "size": [0.05, 0.05, 2.0], "color": "#000000"})
    doc = {
        "format": "tng-world",
        "version": 1,
        "name": "fov",
        "size": [20, 20],
        "floors": [{"min": [0, 0], "max": [20, 20], "texture": "concrete", "color": "#ffffff"}],
        "walls": [{"name": "far", "from": [19, 1], "to": [19, 19], "color": "#ffffff"}],
        "props": props,
        "routes": [{"name": "R", "waypoints": [[2, 5], [10, 5]]}],
        "lighting": {"direction": [0, 0, 1], "ambient": 0.7, "diffuse": 0.3},
    }
    return parse_world(doc)


def test_camera_horizontal_field_of_view_is_70_58_degrees() -> None:
    spec = CameraSpec(width=320, height=240)
    world = _fov_world(30.0)
    with Sim(world, SimConfig(camera=spec)) as sim:
        image = sim.reset(0, Pose2D(2.0, 5.0, 0.0)).image
    row = image[spec.height // 2 + 10].astype(int).sum(axis=1)
    dark = np.flatnonzero(row < 150)
    left, right = dark[dark < spec.width // 2], dark[dark >= spec.width // 2]
    focal = (spec.width / 2) / math.tan(math.radians(70.58 / 2))
    expected = focal * math.tan(math.radians(30.0))
    assert spec.width / 2 - left.mean() == pytest.approx(expected, abs=2.0)
    assert right.mean() - spec.width / 2 == pytest.approx(expected, abs=2.0)
    assert image.shape == (240, 320, 3) and spec.vfov_deg == pytest.approx(55.92, abs=0.01)


def test_variation_changes_images_but_not_walls(office: World) -> None:
    varied = apply_variation(office, "four-weeks-later", seed=1)
    assert varied.walls == office.walls and varied.doors == office.doors and varied.routes == office.routes
    assert varied.lighting != office.lighting and varied.posters != office.posters
    assert varied.props != office.props and len(varied.pedestrians) == 3
    images = []
    for world in (office, varied):
        with Sim(world) as sim:
            images.append(sim.reset(0, "T4").image.astype(int))
    diff = np.abs(images[0] - images[1]).mean()
    assert diff > 5.0, diff
    assert apply_variation(office, "four-weeks-later", seed=1) == varied  # deterministic


def test_pedestrians_walk_and_are_obstacles(office: World) -> None:
    world = apply_variation(office, "workday", seed=2)
    with Sim(world, SimConfig(render=False)) as sim:
        sim.reset(0, "T1")
        before = [p.xy for p in sim.pedestrians]
        for _ in range(20):
            sim.step(Command(0.0, 0.0))
        after = [p.xy for p in sim.pedestrians]
        assert all(math.dist(a, b) > 1.0 for a, b in zip(before, after, strict=True))
        people = sim.pedestrians
        # Stand right in a person's path: the clearance sensor sees them.
        sim.teleport(Pose2D(people[0].x + 0.9 * math.cos(people[0].theta), people[0].y + 0.9 * math.sin(people[0].theta), 0.0))
        assert sim.truth.clearance < 0.6 and sim.truth.nearest == "person"
        assert not sim.truth.moving  # a teleported robot stands
        p = people[0]
        behind = (p.x - 1.0 * math.cos(p.theta), p.y - 1.0 * math.sin(p.theta))  # 1 m behind the person
        facing = sim.nearest_obstacle(Pose2D(*behind, p.theta))
        away = sim.nearest_obstacle(Pose2D(*behind, p.theta + math.pi))
        assert facing.kind == "person" and facing.in_view
        assert away.kind == "person" and not away.in_view  # the person behind the robot


def test_ground_truth_names_the_nearest_obstacle_and_whether_the_robot_moves(office: World) -> None:
    with Sim(office, SimConfig(render=False)) as sim:
        sim.reset(0, Pose2D(12.0, 3.25, math.pi / 2))  # facing the wing wall 1 m away
        wall = sim.truth
        assert wall.nearest == "wall" and wall.clearance == pytest.approx(sim.clearance(wall.pose)) and not wall.moving
        sim.step(Command(0.3, 0.0))
        assert sim.truth.moving
    world = _fov_world(30.0)  # two 5 cm posts, a wall far off
    post = world.props[0].pose
    with Sim(world, SimConfig(render=False)) as sim:
        gap, kind, _ = sim.nearest_obstacle(Pose2D(post.x, post.y - 0.025 - ROBOT_WIDTH / 2 - 0.1, 0.0))  # its side 0.1 m from a post
        assert kind == "furniture" and gap == pytest.approx(0.1, abs=1e-6)
        assert sim.nearest_obstacle(Pose2D(2.0, 15.0, 0.0)) == (math.inf, "", True)  # nothing within 3 m


def test_a_picture_without_people_leaves_them_out_of_that_image_only(office: World) -> None:
    """A goal picture is taken when the corridor is clear: render(people=False) shows the place
    without the person standing in it, and the person is back for the next frame."""
    world = apply_variation(office, "workday", seed=2)
    with Sim(world) as sim:
        sim.reset(0, "T1")
        p = sim.pedestrians[0]
        camera = Pose2D(p.x - 2.0 * math.cos(p.theta), p.y - 2.0 * math.sin(p.theta), p.theta)  # 2 m behind them
        with_them = sim.render(camera)
        clear = sim.render(camera, people=False)
        assert np.abs(with_them.astype(int) - clear.astype(int)).max(axis=2).astype(bool).mean() > 0.05
        assert np.array_equal(sim.render(camera), with_them)
        assert sim.pedestrians[0] == p


def test_a_person_the_robot_stands_in_front_of_waits_then_walks_round_it(office: World) -> None:
    """A robot parked in a person's way does not hold them up for ever (nor they it): they stop,
    wait, step aside and pass it without touching it, then carry on along their path."""
    from sim.sim import WALKER_PATIENCE_S

    world = apply_variation(office, "workday", seed=2)
    with Sim(world, SimConfig(render=False)) as sim:
        sim.reset(0, "T1")
        path = Polyline.of(world.pedestrians[0].path, world.pedestrians[0].closed)
        p = sim.pedestrians[0]
        robot = Pose2D(p.x + 1.2 * math.cos(p.theta), p.y + 1.2 * math.sin(p.theta), p.theta + math.pi)
        sim.teleport(robot)
        start_s = path.project(p.xy)[0]
        waited, clearances = 0.0, []
        for _ in range(int(12.0 / sim.dt)):
            before = sim.pedestrians[0]
            sim.step(Command(0.0, 0.0))
            waited += sim.dt if sim.pedestrians[0].xy == before.xy else 0.0
            clearances.append(sim.truth.clearance)
        assert WALKER_PATIENCE_S - sim.dt <= waited <= WALKER_PATIENCE_S + 2.0, waited  # stood still (to a step), then went
        end = sim.pedestrians[0]
        along = abs(path.project(end.xy)[0] - start_s)
        along = min(along, path.length - along) if path.closed else along
        assert along > 6.0 and math.dist(end.xy, robot.xy) > 3.0
        assert min(clearances) > 0.1 and not sim.collision, min(clearances)
        assert path.project(end.xy)[1] == pytest.approx(0.0, abs=0.05)  # back on its path


def test_a_person_stepping_back_onto_their_path_does_not_walk_into_the_robot(office: World) -> None:
    """A person who stepped aside steps back onto their path where the robot now stands: they stop
    short of it. (Measured in Table 2: a pedestrian is moved, not pushed, so stepping back they
    pressed a robot into the wall behind it with 300 kN, and it flew 4 m up and landed on end.)"""
    world = apply_variation(office, "workday", seed=2)
    with Sim(world, SimConfig(render=False)) as sim:
        sim.reset(0, "T1")
        walker = sim._walkers[0]  # where that one was, 1.5 m aside and stepping back
        walker.s, walker.direction, walker.offset, walker.target, walker.waited = 160.617, 1.0, 1.533, -0.168, 0.2
        robot = Pose2D(21.959, 2.894, -1.164)  # just by their path, its bumper near the wall
        sim.teleport(robot)
        touched = 0
        for _ in range(int(3.0 / sim.dt)):
            sim.step(Command(0.0, 0.0))
            touched += sim.collision
        assert touched == 0
        assert math.dist(sim.pose.xy, robot.xy) < 0.05  # nobody shoved it


def test_a_person_stepped_aside_walks_round_a_corner_of_their_path() -> None:
    """Stepped aside (passing the robot) a person goes on along their path; where it turns a
    corner they walk round it, not jump (read at the point, the 1.3 m step aside turned with the
    corner at once: 1.8 m in one step)."""
    from sim.geometry import Polyline
    from sim.sim import _Walker

    corner = Polyline.of(np.array([[0.0, 0.0], [0.0, 10.0], [-10.0, 10.0]]), closed=False)  # north, then west
    walker = _Walker(corner, speed=1.2, phase=7.0)
    for offset in (1.3, -1.3):  # inside and outside the corner
        walker.offset = offset
        poses = []
        for k in range(61):  # 7.2 m along the path, at 1.2 m/s in 0.1 s steps
            walker.s = 7.0 + 0.12 * k
            poses.append(walker.pose())
        steps = [math.dist(a.xy, b.xy) for a, b in itertools.pairwise(poses)]
        assert max(steps) < 3.0 * 0.12, (offset, max(steps))
        assert math.dist(poses[0].xy, (-offset, 7.0)) < 1e-6  # aside, on the first leg...
        assert math.dist(poses[-1].xy, (-4.2, 10.0 - offset)) < 1e-6  # ...and on the second


def test_step_before_reset_is_a_clear_error(office: World) -> None:
    with Sim(office, SimConfig(render=False)) as sim, pytest.raises(Exception, match="call reset"):
        sim.step(Command())


def test_unknown_start_names_the_choices(office: World) -> None:
    with Sim(office, SimConfig(render=False)) as sim, pytest.raises(Exception, match="known: lobby"):
        sim.reset(0, "roof")


def test_importing_sim_pulls_in_no_torch_viser_or_store() -> None:
    code = (
        "import sys, sim, sim.sim, sim.expert, sim.variations, sim.topdown, sim.bench;"
        "print(sorted(m for m in ('torch', 'viser', 'sqlite_utils', 'tng_studio') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip().splitlines()[-1] == "[]"
