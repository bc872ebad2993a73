"""The lab's layout (``sim/worlds/lab.json``)."""

from __future__ import annotations

from typing import Any

from sim.worldgen.layout import LANE_M, Area, Block, Layout, prop, route


def desk_pod(
    x0: float, y0: float, n: int, along_x: bool, screen: str, chair: str, top: str
) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """``n`` pairs of 1.6 m x 0.8 m desks facing each other across a low screen, with chairs;
    (x0, y0) is the pod's lower-left corner. Returns (props, screen walls)."""
    props: list[dict[str, Any]] = []
    for k in range(n):
        for side in (-1, 1):
            if along_x:
                cx, cy = x0 + 0.8 + 1.6 * k, y0 + 0.8 + side * 0.4
                props.append(prop("table", cx, cy, 0, (1.6, 0.8, 0.75), top))
                props.append(prop("chair", cx, cy + side * 0.75, -90 if side > 0 else 90, (0.5, 0.5, 0.9), chair))
            else:
                cx, cy = x0 + 0.8 + side * 0.4, y0 + 0.8 + 1.6 * k
                props.append(prop("table", cx, cy, 90, (1.6, 0.8, 0.75), top))
                props.append(prop("chair", cx + side * 0.75, cy, 180 if side > 0 else 0, (0.5, 0.5, 0.9), chair))
    a, b = ((x0, y0 + 0.8), (x0 + 1.6 * n, y0 + 0.8)) if along_x else ((x0 + 0.8, y0), (x0 + 0.8, y0 + 1.6 * n))
    name = f"screen-{x0:g}-{y0:g}".replace(".", "_")
    walls = [
        {
            "name": name,
            "from": list(a),
            "to": list(b),
            "height": 1.25,
            "thickness": 0.04,
            "texture": "panel",
            "left_color": screen,
            "right_color": screen,
        }
    ]
    return props, walls


