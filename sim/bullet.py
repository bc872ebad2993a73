"""The one module that talks to pybullet.

:class:`BulletScene` owns one physics client (``DIRECT``, never the global state). It builds a
:class:`~sim.world.World` into bodies (textured wall and floor meshes, furniture, pedestrians), loads
the Clearpath Husky from ``pybullet_data``, drives its wheels, steps physics and renders the
onboard camera with the CPU TinyRenderer.
"""

from __future__ import annotations

import contextlib
import math
import os
import re
import shutil
import sys
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import pybullet
import pybullet_data

from sim import textures as tx
from sim.robot import ROBOT_LENGTH, ROBOT_WIDTH, CameraSpec
from sim.world import Color, Pedestrian, Pose2D, Prop, Wall, World

HUSKY_WHEELS = ("front_left_wheel", "rear_left_wheel", "front_right_wheel", "rear_right_wheel")
HUSKY_WHEEL_RADIUS = 0.17775  # m, from husky.urdf
HUSKY_TRACK = 0.5708  # m, distance between left and right wheel centres
PEDESTRIAN_SIZE = (0.3, 0.45, 1.7)  # depth, width, height in metres
SOLVER_ITERATIONS = 10


@dataclass
class _Mesh:
    """Triangles with normals and texture coordinates, built on the CPU then handed to pybullet."""

    vertices: list[list[float]] = field(default_factory=list)
    normals: list[list[float]] = field(default_factory=list)
    uvs: list[list[float]] = field(default_factory=list)
    indices: list[int] = field(default_factory=list)

    def quad(self, corners: np.ndarray, normal: np.ndarray, uv: np.ndarray) -> None:
        """Add a quad from 4 corners (counter-clockwise seen from the front) and their uvs."""
        base = len(self.vertices)
        self.vertices += [list(map(float, c)) for c in corners]
        self.normals += [list(map(float, normal))] * 4
        self.uvs += [list(map(float, t)) for t in uv]
        self.indices += [base, base + 1, base + 2, base, base + 2, base + 3]

    def box(self, center: np.ndarray, half: np.ndarray, yaw: float, uv: tuple[float, float, float, float]) -> None:
        """Add the five visible faces of an oriented box (no bottom), all mapped to one uv rect."""
        c, s = math.cos(yaw), math.sin(yaw)
        rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
        u0, v0, u1, v1 = uv
        tex = np.array([[u0, v0], [u1, v0], [u1, v1], [u0, v1]])
        hx, hy, hz = half
        faces = [  # (normal, 4 local corners counter-clockwise seen from outside)
            ((1, 0, 0), [(hx, -hy, -hz), (hx, hy, -hz), (hx, hy, hz), (hx, -hy, hz)]),
            ((-1, 0, 0), [(-hx, hy, -hz), (-hx, -hy, -hz), (-hx, -hy, hz), (-hx, hy, hz)]),
            ((0, 1, 0), [(hx, hy, -hz), (-hx, hy, -hz), (-hx, hy, hz), (hx, hy, hz)]),
            ((0, -1, 0), [(-hx, -hy, -hz), (hx, -hy, -hz), (hx, -hy, hz), (-hx, -hy, hz)]),
            ((0, 0, 1), [(-hx, -hy, hz), (hx, -hy, hz), (hx, hy, hz), (-hx, hy, hz)]),
        ]
        for normal, corners in faces:
            world = np.asarray(corners) @ rot.T + center
            self.quad(world, rot @ np.asarray(normal, float), tex)


@contextlib.contextmanager
def _quiet_stdout() -> Iterator[None]:
    """Silence Bullet's C-level warnings (the URDF importer prints one per link without inertia,
    on stdout)."""
    sys.stdout.flush()
    try:
        saved = os.dup(1)
    except OSError:
        yield
        return
    try:
        with open(os.devnull, "w") as devnull:
            os.dup2(devnull.fileno(), 1)
            yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)


# Collision filter groups. Obstacles are tested against the chassis only: walls meet at corners,
# and letting static bodies test each other would cost most of a physics step for no effect.
CHASSIS_GROUP, WHEEL_GROUP, OBSTACLE_GROUP, FLOOR_GROUP = 1, 2, 4, 8
_SPECK = '<visual><origin xyz="0 0 -1"/><geometry><box size="0.001 0.001 0.001"/></geometry></visual>'
_TINY_INERTIA = '<inertial><mass value="0.001"/><inertia ixx="1e-6" ixy="0" ixz="0" iyy="1e-6" iyz="0" izz="1e-6"/></inertial>'
_COSMETIC_LINKS = ("imu_link", "top_plate_link", "user_rail_link", "front_bumper_link", "rear_bumper_link")


