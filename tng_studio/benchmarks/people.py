"""``tng-studio bench people``: a project's people heads on the same held-out views, rendered on the
lane and off it (moved sideways, on and turned, as navigation strays and turns), scored by
:func:`~tng_studio.learning.people_data.detection_metrics`."""

from __future__ import annotations

import argparse
import json
from typing import Any

import numpy as np

from sim.world import load_world
from tng_studio.errors import UsageError
from tng_studio.learning.encoder import load_encoder
from tng_studio.learning.people import load_people
from tng_studio.learning.people_data import detection_metrics, held_out_poses, render_people_views
from tng_studio.projects import open_project


def run(project: str, model_ids: list[int] | None, views: int, seed: int) -> list[dict[str, Any]]:
    encoder = load_encoder()
    size = (int(encoder.input_size[0]), int(encoder.input_size[1]))
    rows = []
    with open_project(project) as store:
        records = [store.model(m) for m in model_ids] if model_ids else store.models("people", current_only=False)
        bad = [f"{r.id} ({r.kind})" for r in records if r.kind != "people"]
        if bad:
            listing = f"tng-studio models --project {project}"
            raise UsageError(f"bench people: --model {', '.join(bad)} is not a people model; `{listing}` lists them")
        if not records:
            raise UsageError(f"bench people: {project} has no people model; train one: tng-studio train --project {project} --kind people")
        held = held_out_poses(store)
        if not held:
            raise UsageError(f"bench people: {project} has no held-out pass with simulator poses")
        rng = np.random.default_rng(seed)
        picked = [held[int(i)] for i in rng.choice(len(held), size=min(views, len(held)), replace=False)]
        world = load_world(store.world)
        sets = {
            where: render_people_views(world, picked, seed=seed + 1, off_lane_share=share)
            for where, share in (("on lane", 0.0), ("off lane", 1.0))
        }
        encoded = {where: encoder.encode(v.images) for where, v in sets.items()}
        for record in records:
            head = load_people(store, record, encoder.id, size)
            for where, v in sets.items():
                rows.append({"model": record.id, "views": where, **detection_metrics(head, encoded[where], v.people)})
    return rows


def main(args: argparse.Namespace) -> int:
    rows = run(args.project, args.model, args.views, args.seed)
    if args.json:
        print(json.dumps(rows))
        return 0
    print("model  views     in the way  recall  false/empty  false stops/empty  median dist err")
    for r in rows:
        print(
            f"{r['model']:>5}  {r['views']:<8}  {r['in_the_way']:>10}  {r['recall_in_the_way']}  {r['false_per_empty_image']:>11}"
            f"  {r['false_stops_per_empty_image']:>17}  {r['median_distance_error_m']} m"
        )
    return 0
