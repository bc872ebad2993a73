"""The simulator's loop: a Husky in a world, driven by ``(v, ω)`` commands at a fixed control rate.

``Sim.step`` returns an :class:`Observation` — what a real robot would have: the camera image,
wheel odometry and a timestamp. The simulator's ground truth (pose, distance, collision,
clearance) is kept apart in :attr:`Sim.truth`, for the expert, a safety driver and metrics only.
"""

from __future__ import annotations

import math
import time
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from sim.bullet import HUSKY_WHEEL_RADIUS, PEDESTRIAN_SIZE, BulletScene
from sim.errors import SimError
from sim.geometry import Polyline, rectangle_corners, rectangles_clearance, wrap_angle
from sim.robot import ROBOT_FOOTPRINT, STOP, CameraSpec, Command, Observation, Odometry
from sim.world import Pose2D, World

PEDESTRIAN_HIDDEN_Z = -50.0  # where render(people=False) puts the pedestrians for one image: under the floor, out of view
_NO_IMAGE = np.zeros((0, 0, 3), np.uint8)


@dataclass(frozen=True)
class GroundTruth:
    """The simulator's truth: never given to a learner or navigator."""

    pose: Pose2D
    distance: float  # metres travelled by the robot's centre
    collision: bool  # touching a wall, a piece of furniture or a pedestrian now
    clearance: float  # metres from the robot's footprint to the nearest obstacle
    t: float
    nearest: str = ""  # what that obstacle is: "wall", "furniture" or "person" ("" when none is within 3 m)
    nearest_in_view: bool = True  # a person: their centre is in the camera's field of view
    moving: bool = True  # the robot's applied command moves or turns it (False: it stands)


class Nearest(NamedTuple):
    """The nearest obstacle: metres from the robot's footprint, what it is, and (a person) whether
    the camera sees them."""

    clearance: float
    kind: str
    in_view: bool = True


@dataclass(frozen=True)
class RobotLimits:
    """The Husky's limits. ``track`` is the effective track of skid steering (wider than the
    0.571 m wheel spacing because the wheels slip sideways when turning), fitted in this sim so that
    turn rates follow the command."""

    max_v: float = 1.0  # m/s
    max_w: float = 2.0  # rad/s
    max_accel: float = 1.5  # m/s^2
    max_ang_accel: float = 4.0  # rad/s^2
    track: float = 0.88  # m: the effective track that makes turn rates follow the command, in place and on arcs


@dataclass(frozen=True)
class SimConfig:
    camera: CameraSpec = field(default_factory=CameraSpec)
    control_hz: int = 10
    physics_hz: int = 240
    realtime: bool = False  # pace steps to the wall clock (for a person watching)
    render: bool = True  # False: observations carry an empty image (physics-only runs, e.g. tests)
    limits: RobotLimits = field(default_factory=RobotLimits)

    def __post_init__(self) -> None:
        if self.control_hz <= 0 or self.physics_hz % self.control_hz:
            raise SimError(f"control_hz={self.control_hz}: expected a positive divisor of physics_hz={self.physics_hz}")


def _clamp(x: float, limit: float) -> float:
    """Clamp to [-limit, limit] (plain floats: np.clip costs 15 µs a call, a lot in the loop)."""
    return max(-limit, min(limit, float(x)))


MOVING_EPS = 0.01  # m/s or rad/s: an applied command below this in both stands the robot
WALKER_PATIENCE_S = 2.0  # a person the robot stands in front of waits this long, then walks round it
WALKER_PASS_M = 1.0  # ...keeping this far to the side of the robot's centre
WALKER_IN_WAY_M = 0.9  # the robot is in a person's way when its centre is this near their line, ahead of them
WALKER_SIDESTEP_MPS = 0.6  # how fast a person steps aside (and back once past)...
WALKER_CLEAR_M = 1.5  # ...once the robot's centre is this far behind them (not across its bumper)
WALKER_GAP_M = 0.05  # a person takes no step that brings them nearer the robot than this


