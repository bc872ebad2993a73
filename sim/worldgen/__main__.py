"""``python -m sim.worldgen [ward|lab ...]``: write the bundled worlds from their layouts."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from sim.worldgen.builder import Builder
from sim.worldgen.lab import lab
from sim.worldgen.layout import closed_length
from sim.worldgen.ward import ward

WORLDS = Path(__file__).resolve().parents[1] / "worlds"  # the bundled worlds' folder
LAYOUTS = {"ward": ward, "lab": lab}


def main(argv: list[str]) -> int:
    for name in argv or list(LAYOUTS):
        doc = Builder(LAYOUTS[name]()).build()
        path = WORLDS / f"{name}.json"
        path.write_text(json.dumps(doc, indent=1) + "\n")
        lengths = ", ".join(f"{r['name']} {closed_length([tuple(p) for p in r['waypoints']]):.1f} m" for r in doc["routes"])
        counts = ", ".join(f"{len(doc[k])} {k}" for k in ("walls", "doors", "posters", "props"))
        print(f"{path}: {counts}; {lengths}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
