"""Graph proposal: where mapped paths meet (without images, on the office's route lines and on
driven paths with their corners cut), which passes a proposal's snapshots come from, the
skid-steer's rotation scale, and a teaching session proposed end to end and scored."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tng_studio.navigation.propose import path_meetings
from tng_studio.navigation.propose.meetings import Vote
from tng_studio.navigation.propose.pipeline import make_proposal
from tng_studio.store import Frame


def _frames(pass_id: int, world_xy: np.ndarray, world_theta: np.ndarray) -> list[Frame]:
    """A pass along ``world_xy`` whose odometry is exact (the world's frame)."""
    out, dist = [], 0.0
    for k, ((x, y), th) in enumerate(zip(world_xy, world_theta, strict=True)):
        if k:
            dist += float(np.hypot(*(world_xy[k] - world_xy[k - 1])))
        out.append(Frame(pass_id * 1000 + k, pass_id, k, k * 0.1, "", 0.5, 0.0, x, y, th, dist, "expert", x, y, th))
    return out


def test_a_proposals_snapshots_come_from_the_passes_its_recogniser_calibrates_on() -> None:
    # A's pass 3 is held out (features.split_passes) and its views made most of the votes; the
    # snapshots are taken on passes 2 (it voted) and 1 (it did not), before the place, as a hand mark.
    east = np.arange(0.0, 20.0, 0.05)
    line = np.stack([east, np.zeros_like(east)], 1)
    passes = {pid: _frames(pid, line, np.zeros_like(east)) for pid in (1, 2, 3)}
    votes = [Vote("A", "B", 10.0, 2.0, 0.0, 3, 8, 0.0), Vote("A", "B", 10.1, 2.0, 0.0, 2, 3, 0.0)]
    p = make_proposal(1, votes, lambda pid: passes[pid], trained=[1, 2])
    assert [{f // 1000 for f in snap} for snap in p.snapshot_frames] == [{2}, {1}]
    assert all(passes[2][0].odom_distance <= passes[2][f % 1000].odom_distance <= p.at_m for f in p.snapshot_frames[0])
    # Only when no pass it calibrates on was sampled do the voting passes give the snapshots.
    alone = make_proposal(2, votes, lambda pid: passes[pid], trained=[])
    assert [{f // 1000 for f in snap} for snap in alone.snapshot_frames] == [{3}, {2}]


def test_passes_that_share_no_odometry_are_refused_naming_the_fix(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """Two trajectories each recorded from a fresh start (each pass its own odometry frame) cannot be
    put on one map: the proposer refuses before it matches a view, and says how to record them."""
    from tng_studio.navigation.propose import ProposalError, propose_graph
    from tng_studio.store import ProjectStore

    ys, xs = np.mgrid[0:120, 0:160]
    picture = np.clip(np.stack([xs * 1.5, ys * 2.0, (xs + ys) % 255], axis=-1), 0, 255).astype(np.uint8)
    with ProjectStore.create(tmp_path / "apart", world="office") as store:
        for name in ("T1", "T4"):
            store.add_trajectory(name, world="office")
            p = store.start_pass(name, "operator", odometry=(f"reset-before-{name}", 0.0, 0.0, 0.0, 0.0))
            for k in range(30):
                store.add_frame(p.id, picture, 0.1 * k, 0.5, 0.0, (0.05 * k, 0.0, 0.0, 0.05 * k), "operator")
            store.finish_pass(p.id)
        with pytest.raises(ProposalError, match=r"no two of its passes share the robot's odometry.*record --continuous"):
            propose_graph(store, lambda images: np.zeros((len(images), 8), np.float32), "no-encoder")


# ---- a teaching session mapped by its odometry ----------------------------------------------------


def _meetings_match_route_meetings(office, paths: dict, within: float) -> list:  # type: ignore[no-untyped-def]
    """``path_meetings`` between every two of ``paths`` (one per office route): the 24 meetings of
    ``route_meetings``, each within ``within`` metres of its route-line place (an alongside one
    up to 1 m more: it is left before the source's own corner). Returns them."""
    from sim.geometry import Polyline
    from tng_studio.teach import TURNING, route_meetings

    exact = {r.name: Polyline.of(r.waypoints, r.closed) for r in office.routes}
    truth = route_meetings(office)
    got = [m for a in paths for b in paths if a != b for m in path_meetings(a, paths[a], b, paths[b])]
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
