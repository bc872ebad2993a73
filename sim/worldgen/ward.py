"""The ward's layout (``sim/worlds/ward.json``)."""

from __future__ import annotations

from sim.worldgen.layout import LANE_M, Area, Block, Layout, prop, route


def ward() -> Layout:
    """A hospital ward: plain corridors round three blocks of rooms, a nurses' station at a
    T-junction, a day room with windows at the north-east."""
    X0, Y0, X1, Y1 = 2.0, 2.0, 36.4, 25.6
    w = 2.6
    xw, yn = X0 + w, Y1 - w  # inner faces of the west and north corridors
    xe, ys = X1 - w, Y0 + w
    xc0, xc1 = 14.0, 14.0 + w  # corridor C (south to M)
    ym0, ym1 = 12.0, 12.0 + w  # corridor M (west to the day room)
    xd = 22.0  # the day room's west wall
    st0, st1, sty = 12.3, 18.3, ym1 + 2.4  # the nurses' station alcove
    cl = {"W": X0 + w / 2, "S": Y0 + w / 2, "N": Y1 - w / 2, "E": X1 - w / 2, "C": (xc0 + xc1) / 2, "M": (ym0 + ym1) / 2}
    dr_w = xd + 1.6  # the day room's west lane pair (centre line)

    mint, cream, blue, grey, sand = "#dfe9e1", "#ece6d6", "#dce6ee", "#e3e3dc", "#efe2c4"
    blocks = [
        Block(
            "rooms-sw", [(xw, ys, xc0, ym0)], color=mint, doors="Room ", door_every=4.2, door_width=1.2, door_color="#c9b48f", first_room=1
        ),
        Block(
            "rooms-se", [(xc1, ys, xe, ym0)], color=mint, doors="Room ", door_every=4.2, door_width=1.2, door_color="#c9b48f", first_room=7
        ),
        Block(
            "rooms-n",
            [(xw, ym1, st0, yn), (st0, sty, st1, yn), (st1, ym1, xd, yn)],
            color=cream,
            doors="Bay ",
            door_every=5.0,
            door_width=1.2,
            door_color="#b7c9c2",
            first_room=1,
        ),
    ]
    areas = [
        Area("corridor S", (X0, Y0, X1, ys), "concrete", "#b9c2bd", wall_color=mint, posters=0.02, poster_styles=("notice",)),
        Area("corridor W", (X0, ys, xw, yn), "concrete", "#bcc0c4", wall_color=blue, posters=0.02, poster_styles=("notice",)),
        Area("corridor N", (X0, yn, xd, Y1), "concrete", "#c2bfb5", wall_color=cream, posters=0.02, poster_styles=("notice",)),
        Area("corridor C", (xc0, ys, xc1, ym0), "concrete", "#b9c2bd", wall_color=grey),
        Area("corridor M", (xw, ym0, xd, ym1), "tiles", "#c6cbc4", wall_color=grey, posters=0.03, poster_styles=("notice", "photo")),
        Area("corridor E", (xe, ys, X1, ym0), "concrete", "#b9c2bd", wall_color=mint),
        Area("nurses station", (st0, ym1, st1, sty), "tiles", "#a9b9c6", wall_color="#c8dbe6"),
        Area("day room", (xd, ym0, X1, Y1), "wood", "#a67c52", wall_color=sand, posters=0.06, poster_styles=("photo", "abstract")),
    ]
    # Routes on centre lines (lanes are added by `route`); each corridor leg is driven at most once each way.
    A = [
        (cl["W"], 8.0),
        (cl["W"], cl["N"]),
        (dr_w, cl["N"]),
        (dr_w, cl["M"]),
        (cl["C"], cl["M"]),
        (cl["C"], cl["S"]),
        (cl["W"], cl["S"]),
    ]
    B = [(cl["C"], 8.0), (cl["C"], cl["M"]), (cl["E"], cl["M"]), (cl["E"], cl["S"]), (cl["C"], cl["S"])]
    C = [(dr_w, 18.5), (dr_w, cl["N"]), (cl["E"], cl["N"]), (cl["E"], cl["M"]), (dr_w, cl["M"])]
    D = [(10.0, cl["S"]), (cl["E"], cl["S"]), (cl["E"], cl["N"]), (cl["W"], cl["N"]), (cl["W"], cl["S"])]
    routes = [
        route("W1", "#e6194b", "clockwise round the south-west rooms and the north bays: north on W, east on N, "
              "south down the day room, west on M, left at the nurses' station, south on C, west on S", A),
        route("W2", "#3cb44b", "clockwise round the south-east rooms: north on C to the nurses' station, east on M "
              "along the day room's south side, south on E, west on S", B),
        route("W3", "#4363d8", "clockwise round the day room's furniture", C, speed=0.6),
        route("W4", "#f58231", "counter-clockwise round the whole ward: east on S, north on E and up the day room, "
              "west along its windows and on N, south on W", D),
    ]  # fmt: skip
    props = [
        # nurses' station: a counter across the alcove's mouth, cabinets and a desk behind it
        prop("counter", (st0 + st1) / 2, ym1 + 0.55, 180, (4.2, 0.6, 1.05), "#e8e4dc"),
        prop("cabinet", st0 + 1.2, sty - 0.3, 0, (1.8, 0.45, 1.9), "#9fb3c4"),
        prop("shelf", st1 - 1.3, sty - 0.25, 0, (2.0, 0.4, 1.8), "#c9c1b0"),
        prop("chair", st0 + 0.5, ym1 + 1.4, -90, (0.5, 0.5, 0.9), "#2f4f6f"),
        prop("plant", st1 - 0.35, ym1 + 0.35, 0, (0.45, 0.45, 1.2), "#3f7a3a"),
        # day room: a sitting group round a coffee table, a TV, dining tables, a bookcase, plants
        prop("couch", 27.0, 17.2, 0, (2.2, 0.9, 0.85), "#6b8f71"),
        prop("couch", 25.4, 19.3, -90, (2.0, 0.9, 0.85), "#6b8f71"),
        prop("table", 27.0, 19.2, 0, (1.2, 0.7, 0.45), "#d9c7a3"),
        prop("chair", 28.4, 19.9, -155, (0.6, 0.6, 0.95), "#8c6a4f"),
        prop("cabinet", 27.0, 21.6, 180, (1.8, 0.5, 0.7), "#5a4a3a"),
        prop("box", 27.0, 21.6, 0, (1.1, 0.12, 1.45), "#1e2226"),
        prop("table", 31.6, 16.6, 0, (1.4, 0.9, 0.75), "#c8a878"),
        prop("chair", 31.0, 15.85, 90, (0.5, 0.5, 0.9), "#5b6f7a"),
        prop("chair", 32.2, 15.85, 90, (0.5, 0.5, 0.9), "#5b6f7a"),
        prop("chair", 31.0, 17.35, -90, (0.5, 0.5, 0.9), "#5b6f7a"),
        prop("chair", 32.2, 17.35, -90, (0.5, 0.5, 0.9), "#5b6f7a"),
        prop("table", 31.6, 20.6, 90, (1.4, 0.9, 0.75), "#c8a878"),
        prop("chair", 30.85, 20.0, 0, (0.5, 0.5, 0.9), "#5b6f7a"),
        prop("chair", 32.35, 21.2, 180, (0.5, 0.5, 0.9), "#5b6f7a"),
        prop("shelf", 33.35, 18.6, 90, (2.0, 0.4, 1.6), "#8a6a48"),
        prop("plant", 29.3, 22.7, 0, (0.6, 0.6, 1.5), "#2f6d32"),
        prop("plant", 25.4, 15.2, 0, (0.5, 0.5, 1.2), "#4f8a3a"),
        # corridor things, kept 0.7 m or more from every lane
        prop("bench", 9.0, ym0 + 0.3, 0, (1.8, 0.45, 0.45), "#7d8b94"),
        prop("box", 7.0, ym1 - 0.3, 0, (0.9, 0.5, 1.0), "#8fa3b5"),
        prop("box", 11.0, ym1 - 0.35, 0, (0.7, 0.6, 1.0), "#4a5560"),  # a wheelchair's bulk, parked
    ]
    pedestrians = [
        {"name": "nurse", "path": [[st0 + 1.1, ym1 + 1.4], [st1 - 1.0, ym1 + 1.4]], "speed": 0.6},
        {"name": "visitor", "path": [[6.2, cl["M"]], [12.6, cl["M"]]], "speed": 0.8},
        {"name": "patient", "path": [[29.2, 15.9], [29.2, 21.6]], "speed": 0.35},
    ]
    starts = [
        {"name": "station", "pose": [cl["C"] + LANE_M, 8.0, 90]},
        {"name": "south", "pose": [10.0, cl["S"] - LANE_M, 0]},
        {"name": "west", "pose": [cl["W"] + LANE_M, 8.0, 90]},
        {"name": "dayroom", "pose": [dr_w + LANE_M, 18.5, 90]},
        {"name": "east", "pose": [cl["E"] - LANE_M, 8.0, -90]},
    ]
    signs = [
        (((st0 + st1) / 2, sty), "nurses station", "NURSES' STATION", 2.05),
        ((21.2, ym1), "corridor M", "DAY ROOM", 2.0),
        ((xd, 19.3), "day room", "QUIET PLEASE", 1.8),
        ((X1, 8.0), "corridor E", "EXIT", 2.3),
        ((X0, 20.0), "corridor W", "WARD 7 WEST", 2.0),
        ((20.0, ys), "corridor S", "WARD 7", 2.0),
        ((8.0, Y1), "corridor N", "LIFTS", 2.0),
    ]
    doors = [
        ((X1, 8.0), "corridor E", {"width": 1.4, "color": "#4f7a5a"}),  # fire exit
        ((6.0, Y1), "corridor N", {"width": 1.8, "color": "#8b949c", "sign": "Lifts"}),
        ((26.0, Y0), "corridor S", {"width": 1.2, "color": "#c9b48f", "sign": "Sluice"}),
        ((X0, 8.0), "corridor W", {"width": 1.2, "color": "#c9b48f", "sign": "Linen"}),
    ]
    posters = [
        ((xd, 17.0), "day room", {"size": [1.2, 0.8], "style": "photo", "seed": 41, "z": 1.5}),
        ((xd, 21.6), "day room", {"size": [0.9, 0.7], "style": "photo", "seed": 42, "z": 1.5}),
        ((19.3, ym1), "corridor M", {"size": [0.5, 0.7], "style": "notice", "seed": 7, "text": "WASH HANDS", "z": 1.4}),
        ((xc0, 7.0), "corridor C", {"size": [0.5, 0.7], "style": "notice", "seed": 8, "z": 1.45}),
    ]
    return Layout(
        name="ward",
        description=(
            "A hospital ward (34.4 m x 23.6 m): plain 2.6 m corridors with few posters round three blocks of rooms, a nurses' "
            "station at the T-junction of corridors C and M, and a 14.4 m x 13.6 m day room with windows at the north-east, "
            "furnished in its middle. Routes W1-W4: three clockwise (W1 L-shaped with one left turn), W4 counter-clockwise "
            "round the whole ward. Evaluation world: the navigator was not tuned on it."
        ),
        seed=23,
        size=(38.4, 27.6),
        outline=(X0, Y0, X1, Y1),
        outline_color={"s": mint, "e": mint, "n": cream, "w": blue, "e|day room": "#b9d3e0", "n|day room": "#b9d3e0"},
        outline_texture={"e|day room": "glass", "n|day room": "glass"},
        outline_thickness=0.2,
        blocks=blocks,
        areas=areas,
        lighting={"direction": [-0.4, 0.3, 1.0], "color": "#f4f8ff", "ambient": 0.6, "diffuse": 0.36, "specular": 0.03},
        props=props,
        signs=signs,
        doors=doors,
        posters=posters,
        routes=routes,
        starts=starts,
        pedestrians=pedestrians,
    )
