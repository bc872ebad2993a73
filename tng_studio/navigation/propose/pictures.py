"""What the paper warns about, checked on each proposal and shown with a picture in
``<project>/proposals/``: its snapshots firing on the source far from the mark (likely false fires),
two trajectories that look the same for metres (look-alike places, not proposed), snapshots without
keypoints, and a placement on the map that no view of the two trajectories confirms directly."""

from __future__ import annotations

import math
import threading
from pathlib import Path

import cv2
import numpy as np

from tng_studio.learning.recogniser import Features, FeatureSettings, Recogniser, RecogniserSettings, describe
from tng_studio.navigation.propose.records import Proposal, ProposalWarning
from tng_studio.navigation.propose.samples import Samples
from tng_studio.navigation.propose.session_map import MapResult, tie
from tng_studio.navigation.propose.views import MIN_INLIERS
from tng_studio.store import Frame, ProjectStore

FALSE_FIRE_CHECKS = 60  # far frames of src most like the snapshots that are checked with keypoints
FAR_M = 3.0  # a snapshot firing on i further than this from the mark is a likely false fire


class Described:
    """Keypoint descriptions of recorded frames, each computed once (threads may share it; two that
    miss the same frame at once both compute it, and either result is kept)."""

    def __init__(self, store: ProjectStore, settings: FeatureSettings) -> None:
        self.store, self.settings = store, settings
        self._done: dict[int, Features] = {}
        self._lock = threading.Lock()

    def frame(self, frame: Frame) -> Features:
        with self._lock:
            hit = self._done.get(frame.id)
        if hit is not None:
            return hit
        feat = describe(self.store.load_image(frame.image), self.settings)
        with self._lock:
            self._done[frame.id] = feat
        return feat


def check_false_fires(store: ProjectStore, p: Proposal, own: Samples, described: Described) -> None:
    """Does a recogniser of the proposal's snapshots fire on ``src`` far from the mark? With the
    intersection recogniser's own settings: the one navigation will use."""
    settings = RecogniserSettings()
    images, feats = [], []
    for fid in [fid for snap in p.snapshot_frames for fid in snap]:
        img = store.load_image(store.frame(fid).image)
        feat = describe(img, settings.features)
        if feat.count >= settings.min_inliers:
            images.append(img)
            feats.append(feat)
    if not images:
        p.warnings.append(
            ProposalWarning("blank", "its snapshot images have too few keypoints to recognise the place; pick other frames", "")
        )
        return
    rec = Recogniser(feats, settings)
    # Far frames of src that look most like the snapshots (pooled features), then keypoints on those.
    mine = np.flatnonzero(np.abs(own.s - p.at_m) <= 1.0)
    far = np.flatnonzero(np.abs(own.s - p.at_m) > FAR_M)
    if len(mine) and len(far):
        likeness = (own.pooled[far] @ own.pooled[mine].T).max(axis=1)
        far = far[np.argsort(-likeness)[:FALSE_FIRE_CHECKS]]
    worst = None
    fires = 0
    for far_k in far:
        d = rec.check_features(described.frame(own.frames[int(far_k)]))
        if d.fired and d.inliers >= MIN_INLIERS:
            fires += 1
            if worst is None or d.inliers > worst[1]:
                worst = (int(far_k), d.inliers, d.best_snapshot)
    if worst is None:
        return
    k, inliers, best = worst
    f = own.frames[k]
    text = (
        f"its snapshots also fire {fires} time(s) on {p.src} away from the mark, strongest {inliers} inliers at "
        f"{f.odom_distance:.1f} m (mark at {p.at_m:.1f} m): the recogniser needs a threshold above that"
    )
    rel = f"proposals/{p.id:03d}-false-fire.png"
    _match_picture(
        store, images[best or 0], store.load_image(f.image), settings, store.root / rel, "snapshot", f"{p.src} at {f.odom_distance:.1f} m"
    )
    p.warnings.append(ProposalWarning("false-fire", text, rel))


def warn_alongside(store: ProjectStore, p: Proposal, A: Samples, B: Samples, settings: RecogniserSettings) -> None:
    ka = int(np.argmin(np.abs(A.s - (p.at_m + p.alongside_m / 2))))
    kb = int(np.argmin(np.abs(B.s - (p.entry_m + p.alongside_m / 2))))
    rel = f"proposals/{p.id:03d}-alongside.png"
    _match_picture(
        store, store.load_image(A.frames[ka].image), store.load_image(B.frames[kb].image), settings, store.root / rel, p.src, p.dst
    )
    p.warnings.append(
        ProposalWarning(
            "alongside",
            f"{p.src} and {p.dst} look the same for {p.alongside_m:.1f} m from {p.at_m:.1f} m along {p.src}: either they share "
            f"that corridor (then the classifier g confuses them there) or these are look-alike places; not proposed",
            rel,
        )
    )


