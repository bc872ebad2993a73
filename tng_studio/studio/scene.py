"""The 3D view: the world (floors, walls, doors, furniture) built from the world's data, the robot
with its camera frustum, and the recorded paths drawn in each trajectory's colour.

Scene nodes have stable names (``/world/walls``, ``/robot``, ``/paths/<trajectory id>``): a redraw
adds a node again under the same name, which replaces it.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Sequence

import numpy as np
import trimesh
import viser
import viser.transforms as vtf

from sim.robot import ROBOT_LENGTH, ROBOT_WIDTH, CameraSpec
from sim.world import Color, Pose2D, World

# Walls are drawn cut away at this height (metres) so the routes stay visible from above; the
# camera view shows them at their real height.
CUTAWAY_WALL_M = 1.1
PATH_Z = 0.04  # recorded paths float just above the floor
MOVES_HZ = 1.0  # the 3D view's robot moves at most this often (with the live path; see WorldScene.set_robot)
ROBOT_COLOR = (240, 190, 30)  # Husky yellow


def hex_rgb(color: str) -> tuple[int, int, int]:
    """``"#rrggbb"`` as an (r, g, b) tuple of 0..255."""
    c = color.lstrip("#")
    return (int(c[0:2], 16), int(c[2:4], 16), int(c[4:6], 16))


def _rgb255(color: Color, k: float = 1.0) -> tuple[int, int, int]:
    return tuple(int(max(0, min(255, round(c * 255 * k)))) for c in color)  # type: ignore[return-value]


def _box(center: tuple[float, float, float], size: tuple[float, float, float], yaw: float, color: tuple[int, int, int]) -> trimesh.Trimesh:
    m = np.eye(4)
    m[:3, :3] = vtf.SO3.from_z_radians(yaw).as_matrix()
    m[:3, 3] = center
    box = trimesh.creation.box(extents=size, transform=m)
    box.visual.face_colors = np.array([*color, 255], np.uint8)
    return box


def _concat(meshes: list[trimesh.Trimesh]) -> trimesh.Trimesh:
    out = trimesh.util.concatenate(meshes)
    assert isinstance(out, trimesh.Trimesh)
    return out


def yaw_wxyz(theta: float) -> np.ndarray:
    return vtf.SO3.from_z_radians(theta).wxyz


# Camera looks along its +z with +y down (OpenCV); the robot's camera looks along the robot's +x.
_CAMERA_IN_ROBOT = vtf.SO3.from_matrix(np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]))


class WorldScene:
    """Draws ``world`` into ``server.scene`` and keeps the robot and the paths up to date."""

    def __init__(self, server: viser.ViserServer, world: World, camera: CameraSpec | None = None) -> None:
        self.server, self.world = server, world
        self.camera = camera or CameraSpec()
        self._paths: set[str] = set()
        self._moves = threading.Lock()
        self._pending_robot: Pose2D | None = None
        self._last_move = 0.0
        scene = server.scene
        scene.set_up_direction("+z")
        # Without a GPU, Chromium draws WebGL in software, where image-based lighting and shadows
        # make each 3D frame cost several times what plain lights do and starve the camera stream
        # (`tng-studio bench studio` measures it; docs/results/performance.md).
        scene.configure_environment_map(hdri=None)
        scene.configure_default_lights(enabled=True, cast_shadow=False)
        self._add_world()
        self.robot = scene.add_frame("/robot", show_axes=False)
        scene.add_box(
            "/robot/body",
            color=ROBOT_COLOR,
            dimensions=(ROBOT_LENGTH, ROBOT_WIDTH, 0.32),
            position=(0.0, 0.0, 0.26),
            cast_shadow=False,
            receive_shadow=False,
        )
        scene.add_box("/robot/nose", color=(40, 40, 40), dimensions=(0.12, 0.3, 0.1), position=(ROBOT_LENGTH / 2, 0.0, 0.38))
        c = self.camera
        scene.add_camera_frustum(
            "/robot/camera",
            fov=math.radians(c.vfov_deg),
            aspect=c.width / c.height,
            scale=0.45,
            color=(30, 30, 30),
            wxyz=_CAMERA_IN_ROBOT.wxyz,
            position=(c.forward, 0.0, c.height_m),
        )

    def _add_world(self) -> None:
        w = self.world
        floors = [
            _box(
                ((f.min[0] + f.max[0]) / 2, (f.min[1] + f.max[1]) / 2, -0.02),
                (f.max[0] - f.min[0], f.max[1] - f.min[1], 0.02),
                0.0,
                _rgb255(f.color, 1.1),
            )
            for f in w.floors
        ]
        base = _box((w.size[0] / 2, w.size[1] / 2, -0.05), (w.size[0], w.size[1], 0.02), 0.0, (236, 236, 232))
        self.server.scene.add_mesh_trimesh("/world/floor", _concat([base, *floors]), cast_shadow=False, receive_shadow=False)
        walls = []
        for wall in w.walls:
            yaw = math.atan2(wall.direction[1], wall.direction[0])
            color = tuple((a + b) / 2 for a, b in zip(wall.left_color, wall.right_color, strict=True))
            h = min(wall.height, CUTAWAY_WALL_M)
            for s0, s1 in w.solid_spans(wall):
                cx, cy = wall.point_at((s0 + s1) / 2)
                walls.append(_box((cx, cy, h / 2), (s1 - s0, wall.thickness, h), yaw, _rgb255(color, 0.85)))  # type: ignore[arg-type]
        for door in w.doors:
            wall = w.wall(door.wall)
            yaw = math.atan2(wall.direction[1], wall.direction[0])
            nx, ny = -wall.direction[1], wall.direction[0]
            side = 1.0 if door.side == "left" else -1.0
            cx, cy = wall.point_at(door.at)
            off = side * (wall.thickness / 2 + 0.02)
            walls.append(_box((cx + nx * off, cy + ny * off, 0.5), (door.width, 0.03, 1.0), yaw, _rgb255(door.color)))
        self.server.scene.add_mesh_trimesh("/world/walls", _concat(walls), cast_shadow=False, receive_shadow=False)
        props = [_box((p.pose.x, p.pose.y, p.size[2] / 2), p.size, p.pose.theta, _rgb255(p.color)) for p in w.props if p.size[2] > 0.01]
        if props:
            self.server.scene.add_mesh_trimesh("/world/props", _concat(props), cast_shadow=False, receive_shadow=False)

    def set_robot(self, pose: Pose2D, now: bool = False) -> None:
        """Move the robot in the 3D view: at once with ``now`` (a reset), else at most
        :data:`MOVES_HZ` times a second (the rest waits for :meth:`flush`, which the UI ticker calls).
        Each change makes the page redraw the 3D view for a quarter of a second, and without a GPU
        Chromium's software WebGL then starves the camera stream and the drive keys."""
        with self._moves:
            self._pending_robot = pose
        if now:
            self.flush(force=True)
        else:
            self.flush()

    def flush(self, force: bool = False, also: Callable[[], None] | None = None) -> None:
        """Send the pending robot pose if its turn has come (or ``force``), with ``also`` (more scene
        changes) in the same update."""
        t = time.monotonic()
        with self._moves:
            due = force or also is not None or t - self._last_move >= 1.0 / MOVES_HZ
            pose = self._pending_robot if due else None
            if due:
                self._pending_robot = None
                self._last_move = t
        if pose is None and also is None:
            return
        with self.server.atomic():
            if pose is not None:
                self.robot.position = (pose.x, pose.y, 0.0)
                self.robot.wxyz = yaw_wxyz(pose.theta)
            if also is not None:
                also()

    def set_path(self, key: str, points: Sequence[tuple[float, float]], color: str, thickness: float = 0.08) -> None:
        """Draw (or replace) the path ``key`` through ``points`` (metres) in ``color`` ("#rrggbb")."""
        name = f"/paths/{key}"
        self._paths.add(key)
        if len(points) < 2:
            self.server.scene.remove_by_name(name)
            return
        p = np.array([(x, y, PATH_Z) for x, y in points], np.float32)
        segments = np.stack([p[:-1], p[1:]], axis=1)
        # A pass that jumps (a reset of the robot in between) should not draw a line across walls.
        keep = np.linalg.norm(segments[:, 1, :2] - segments[:, 0, :2], axis=1) < 1.5
        if not keep.any():
            self.server.scene.remove_by_name(name)
            return
        self.server.scene.add_line_segments(name, segments[keep], colors=hex_rgb(color), thickness=thickness)

    def remove_paths_except(self, keys: set[str]) -> None:
        for key in self._paths - keys:
            self.server.scene.remove_by_name(f"/paths/{key}")
        self._paths &= keys


def floor_point(origin: Sequence[float], direction: Sequence[float]) -> tuple[float, float] | None:
    """Where a click ray meets the floor (z = 0), or None when it points away from it."""
    oz, dz = float(origin[2]), float(direction[2])
    if abs(dz) < 1e-9 or -oz / dz <= 0:
        return None
    s = -oz / dz
    return (float(origin[0] + s * direction[0]), float(origin[1] + s * direction[1]))
