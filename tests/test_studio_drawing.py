"""What the studio draws, checked without a browser: the plan's colour against the trajectories'
palette, where the vertex markers (and their 3D names) stand, the 3D view's first camera, and
the words of the status line and the navigation readout."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tng_studio.store import PALETTE
from tng_studio.studio.framing import frame_world, project, world_corners
from tng_studio.studio.graph_diagram import MARKERS_APART_M, PLAN_COLOR, spread_markers
from tng_studio.studio.live_panel import driving_pill
from tng_studio.studio.scene import hex_rgb

# A colour difference (CIE 1976 ΔE in L*a*b*) this large is a different colour at a glance, not a
# shade of the same one (one unit is about the smallest difference a person notices side by side).
DISTINCT_DELTA_E = 30.0


def lab(color: str) -> np.ndarray:
    """CIE L*a*b* (D65) of an sRGB ``"#rrggbb"``."""
    c = np.array(hex_rgb(color), float) / 255
    c = np.where(c > 0.04045, ((c + 0.055) / 1.055) ** 2.4, c / 12.92)
    m = np.array([[0.4124, 0.3576, 0.1805], [0.2126, 0.7152, 0.0722], [0.0193, 0.1192, 0.9505]])
    xyz = m @ c / np.array([0.9505, 1.0, 1.089])
    f = np.where(xyz > 0.008856, np.cbrt(xyz), 7.787 * xyz + 16 / 116)
    return np.array([116 * f[1] - 16, 500 * (f[0] - f[1]), 200 * (f[1] - f[2])])


def test_the_plan_is_drawn_in_a_colour_no_trajectory_has() -> None:
    distances = {c: float(np.linalg.norm(lab(PLAN_COLOR) - lab(c))) for c in PALETTE}
    assert min(distances.values()) > DISTINCT_DELTA_E, distances
    assert float(np.linalg.norm(lab("#f08c00") - lab("#f58231"))) < DISTINCT_DELTA_E  # the bound tells the old orange from T4's


def _line(a: tuple[float, float], b: tuple[float, float], n: int = 100) -> np.ndarray:
    return np.linspace(a, b, n)


def test_markers_of_trajectories_that_meet_stand_apart() -> None:
    # Northbound from the office's central crossing, Eastbound through it: a quarter along, both
    # are beside the crossing, 3 m apart.
    north, east = _line((22.0, 17.0), (22.0, 29.0)), _line((16.0, 16.5), (28.0, 16.5))
    markers = spread_markers({"Northbound": north, "Eastbound": east})
    assert markers["Northbound"] == pytest.approx(tuple(north[round(0.25 * 99)]))  # the first keeps its place
    assert math.dist(markers["Northbound"], markers["Eastbound"]) >= MARKERS_APART_M
    assert min(np.linalg.norm(east - markers["Eastbound"], axis=1)) < 1e-9  # on its own trajectory
    # Two passes of one corridor: the second marker goes as far along as it can.
    same = spread_markers({"A": north, "B": north})
    assert math.dist(same["A"], same["B"]) >= MARKERS_APART_M
    # A marker the operator put counts as taken.
    fixed = spread_markers({"Northbound": north}, fixed=[tuple(north[25])])
    assert math.dist(fixed["Northbound"], tuple(north[25])) >= MARKERS_APART_M
    # Where no point is far enough, the furthest one.
    short = spread_markers({"A": _line((0, 0), (2, 0)), "B": _line((0, 1), (2, 1))})
    assert short["A"] == pytest.approx((0.5, 0.0), abs=0.02) and short["B"] == pytest.approx((2.0, 1.0))


@pytest.mark.parametrize("canvas", [(1400, 902), (1280, 753), (1200, 803), (1920, 1033)])
def test_the_first_view_shows_the_whole_office_beside_the_controls_and_the_camera_window(canvas: tuple[int, int]) -> None:
    controls, window, fov = 400.0, (359.0, 400.0), math.radians(75)
    framing = frame_world((44.0, 34.0), 1.1, canvas, fov, controls, window)
    px = project(world_corners((44.0, 34.0), 1.1), framing.position, framing.look_at, fov, canvas)
    w, h = canvas
    assert (px[:, 0] >= 0).all() and (px[:, 0] <= w - controls).all(), px  # none under the controls
    assert (px[:, 1] >= 0).all() and (px[:, 1] <= h).all(), px
    under_window = (px[:, 0] < window[0]) & (px[:, 1] > h - window[1])
    assert not under_window.any(), px
    span = px[:, 0].max() - px[:, 0].min()
    assert span > 0.6 * min(w - controls, w - window[0]), f"the office is drawn {span:.0f} px wide: too small"
    assert framing.look_at[2] == pytest.approx(0.0)


def test_a_window_too_small_to_leave_room_shows_the_world_in_the_whole_canvas() -> None:
    framing = frame_world((44.0, 34.0), 1.1, (640, 480), math.radians(75), 400.0, (359.0, 400.0))
    px = project(world_corners((44.0, 34.0), 1.1), framing.position, framing.look_at, math.radians(75), (640, 480))
    assert (px >= 0).all() and (px[:, 0] <= 640).all() and (px[:, 1] <= 480).all()


def test_the_status_says_who_drives() -> None:
    assert driving_pill("", "", "", None) == ("", '<span class="tng-pill tng-idle">driving: nobody</span>')
    assert driving_pill("", "", "", 3)[0] == "client 3"
    driver, pill = driving_pill("driving", "navigator", "", 3)
    assert driver == "navigator" and "driving: the navigator (sent by client 3)" in pill
    driver, pill = driving_pill("taken over", "navigator", "client 4", 4)
    assert driver == "client 4" and "driving: client 4 (took over from the navigator)" in pill


def test_the_readout_says_where_the_navigator_placed_the_goal() -> None:
    from tng_studio.studio.navigate_readout import status_html
    from tng_studio.studio.navigate_session import NavSnapshot

    snap = NavSnapshot(None, 0.0, 1.0, False, 0, "", (("localise", 1.0),), ())
    text = status_html(snap, "kitchen · marked at 30.6 m along T2", "", "", ("T2", 31.44))
    assert 'id="tng-nav-goal" data-vertex="T2" data-at="31.4"' in text
    assert "goal placed at <b>31.4 m</b> along <b>T2</b>" in text and "marked at 30.6 m" in text


def test_a_pass_an_operator_drove_gets_the_path_it_drove_as_the_route_its_offset_views_return_to() -> None:
    from tng_studio.learning.sim_views import driven_route
    from tng_studio.store import Frame

    def frame(k: int, x: float, v: float, w: float = 0.0) -> Frame:
        return Frame(k, 1, k, 0.1 * k, f"f{k}.jpg", v, w, x, 0.0, 0.0, x, "operator", 17.5 + x, 16.5, 0.0)

    # Driving east at 1 m/s, a stop to turn on the spot (no new point), then on.
    frames = [frame(k, 0.1 * k, 1.0) for k in range(40)] + [frame(40 + k, 3.9, 0.0, 0.8) for k in range(10)]
    frames += [frame(50 + k, 4.0 + 0.1 * k, 1.0) for k in range(30)]
    route = driven_route(frames)
    assert route is not None and not route.closed and route.speed == pytest.approx(1.0)
    assert route.waypoints[0] == pytest.approx((17.5, 16.5)) and route.waypoints[-1][0] == pytest.approx(17.5 + 6.9, abs=0.11)
    assert all(math.dist(a, b) >= 0.099 for a, b in zip(route.waypoints, route.waypoints[1:], strict=False))
    assert driven_route([frame(k, 0.01 * k, 0.2) for k in range(20)]) is None  # it hardly moved: nothing to return to