def lab() -> Layout:
    """An open-plan lab floor: desk rows, glass-walled labs and meeting rooms, a core and an open
    breakout area, in a grid of aisles with two four-way crossings and six T-junctions."""
    X0, Y0, X1, Y1 = 2.0, 2.0, 42.0, 28.0
    vx = [(2.0, 4.8), (15.0, 18.0), (27.0, 30.0), (39.2, 42.0)]  # north-south aisles V0..V3
    hy = [(2.0, 4.8), (13.5, 16.5), (25.2, 28.0)]  # east-west aisles H0..H2
    V = [(a + b) / 2 for a, b in vx]
    H = [(a + b) / 2 for a, b in hy]
    glass, glass2, core = "#cfe3ee", "#d6e8e2", "#7c8794"
    white, warm = "#eeeeea", "#e9e4d8"
    blocks = [
        Block("lab-a", [(vx[1][1], hy[0][1], vx[2][0], hy[1][0])], texture="glass", color=glass, thickness=0.08),
        Block("meeting-1", [(vx[0][1], hy[1][1], 9.9, hy[2][0])], texture="glass", color=glass2, thickness=0.08),
        Block("meeting-2", [(9.9, hy[1][1], vx[1][0], hy[2][0])], texture="glass", color=glass, thickness=0.08),
        Block("core", [(vx[1][1], hy[1][1], vx[2][0], hy[2][0])], texture="panel", color=core, thickness=0.2),
    ]
    aisle, aisle2 = "#6f7780", "#7d7a72"
    areas = [
        Area("aisle H0", (X0, Y0, X1, hy[0][1]), "concrete", "#9a9c98", wall_color=None),
        Area("aisle H1", (X0, hy[1][0], X1, hy[1][1]), "carpet", aisle, posters=0.05, poster_styles=("chart", "notice")),
        Area(
            "aisle H2",
            (X0, hy[2][0], X1, Y1),
            "carpet",
            aisle2,
            wall_color=white,
            posters=0.16,
            poster_styles=("chart", "notice", "abstract"),
        ),
    ]
    for i, (a, b) in enumerate(vx):
        for j, (lo, hi) in enumerate(((hy[0][1], hy[1][0]), (hy[1][1], hy[2][0]))):
            areas.append(Area(f"aisle V{i} {'south' if j == 0 else 'north'}", (a, lo, b, hi), "carpet", aisle,
                              wall_color=white if i == 0 else None, posters=0.12 if i in (0, 1) else 0.05,
                              poster_styles=("chart", "notice", "photo")))  # fmt: skip
    areas += [
        Area("desks A", (vx[0][1], hy[0][1], vx[1][0], hy[1][0]), "carpet", "#4f6a80"),
        Area("desks B", (vx[2][1], hy[0][1], vx[3][0], hy[1][0]), "carpet", "#5d6e5a"),
        Area("breakout", (vx[2][1], hy[1][1], vx[3][0], hy[2][0]), "wood", "#b08a5e"),
    ]
    # Routes on aisle centre lines (lanes added by `route`).
    B1 = [(V[0], 9.0), (V[0], H[1]), (V[1], H[1]), (V[1], H[2]), (V[2], H[2]), (V[2], H[0]), (V[0], H[0])]
    B2 = [(V[0], 20.0), (V[0], H[2]), (V[1], H[2]), (V[1], H[1]), (V[0], H[1])]
    B3 = [(V[2], 9.0), (V[2], H[1]), (V[3], H[1]), (V[3], H[0]), (V[2], H[0])]
    B4 = [(V[2], 19.0), (V[2], H[2] - 4.0), (V[2] + 4.0, H[2]), (V[3], H[2]), (V[3], H[1]), (V[2], H[1])]
    B5 = [(22.0, H[0]), (V[3], H[0]), (V[3], H[1]), (V[1], H[1]), (V[1], H[0])]
    routes = [
        route("B1", "#e6194b", "clockwise round desks A, lab A and the core: north on V0, east on H1, left at the crossing "
              "up V1, east on H2, south on V2 straight over the crossing, west along the windows", B1),
        route("B2", "#3cb44b", "clockwise round the glass meeting rooms: north on V0, east on H2, south on V1, west on H1", B2),
        route("B3", "#4363d8", "clockwise round desks B: north on V2, east on H1, south on V3, west along the windows", B3),
        route("B4", "#f58231", "clockwise round the breakout area, cutting its north-west corner: north on V2, "
              "diagonally to H2, east, south on V3, west on H1", B4),
        route("B5", "#911eb4", "counter-clockwise round lab A and desks B: east along the windows, north on V3, "
              "west on H1 over the crossing (beside B4 to V2), south on V1", B5),
    ]  # fmt: skip
    props: list[dict[str, Any]] = []
    extra: list[dict[str, Any]] = []
    for x0, y0, n in ((5.6, 6.1, 2), (10.6, 6.1, 2), (5.6, 10.6, 2), (10.6, 10.6, 2)):
        p, w = desk_pod(x0, y0, n, True, "#6f8294", "#2b2f36", "#e8e6e0")
        props += p
        extra += w
    for x0, y0, n in ((31.4, 5.8, 2), (35.8, 5.8, 2), (31.4, 9.4, 2), (35.8, 9.4, 2)):
        p, w = desk_pod(x0, y0, n, False, "#8a7f6e", "#2f4f8f", "#dcd6c8")
        props += p
        extra += w
    props += [
        prop("cabinet", 9.7, 6.9, 90, (1.2, 0.5, 1.1), "#c9ccd0"),
        prop("cabinet", 9.7, 11.4, 90, (1.2, 0.5, 1.1), "#c9ccd0"),
        prop("plant", 14.4, 9.1, 0, (0.5, 0.5, 1.4), "#3f7a3a"),
        prop("plant", 5.4, 9.1, 0, (0.45, 0.45, 1.1), "#4f8a3a"),
        prop("shelf", 34.6, 5.6, 0, (1.6, 0.4, 1.8), "#8d8070"),
        prop("plant", 34.6, 13.0, 0, (0.5, 0.5, 1.3), "#2f6d32"),
        # breakout: kitchenette, a high table, a sitting group, a bookcase, plants
        prop("counter", 35.2, 24.35, 180, (3.2, 0.6, 0.95), "#f0efe9"),
        prop("cabinet", 37.3, 24.3, 180, (0.7, 0.7, 1.9), "#b7bcc2"),
        prop("table", 35.2, 21.0, 0, (1.6, 0.8, 1.05), "#d8d0c0"),
        prop("chair", 34.6, 20.25, 90, (0.45, 0.45, 1.05), "#3b3b3b"),
        prop("chair", 35.8, 20.25, 90, (0.45, 0.45, 1.05), "#3b3b3b"),
        prop("chair", 34.6, 21.75, -90, (0.45, 0.45, 1.05), "#3b3b3b"),
        prop("chair", 35.8, 21.75, -90, (0.45, 0.45, 1.05), "#3b3b3b"),
        prop("couch", 32.6, 17.6, 0, (2.2, 0.9, 0.85), "#c0563b"),
        prop("couch", 30.9, 19.6, -90, (1.8, 0.85, 0.85), "#3b6ea5"),
        prop("table", 32.6, 19.4, 0, (1.1, 0.7, 0.42), "#6b4a2e"),
        prop("chair", 34.0, 19.3, 180, (0.7, 0.7, 0.9), "#c0563b"),
        prop("shelf", 38.5, 20.6, 90, (2.0, 0.4, 1.7), "#8a6a48"),
        prop("plant", 38.5, 17.3, 0, (0.6, 0.6, 1.6), "#2f6d32"),
        prop("plant", 31.0, 23.0, 0, (0.5, 0.5, 1.2), "#4f8a3a"),
        # aisles: a printer and recycling bins against the core, clear of the lanes
        prop("box", 21.5, hy[1][1] + 0.3, 0, (1.0, 0.6, 1.0), "#d9d9d9"),
    ]
    extra.append(
        {"name": "breakout-glass", "from": [35.2, 16.75], "to": [38.9, 16.75], "height": 2.2, "thickness": 0.05,
         "texture": "glass", "left_color": glass, "right_color": glass}
    )  # fmt: skip
    pedestrians = [
        {"name": "researcher A", "path": [[5.4, 9.15], [13.8, 9.15]], "speed": 0.9},
        {"name": "researcher B", "path": [[34.4, 5.2], [34.4, 12.6]], "speed": 0.7},
        {"name": "coffee", "path": [[32.2, 22.9], [37.8, 22.9]], "speed": 0.6},
    ]
    starts = [
        {"name": "west", "pose": [V[0] + LANE_M, 9.0, 90]},
        {"name": "meeting", "pose": [V[0] + LANE_M, 20.0, 90]},
        {"name": "desks", "pose": [V[2] + LANE_M, 9.0, 90]},
        {"name": "breakout", "pose": [V[2] + LANE_M, 19.0, 90]},
        {"name": "windows", "pose": [22.0, H[0] - LANE_M, 0]},
    ]
    signs = [
        ((22.5, hy[0][1]), "aisle H0", "LAB A - OPTICS", 2.2),
        ((vx[1][1], 20.0), "aisle V1 north", "LIFTS", 2.2),
        ((vx[2][0], 21.0), "aisle V2 north", "STAIRS", 2.2),
        ((X1, 21.0), "aisle V3 north", "BREAKOUT", 2.1),
        ((X0, 20.0), "aisle V0 north", "MEETING ROOMS", 2.1),
        ((X0, 9.0), "aisle V0 south", "ZONE A", 2.1),
        ((X1, 9.0), "aisle V3 south", "ZONE B", 2.1),
        ((34.0, Y1), "aisle H2", "KITCHEN", 2.1),
        ((X0, 26.6), "aisle H2", "EXIT", 2.2),
    ]
    doors = [
        ((7.35, hy[1][1]), "aisle H1", {"width": 0.9, "color": "#d0d8dc", "sign": "Meeting 1"}),
        ((12.45, hy[1][1]), "aisle H1", {"width": 0.9, "color": "#d0d8dc", "sign": "Meeting 2"}),
        ((vx[1][1], 8.0), "aisle V1 south", {"width": 1.0, "color": "#d0d8dc", "sign": "Lab A"}),
        ((vx[2][0], 10.5), "aisle V2 south", {"width": 1.0, "color": "#d0d8dc", "sign": "Lab A"}),
        ((vx[1][1], 22.8), "aisle V1 north", {"width": 1.8, "color": "#9aa3ab"}),
        ((vx[1][1], 18.4), "aisle V1 north", {"width": 1.8, "color": "#9aa3ab"}),
        ((vx[2][0], 19.3), "aisle V2 north", {"width": 1.0, "color": "#5e6b78", "sign": "Stairs"}),
        ((23.5, hy[2][0]), "aisle H2", {"width": 0.9, "color": "#5e6b78", "sign": "WC"}),
        ((20.0, hy[2][0]), "aisle H2", {"width": 0.9, "color": "#5e6b78", "sign": "Comms"}),
        ((25.0, hy[1][1]), "aisle H1", {"width": 0.9, "color": "#5e6b78", "sign": "Store"}),
        ((X0, 26.6), "aisle H2", {"width": 1.4, "color": "#4f7a5a"}),
    ]
    posters = [
        ((19.5, hy[1][1]), "aisle H1", {"size": [1.2, 0.9], "style": "chart", "seed": 5, "z": 1.5}),
        ((vx[2][0], 23.5), "aisle V2 north", {"size": [0.9, 1.1], "style": "notice", "seed": 6, "z": 1.45}),
    ]
    return Layout(
        name="lab",
        description=(
            "An open-plan lab floor (40 m x 26 m): two zones of desk rows with low screens, a glass-walled lab and two glass "
            "meeting rooms, a core with lifts and stairs, and an open breakout area with a kitchenette, in a grid of "
            "2.8-3 m aisles with two four-way crossings and six T-junctions; windows along the south and east. Routes "
            "B1-B5: B1 L-shaped with a left turn, B4 cuts a corner diagonally, B5 counter-clockwise and beside B4 on H1. "
            "Evaluation world: the navigator was not tuned on it."
        ),
        seed=31,
        size=(44.0, 30.0),
        outline=(X0, Y0, X1, Y1),
        outline_color={"s": "#b8d0dc", "e": "#b8d0dc", "n": white, "w": warm},
        outline_texture={"s": "glass", "e": "glass"},
        outline_thickness=0.2,
        blocks=blocks,
        areas=areas,
        lighting={"direction": [0.25, -0.55, 1.0], "color": "#ffffff", "ambient": 0.6, "diffuse": 0.36, "specular": 0.05},
        extra_walls=extra,
        props=props,
        signs=signs,
        doors=doors,
        posters=posters,
        routes=routes,
        starts=starts,
        pedestrians=pedestrians,
    )