def husky_urdf() -> str:
    """The Clearpath Husky URDF from ``pybullet_data``, prepared for a fast camera simulation.

    Kinematics, masses, inertia and wheel joints are as shipped. Changes, each for speed or fidelity
    (their cost is printed by ``tng-studio bench sim``; figures in docs/results/performance.md):
    - visual meshes become a speck below the floor: the camera cannot see the robot from its mount,
      and TinyRenderer would rasterise them every frame (half the render time at 160x120);
    - the fixed links without collision (IMU, top plate, rail, bumpers) are dropped, and the
      massless root gets a negligible inertia (Bullet would give each 1 kg and 1 kg·m², which
      slowed turning several-fold), which also makes each physics step cheaper;
    - the wheels touch the floor as spheres of the same radius instead of cylinders (a sphere-plane
      contact is far cheaper than a cylinder's) and collide with nothing else; the chassis box is widened and lengthened to the
      real 0.99 m x 0.67 m footprint, wheels and bumpers included, so walls meet the robot where
      its wheels and bumpers are.
    """
    src = Path(pybullet_data.getDataPath()) / "husky" / "husky.urdf"
    text = src.read_text()
    text = re.sub(r"<visual>.*?</visual>", _SPECK, text, flags=re.S)
    for name in _COSMETIC_LINKS:
        text = re.sub(rf'<link name="{name}"\s*/>', "", text)
        text = re.sub(rf'<link name="{name}">.*?</link>', "", text, flags=re.S)
        text = re.sub(
            rf'<joint name="[^"]+" type="fixed">(?:(?!</joint>).)*?<child link="{name}"/>.*?</joint>',
            "",
            text,
            flags=re.S,
        )
    text = re.sub(r'<link name="([^"]+)"\s*/>', lambda m: f'<link name="{m.group(1)}">{_TINY_INERTIA}</link>', text)
    text = text.replace('<cylinder length="0.1143" radius="0.17775"/>', '<sphere radius="0.17775"/>')
    text = text.replace('<box size="1.0074 0.5709 0.2675"/>', f'<box size="{ROBOT_LENGTH} {ROBOT_WIDTH} 0.2675"/>')
    if "<sphere" not in text or f"{ROBOT_WIDTH} 0.2675" not in text:
        raise RuntimeError(f"{src}: unexpected Husky URDF; update sim.bullet.husky_urdf for this pybullet_data")
    return text.replace('filename="meshes/', f'filename="{src.parent / "meshes"}/')


