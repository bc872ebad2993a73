"""Where the 3D view's camera starts: the whole world in view, in the part of the page that the
floating controls and the camera window leave free (pure geometry, no server).

The camera looks north and down at a fixed pitch. A point of the world is in view when its pinhole
projection falls inside a rectangle of the canvas; with the camera's orientation fixed, that is a
set of linear inequalities in the camera's position, so the closest position that keeps every
corner of the world's box inside the rectangle is a small linear program. Each free rectangle the
page offers (left of the controls and above the camera window, or left of the controls and right
of it) is tried, and the one that shows the world largest is kept.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

PITCH_DEG = 60.0  # the view looks this far below the horizon, north up the screen: a map with some depth
MARGIN_PX = 12.0  # room kept between the world and the edge of the free part of the canvas
MIN_FREE_PX = 240.0  # a free rectangle narrower or lower than this is no use (a small window): ignored


@dataclass(frozen=True)
class Box:
    """A rectangle of the canvas in pixels, origin at its top left."""

    x0: float
    y0: float
    x1: float
    y1: float

    @property
    def usable(self) -> bool:
        return self.x1 - self.x0 >= MIN_FREE_PX and self.y1 - self.y0 >= MIN_FREE_PX


@dataclass(frozen=True)
class Framing:
    position: tuple[float, float, float]  # metres
    look_at: tuple[float, float, float]  # where the view's centre meets the floor (metres)
    free: Box  # the canvas rectangle the world was fitted into


def _basis(pitch_rad: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(forward, right, up) of a camera looking north, ``pitch_rad`` below the horizon, with +z up."""
    c, s = math.cos(pitch_rad), math.sin(pitch_rad)
    return np.array([0.0, c, -s]), np.array([1.0, 0.0, 0.0]), np.array([0.0, s, c])


def project(
    points: np.ndarray, position: Sequence[float] | np.ndarray, look_at: Sequence[float] | np.ndarray, fov: float, image: tuple[int, int]
) -> np.ndarray:
    """Pixel coordinates (N, 2) of world points (N, 3) seen by a pinhole camera at ``position``
    looking at ``look_at`` with +z up, vertical field of view ``fov`` (radians), on a canvas of
    ``image`` = (width, height) pixels (three.js's perspective camera, as viser's browser draws it)."""
    eye = np.asarray(position, np.float64)
    f = np.asarray(look_at, np.float64) - eye
    f /= np.linalg.norm(f)
    r = np.cross(f, (0.0, 0.0, 1.0))
    r /= np.linalg.norm(r)
    u = np.cross(r, f)
    d = np.asarray(points, np.float64) - eye
    z = d @ f
    k = (image[1] / 2) / math.tan(fov / 2)
    return np.stack([image[0] / 2 + k * (d @ r) / z, image[1] / 2 - k * (d @ u) / z], axis=1)


def world_corners(size: tuple[float, float], height: float) -> np.ndarray:
    """The eight corners (metres) of the box from the floor to ``height`` over a world of ``size``."""
    return np.array([(x, y, z) for x in (0.0, size[0]) for y in (0.0, size[1]) for z in (0.0, height)])


def _fit(corners: np.ndarray, free: Box, fov: float, image: tuple[int, int], pitch: float) -> np.ndarray | None:
    """The camera position nearest the world that projects every corner into ``free`` (None if none does)."""
    from scipy.optimize import linprog

    f, r, u = _basis(pitch)
    k = (image[1] / 2) / math.tan(fov / 2)
    a0, a1 = (free.x0 + MARGIN_PX - image[0] / 2) / k, (free.x1 - MARGIN_PX - image[0] / 2) / k
    b0, b1 = (image[1] / 2 - (free.y1 - MARGIN_PX)) / k, (image[1] / 2 - (free.y0 + MARGIN_PX)) / k
    if a1 <= a0 or b1 <= b0:
        return None
    # A corner P is in view when a0 ≤ x/z ≤ a1 and b0 ≤ y/z ≤ b1, with x, y, z its coordinates along
    # right, up and forward from the camera C: each is n · C ≤ n · P for one normal n.
    normals = [r - a0 * f, a1 * f - r, u - b0 * f, b1 * f - u]
    a_ub = np.array([n for n in normals for _ in corners])
    b_ub = np.array([n @ p for n in normals for p in corners])
    # ...and in front of the camera (z > 0); as close as those allow: the largest C · f.
    a_ub = np.vstack([a_ub, np.tile(f, (len(corners), 1))])
    b_ub = np.concatenate([b_ub, corners @ f - 1.0])
    done = linprog(-f, A_ub=a_ub, b_ub=b_ub, bounds=[(None, None)] * 3, method="highs")
    return np.asarray(done.x) if done.success else None


