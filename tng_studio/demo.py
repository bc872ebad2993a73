"""The simulator demo: the scripted expert drives one route of a world headless, and the run is
written out as a camera video, a contact sheet of camera frames and a top-down map of the path."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from sim.expert import Expert, HumanNoise
from sim.sim import Sim
from sim.topdown import PathOverlay, render_map, save_png
from sim.variations import apply_variation
from sim.world import load_world
from tng_studio.progress import progress_bar


@dataclass(frozen=True)
class DemoResult:
    video: Path
    sheet: Path
    map: Path
    steps: int
    sim_seconds: float
    distance_m: float
    min_clearance_m: float
    collisions: int


def run_demo(world_name: str, route_name: str, out: Path, variation: str = "none", seed: int = 0, laps: float = 1.0) -> DemoResult:
    world = apply_variation(load_world(world_name), variation, seed)
    route = world.route(route_name)
    out.mkdir(parents=True, exist_ok=True)
    with Sim(world) as sim:
        expert = Expert(route, noise=HumanNoise(), seed=seed)
        obs = sim.reset(seed, route.name)
        expert.reset(sim.pose)
        h, w = obs.image.shape[:2]
        video_path = out / f"{world_name}-{route_name}.mp4"
        writer = cv2.VideoWriter(str(video_path), cv2.VideoWriter.fourcc(*"mp4v"), sim.config.control_hz, (w * 2, h * 2))
        frames, path = [], [sim.pose.xy]
        min_clear, collisions, steps = math.inf, 0, 0
        goal = expert.line.length * laps
        with progress_bar(round(goal, 1), f"{world_name}/{route_name}", unit="m") as bar:
            while expert.progress < goal and not expert.done and steps < 20_000:
                obs = sim.step(expert.act(sim.pose, sim.dt))
                steps += 1
                truth = sim.truth
                min_clear = min(min_clear, truth.clearance)
                collisions += truth.collision
                path.append(truth.pose.xy)
                big = cv2.resize(obs.image, (w * 2, h * 2), interpolation=cv2.INTER_NEAREST)
                writer.write(big[:, :, ::-1])
                if steps % max(1, int(goal / 0.7 / 12 * sim.config.control_hz)) == 0:
                    frames.append(obs.image)
                bar.update(round(min(expert.progress, goal), 1) - bar.n)
        writer.release()
    sheet = _contact_sheet(frames[:12])
    sheet_path = out / f"{world_name}-{route_name}-frames.png"
    save_png(sheet, str(sheet_path))
    map_path = out / f"{world_name}-{route_name}-map.png"
    save_png(
        render_map(world, paths=[PathOverlay(path, (0.1, 0.1, 0.1), 2)], title=f"{world_name}: expert on {route_name}"),
        str(map_path),
    )
    return DemoResult(video_path, sheet_path, map_path, steps, steps * sim.dt, expert.progress, min_clear, collisions)


def _contact_sheet(frames: list[np.ndarray], cols: int = 4) -> np.ndarray:
    if not frames:
        return np.zeros((8, 8, 3), np.uint8)
    h, w = frames[0].shape[:2]
    rows = math.ceil(len(frames) / cols)
    sheet = np.full((rows * (h + 4) + 4, cols * (w + 4) + 4, 3), 255, np.uint8)
    for i, f in enumerate(frames):
        r, c = divmod(i, cols)
        sheet[4 + r * (h + 4) : 4 + r * (h + 4) + h, 4 + c * (w + 4) : 4 + c * (w + 4) + w] = f
    return sheet
