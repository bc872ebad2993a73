"""Procedural textures: wall paint, brick, panels, glass and shop fronts, floor tiles, carpet,
concrete and wood, posters, door plates and signs. Deterministic from a seed; no downloads.

Images are ``uint8`` RGB arrays, row 0 at the top. Wall textures are laid out as the viewer sees
the wall (column 0 at the viewer's left), at ``PX_PER_M`` pixels per metre.
"""

from __future__ import annotations

import zlib
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from sim.world import Color

PX_PER_M = 64  # wall textures
FLOOR_PX_PER_M = 40


def seed_of(*parts: object) -> int:
    """A stable 32-bit seed from any printable parts (Python's hash() is salted per process)."""
    return zlib.crc32("|".join(map(str, parts)).encode())


def _rgb255(color: Color) -> np.ndarray:
    return np.array(color, dtype=np.float32) * 255.0


def _smooth_noise(rng: np.random.Generator, h: int, w: int, cell: int) -> np.ndarray:
    """Low-frequency noise in [-1, 1] (random grid upsampled bicubically)."""
    gh, gw = max(2, h // cell + 2), max(2, w // cell + 2)
    grid = rng.uniform(-1, 1, size=(gh, gw)).astype(np.float32)
    return cv2.resize(grid, (w, h), interpolation=cv2.INTER_CUBIC).clip(-1, 1)


def _finish(img: np.ndarray) -> np.ndarray:
    return np.clip(img, 0, 255).astype(np.uint8)


# ---- walls -----------------------------------------------------------------------------------


def wall_base(kind: str, color: Color, width_m: float, height_m: float, seed: int) -> np.ndarray:
    """The bare surface of one side of a wall, before doors, posters and signs."""
    rng = np.random.default_rng(seed)
    w, h = max(4, round(width_m * PX_PER_M)), max(4, round(height_m * PX_PER_M))
    base = _rgb255(color)
    img = np.empty((h, w, 3), np.float32)
    img[:] = base
    if kind == "paint":
        img *= 1.0 + 0.035 * _smooth_noise(rng, h, w, 48)[..., None]
        img += rng.normal(0, 2.0, size=(h, w, 1))
    elif kind == "brick":
        bh, bw = 0.075 * PX_PER_M, 0.23 * PX_PER_M
        ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
        row = (ys // bh).astype(int)
        xoff = xs + (row % 2) * bw / 2
        col = (xoff // bw).astype(int)
        tint = rng.uniform(0.85, 1.1, size=(row.max() + 1, col.max() + 2))
        img *= tint[row, col][..., None]
        mortar = ((ys % bh) < 1.5) | ((xoff % bw) < 1.5)
        img[mortar] = (205, 200, 190)
    elif kind == "panel":
        pw = int(0.6 * PX_PER_M)
        for x0 in range(0, w, pw):
            img[:, x0 : x0 + pw] *= rng.uniform(0.9, 1.08)
            img[:, x0 : x0 + 2] *= 0.7
        img *= 1.0 + 0.05 * _smooth_noise(rng, h, w, 6)[..., None]
    elif kind == "glass":
        img[:] = base * 0.6 + np.array([120, 150, 170]) * 0.4
        grad = np.linspace(1.15, 0.85, h, dtype=np.float32)[:, None, None]
        img *= grad
        mull = int(1.2 * PX_PER_M)
        img[:, ::mull] = (70, 75, 80)
        img[: int(0.12 * PX_PER_M)] = (90, 95, 100)
        img[h - int(0.9 * PX_PER_M) : h - int(0.86 * PX_PER_M)] = (70, 75, 80)
    elif kind == "shopfront":
        _shopfront(img, rng, base)
    # skirting board along the floor
    skirt = int(0.08 * PX_PER_M)
    img[h - skirt :] = base * 0.45
    return _finish(img)


def _shopfront(img: np.ndarray, rng: np.random.Generator, base: np.ndarray) -> None:
    h, w = img.shape[:2]
    bay = int(rng.uniform(3.0, 5.0) * PX_PER_M)
    for x0 in range(0, w, bay):
        hue = rng.uniform(0, 180)
        hsv = np.array([[[hue, 200, 230]]], dtype=np.uint8)
        banner = np.asarray(cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB))[0, 0].astype(np.float32)
        top = int(0.55 * PX_PER_M)
        img[:top, x0 : x0 + bay] = banner
        window = img[top : h - int(0.3 * PX_PER_M), x0 + 6 : x0 + bay - 6]
        window[:] = np.array([150, 175, 190], np.float32) * rng.uniform(0.8, 1.1)
        # goods on display: a few coloured blocks
        for _ in range(int(rng.integers(3, 7))):
            gw, gh = int(rng.integers(8, 40)), int(rng.integers(10, 60))
            gx = int(rng.integers(0, max(1, window.shape[1] - gw)))
            gy = window.shape[0] - gh - int(rng.integers(0, 20))
            window[max(0, gy) : gy + gh, gx : gx + gw] = rng.uniform(30, 250, size=3)
        img[:, x0 : x0 + 6] = base * 0.5
        name = "".join(chr(int(c)) for c in rng.integers(65, 91, size=int(rng.integers(4, 8))))
        _put_text(img, name, (x0 + 12, top - 10), cv2.FONT_HERSHEY_DUPLEX, 1.0, (255, 255, 255), 2)


def poster(style: str, width_m: float, height_m: float, seed: int, text: str | None = None) -> np.ndarray:
    """A poster image sized for the wall texture."""
    rng = np.random.default_rng(seed)
    w, h = max(8, int(width_m * PX_PER_M)), max(8, int(height_m * PX_PER_M))
    img = np.full((h, w, 3), 245, np.float32)
    palette = rng.uniform(20, 240, size=(6, 3))
    if style == "abstract":
        img[:] = palette[0]
        for _ in range(int(rng.integers(4, 9))):
            c = tuple(float(v) for v in palette[int(rng.integers(1, 6))])
            if rng.random() < 0.5:
                center = (int(rng.integers(0, w)), int(rng.integers(0, h)))
                cv2.circle(img, center, int(rng.integers(4, max(5, w // 2))), c, -1, cv2.LINE_AA)
            else:
                p0 = (int(rng.integers(0, w)), int(rng.integers(0, h)))
                p1 = (int(rng.integers(0, w)), int(rng.integers(0, h)))
                cv2.rectangle(img, p0, p1, c, -1)
    elif style == "chart":
        n = int(rng.integers(4, 9))
        bw = (w - 12) // n
        for i in range(n):
            bh = int(rng.uniform(0.15, 0.8) * (h - 20))
            cv2.rectangle(img, (6 + i * bw, h - 8 - bh), (6 + (i + 1) * bw - 3, h - 8), tuple(map(float, palette[i % 6])), -1)
        cv2.line(img, (5, h - 7), (w - 5, h - 7), (40, 40, 40), 1)
        pts = np.stack([np.linspace(6, w - 6, 8), rng.uniform(8, h * 0.5, 8)], 1).astype(np.int32)
        cv2.polylines(img, [pts], False, (200, 30, 30), 2, cv2.LINE_AA)
    elif style == "photo":
        sky, ground = palette[0], palette[1] * 0.6
        horizon = int(h * rng.uniform(0.4, 0.65))
        img[:horizon] = np.linspace(sky * 1.1, sky * 0.8, horizon)[:, None, :]
        img[horizon:] = ground
        for _ in range(int(rng.integers(2, 5))):
            base_x = int(rng.integers(0, w))
            peak = (base_x, int(horizon - rng.uniform(0.1, 0.35) * h))
            tri = np.array([[base_x - w // 3, horizon], peak, [base_x + w // 3, horizon]], np.int32)
            cv2.fillPoly(img, [tri], tuple(map(float, palette[int(rng.integers(2, 6))] * 0.7)))
        cv2.circle(img, (int(rng.integers(0, w)), int(h * 0.15)), max(3, w // 12), (250, 240, 180), -1)
    elif style == "notice":
        img[:] = (250, 250, 245)
        cv2.rectangle(img, (0, 0), (w - 1, int(h * 0.18)), tuple(map(float, palette[0])), -1)
        for y in range(int(h * 0.28), h - 8, 7):
            x1 = int(w * rng.uniform(0.45, 0.92))
            cv2.line(img, (6, y), (x1, y), (90, 90, 90), 2)
    else:  # shop sign / banner
        img[:] = palette[0]
        cv2.rectangle(img, (3, 3), (w - 4, h - 4), (255, 255, 255), 2)
    if text:
        _centered_text(img, text, (255, 255, 255) if style in ("abstract", "shop") else (30, 30, 30))
    cv2.rectangle(img, (0, 0), (w - 1, h - 1), (40, 40, 40), 1)
    return _finish(img)


def plate(text: str, width_m: float = 0.32, height_m: float = 0.14, seed: int = 0) -> np.ndarray:
    """A door or wall sign: dark text on a light plate."""
    w, h = int(width_m * PX_PER_M), int(height_m * PX_PER_M)
    rng = np.random.default_rng(seed)
    img = np.full((h, w, 3), (235, 235, 228), np.float32)
    stripe = tuple(float(v) for v in rng.uniform(30, 200, 3))
    img[:, :4] = stripe
    _centered_text(img, text, (25, 35, 60))
    cv2.rectangle(img, (0, 0), (w - 1, h - 1), (60, 60, 60), 1)
    return _finish(img)


def _centered_text(img: np.ndarray, text: str, color: tuple[float, float, float]) -> None:
    h, w = img.shape[:2]
    font = cv2.FONT_HERSHEY_SIMPLEX
    scale = 1.0
    (tw, th), _ = cv2.getTextSize(text, font, scale, 2)
    scale = min((w * 0.85) / max(tw, 1), (h * 0.6) / max(th, 1))
    (tw, th), _ = cv2.getTextSize(text, font, scale, 2)
    org = ((w - tw) // 2, (h + th) // 2)
    _put_text(img, text, org, font, scale, color, max(1, round(scale * 1.5)))


def _put_text(
    img: np.ndarray,
    text: str,
    org: tuple[int, int],
    font: int,
    scale: float,
    color: tuple[float, float, float],
    thickness: int,
) -> None:
    """cv2.putText on a float image (OpenCV 5 draws text on 8-bit images only)."""
    canvas = np.clip(img, 0, 255).astype(np.uint8)
    cv2.putText(canvas, text, org, font, scale, color, thickness, cv2.LINE_AA)
    img[:] = canvas


def door(width_m: float, height_m: float, color: Color, seed: int) -> np.ndarray:
    """A closed door with frame, panels and handle (handle on the viewer's right)."""
    rng = np.random.default_rng(seed)
    w, h = int(width_m * PX_PER_M), int(height_m * PX_PER_M)
    base = _rgb255(color)
    img = np.empty((h, w, 3), np.float32)
    img[:] = base * (1.0 + 0.06 * _smooth_noise(rng, h, w, 5)[..., None])
    frame = 4
    img[:frame], img[:, :frame], img[:, w - frame :] = base * 0.55, base * 0.55, base * 0.55
    for y0, y1 in ((0.12, 0.45), (0.55, 0.9)):
        cv2.rectangle(img, (int(w * 0.18), int(h * y0)), (int(w * 0.82), int(h * y1)), tuple(map(float, base * 0.8)), 2)
    cv2.circle(img, (int(w * 0.85), int(h * 0.5)), 3, (200, 200, 190), -1)
    return _finish(img)


@dataclass(frozen=True)
class Decal:
    """An image placed on a wall side: ``u`` metres from the viewer's left edge to the decal's
    centre, ``z`` metres from the floor to its centre."""

    image: np.ndarray
    u: float
    z: float


def compose(base: np.ndarray, decals: Sequence[Decal]) -> np.ndarray:
    """Paste decals onto a wall side (clipped at the edges)."""
    out = base.copy()
    h, w = out.shape[:2]
    for d in decals:
        dh, dw = d.image.shape[:2]
        x0 = round(d.u * PX_PER_M - dw / 2)
        y0 = round(h - d.z * PX_PER_M - dh / 2)
        xa, ya, xb, yb = max(0, x0), max(0, y0), min(w, x0 + dw), min(h, y0 + dh)
        if xa < xb and ya < yb:
            out[ya:yb, xa:xb] = d.image[ya - y0 : yb - y0, xa - x0 : xb - x0]
    return out


# ---- floors ----------------------------------------------------------------------------------


def floor(kind: str, color: Color, width_m: float, depth_m: float, seed: int) -> np.ndarray:
    """A floor texture covering ``width_m`` (image columns, +x) by ``depth_m`` (rows, +y up)."""
    rng = np.random.default_rng(seed)
    w = max(4, round(width_m * FLOOR_PX_PER_M))
    h = max(4, round(depth_m * FLOOR_PX_PER_M))
    base = _rgb255(color)
    img = np.empty((h, w, 3), np.float32)
    img[:] = base
    if kind == "tiles":
        t = int(0.6 * FLOOR_PX_PER_M)
        ys, xs = np.mgrid[0:h, 0:w]
        tint = rng.uniform(0.93, 1.07, size=(h // t + 2, w // t + 2))
        img *= tint[ys // t, xs // t][..., None]
        grout = (ys % t == 0) | (xs % t == 0)
        img[grout] *= 0.72
    elif kind == "carpet":
        img *= 1.0 + 0.06 * _smooth_noise(rng, h, w, 8)[..., None]
        img += rng.normal(0, 7.0, size=(h, w, 1))
    elif kind == "concrete":
        img *= 1.0 + 0.08 * _smooth_noise(rng, h, w, 30)[..., None]
        img += rng.normal(0, 4.0, size=(h, w, 1))
    elif kind == "wood":
        plank = int(0.18 * FLOOR_PX_PER_M)
        for y0 in range(0, h, plank):
            img[y0 : y0 + plank] *= rng.uniform(0.85, 1.12)
            img[y0] *= 0.7
        img *= 1.0 + 0.05 * _smooth_noise(rng, h, w, 3)[..., None]
    return _finish(img)


def solid(color: Color, size: int = 8, seed: int = 0, grain: float = 0.04) -> np.ndarray:
    """A small, slightly mottled texture for furniture and people."""
    rng = np.random.default_rng(seed)
    img = np.empty((size, size, 3), np.float32)
    img[:] = _rgb255(color)
    img *= 1.0 + grain * rng.uniform(-1, 1, size=(size, size, 1))
    return _finish(img)
