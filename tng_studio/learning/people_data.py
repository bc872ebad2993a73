"""Training the people head (:mod:`tng_studio.learning.people`) on simulator views with people at
known places, and its job (``tng-studio train --kind people``).

Views are taken from the recorded frames' ground-truth poses (kept for metrics and simulator
augmentation, never a model input), half of them moved off the lane and turned towards the walls
as navigation turns and strays (:data:`OFF_LANE_SHARE`), and each is also trained on mirrored
(:func:`mirrored`): one, two or no people are placed at random places in view, clear of walls and
furniture, and the simulator renders the picture. A person's box is where the
picture changes when that person alone is added (so a person hidden behind a wall or a door frame
has no box, and a person cut by the image's edge has the visible part); their distance is the
simulator's. The people used wear other clothes than the pedestrians the experiments' variations put
in the building (other pedestrian bodies of the same world), so the head is judged on people it has
not seen.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from sim.robot import CameraSpec
from sim.sim import Sim, SimConfig
from sim.world import Pedestrian, Pose2D, World, load_world
from tng_studio.learning.encoder import EncoderOutput, feature_shapes
from tng_studio.learning.heads import TrainingError
from tng_studio.learning.people import CELL_PX, OUTPUTS, PeopleConfig, PeopleHead, config_dict
from tng_studio.store import ProjectStore

# The people used for training are pedestrian bodies beyond those any variation walks through the
# building (it adds at most a handful), so their clothes are ones the experiments never show.
FIRST_BODY = 8
BODIES = 4
NEAREST_M, FARTHEST_M = 0.8, 6.5  # a person is placed this far from the camera...
BEARING_MARGIN_DEG = 4.0  # ...within the field of view and this much beyond (a person half in view)
CHANGED_LEVEL = 10  # grey levels: a pixel the person changes
MIN_PIXELS = 25  # a person who changes fewer pixels than this is not in view
ONE, TWO = 0.5, 0.2  # shares of views with one and with two people (the rest have none)
# The head sees what navigation sees, not only what was taught: turning in place the camera sweeps
# across walls, and a robot off its lane or at a corner faces them close up. This share of the views
# is taken from a recorded pose moved sideways by up to OFF_LANE_M, turned by up to OFF_LANE_DEG and
# moved on by up to OFF_LANE_AHEAD_M, wherever the robot fits there (else the recorded pose).
OFF_LANE_SHARE = 0.5
OFF_LANE_M, OFF_LANE_DEG, OFF_LANE_AHEAD_M = 0.8, 100.0, 1.0


@dataclass(frozen=True)
class PeopleViews:
    """Rendered views and their labels: per image a list of (box x0, y0, x1, y1, distance m)."""

    images: np.ndarray  # (N, H, W, 3) uint8
    people: list[list[tuple[float, float, float, float, float]]]


def _with_bodies(world: World) -> World:
    """``world`` with enough pedestrian bodies to place the training people (never walking: placed)."""
    far = (-100.0, -100.0)
    extra = tuple(Pedestrian(f"placed-{k}", (far, (far[0] + 1.0, far[1])), 0.0, False) for k in range(FIRST_BODY + BODIES))
    return dataclasses.replace(world, pedestrians=extra)


def _off_lane(sim: Sim, pose: Pose2D, rng: np.random.Generator) -> Pose2D:
    """``pose`` moved sideways, turned and moved on at random (:data:`OFF_LANE_SHARE`), where the
    robot fits; the recorded pose when five tries do not fit."""
    for _ in range(5):
        side, ahead = rng.uniform(-OFF_LANE_M, OFF_LANE_M), rng.uniform(0.0, OFF_LANE_AHEAD_M)
        c, s = math.cos(pose.theta), math.sin(pose.theta)
        turn = math.radians(rng.uniform(-OFF_LANE_DEG, OFF_LANE_DEG))
        moved = Pose2D(pose.x + ahead * c - side * s, pose.y + ahead * s + side * c, pose.theta + turn)
        if sim.clearance(moved) > 0.02:
            return moved
    return pose


def render_people_views(
    world: World,
    poses: list[Pose2D],
    seed: int,
    progress: Callable[[float], None] | None = None,
    off_lane_share: float = OFF_LANE_SHARE,
) -> PeopleViews:
    """One labelled view from each pose (a robot's pose: the camera is mounted ahead of it), or
    from near it for ``off_lane_share`` of them (:func:`_off_lane`)."""
    rng = np.random.default_rng(seed)
    cam = CameraSpec()
    half = math.radians(cam.hfov_deg / 2 + BEARING_MARGIN_DEG)
    images, labels = [], []
    with Sim(_with_bodies(world), SimConfig()) as sim:
        for k, recorded in enumerate(poses):
            pose = _off_lane(sim, recorded, rng) if rng.random() < off_lane_share else recorded
            camera = (pose.x + cam.forward * math.cos(pose.theta), pose.y + cam.forward * math.sin(pose.theta))
            u = rng.random()
            count = 1 if u < ONE else 2 if u < ONE + TWO else 0
            placed: list[tuple[int, Pose2D, float]] = []
            for _ in range(12):
                if len(placed) == count:
                    break
                d, b = rng.uniform(NEAREST_M, FARTHEST_M), rng.uniform(-half, half)
                heading = rng.uniform(-math.pi, math.pi)
                where = Pose2D(camera[0] + d * math.cos(pose.theta + b), camera[1] + d * math.sin(pose.theta + b), heading)
                apart = all(math.dist(where.xy, q.xy) > 0.6 for _, q, _ in placed)
                if apart and sim.person_fits(where):
                    placed.append((FIRST_BODY + int(rng.integers(BODIES)), where, d))
            empty = sim.render_people(pose, [])
            boxes = []
            for body, where, d in placed:
                alone = sim.render_people(pose, [(body, where)])
                changed = np.abs(alone.astype(np.int16) - empty.astype(np.int16)).max(axis=2) > CHANGED_LEVEL
                if changed.sum() >= MIN_PIXELS:
                    ys, xs = np.nonzero(changed)
                    boxes.append((float(xs.min()), float(ys.min()), float(xs.max() + 1), float(ys.max() + 1), float(d)))
            if len({b for b, _, _ in placed}) < len(placed):  # one body cannot stand in two places: keep the first
                placed, boxes = placed[:1], boxes[:1]
            if not placed:
                image = empty
            elif len(placed) == 1:
                image = alone  # the one person's own picture
            else:
                image = sim.render_people(pose, [(b, w) for b, w, _ in placed])
            images.append(image)
            labels.append(boxes)
            if progress and k % 20 == 0:
                progress(k / max(len(poses), 1))
    return PeopleViews(np.stack(images), labels)


def targets(people: list[list[tuple[float, float, float, float, float]]], input_size: tuple[int, int]) -> np.ndarray:
    """(N, OUTPUTS, h, w) grid targets: the cell holding a box's centre gets that person (the nearer
    of two in one cell)."""
    _, h, w = feature_shapes(input_size)["c4"]
    out = np.zeros((len(people), OUTPUTS, h, w), np.float32)
    nearest = np.full((len(people), h, w), np.inf)
    for n, boxes in enumerate(people):
        for x0, y0, x1, y1, d in boxes:
            cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
            i, j = min(int(cy // CELL_PX), h - 1), min(int(cx // CELL_PX), w - 1)
            if d >= nearest[n, i, j]:
                continue
            nearest[n, i, j] = d
            out[n, :, i, j] = (
                1.0,
                cx / CELL_PX - j,
                cy / CELL_PX - i,
                math.log(max(x1 - x0, 1.0) / CELL_PX),
                math.log(max(y1 - y0, 1.0) / CELL_PX),
                math.log(d),
            )
    return out


def loss(out: torch.Tensor, target: torch.Tensor, positive_weight: float) -> torch.Tensor:
    """Person/no-person per cell (weighted for the rare positive cells), and the box and distance
    of the cells that hold a person."""
    obj = target[:, 0]
    cls = F.binary_cross_entropy_with_logits(out[:, 0], obj, pos_weight=torch.tensor(positive_weight))
    mask = obj > 0.5
    if not mask.any():
        return cls
    reg = F.smooth_l1_loss(out[:, 1:].permute(0, 2, 3, 1)[mask], target[:, 1:].permute(0, 2, 3, 1)[mask])
    return cls + reg


def train_people(
    encoded: EncoderOutput,
    grid: np.ndarray,
    config: PeopleConfig,
    input_size: tuple[int, int],
    progress: Callable[[float, int, float], None] | None = None,
) -> tuple[PeopleHead, list[float]]:
    torch.manual_seed(config.seed)
    model = PeopleHead(config, input_size, CameraSpec().hfov_deg)
    c4, c5, y = torch.from_numpy(encoded.c4), torch.from_numpy(encoded.c5), torch.from_numpy(grid)
    opt = torch.optim.AdamW(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    rng = np.random.default_rng(config.seed)
    history = []
    for epoch in range(config.epochs):
        order = rng.permutation(len(y))
        total = 0.0
        for k in range(0, len(order), config.batch_size):
            idx = torch.from_numpy(order[k : k + config.batch_size])
            value = loss(model(c4[idx], c5[idx]), y[idx], config.positive_weight)
            opt.zero_grad()
            value.backward()
            opt.step()
            total += float(value.detach()) * len(idx)
        history.append(total / len(y))
        if progress:
            progress((epoch + 1) / config.epochs, epoch + 1, history[-1])
    model.eval()
    return model, history


Label = tuple[float, float, float, float, float]  # box x0, y0, x1, y1 (pixels) and distance (m)
# The lane and the standing distance of the navigator's default people settings, for the metrics.
LANE_HALF_M, STOP_AHEAD_M = 0.7, 1.6


def detection_metrics(model: PeopleHead, encoded: EncoderOutput, people: list[list[Label]]) -> dict[str, Any]:
    """Recall and precision of people within 4 m (a found box whose centre lies in a labelled box
    matches it), the recall of those in the robot's way (within 3 m ahead and 0.7 m of its axis,
    the navigator's concern), the median distance error, false people per empty image, and the
    share of empty images that would stop the robot (a person found in its lane within
    :data:`STOP_AHEAD_M`)."""
    found = model.detect(encoded)
    hits = near = wrong = 0
    in_way = in_way_hits = 0
    errors = []
    false_in_empty = false_stops = 0
    empties = 0
    for got, want in zip(found, people, strict=True):
        if not want:
            empties += 1
            false_in_empty += len(got)
            false_stops += any(p.ahead_m <= STOP_AHEAD_M and abs(p.lateral_m) <= LANE_HALF_M for p in got)
        used = set()
        for x0, y0, x1, y1, d in want:
            if d > 4.0:
                continue
            near += 1
            bearing = math.atan2(model.input_size[1] / 2 - (x0 + x1) / 2, model.focal_px)
            way = d * math.cos(bearing) <= 3.0 and abs(d * math.sin(bearing)) <= 0.7
            in_way += way
            for k, p in enumerate(got):
                cx, cy = (p.box[0] + p.box[2]) / 2, (p.box[1] + p.box[3]) / 2
                if k not in used and x0 <= cx <= x1 and y0 <= cy <= y1:
                    used.add(k)
                    hits += 1
                    in_way_hits += way
                    errors.append(abs(p.distance_m - d))
                    break
        for k, p in enumerate(got):
            if (
                k not in used
                and p.distance_m <= 4.0
                and not any(x0 <= (p.box[0] + p.box[2]) / 2 <= x1 and y0 <= (p.box[1] + p.box[3]) / 2 <= y1 for x0, y0, x1, y1, _ in want)
            ):
                wrong += 1
    return {
        "people_within_4m": near,
        "recall_within_4m": round(hits / near, 3) if near else None,
        "in_the_way": in_way,
        "recall_in_the_way": round(in_way_hits / in_way, 3) if in_way else None,
        "false_within_4m": wrong,
        "false_per_empty_image": round(false_in_empty / empties, 3) if empties else None,
        "false_stops_per_empty_image": round(false_stops / empties, 3) if empties else None,
        "median_distance_error_m": round(float(np.median(errors)), 3) if errors else None,
    }


def _poses(store: ProjectStore, every: int, held_out: bool) -> list[Pose2D]:
    """Ground-truth poses of recorded frames, every ``every``-th: of the trajectories' held-out
    passes (the last complete one) or of the others."""
    from tng_studio.learning.features import split_passes

    split = split_passes(store)
    passes = []
    for t in store.trajectories():
        held = split.held_out[t.id]
        passes += ([held] if held is not None else []) if held_out else split.train[t.id]
    out = []
    for p in passes:
        for f in store.frames(p.id)[::every]:
            if f.gt_x is not None and f.gt_y is not None and f.gt_theta is not None:
                out.append(Pose2D(f.gt_x, f.gt_y, f.gt_theta))
    return out


def mirrored(views: PeopleViews) -> PeopleViews:
    """``views`` and each of them mirrored left to right, its people's boxes with it: a building's
    mirror image is as plausible a building, and a person's distance does not change (twice the
    views at no render cost)."""
    width = views.images.shape[2]
    flipped = [[(width - x1, y0, width - x0, y1, d) for x0, y0, x1, y1, d in people] for people in views.people]
    return PeopleViews(np.concatenate([views.images, views.images[:, :, ::-1]]), views.people + flipped)


def held_out_poses(store: ProjectStore) -> list[Pose2D]:
    """The simulator poses of every frame of the trajectories' held-out passes (never trained on)."""
    return _poses(store, 1, held_out=True)