class _Walker:
    """A pedestrian walking its path. When the robot is right in front of it, on its line, it stops;
    if the robot stays there it steps aside, as a person would, and passes it (on the side away from the robot,
    or the other side if a wall is there), then steps back onto its path."""

    def __init__(self, path: Polyline, speed: float, phase: float) -> None:
        self.path, self.speed, self.s = path, speed, phase
        self.direction = 1.0
        self.waited = 0.0
        self.offset = 0.0  # metres to the left of the path (while passing the robot)
        self.target = 0.0
        self.blocked = False  # the last step would have brought them against the robot

    def advance(
        self,
        dt: float,
        robot_xy: tuple[float, float],
        free: Callable[[Pose2D], bool] | None = None,
        gap: Callable[[Pose2D], float] | None = None,
    ) -> Pose2D:
        """One step along the path. ``gap(pose)``: metres from a person standing at ``pose`` to
        the robot; they take no step that brings them nearer it than :data:`WALKER_GAP_M` (a
        person does not walk into a robot; a pedestrian is moved kinematically, not pushed, so a step
        into the robot's place would shove it with no limit, e.g. press it into a wall)."""
        before = (self.s, self.direction, self.offset)
        here = self._step(dt, robot_xy, free)
        after = self.pose()
        if gap is not None:
            nearer = gap(after)
            self.blocked = nearer < WALKER_GAP_M and nearer < gap(here)
            if self.blocked:  # stand, and after a while walk round it (as if it stood in the way)
                self.s, self.direction, self.offset = before
                return here
        return after

    def _step(self, dt: float, robot_xy: tuple[float, float], free: Callable[[Pose2D], bool] | None) -> Pose2D:
        """Move along the path (or aside); returns where the person was."""
        here = self.pose()
        c, s = math.cos(here.theta), math.sin(here.theta)
        dx, dy = robot_xy[0] - here.x, robot_xy[1] - here.y
        ahead, lateral = dx * c + dy * s, -dx * s + dy * c
        in_way = (0 < ahead < 1.3 and abs(lateral) < WALKER_IN_WAY_M) or self.blocked  # the robot right in front, on their line
        if in_way:
            self.waited += dt
            if self.waited >= WALKER_PATIENCE_S and free is not None and abs(self.offset - self.target) < 0.05:
                self.target = self._sidestep(robot_xy, free)
                self.waited = 0.0 if self.target != 0.0 else self.waited
        elif ahead < -WALKER_CLEAR_M or math.hypot(dx, dy) > 3.0:
            self.waited, self.target = 0.0, 0.0  # well past the robot (or it moved on): back onto the path
        step = WALKER_SIDESTEP_MPS * dt
        self.offset += max(-step, min(step, self.target - self.offset))
        if not in_way:
            self.s += self.direction * self.speed * dt
            if not self.path.closed and not 0 <= self.s <= self.path.length:
                self.direction = -self.direction  # open paths are walked back and forth
                self.s = min(max(self.s, 0.0), self.path.length)
        return here

    def pose(self) -> Pose2D:
        p = self.path.pose_at(self.s)
        theta = p.theta if self.direction > 0 else p.theta + math.pi
        if self.offset == 0.0:
            return Pose2D(p.x, p.y, theta)
        # Left of the walking direction; the path's own left when walked forwards. "Left" is read
        # across the path's chord from |offset| behind to |offset| ahead, so a person stepped
        # aside walks round the path's corners; read at the point, the side would swing with the
        # corner at once and move the person metres in one step, into whatever stands there.
        a, b = self.path.point_at(self.s - abs(self.offset)), self.path.point_at(self.s + abs(self.offset))
        along = math.atan2(float(b[1] - a[1]), float(b[0] - a[0])) if np.linalg.norm(b - a) > 1e-6 else p.theta
        side = self.offset * self.direction
        return Pose2D(p.x - side * math.sin(along), p.y + side * math.cos(along), theta)

    def _sidestep(self, robot_xy: tuple[float, float], free: Callable[[Pose2D], bool]) -> float:
        """The offset (metres, + left of the walking direction) that passes the robot at
        :data:`WALKER_PASS_M`, away from it first; 0 (keep waiting) when walls allow neither."""
        here = self.pose()
        c, s = math.cos(here.theta), math.sin(here.theta)
        lateral = -(robot_xy[0] - here.x) * s + (robot_xy[1] - here.y) * c + self.offset  # robot, left of the path
        away = -1.0 if lateral > 0 else 1.0
        for target in (lateral + away * WALKER_PASS_M, lateral - away * WALKER_PASS_M):
            d = target * self.direction
            ok = True
            for k in (0.0, 0.6, 1.2, 1.8):  # free beside the robot and a little on
                q = self.path.pose_at(self.s + self.direction * k)
                ok = ok and free(Pose2D(q.x - d * math.sin(q.theta), q.y + d * math.cos(q.theta), here.theta))
            if ok:
                return target
        return 0.0


