"""What each kind of encoder feature can tell a lane-keeping head (``tng-studio bench features``).

Views are rendered from poses beside and turned from a world's routes (on straight stretches, up to
0.9 m aside and 30° turned, clear of furniture, nobody in them), each labelled with the robot's
offset, its heading error and the expert's turn command there. A ridge regression from each feature
kind to those three is fitted on most places and scored (R², 1 is perfect, 0 no better than the mean)
on held-out places: every fourth 5 m stretch of each route, so that no view of a held-out place was
seen in fitting. A linear probe is a lower bound on what an MLP can read, but a feature that gives a
probe nothing about which side of the lane the robot is on gives a head little to steer by.
"""

from __future__ import annotations

import json
import math
import time
from typing import Any

import numpy as np

from sim.expert import Expert
from sim.geometry import Polyline
from sim.sim import Sim, SimConfig
from sim.world import Pose2D, load_world

LATERAL_M, YAW_DEG = 0.9, 30.0
BLOCK_M = 5.0  # held-out places: every fourth stretch of this length along each route
LAMBDAS = (10.0, 100.0, 1000.0, 10000.0, 100000.0)


def views(world_name: str, per_route: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(images, targets (lateral m, yaw rad, expert ω), route index, route metres) of ``per_route``
    offset views of each route of ``world_name``."""
    world = load_world(world_name)
    rng = np.random.default_rng(seed)
    images, targets, routes, places = [], [], [], []
    with Sim(world, SimConfig()) as sim:
        sim.reset(seed)
        for r, route in enumerate(world.routes):
            line = Polyline.of(route.waypoints, route.closed)
            n = tries = 0
            while n < per_route and tries < 50 * per_route:
                tries += 1
                s = float(rng.uniform(0.0, line.length))
                if not line.straight_at(s, 1.5):
                    continue
                on = line.pose_at(s)
                lateral, yaw = float(rng.uniform(-LATERAL_M, LATERAL_M)), math.radians(float(rng.uniform(-YAW_DEG, YAW_DEG)))
                pose = Pose2D(on.x - lateral * math.sin(on.theta), on.y + lateral * math.cos(on.theta), on.theta + yaw)
                if sim.clearance(pose) < 0.1:
                    continue
                expert = Expert(route)
                expert.reset(on)
                images.append(sim.render(pose, people=False))
                targets.append((lateral, yaw, expert.act(pose, sim.dt).w))
                routes.append(r)
                places.append(s)
                n += 1
    return np.stack(images), np.array(targets), np.array(routes), np.array(places)


def probe(x: np.ndarray, y: np.ndarray, held: np.ndarray) -> tuple[np.ndarray, float]:
    """Held-out R² of each column of ``y`` by ridge regression on standardised ``x`` (the ridge
    strength with the best ω score), and that strength."""
    mu, sd = x[~held].mean(0), x[~held].std(0) + 1e-6
    xs = (x - mu) / sd
    a = xs[~held]
    best: tuple[np.ndarray, float] | None = None
    for lam in LAMBDAS:
        w = np.linalg.solve(a.T @ a + lam * np.eye(a.shape[1]), a.T @ y[~held])
        pred = xs[held] @ w
        r2 = 1.0 - ((pred - y[held]) ** 2).sum(0) / ((y[held] - y[held].mean(0)) ** 2).sum(0)
        if best is None or r2[2] > best[0][2]:
            best = (r2, lam)
    assert best is not None
    return best


def run(world_name: str, per_route: int, seed: int) -> dict[str, Any]:
    from tng_studio.learning.encoder import column_features, load_encoder

    started = time.perf_counter()
    images, y, _, places = views(world_name, per_route, seed)
    encoder = load_encoder()
    out = encoder.encode(images)
    held = (np.floor(places / BLOCK_M).astype(int) % 4) == 0
    kinds = {
        "pooled": out.pooled,
        "columns": column_features(out.c5),
        "c5 map": out.c5.reshape(len(images), -1),
    }
    rows = {}
    for name, x in kinds.items():
        r2, lam = probe(np.asarray(x, np.float64), y, held)
        rows[name] = {
            "dims": int(x.shape[1]),
            "lateral_r2": round(float(r2[0]), 3),
            "yaw_r2": round(float(r2[1]), 3),
            "omega_r2": round(float(r2[2]), 3),
            "ridge": lam,
        }
    return {
        "world": world_name,
        "views": len(images),
        "held_out": int(held.sum()),
        "encoder": encoder.id,
        "features": rows,
        "seconds": round(time.perf_counter() - started, 1),
    }


def main(args: Any) -> int:
    figures = run(args.world, args.views, args.seed)
    if args.json:
        print(json.dumps(figures))
        return 0
    print(
        f"{figures['world']}: {figures['views']} views up to {LATERAL_M} m aside and {YAW_DEG:.0f} deg turned, "
        f"{figures['held_out']} of them at held-out places; ridge R2 on those ({figures['encoder']})"
    )
    print(f"{'features':<10}{'dims':>6}{'offset':>9}{'heading':>9}{'expert w':>10}")
    for name, r in figures["features"].items():
        print(f"{name:<10}{r['dims']:>6}{r['lateral_r2']:>9.3f}{r['yaw_r2']:>9.3f}{r['omega_r2']:>10.3f}")
    print(f"{figures['seconds']:.0f} s")
    return 0
