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
import pytest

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


def test_a_proposals_snapshots_come_from_the_passes_its_recogniser_calibrates_on() -> None:
    # A's pass 3 is held out (features.split_passes) and its views made most of the votes; the
    # snapshots are taken on passes 2 (it voted) and 1 (it did not), before the place, as a hand mark.
    east = np.arange(0.0, 20.0, 0.05)
    line = np.stack([east, np.zeros_like(east)], 1)
    passes = {pid: _frames(pid, line, np.zeros_like(east), to_odom=False) for pid in (1, 2, 3)}
    votes = [P._Vote("A", "B", 10.0, 2.0, 0.0, 3, 8, 30.0, 0.0), P._Vote("A", "B", 10.1, 2.0, 0.0, 2, 3, 30.0, 0.0)]
    p = P._proposal(1, votes, lambda pid: passes[pid], trained=[1, 2])
    assert [{f // 1000 for f in snap} for snap in p.snapshot_frames] == [{2}, {1}]
    assert all(passes[2][0].odom_distance <= passes[2][f % 1000].odom_distance <= p.at_m for f in p.snapshot_frames[0])
    # Only when no pass it calibrates on was sampled do the voting passes give the snapshots.
    alone = P._proposal(2, votes, lambda pid: passes[pid], trained=[])
    assert [{f // 1000 for f in snap} for snap in alone.snapshot_frames] == [{3}, {2}]


# ---- a teaching session mapped by its odometry ----------------------------------------------------


def _meetings_match_route_meetings(office, paths: dict, within: float) -> list:  # type: ignore[no-untyped-def]
    """``path_meetings`` between every two of ``paths`` (one per office route): the 24 meetings of
    ``route_meetings``, each within ``within`` metres of its route-line place (an alongside one
    up to 1 m more: it is left before the source's own corner). Returns them."""
    from sim.geometry import Polyline
    from tng_studio.teach import TURNING, route_meetings

    exact = {r.name: Polyline.of(r.waypoints, r.closed) for r in office.routes}
    truth = route_meetings(office)
    got = [m for a in paths for b in paths if a != b for m in P.path_meetings(a, paths[a], b, paths[b])]
    assert len(got) == len(truth) == 24
    for m in got:
        here = paths[m.src].point_at(m.at)
        near = min(float(np.linalg.norm(exact[m.src].point_at(t.at) - here)) for t in truth if (t.src, t.dst) == (m.src, m.dst))
        allowed = within + (1.0 if abs(m.turn) <= TURNING else 0.0)
        assert near < allowed, f"{m.src} -> {m.dst} at {m.at:.1f} m is {near:.2f} m from route_meetings'"
    return got


def test_path_meetings_on_the_office_route_lines_are_route_meetings(office) -> None:  # type: ignore[no-untyped-def]
    from sim.geometry import Polyline

    _meetings_match_route_meetings(office, {r.name: Polyline.of(r.waypoints, r.closed) for r in office.routes}, within=0.5)


def _cut_corners(points: list[tuple[float, float]], radius: float, n: int = 12) -> list[np.ndarray]:
    """A closed route's corners replaced by arcs of ``radius``, as a driver cuts them."""
    pts = [np.asarray(p, float) for p in points]
    out = []
    for i, v in enumerate(pts):
        d1 = (pts[i - 1] - v) / np.linalg.norm(pts[i - 1] - v)
        d2 = (pts[(i + 1) % len(pts)] - v) / np.linalg.norm(pts[(i + 1) % len(pts)] - v)
        angle = math.acos(float(np.clip(d1 @ d2, -1.0, 1.0)))
        if angle > math.radians(175):  # no corner here
            out.append(v)
            continue
        centre = v + (d1 + d2) / np.linalg.norm(d1 + d2) * radius / math.sin(angle / 2)
        p1, p2 = v + d1 * radius / math.tan(angle / 2), v + d2 * radius / math.tan(angle / 2)
        a1, a2 = math.atan2(*(p1 - centre)[::-1]), math.atan2(*(p2 - centre)[::-1])
        da = (a2 - a1 + math.pi) % (2 * math.pi) - math.pi
        out += [centre + radius * np.array([math.cos(a1 + da * k / n), math.sin(a1 + da * k / n)]) for k in range(n + 1)]
    return out


def test_path_meetings_round_the_outside_of_a_cut_corner(office) -> None:  # type: ignore[no-untyped-def]
    """T5 runs round the outside of the other four loops, the other way: at each of its corners it
    may turn into the inner loop after that loop's corner (route_meetings enters the corner's
    vertex). Driven paths cut corners, the outer one wider, so their arcs cross and, where the
    paths are nearest, the inner one still heads back the way T5 came."""
    from sim.geometry import Polyline

    driven = {r.name: Polyline.of(np.array(_cut_corners(r.waypoints, 1.4 if r.name == "T5" else 0.4)), True) for r in office.routes}
    got = _meetings_match_route_meetings(office, driven, within=1.0)
    # Not the other way: from the inside of a corner the outer loop, nearest, heads back.
    into_t5 = sorted(m.src for m in got if m.dst == "T5")
    assert into_t5 == ["T1", "T2", "T3", "T4"], into_t5


def test_an_alongside_meeting_is_left_before_the_sources_own_corner(office) -> None:  # type: ignore[no-untyped-def]
    """Where the source turns away and the robot goes straight on into the other (T2 -> T1: T2
    turns north where T1 comes down and turns west), a mark in the source's corner hands the robot
    to the other's controller already turning (measured: 40° turned, a take-over). On driven
    paths (corners cut) every alongside mark is at least 1 m before the source's corner, where
    route_meetings marks them 0.5 m before it."""
    from sim.geometry import Polyline
    from tng_studio.teach import TURNING

    exact = {r.name: Polyline.of(r.waypoints, r.closed) for r in office.routes}
    driven = {r.name: Polyline.of(np.array(_cut_corners(r.waypoints, 1.4 if r.name == "T5" else 0.4)), True) for r in office.routes}
    got = _meetings_match_route_meetings(office, driven, within=1.0)
    alongside = [m for m in got if abs(m.turn) <= TURNING]
    assert len(alongside) == 8
    for m in alongside:
        line = exact[m.src]
        at, _ = line.project(driven[m.src].point_at(m.at))
        corner = min(float(c) for c in line.cumulative[1:] if c > at)  # the source's next corner
        assert corner - at >= 1.0, (m.src, m.dst, round(corner - at, 2))


def test_the_rotation_scale_makes_closed_passes_whole_turns() -> None:
    from tng_studio.navigation.odomap import rotation_scale

    assert rotation_scale([math.radians(-335.0), math.radians(336.0), math.radians(-334.0)]) == pytest.approx(360 / 335, rel=2e-3)
    assert rotation_scale([math.radians(700.0)]) == pytest.approx(720 / 700)
    assert rotation_scale([]) == 1.0
    assert rotation_scale([math.radians(250.0)]) == 1.0  # 1.44: not odometry, a pass that did not close


def test_a_session_shares_one_odometry_frame_and_keeps_the_drive_between_passes(office_session) -> None:  # type: ignore[no-untyped-def]
    from tng_studio.store import ProjectStore

    with ProjectStore.open(office_session) as store:
        p1, p4 = store.passes()
        assert p1.odom_frame and p1.odom_frame == p4.odom_frame and p1.odom0 == (0.0, 0.0, 0.0, 0.0)
        assert p4.odom0 is not None and p4.odom0[3] > p1.distance + 10  # driven from T1's start to T4's
        track = store.track(p1.odom_frame, p1.distance, p4.odom0[3])
        views = [t for t in track if t.image]
        assert len(track) > 100 and 20 < len(views) < len(track) and all(t.gt is not None for t in track)
        gaps = np.diff([t.distance for t in views])
        assert gaps.min() >= 0.49 and np.median(gaps) < 0.6  # a view every half metre
        assert store.load_image(views[0].image).shape == (120, 160, 3)


def test_graph_propose_maps_a_session_and_finds_where_its_trajectories_meet(office_session, tmp_path) -> None:  # type: ignore[no-untyped-def]
    import json
    import shutil

    from conftest import run_cli

    shutil.copytree(office_session, tmp_path / "meet")
    done = run_cli("graph", "propose", "--project", "meet", "--score", "--json", projects=tmp_path)
    assert done.returncode == 0, done.stderr  # type: ignore[attr-defined]
    got = json.loads(done.stdout.strip().splitlines()[-1])  # type: ignore[attr-defined]
    assert {(p["src"], p["dst"]) for p in got["proposals"]} == {("T1", "T4"), ("T4", "T1")}
    assert all(p["mapped"] and p["snapshot_frames"] for p in got["proposals"])
    assert got["score"]["precision"] == 1.0 and got["score"]["recall"] == 1.0
    # Both meetings run alongside: each is left before the source's own corner, up to 1 m before
    # route_meetings' place (test_an_alongside_meeting_is_left_before_the_sources_own_corner).
    assert max(got["score"]["location_errors_m"]) < 1.0
    assert 1.05 < got["timings"]["rotation_scale"] < 1.10  # closed laps calibrate the skid-steer's turns