class Sim:
    """One simulated Husky in one world. Owns its pybullet client through :class:`BulletScene`."""

    def __init__(self, world: World, config: SimConfig | None = None) -> None:
        self.world = world
        self.config = config or SimConfig()
        self.scene = BulletScene(world, self.config.camera, self.config.physics_hz, tile=2.0)
        self._substeps = self.config.physics_hz // self.config.control_hz
        self.dt = 1.0 / self.config.control_hz
        self._static_obstacles = self._obstacle_corners()  # the walls' solid spans, then the props
        self._is_wall = np.arange(len(self._static_obstacles)) < len(self._static_obstacles) - len(world.props)
        self._walkers: list[_Walker] = []
        self._walker_poses: list[Pose2D] = []
        self._pose = Pose2D(0.0, 0.0, 0.0)
        self._started = False
        self.odometry_frame = ""  # names the frame odometry counts in; new at every reset and teleport

    # ---- episode -----------------------------------------------------------------------------

    def reset(self, seed: int = 0, start: Pose2D | str | None = None) -> Observation:
        """Start an episode at ``start`` (a pose, a start name, or a route name: its first pose)."""
        pose = self._resolve_start(start)
        rng = np.random.default_rng(seed)
        self.scene.reset_robot(pose)
        self._walkers = [
            _Walker(Polyline.of(p.path, p.closed), p.speed, float(rng.uniform(0, Polyline.of(p.path, p.closed).length)))
            for p in self.world.pedestrians
        ]
        self._move_walkers(0.0, pose)
        # Let the robot settle on its wheels before the clock starts.
        self.scene.step_physics(self._substeps)
        self._t, self._step_count = 0.0, 0
        self._command = STOP
        self._wheels = self.scene.wheel_angles()
        self._odom = Odometry(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        self.odometry_frame = uuid.uuid4().hex[:16]
        self._pose = self.scene.robot_pose()
        self._distance = 0.0
        self._wall_start = time.perf_counter()
        self._started = True
        return self._observe()

    def step(self, command: Command) -> Observation:
        """Apply ``command`` for one control period and return the new observation."""
        if not self._started:
            raise SimError("Sim.step called before Sim.reset; call reset(seed, start) first")
        limits, dt = self.config.limits, self.dt
        v_target = _clamp(command.v, limits.max_v)
        w_target = _clamp(command.w, limits.max_w)
        # Ramp towards the target within acceleration limits, in 4 slices of the period.
        slices = 4
        per_slice = self._substeps // slices
        v, w = self._command.v, self._command.w
        for k in range(slices):
            n = per_slice if k < slices - 1 else self._substeps - per_slice * (slices - 1)
            h = n / self.config.physics_hz
            v += _clamp(v_target - v, limits.max_accel * h)
            w += _clamp(w_target - w, limits.max_ang_accel * h)
            half = w * limits.track / 2
            self.scene.set_wheel_speeds((v - half) / HUSKY_WHEEL_RADIUS, (v + half) / HUSKY_WHEEL_RADIUS)
            self.scene.step_physics(n)
        self._command = Command(v, w)
        self._t += dt
        self._step_count += 1
        pose = self.scene.robot_pose()
        self._distance += math.dist(pose.xy, self._pose.xy)
        self._pose = pose
        self._move_walkers(dt, pose)
        self._integrate_odometry()
        if self.config.realtime:
            lag = self._wall_start + self._t - time.perf_counter()
            if lag > 0:
                time.sleep(lag)
        return self._observe()

    def teleport(self, pose: Pose2D) -> Observation:
        """Put the robot at ``pose`` (standing still) without ending the episode; odometry keeps
        counting from where it was, as a real robot's would if it were carried, so what it counted
        before no longer relates to what it counts after: :attr:`odometry_frame` changes."""
        self.scene.reset_robot(pose)
        self.odometry_frame = uuid.uuid4().hex[:16]
        self.scene.step_physics(self._substeps)
        self._pose = self.scene.robot_pose()
        self._command = STOP
        self._wheels = self.scene.wheel_angles()
        return self._observe()

    @property
    def camera(self) -> CameraSpec:
        """The onboard camera the observations' images come from."""
        return self.config.camera

    @property
    def pose(self) -> Pose2D:
        """The robot's true pose (ground truth; cheap, for the expert)."""
        return self._pose

    @property
    def pedestrians(self) -> tuple[Pose2D, ...]:
        """Where the world's pedestrians stand now, in the world's order (ground truth)."""
        return tuple(self._walker_poses)

    @property
    def collision(self) -> bool:
        """Whether the robot touches an obstacle now (ground truth; cheaper than :attr:`truth`)."""
        return self.scene.in_collision()

    @property
    def truth(self) -> GroundTruth:
        """All ground truth, including collision and clearance (costs ~0.2 ms)."""
        nearest = self.nearest_obstacle(self._pose)
        return GroundTruth(
            pose=self._pose,
            distance=self._distance,
            collision=self.scene.in_collision(),
            clearance=nearest.clearance,
            t=self._t,
            nearest=nearest.kind,
            nearest_in_view=nearest.in_view,
            moving=abs(self._command.v) > MOVING_EPS or abs(self._command.w) > MOVING_EPS,
        )

    @property
    def command(self) -> Command:
        """The command actually applied after acceleration limits."""
        return self._command

    def render(self, pose: Pose2D | None = None, people: bool = True) -> np.ndarray:
        """The camera image from the robot's pose (or any other pose, e.g. a goal); with
        ``people=False`` the pedestrians are left out of this one image (a picture taken when the
        corridor was clear). The simulation itself is not changed."""
        if people or not self._walker_poses:
            return self.scene.render(pose or self._pose)
        for i in range(len(self._walker_poses)):
            self.scene.place_pedestrian(i, 0.0, 0.0, 0.0, z=PEDESTRIAN_HIDDEN_Z)
        try:
            return self.scene.render(pose or self._pose)
        finally:
            for i, p in enumerate(self._walker_poses):
                self.scene.place_pedestrian(i, p.x, p.y, p.theta)

    def render_people(self, pose: Pose2D, people: Sequence[tuple[int, Pose2D]]) -> np.ndarray:
        """The camera image from ``pose`` with the world's pedestrians ``(index, pose)`` standing
        where given and the others out of view: a picture of people at known places. The simulation
        itself is not changed."""
        placed = dict(people)
        bad = [i for i in placed if not 0 <= i < len(self.scene.pedestrians)]
        if bad:
            raise SimError(f"render_people: pedestrian {bad[0]}, but world {self.world.name!r} has {len(self.scene.pedestrians)}")
        for i in range(len(self.scene.pedestrians)):
            if i in placed:
                self.scene.place_pedestrian(i, placed[i].x, placed[i].y, placed[i].theta)
            else:
                self.scene.place_pedestrian(i, 0.0, 0.0, 0.0, z=PEDESTRIAN_HIDDEN_Z)
        try:
            return self.scene.render(pose)
        finally:
            for i in range(len(self.scene.pedestrians)):
                if i < len(self._walker_poses):
                    p = self._walker_poses[i]
                    self.scene.place_pedestrian(i, p.x, p.y, p.theta)
                else:
                    self.scene.place_pedestrian(i, 0.0, 0.0, 0.0, z=PEDESTRIAN_HIDDEN_Z)

    def clearance(self, pose: Pose2D) -> float:
        """Metres from the robot's footprint at ``pose`` to the nearest wall, prop or pedestrian."""
        return self.nearest_obstacle(pose).clearance

    def nearest_obstacle(self, pose: Pose2D) -> Nearest:
        """The nearest obstacle to the robot's footprint at ``pose``: how far, what it is ("wall",
        "furniture" or "person"; ``Nearest(inf, "")`` when nothing is within 3 m) and, for a
        person, whether their centre is in the camera's horizontal field of view."""
        robot = rectangle_corners(pose.x, pose.y, pose.theta, *ROBOT_FOOTPRINT)
        near = np.linalg.norm(self._obstacle_centres - np.array(pose.xy), axis=1) - self._obstacle_radii < 3.0
        best = Nearest(math.inf, "")
        for kind, mask in (("wall", near & self._is_wall), ("furniture", near & ~self._is_wall)):
            if mask.any():
                gap = rectangles_clearance(robot, self._static_obstacles[mask])
                best = min(best, Nearest(gap, kind), key=lambda b: b.clearance)
        if not self._walker_poses:
            return best
        people = np.array([rectangle_corners(p.x, p.y, p.theta, PEDESTRIAN_SIZE[0], PEDESTRIAN_SIZE[1]) for p in self._walker_poses])
        gap = rectangles_clearance(robot, people)  # one call on the control loop's path; which person only when one is nearest
        if gap >= best.clearance:
            return best
        p = min(zip(self._walker_poses, people, strict=True), key=lambda wc: rectangles_clearance(robot, wc[1][None]))[0]
        camera = self.config.camera
        eye = (pose.x + camera.forward * math.cos(pose.theta), pose.y + camera.forward * math.sin(pose.theta))
        bearing = math.atan2(p.y - eye[1], p.x - eye[0]) - pose.theta
        return Nearest(gap, "person", abs(math.remainder(bearing, math.tau)) <= math.radians(camera.hfov_deg) / 2)

    def close(self) -> None:
        self.scene.close()

    def __enter__(self) -> Sim:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ---- internals ---------------------------------------------------------------------------

    def _resolve_start(self, start: Pose2D | str | None) -> Pose2D:
        if isinstance(start, Pose2D):
            return start
        if start is None:
            if self.world.starts:
                return self.world.starts[0].pose
            start = self.world.routes[0].name
        names = {s.name: s.pose for s in self.world.starts}
        if start in names:
            return names[start]
        routes = {r.name: r for r in self.world.routes}
        if start in routes:
            r = routes[start]
            return Polyline.of(r.waypoints, r.closed).pose_at(0.0)
        known = ", ".join([*names, *routes])
        raise SimError(f"start {start!r}: not a start pose or route of world {self.world.name!r}; known: {known}")

    def _obstacle_corners(self) -> np.ndarray:
        rects = []
        for wall in self.world.walls:
            yaw = math.atan2(wall.direction[1], wall.direction[0])
            for s0, s1 in self.world.solid_spans(wall):
                cx, cy = wall.point_at((s0 + s1) / 2)
                rects.append(rectangle_corners(cx, cy, yaw, s1 - s0, wall.thickness))
        for prop in self.world.props:
            rects.append(rectangle_corners(prop.pose.x, prop.pose.y, prop.pose.theta, prop.size[0], prop.size[1]))
        corners = np.array(rects)
        self._obstacle_centres = corners.mean(axis=1)
        self._obstacle_radii = np.linalg.norm(corners - self._obstacle_centres[:, None, :], axis=2).max(axis=1)
        return corners

    def _move_walkers(self, dt: float, robot: Pose2D) -> None:
        body = rectangle_corners(robot.x, robot.y, robot.theta, *ROBOT_FOOTPRINT)

        def gap(pose: Pose2D) -> float:
            if math.dist(pose.xy, robot.xy) > 2.0:
                return math.inf
            return rectangles_clearance(body, rectangle_corners(pose.x, pose.y, pose.theta, PEDESTRIAN_SIZE[0], PEDESTRIAN_SIZE[1])[None])

        self._walker_poses = [w.advance(dt, robot.xy, self._walker_free, gap) for w in self._walkers]
        for i, p in enumerate(self._walker_poses):
            self.scene.place_pedestrian(i, p.x, p.y, p.theta)

    def person_fits(self, pose: Pose2D) -> bool:
        """Whether a person standing at ``pose`` touches no wall or prop."""
        return self._walker_free(pose)

    def _walker_free(self, pose: Pose2D) -> bool:
        """Whether a person standing at ``pose`` touches no wall or prop."""
        body = rectangle_corners(pose.x, pose.y, pose.theta, PEDESTRIAN_SIZE[0], PEDESTRIAN_SIZE[1])
        near = np.linalg.norm(self._obstacle_centres - np.array(pose.xy), axis=1) - self._obstacle_radii < 2.0
        return not near.any() or rectangles_clearance(body, self._static_obstacles[near]) > 0.05

    def _integrate_odometry(self) -> None:
        wheels = self.scene.wheel_angles()
        delta = (wheels - self._wheels) * HUSKY_WHEEL_RADIUS
        self._wheels = wheels
        left, right = (delta[0] + delta[1]) / 2, (delta[2] + delta[3]) / 2
        d, dtheta = (left + right) / 2, (right - left) / self.config.limits.track
        o = self._odom
        mid = o.theta + dtheta / 2
        self._odom = Odometry(
            x=o.x + d * math.cos(mid),
            y=o.y + d * math.sin(mid),
            theta=wrap_angle(o.theta + dtheta),
            distance=o.distance + abs(d),
            v=d / self.dt,
            w=dtheta / self.dt,
        )

    def _observe(self) -> Observation:
        image = self.scene.render(self._pose) if self.config.render else _NO_IMAGE
        return Observation(image=image, odometry=self._odom, t=self._t, step=self._step_count)