def job_people(ctx: Any) -> int | None:
    """Train the people head on views rendered from this project's recorded poses (the held-out
    passes' poses give the metrics)."""
    from tng_studio.learning.encoder import load_encoder
    from tng_studio.learning.models import project_id, publish

    store = ctx.store
    started = time.perf_counter()
    views = int(ctx.params.get("views", 1200))
    train_poses = _poses(store, 1, held_out=False)
    held_poses = held_out_poses(store)
    if not train_poses:
        raise TrainingError(
            "people: no recorded frame has a simulator pose to place people around; record a trajectory in the simulator first"
        )
    rng = np.random.default_rng(int(ctx.params.get("seed", 0)))
    picked = [train_poses[int(i)] for i in rng.choice(len(train_poses), size=min(views, len(train_poses)), replace=False)]
    held = []
    if held_poses:
        held = [held_poses[int(i)] for i in rng.choice(len(held_poses), size=min(views // 4, len(held_poses)), replace=False)]
    world = load_world(store.world)
    train_views = render_people_views(world, picked, seed=1, progress=lambda f: ctx.progress(0.35 * f))
    held_views = render_people_views(world, held, seed=2, progress=lambda f: ctx.progress(0.35 + 0.1 * f)) if held else None
    ctx.log(f"people: {len(picked)} views rendered, {sum(map(len, train_views.people))} people in them (and as many mirrored)")
    encoder = load_encoder(ctx.params.get("backend", "auto"))
    input_size = (int(encoder.input_size[0]), int(encoder.input_size[1]))
    train_views = mirrored(train_views)
    encoded = encoder.encode(train_views.images)
    ctx.progress(0.55)
    cfg = PeopleConfig(**ctx.params.get("config", {}))
    grid = targets(train_views.people, input_size)
    model, history = train_people(encoded, grid, cfg, input_size, lambda f, e, v: ctx.progress(0.55 + 0.4 * f, e, v))
    metrics: dict[str, Any] = {"train_loss": history[-1], "views": len(picked), "seconds": round(time.perf_counter() - started, 1)}
    if held_views is not None:
        metrics["held_out"] = detection_metrics(model, encoder.encode(held_views.images), held_views.people)
    ctx.log(f"metrics {metrics}")
    meta = {
        "encoder": encoder.id,
        "input_size": list(input_size),
        "project_id": project_id(store),
        "config": config_dict(cfg),
        "metrics": metrics,
        "loss_history": history,
    }
    payload = {"state_dict": model.state_dict(), "config": config_dict(cfg), "input_size": list(input_size), "hfov_deg": model.hfov_deg}
    return int(ctx.commit(publish, "people", payload, meta, None, ctx.job.id).id)
