"""A recogniser calibrated on a recording of its route (:func:`calibrate`): which snapshot images
it keeps and the thresholds that keep every frame elsewhere on the route from firing."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

from tng_studio.learning.recogniser.keypoints import Features
from tng_studio.learning.recogniser.matcher import Recogniser
from tng_studio.learning.recogniser.results import Calibration, Decision
from tng_studio.learning.recogniser.settings import RecogniserError, RecogniserSettings, check_range


def _evidence_matrix(decisions: Sequence[Decision], n_snapshots: int, min_ratio: float, min_angle: float) -> np.ndarray:
    """(frames, snapshots) inliers of each snapshot on each frame that pass the ratio and angle checks (0 otherwise)."""
    out = np.zeros((len(decisions), n_snapshots), dtype=np.int64)
    for k, d in enumerate(decisions):
        for sc in d.scores:
            if sc.matches and sc.inliers / sc.matches >= min_ratio and sc.corner_angle_deg >= min_angle:
                out[k, sc.snapshot] = sc.inliers
    return out


def _subset_score(pos: np.ndarray, neg: np.ndarray, subset: Sequence[int], floor: int, margin: int) -> tuple[float, int, int]:
    """(recall, threshold, negative max) when only ``subset`` of the snapshots is kept."""
    cols = list(subset)
    negative_max = int(neg[:, cols].max(initial=0))
    threshold = max(floor, negative_max + margin)
    recall = float(np.mean(pos[:, cols].max(axis=1) >= threshold)) if len(pos) else 0.0
    return recall, threshold, negative_max


def _choose_snapshots(pos: np.ndarray, neg: np.ndarray, floor: int, margin: int, limit: int, keep: Sequence[int] = ()) -> list[int]:
    """Greedy: keep adding the snapshot that raises recall most (ties: the lower threshold) until
    ``limit`` are kept or none helps. Fewer snapshots cost less per frame, and a snapshot that
    matches the rest of the route raises everyone's threshold, so leaving it out can raise recall."""
    chosen: list[int] = sorted(set(keep))
    best_recall = _subset_score(pos, neg, chosen, floor, margin)[0] if chosen else -1.0
    while len(chosen) < limit:
        candidates = [i for i in range(pos.shape[1]) if i not in chosen]
        if not candidates:
            break
        scored = [(_subset_score(pos, neg, [*chosen, i], floor, margin), i) for i in candidates]
        (recall, _, _), pick = max(scored, key=lambda t: (t[0][0], -t[0][1], -t[1]))
        if chosen and recall <= best_recall:
            break
        chosen.append(pick)
        best_recall = recall
    return sorted(chosen)


def calibrate(
    snapshots: Sequence[np.ndarray],
    positives: Sequence[np.ndarray | Features],
    negatives: Sequence[np.ndarray | Features],
    settings: RecogniserSettings | None = None,
    names: Sequence[str] | None = None,
    margin: int = 3,
    ratio_choices: Sequence[float] = (0.3, 0.4, 0.5),
    max_snapshots: int = 4,
    keep: Sequence[int] = (),
) -> Recogniser:
    """A recogniser whose thresholds, and which of the snapshot images it keeps, are learned from
    a recording of the route.

    ``positives`` are frames of the same place on other passes (e.g. within about 1 m before
    the snapshots), ``negatives`` frames elsewhere on the same trajectory (the more, the safer:
    the threshold is set by the worst one). For each inlier ratio in ``ratio_choices`` (never
    below ``settings.min_inlier_ratio``), at most ``max_snapshots`` images are kept (greedily, by
    recall) and ``min_inliers`` becomes the smallest count that keeps every negative below it by
    ``margin`` inliers, never below ``settings.min_inliers``; the ratio with the best recall on the
    positives wins (ties: the smaller ratio). Snapshots listed in ``keep`` (indices) are always kept
    (a goal's own image, say). Matching cost grows with the snapshots kept: four of
    six cost two thirds as much per frame. Positives and negatives are images, or their
    :class:`Features` when the caller keeps them (they must have been described with
    ``settings.features``). Raises :class:`RecogniserError` when no positive would fire.
    """
    base = settings or RecogniserSettings()
    if not positives or not negatives:
        raise RecogniserError(
            f"calibrate: got {len(positives)} positive and {len(negatives)} negative frames; need at least one of each "
            "(positives: the place on other passes; negatives: the rest of the route)"
        )
    if not isinstance(margin, int) or isinstance(margin, bool) or margin < 0:
        raise RecogniserError(f"calibrate: margin={margin!r}: expected a whole number of inliers >= 0")
    if not isinstance(max_snapshots, int) or isinstance(max_snapshots, bool) or max_snapshots < 1:
        raise RecogniserError(f"calibrate: max_snapshots={max_snapshots!r}: expected a whole number of images >= 1")
    ratios = sorted({max(float(r), base.min_inlier_ratio) for r in ratio_choices} or {base.min_inlier_ratio})
    for r in ratios:
        check_range("calibrate", "ratio_choices", r, 0.0, 1.0)
    bad = [k for k in keep if not (isinstance(k, int) and 0 <= k < len(snapshots))]
    if bad:
        raise RecogniserError(f"calibrate: keep={list(keep)!r}: indices must name snapshot images 0-{len(snapshots) - 1}")
    recogniser = Recogniser.from_images(snapshots, base, names)
    n = len(recogniser.snapshots)
    # Score with the floor threshold so every snapshot that could pass is tried.

    def features(frame: np.ndarray | Features) -> Features:
        if not isinstance(frame, Features):
            return recogniser.describe(frame)
        if frame.settings != base.features:
            raise RecogniserError(f"calibrate: a frame was described with {frame.settings}; these snapshots use {base.features}")
        return frame

    pos = [recogniser.check_features(features(img), try_all=True) for img in positives]
    neg = [recogniser.check_features(features(img), try_all=True) for img in negatives]
    best: Calibration | None = None
    for r in ratios:
        pos_m = _evidence_matrix(pos, n, r, base.min_corner_angle_deg)
        neg_m = _evidence_matrix(neg, n, r, base.min_corner_angle_deg)
        kept = _choose_snapshots(pos_m, neg_m, base.min_inliers, margin, max(max_snapshots, len(set(keep))), keep)
        recall, threshold, negative_max = _subset_score(pos_m, neg_m, kept, base.min_inliers, margin)
        pos_ev = tuple(int(v) for v in pos_m[:, kept].max(axis=1))
        neg_ev = tuple(int(v) for v in neg_m[:, kept].max(axis=1))
        candidate = Calibration(pos_ev, neg_ev, negative_max, margin, threshold, r, recall, tuple(kept), n)
        if best is None or candidate.recall > best.recall:
            best = candidate
    assert best is not None  # ratios is never empty
    if best.recall == 0.0:
        raise RecogniserError(
            f"calibrate: no positive frame reaches {best.min_inliers} inliers (positives reach {best.positive_max}, negatives "
            f"{best.negative_max}): these snapshots do not tell the place from the rest of the route; choose snapshots with a more "
            "distinctive view or more positives"
        )
    chosen = dataclasses.replace(base, min_inliers=best.min_inliers, min_inlier_ratio=best.min_inlier_ratio)
    keep = list(best.kept)
    kept_names = [recogniser.names[i] for i in keep] if recogniser.names is not None else None
    return Recogniser([recogniser.snapshots[i] for i in keep], chosen, kept_names, best)