def _centred(c: np.ndarray, corners: np.ndarray, free: Box, fov: float, image: tuple[int, int], pitch: float) -> np.ndarray:
    """``c`` moved across the view (its distance kept) so that the world's picture sits in the middle
    of ``free``: the nearest position leaves it against one edge where the other way has room."""
    f, r, u = _basis(pitch)
    k = (image[1] / 2) / math.tan(fov / 2)
    nearest = c
    for _ in range(4):  # perspective makes one shift slightly uneven: a few rounds settle it
        look = c + f * (c[2] / math.sin(pitch))
        p = project(corners, c, look, fov, image)
        depth = float(np.mean((corners - c) @ f))
        dx = (free.x0 + free.x1) / 2 - (p[:, 0].min() + p[:, 0].max()) / 2
        dy = (free.y0 + free.y1) / 2 - (p[:, 1].min() + p[:, 1].max()) / 2
        c = c - r * (dx * depth / k) + u * (dy * depth / k)
    p = project(corners, c, c + f * (c[2] / math.sin(pitch)), fov, image)
    inside = (p[:, 0] >= free.x0).all() and (p[:, 0] <= free.x1).all() and (p[:, 1] >= free.y0).all() and (p[:, 1] <= free.y1).all()
    return c if inside else nearest


def frame_world(
    size: tuple[float, float],
    height: float,
    image: tuple[int, int],
    fov: float,
    controls_px: float,
    camera_window: tuple[float, float] = (0.0, 0.0),
    pitch_deg: float = PITCH_DEG,
) -> Framing:
    """The camera that shows the whole world (``size`` metres, walls up to ``height``) as large as
    possible on a canvas of ``image`` = (width, height) pixels with vertical field of view ``fov``
    (radians), beside the controls floating over its right ``controls_px`` and the camera window
    (width, height in pixels) at its bottom left. A canvas too small to leave room beside them gets
    the world in the whole canvas."""
    w, h = float(image[0]), float(image[1])
    left = w - controls_px
    cw, ch = camera_window
    candidates = [Box(0.0, 0.0, left, h - ch), Box(cw, 0.0, left, h)] if cw > 0 and ch > 0 else [Box(0.0, 0.0, left, h)]
    candidates = [b for b in candidates if b.usable] or [Box(0.0, 0.0, w, h)]
    pitch = math.radians(pitch_deg)
    corners = world_corners(size, height)
    f = _basis(pitch)[0]
    best: tuple[float, np.ndarray, Box] | None = None
    for free in candidates:
        c = _fit(corners, free, fov, (int(w), int(h)), pitch)
        if c is not None and (best is None or c @ f > best[0]):
            best = (float(c @ f), c, free)
    if best is None:  # no rectangle fits (a degenerate canvas): from high above the centre
        centre = np.array([size[0] / 2, size[1] / 2, 0.0])
        c = centre - f * 2.0 * max(size)
        best = (0.0, c, candidates[0])
    c, free = _centred(best[1], corners, best[2], fov, (int(w), int(h)), pitch), best[2]
    reach = c[2] / math.sin(pitch)  # along the view to the floor
    look = c + f * reach
    return Framing((float(c[0]), float(c[1]), float(c[2])), (float(look[0]), float(look[1]), 0.0), free)
