"""Graph proposal's geometry, without images: two passes whose odometry frames differ by an unknown
rotation and translation, a few matched views between them, and the junction they imply.

Trajectory A drives east along y = 0 to x = 10 and turns south; trajectory B starts 0.8 m further
on and drives east (the office's "straight on at a junction" meeting). B's odometry frame is turned
by 0.7 rad and shifted, as a pass started elsewhere would be. The matched views are 1.2-3 m apart,
B's ahead, as the office's views of one junction are; their forward offset comes from the inliers'
spread, their heading difference from the image shift."""

from __future__ import annotations

import math

import numpy as np

from tng_studio.navigation import propose as P
from tng_studio.store import Frame

DEPTH_M = 6.0
TURN_B = 0.7  # radians: B's odometry frame against the world's
SHIFT_B = np.array([3.0, -2.0])  # metres: the world origin in B's odometry frame


def _frames(pass_id: int, world_xy: np.ndarray, world_theta: np.ndarray, to_odom: bool) -> list[Frame]:
    c, s = math.cos(-TURN_B), math.sin(-TURN_B)
    out, dist = [], 0.0
    for k, ((x, y), th) in enumerate(zip(world_xy, world_theta, strict=True)):
        if k:
            dist += float(np.hypot(*(world_xy[k] - world_xy[k - 1])))
        ox, oy, ot = (c * x - s * y + SHIFT_B[0], s * x + c * y + SHIFT_B[1], th - TURN_B) if to_odom else (x, y, th)
        out.append(Frame(pass_id * 1000 + k, pass_id, k, k * 0.1, "", 0.5, 0.0, ox, oy, ot, dist, "expert", x, y, th))
    return out


def _passes() -> tuple[list[Frame], list[Frame]]:
    east = np.arange(0.0, 10.0, 0.05)
    south = np.arange(0.05, 6.0, 0.05)
    a_xy = np.concatenate([np.stack([east, np.zeros_like(east)], 1), np.stack([np.full_like(south, 10.0), -south], 1)])
    a_th = np.concatenate([np.zeros_like(east), np.full_like(south, -math.pi / 2)])
    b_x = np.arange(10.8, 22.0, 0.05)
    b_xy = np.stack([b_x, np.zeros_like(b_x)], 1)
    return _frames(1, a_xy, a_th, to_odom=False), _frames(2, b_xy, np.zeros_like(b_x), to_odom=True)


def _samples(name: str, frames: list[Frame], keep: list[int]) -> P._Samples:
    picked = [frames[k] for k in keep]
    return P._Samples(
        name,
        picked,
        np.array([f.pass_id for f in picked]),
        np.array([f.odom_distance for f in picked]),
        np.zeros((len(picked), 4)),
        [None] * len(picked),
    )


def test_two_passes_are_aligned_from_matched_views_and_their_junction_found() -> None:
    fa, fb = _passes()
    # A's samples at x = 8.0, 9.0, 9.6 and B's at x = 11.0, 11.5, 12.0 (index = metres / 0.05).
    A = _samples("A", fa, [160, 180, 192])
    B = _samples("B", fb, [4, 14, 24])
    # Spread = metres ahead / depth, as the project's calibration finds it; the same heading (yaw 0).
    pairs = [
        P._Pair(a, b, 30, 0.0, (B.frames[b].odom_distance + 10.8 - A.frames[a].odom_distance) / DEPTH_M) for a in range(3) for b in range(3)
    ]
    (link,) = P._links(A, B, pairs, P.ViewModel(DEPTH_M, 100))
    # A's frame mapped into B's: where the world point (10, 0) is in B's odometry.
    c, s = math.cos(-TURN_B), math.sin(-TURN_B)
    truth = np.array([c * 10.0 + SHIFT_B[0], s * 10.0 + SHIFT_B[1]])
    mapped = link.R @ np.array([10.0, 0.0]) + link.t
    assert np.linalg.norm(mapped - truth) < 0.1, (mapped, truth)

    frames = {1: fa, 2: fb}
    votes = P._votes([link], lambda pid: frames[pid])
    onward = [v for v in votes if (v.src, v.dst) == ("A", "B")]
    assert onward, votes
    v = onward[0]
    # A leaves where B passes within 1.2 m ahead of it, heading the same way: about 9.6-10 m along A;
    # B is entered at its start, straight on.
    assert 9.0 <= v.at_m <= 10.1 and v.entry_m < 0.5 and abs(v.turn) < 0.05, v
    # B never has A ahead of it heading its way: no edge back.
    assert not [w for w in votes if (w.src, w.dst) == ("B", "A")], votes
