"""The generator of the bundled worlds ``sim/worlds/ward.json`` and ``lab.json``, from the layouts in
:mod:`sim.worldgen.ward` and :mod:`sim.worldgen.lab`.

    .venv/bin/python -m sim.worldgen            # rewrite both
    .venv/bin/python -m sim.worldgen ward       # one of them

A layout is a building outline, solid blocks (rooms, cores, glass boxes: their walls are built
where they face a floor) and floor rectangles that cover the rest; the walls are found as the
boundary between floors and blocks (or the outline), each with the free side on its left, so
decorations are placed on their ``left`` side. Routes are drawn on corridor centre lines and
shifted :data:`~sim.worldgen.layout.LANE_M` to their right (keep-right lanes). Decorations are placed by seeded rules
plus a few named ones (signs at junctions, the nurses' station). Edit a layout and run it again
rather than editing the JSON (the JSON is what the simulator reads; this is how it was made).
"""