class BulletScene:
    """A world built in one pybullet client, with the Husky and the pedestrians in it."""

    def __init__(self, world: World, camera: CameraSpec, physics_hz: int = 240, tile: float = 1e9) -> None:
        self.world = world
        self.tile = tile  # metres; split floors and walls into quads of at most this size
        self.camera = camera
        self._tmp = Path(tempfile.mkdtemp(prefix="tng-sim-"))
        self.client = pybullet.connect(pybullet.DIRECT)
        try:
            self._build(physics_hz)
        except BaseException:
            self.close()
            raise

    # ---- building ----------------------------------------------------------------------------

    def _build(self, physics_hz: int) -> None:
        p, cid = pybullet, self.client
        p.setGravity(0, 0, -9.81, physicsClientId=cid)
        p.setTimeStep(1.0 / physics_hz, physicsClientId=cid)
        # With cone friction the skid-steered Husky turns in place at about half the commanded
        # rate; the pyramid approximation lets the wheels slip sideways as real ones do.
        p.setPhysicsEngineParameter(enableConeFriction=0, physicsClientId=cid)
        # 10 solver iterations instead of 50 halve the cost of a step; the Husky's turn rates and
        # odometry agree with the 50-iteration solution to within 5%.
        p.setPhysicsEngineParameter(numSolverIterations=SOLVER_ITERATIONS, physicsClientId=cid)
        # A body without a visual shape is drawn from its collision shapes; give collision-only
        # bodies a speck of a visual so that the renderer skips them.
        self._speck = p.createVisualShape(p.GEOM_BOX, halfExtents=[1e-3] * 3, visualFramePosition=[0, 0, -1.0], physicsClientId=cid)
        ground = p.createCollisionShape(p.GEOM_PLANE, physicsClientId=cid)
        self.ground = p.createMultiBody(0, ground, self._speck, [0, 0, 0], useMaximalCoordinates=True, physicsClientId=cid)
        self.static_bodies: list[int] = []  # walls and furniture: what the robot can hit
        for i, floor in enumerate(self.world.floors):
            self._build_floor(i, floor.min, floor.max, floor.texture, floor.color)
        for wall in self.world.walls:
            self._build_wall(wall)
        for i, prop in enumerate(self.world.props):
            self._build_prop(i, prop)
        self.pedestrians = [self._build_pedestrian(i, ped) for i, ped in enumerate(self.world.pedestrians)]
        self._load_husky()
        near, far = self.camera.near, self.camera.far
        self._projection = p.computeProjectionMatrixFOV(
            self.camera.vfov_deg, self.camera.width / self.camera.height, near, far, physicsClientId=cid
        )
        light = self.world.lighting
        self._light = {
            "lightDirection": list(light.direction),
            "lightColor": list(light.color),
            "lightAmbientCoeff": light.ambient,
            "lightDiffuseCoeff": light.diffuse,
            "lightSpecularCoeff": light.specular,
        }

    def _texture(self, image: np.ndarray, name: str) -> int:
        path = self._tmp / f"{name}.png"
        cv2.imwrite(str(path), image[:, :, ::-1])
        return int(pybullet.loadTexture(str(path), physicsClientId=self.client))

    def _mesh_body(self, mesh: _Mesh, texture: int, collision: int = -1) -> int:
        """A static body drawn as ``mesh``; with a collision shape it is also an obstacle. (Each
        wall or prop is one body holding both: a body without a visual shape would be drawn from
        its collision shapes, and the renderer pays for every extra body.)"""
        p, cid = pybullet, self.client
        shape = p.createVisualShape(
            p.GEOM_MESH,
            vertices=mesh.vertices,
            indices=mesh.indices,
            uvs=mesh.uvs,
            normals=mesh.normals,
            physicsClientId=cid,
        )
        body = int(p.createMultiBody(0, collision, shape, [0, 0, 0], useMaximalCoordinates=True, physicsClientId=cid))
        p.changeVisualShape(body, -1, textureUniqueId=texture, rgbaColor=[1, 1, 1, 1], physicsClientId=cid)
        if collision >= 0:
            self.static_bodies.append(body)
        return body

    def _boxes(self, boxes: list[tuple[list[float], list[float], float]]) -> int:
        """A static compound collision shape of boxes given as (half extents, centre, yaw)."""
        p = pybullet
        return int(
            p.createCollisionShapeArray(
                [p.GEOM_BOX] * len(boxes),
                halfExtents=[b[0] for b in boxes],
                collisionFramePositions=[b[1] for b in boxes],
                collisionFrameOrientations=[p.getQuaternionFromEuler([0, 0, b[2]]) for b in boxes],
                physicsClientId=self.client,
            )
        )

    def _build_floor(self, i: int, lo: tuple[float, float], hi: tuple[float, float], kind: str, color: Color) -> None:
        width, depth = hi[0] - lo[0], hi[1] - lo[1]
        image = tx.floor(kind, color, width, depth, tx.seed_of(self.world.seed, "floor", i))
        mesh = _Mesh()
        nx, ny = max(1, math.ceil(width / self.tile)), max(1, math.ceil(depth / self.tile))
        z = 0.001 * (1 + i % 3)
        for ix in range(nx):
            for iy in range(ny):
                x0, x1 = lo[0] + width * ix / nx, lo[0] + width * (ix + 1) / nx
                y0, y1 = lo[1] + depth * iy / ny, lo[1] + depth * (iy + 1) / ny
                corners = np.array([[x0, y0, z], [x1, y0, z], [x1, y1, z], [x0, y1, z]])
                uv = np.array(
                    [
                        [ix / nx, iy / ny],
                        [(ix + 1) / nx, iy / ny],
                        [(ix + 1) / nx, (iy + 1) / ny],
                        [ix / nx, (iy + 1) / ny],
                    ]
                )
                mesh.quad(corners, np.array([0.0, 0.0, 1.0]), uv)
        self._mesh_body(mesh, self._texture(image, f"floor{i}"))

    def wall_side_image(self, wall: Wall, side: str) -> np.ndarray:
        """One side of a wall with its doors, posters and signs, as the viewer sees it."""
        world, length = self.world, wall.length
        color = wall.left_color if side == "left" else wall.right_color
        base = tx.wall_base(wall.texture, color, length, wall.height, tx.seed_of(world.seed, wall.name, side))

        def u_of(at: float) -> float:  # viewer's left edge is the wall's end for the left side
            return length - at if side == "left" else at

        decals: list[tx.Decal] = []
        for k, door in enumerate(d for d in world.doors if d.wall == wall.name and d.side == side):
            img = tx.door(door.width, 2.05, door.color, tx.seed_of(world.seed, wall.name, "door", k))
            decals.append(tx.Decal(img, u_of(door.at), 2.05 / 2))
            if door.sign:
                plate = tx.plate(door.sign, seed=tx.seed_of(world.seed, door.sign))
                decals.append(tx.Decal(plate, u_of(door.at) + door.width / 2 + 0.28, 1.55))
        for p in world.posters:
            if p.wall == wall.name and p.side == side:
                decals.append(tx.Decal(tx.poster(p.style, p.size[0], p.size[1], p.seed, p.text), u_of(p.at), p.z))
        for s in world.signs:
            if s.wall == wall.name and s.side == side:
                width = max(0.32, 0.09 * len(s.text))
                decals.append(tx.Decal(tx.plate(s.text, width, 0.16, tx.seed_of(s.text)), u_of(s.at), s.z))
        return tx.compose(base, decals)

    def _faces_a_floor(self, wall: Wall, side: str, s0: float, s1: float) -> bool:
        """Whether any floor lies in front of this side of the span. Sides facing no floor (the
        inside of a closed block of rooms) can never be seen, and are not built: TinyRenderer
        rasterises every triangle in view, hidden or not."""
        d = np.array(wall.direction)
        normal = np.array([-d[1], d[0]]) * (1.0 if side == "left" else -1.0)
        offset = wall.thickness / 2 + 0.2
        for s in np.linspace(s0, s1, max(2, int((s1 - s0) / 0.5) + 1)):
            x, y = np.array(wall.point_at(float(s))) + normal * offset
            for f in self.world.floors:
                if f.min[0] <= x <= f.max[0] and f.min[1] <= y <= f.max[1]:
                    return True
        return not self.world.floors  # a world without floors: build everything

    def _build_wall(self, wall: Wall) -> None:
        left = self.wall_side_image(wall, "left")
        right = self.wall_side_image(wall, "right")
        h = left.shape[0]
        cap = np.empty((4, left.shape[1], 3), np.uint8)
        cap[:] = (np.array(wall.right_color) * 200).astype(np.uint8)
        atlas = np.vstack([left, right, cap])
        rows = atlas.shape[0]

        def rect(row0: float, row1: float, u0: float, u1: float) -> np.ndarray:
            """uvs of a quad (bottom-left, bottom-right, top-right, top-left) over atlas rows
            row0 (top) to row1 (bottom); texture v runs up from the image's bottom row."""
            vb, vt = 1.0 - row1 / rows, 1.0 - row0 / rows
            return np.array([[u0, vb], [u1, vb], [u1, vt], [u0, vt]])

        d = np.array([*wall.direction, 0.0])
        n_left = np.array([-d[1], d[0], 0.0])
        length, half_t = wall.length, wall.thickness / 2
        up = np.array([0.0, 0.0, wall.height])
        start = np.array([*wall.start, 0.0])
        cap_uv = rect(2 * h + 0.5, 2 * h + 3.5, 0.0, 1.0)
        mesh = _Mesh()
        for s0, s1 in self.world.solid_spans(wall):
            see_left = self._faces_a_floor(wall, "left", s0, s1)
            see_right = self._faces_a_floor(wall, "right", s0, s1)
            n = max(1, math.ceil((s1 - s0) / self.tile))
            for k in range(n):
                a, b = s0 + (s1 - s0) * k / n, s0 + (s1 - s0) * (k + 1) / n
                pa, pb = start + d * a, start + d * b
                if see_left:  # seen from the left, u runs from the wall's end to its start
                    la, lb = pa + n_left * half_t, pb + n_left * half_t
                    mesh.quad(
                        np.array([lb, la, la + up, lb + up]),
                        n_left,
                        rect(0, h, (length - b) / length, (length - a) / length),
                    )
                if see_right:
                    ra, rb = pa - n_left * half_t, pb - n_left * half_t
                    mesh.quad(np.array([ra, rb, rb + up, ra + up]), -n_left, rect(h, 2 * h, a / length, b / length))
            # End caps show at openings and free wall ends; wall tops are above the camera.
            for s, sign in ((s0, -1.0), (s1, 1.0)):
                pc = start + d * s
                c0, c1 = pc - n_left * half_t, pc + n_left * half_t
                if sign < 0:
                    c0, c1 = c1, c0
                mesh.quad(np.array([c0, c1, c1 + up, c0 + up]), d * sign, cap_uv)
        boxes = []
        yaw = math.atan2(d[1], d[0])
        for s0, s1 in self.world.solid_spans(wall):
            cx, cy = wall.point_at((s0 + s1) / 2)
            boxes.append(([(s1 - s0) / 2, half_t, wall.height / 2], [cx, cy, wall.height / 2], yaw))
        collision = self._boxes(boxes) if boxes else -1
        self._mesh_body(mesh, self._texture(atlas, f"wall-{wall.name}"), collision)

    def _build_prop(self, i: int, prop: Prop) -> None:
        """Furniture from a few boxes, coloured through a small palette texture."""
        l, w, h = prop.size
        base = np.array(prop.color)
        palette = [base, base * 0.7, np.clip(base * 1.25, 0, 1), np.array([0.2, 0.2, 0.22])]
        if prop.kind == "plant":
            palette = [np.array([0.55, 0.35, 0.25]), base, base * 0.75, base * 1.1]
        atlas = np.vstack([tx.solid(tuple(c.clip(0, 1)), 8, tx.seed_of(self.world.seed, "prop", i, k)) for k, c in enumerate(palette)])

        def cell(k: int) -> tuple[float, float, float, float]:
            return (0.1, 1 - (k * 8 + 7) / 32, 0.9, 1 - (k * 8 + 1) / 32)

        mesh = _Mesh()
        x, y, yaw = prop.pose.x, prop.pose.y, prop.pose.theta
        c, s = math.cos(yaw), math.sin(yaw)

        def part(lx: float, ly: float, z0: float, hl: float, hw: float, hh: float, k: int) -> None:
            center = np.array([x + c * lx - s * ly, y + s * lx + c * ly, z0 + hh])
            mesh.box(center, np.array([hl, hw, hh]), yaw, cell(k))

        if prop.kind == "table":
            part(0, 0, h - 0.04, l / 2, w / 2, 0.02, 0)
            for sx in (-1, 1):
                for sy in (-1, 1):
                    part(sx * (l / 2 - 0.06), sy * (w / 2 - 0.06), 0, 0.025, 0.025, (h - 0.04) / 2, 3)
        elif prop.kind == "chair":
            part(0, 0, 0.42, l / 2, w / 2, 0.03, 0)
            part(-l / 2 + 0.03, 0, 0.48, 0.03, w / 2, (h - 0.48) / 2, 1)
            part(0, 0, 0, 0.03, 0.03, 0.21, 3)
        elif prop.kind in ("couch", "bench"):
            seat = 0.45 if prop.kind == "couch" else h
            part(0, 0, 0, l / 2, w / 2, seat / 2 - 0.01, 0 if prop.kind == "couch" else 3)
            if prop.kind == "couch":
                part(0, -w / 2 + 0.1, seat, l / 2, 0.1, (h - seat) / 2, 1)
                for sx in (-1, 1):
                    part(sx * (l / 2 - 0.1), 0.05, seat, 0.1, w / 2 - 0.05, 0.1, 1)
            else:
                part(0, 0, seat - 0.05, l / 2, w / 2, 0.025, 0)
        elif prop.kind == "plant":
            part(0, 0, 0, l * 0.3, w * 0.3, 0.18, 0)
            part(0, 0, 0.36, l / 2, w / 2, (h - 0.36) * 0.35, 1)
            part(0, 0, 0.36 + (h - 0.36) * 0.5, l * 0.35, w * 0.35, (h - 0.36) * 0.25, 2)
        elif prop.kind in ("shelf", "cabinet", "counter"):
            part(0, 0, 0, l / 2, w / 2, h / 2, 0)
            front = -1 if prop.kind != "counter" else 1
            levels = 4 if prop.kind == "shelf" else 2
            for k in range(1, levels):
                part(0, front * (w / 2), h * k / levels, l / 2 - 0.03, 0.01, 0.015, 1)
            if prop.kind == "counter":
                part(0, 0, h - 0.03, l / 2 + 0.02, w / 2 + 0.02, 0.02, 2)
        else:  # box
            part(0, 0, 0, l / 2, w / 2, h / 2, 0)
            part(0, 0, h * 0.45, l / 2 + 0.002, w / 2 + 0.002, 0.03, 1)
        collision = self._boxes([([l / 2, w / 2, h / 2], [x, y, h / 2], yaw)])
        self._mesh_body(mesh, self._texture(atlas, f"prop{i}"), collision)

    def _build_pedestrian(self, i: int, ped: Pedestrian) -> int:
        p, cid = pybullet, self.client
        depth, width, height = PEDESTRIAN_SIZE
        rng = np.random.default_rng(tx.seed_of(self.world.seed, "pedestrian", i))
        clothes = [tuple(rng.uniform(0.1, 0.9, 3)) for _ in range(2)]
        skin = (0.85, 0.68, 0.55)
        atlas = np.vstack([tx.solid(c, 8, i * 3 + k) for k, c in enumerate([clothes[0], clothes[1], skin, (0.15, 0.12, 0.1)])])

        def cell(k: int) -> tuple[float, float, float, float]:
            return (0.1, 1 - (k * 8 + 7) / 32, 0.9, 1 - (k * 8 + 1) / 32)

        mesh = _Mesh()
        legs = 0.85
        mesh.box(np.array([0, -0.1, legs / 2]), np.array([0.09, 0.08, legs / 2]), 0, cell(1))
        mesh.box(np.array([0, 0.1, legs / 2]), np.array([0.09, 0.08, legs / 2]), 0, cell(1))
        mesh.box(np.array([0, 0, legs + 0.3]), np.array([depth / 2, width / 2, 0.3]), 0, cell(0))
        mesh.box(np.array([0, 0, height - 0.12]), np.array([0.1, 0.09, 0.12]), 0, cell(2))
        mesh.box(np.array([-0.02, 0, height - 0.01]), np.array([0.11, 0.1, 0.025]), 0, cell(3))
        shape = p.createVisualShape(
            p.GEOM_MESH,
            vertices=mesh.vertices,
            indices=mesh.indices,
            uvs=mesh.uvs,
            normals=mesh.normals,
            physicsClientId=cid,
        )
        coll = p.createCollisionShape(
            p.GEOM_BOX,
            halfExtents=[depth / 2, width / 2, height / 2],
            collisionFramePosition=[0, 0, height / 2],
            physicsClientId=cid,
        )
        x, y = ped.path[0]
        body = p.createMultiBody(0, coll, shape, [x, y, 0], physicsClientId=cid)
        p.changeVisualShape(body, -1, textureUniqueId=self._texture(atlas, f"ped{i}"), physicsClientId=cid)
        return int(body)

    def _load_husky(self) -> None:
        p, cid = pybullet, self.client
        urdf = self._tmp / "husky_sim.urdf"
        urdf.write_text(husky_urdf())
        with _quiet_stdout():
            self.robot = int(p.loadURDF(str(urdf), [0, 0, 0.01], physicsClientId=cid))
        names = {}
        for j in range(p.getNumJoints(self.robot, physicsClientId=cid)):
            info = p.getJointInfo(self.robot, j, physicsClientId=cid)
            names[info[1].decode()] = j
        self.wheels = [names[n] for n in HUSKY_WHEELS]
        for j in self.wheels:
            p.changeDynamics(self.robot, j, lateralFriction=1.0, rollingFriction=0.0, physicsClientId=cid)
            # Wheels touch the floor only; the chassis box meets walls, furniture and people.
            p.setCollisionFilterGroupMask(self.robot, j, WHEEL_GROUP, FLOOR_GROUP, physicsClientId=cid)
        p.setCollisionFilterGroupMask(self.robot, -1, CHASSIS_GROUP, OBSTACLE_GROUP | FLOOR_GROUP, physicsClientId=cid)
        p.setCollisionFilterGroupMask(self.ground, -1, FLOOR_GROUP, CHASSIS_GROUP | WHEEL_GROUP, physicsClientId=cid)
        for body in [*self.static_bodies, *self.pedestrians]:
            p.setCollisionFilterGroupMask(body, -1, OBSTACLE_GROUP, CHASSIS_GROUP, physicsClientId=cid)

    # ---- running -----------------------------------------------------------------------------

    def set_wheel_speeds(self, left: float, right: float, max_torque: float = 100.0) -> None:
        """Wheel angular velocities in rad/s for the left and right sides."""
        pybullet.setJointMotorControlArray(
            self.robot,
            self.wheels,
            pybullet.VELOCITY_CONTROL,
            targetVelocities=[left, left, right, right],
            forces=[max_torque] * 4,
            physicsClientId=self.client,
        )

    def step_physics(self, n: int) -> None:
        for _ in range(n):
            pybullet.stepSimulation(physicsClientId=self.client)

    def reset_robot(self, pose: Pose2D) -> None:
        p, cid = pybullet, self.client
        quat = p.getQuaternionFromEuler([0, 0, pose.theta])
        p.resetBasePositionAndOrientation(self.robot, [pose.x, pose.y, 0.01], quat, physicsClientId=cid)
        p.resetBaseVelocity(self.robot, [0, 0, 0], [0, 0, 0], physicsClientId=cid)
        for j in self.wheels:
            p.resetJointState(self.robot, j, 0.0, 0.0, physicsClientId=cid)
        self.set_wheel_speeds(0.0, 0.0)

    def robot_pose(self) -> Pose2D:
        pos, quat = pybullet.getBasePositionAndOrientation(self.robot, physicsClientId=self.client)
        yaw = pybullet.getEulerFromQuaternion(quat)[2]
        return Pose2D(float(pos[0]), float(pos[1]), float(yaw))

    def wheel_angles(self) -> np.ndarray:
        """Joint angles (rad) of the four wheels in HUSKY_WHEELS order."""
        states = pybullet.getJointStates(self.robot, self.wheels, physicsClientId=self.client)
        return np.array([s[0] for s in states])

    def in_collision(self) -> bool:
        """Whether the robot touches a wall, a piece of furniture or a pedestrian."""
        p, cid = pybullet, self.client
        return any(p.getContactPoints(self.robot, body, physicsClientId=cid) for body in [*self.static_bodies, *self.pedestrians])

    def place_pedestrian(self, i: int, x: float, y: float, heading: float, z: float = 0.0) -> None:
        quat = pybullet.getQuaternionFromEuler([0, 0, heading])
        pybullet.resetBasePositionAndOrientation(self.pedestrians[i], [x, y, z], quat, physicsClientId=self.client)

    def render(self, pose: Pose2D) -> np.ndarray:
        """The onboard camera image (height, width, 3) uint8 for a robot at ``pose``."""
        cam = self.camera
        c, s = math.cos(pose.theta), math.sin(pose.theta)
        eye = [pose.x + c * cam.forward, pose.y + s * cam.forward, cam.height_m]
        pitch = math.radians(cam.pitch_deg)
        target = [eye[0] + c * math.cos(pitch), eye[1] + s * math.cos(pitch), eye[2] + math.sin(pitch)]
        view = pybullet.computeViewMatrix(eye, target, [0, 0, 1], physicsClientId=self.client)
        _, _, rgba, _, _ = pybullet.getCameraImage(
            cam.width,
            cam.height,
            view,
            self._projection,
            renderer=pybullet.ER_TINY_RENDERER,
            flags=pybullet.ER_NO_SEGMENTATION_MASK,
            shadow=0,
            physicsClientId=self.client,
            **self._light,
        )
        return np.asarray(rgba, dtype=np.uint8).reshape(cam.height, cam.width, 4)[:, :, :3].copy()

    def close(self) -> None:
        if self.client >= 0:
            with contextlib.suppress(Exception):
                pybullet.disconnect(physicsClientId=self.client)
            self.client = -1
        shutil.rmtree(self._tmp, ignore_errors=True)