def warn_odometry_only(store: ProjectStore, p: Proposal, mapped: MapResult) -> None:
    """A proposal between trajectories that no view ties together: say so, with the map around it."""
    rel = f"proposals/{p.id:03d}-map.png"
    src_pass = store.frame(p.snapshot_frames[0][0]).pass_id if p.snapshot_frames and p.snapshot_frames[0] else None
    _map_picture(mapped, p, src_pass, store.root / rel)
    chain = tie(p.src, p.dst, mapped.linked)
    if chain:
        kind, how = "indirect", "views tie them on the map only through " + ", ".join(chain[1:-1])
    else:
        kind, how = "odometry-only", "they are placed on the map by odometry alone"
    p.warnings.append(
        ProposalWarning(kind, f"no view of {p.src} matches a view of {p.dst}: {how}; check the meeting on the map picture", rel)
    )


def _map_picture(mapped: MapResult, p: Proposal, src_pass: int | None, path: Path, half: float = 10.0, ppm: float = 16.0) -> None:
    """The mapped passes within ``half`` metres of the proposal's mark: the source's red, the
    target's blue, the others grey; the mark a white ring. The map has no north: up is the way
    the robot faced when the session's first pass began."""
    size = int(2 * half * ppm)
    canvas = np.full((size, size, 3), 32, np.uint8)
    m = next((m for m in mapped.maps if src_pass in m.pass_frames), None)
    if m is None or src_pass is None:
        cv2.imwrite(str(path), canvas)
        return
    s_, xy, _ = m.path(src_pass)
    centre = xy[int(np.argmin(np.abs(s_ - p.at_m)))]
    first = min(m.pass_frames, key=lambda q: (m.pass_frames[q][0].pass_id, q))
    up = float(m.poses[m.pass_frames[first][0].id][2])  # the way the robot faced when the session began points up
    c, s = math.cos(math.pi / 2 - up), math.sin(math.pi / 2 - up)

    def px(q: np.ndarray) -> np.ndarray:
        d = q[:, :2] - centre
        x, y = c * d[:, 0] - s * d[:, 1], s * d[:, 0] + c * d[:, 1]
        return np.stack([(x + half) * ppm, (half - y) * ppm], axis=1).astype(np.int32)

    order = sorted(m.pass_frames, key=lambda q: (q == src_pass, mapped.trajectory.get(q) == p.dst))
    for pid in order:
        name = mapped.trajectory.get(pid)
        colour, width = ((230, 25, 75), 2) if name == p.src else ((67, 99, 216), 2) if name == p.dst else ((90, 90, 90), 1)
        cv2.polylines(canvas, [px(m.path(pid)[1])], False, colour, width, cv2.LINE_AA)
    c = px(centre[None, :])[0]
    cv2.circle(canvas, (int(c[0]), int(c[1])), 6, (255, 255, 255), 2, cv2.LINE_AA)
    cv2.putText(canvas, f"{p.src} (red) -> {p.dst} (blue)", (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
    label = f"{int(2 * half)} m across; up: where the robot faced at the start"
    cv2.putText(canvas, label, (6, size - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (200, 200, 200), 1, cv2.LINE_AA)
    cv2.imwrite(str(path), cv2.cvtColor(canvas, cv2.COLOR_RGB2BGR))


def _match_picture(
    store: ProjectStore, left: np.ndarray, right: np.ndarray, settings: RecogniserSettings, path: Path, lname: str, rname: str
) -> None:
    """The two images side by side, 2x, with the homography's inlier matches drawn between them."""
    fl, fr = describe(left, settings.features), describe(right, settings.features)
    m = Recogniser([fl], settings).match(fr)
    scale = settings.features.working_width / left.shape[1]
    big = [
        cv2.resize(im, (round(im.shape[1] * scale), round(im.shape[0] * scale)), interpolation=cv2.INTER_NEAREST) for im in (left, right)
    ]
    w = big[0].shape[1]
    canvas = np.concatenate([big[0], np.full((big[0].shape[0], 8, 3), 255, np.uint8), big[1]], axis=1).copy()
    for (xr, yr), (xl, yl) in zip(m.frame_points, m.snapshot_points, strict=True):
        cv2.line(canvas, (int(xl), int(yl)), (int(xr) + w + 8, int(yr)), (255, 220, 0), 1, cv2.LINE_AA)
    for x, text in ((4, lname), (w + 12, rname)):
        cv2.putText(canvas, text, (x, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
    cv2.putText(
        canvas, f"{m.score.inliers} inliers", (4, canvas.shape[0] - 6), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 0), 1, cv2.LINE_AA
    )
    cv2.imwrite(str(path), cv2.cvtColor(canvas, cv2.COLOR_RGB2BGR))
