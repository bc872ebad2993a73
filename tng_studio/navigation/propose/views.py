"""Two views of one place: ORB keypoints and a RANSAC homography between two sampled frames, as the
intersection recogniser matches them but with a stricter floor (:data:`MIN_INLIERS`), and how far
apart matched views stand (:class:`ViewModel`, calibrated on the project's own passes)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from sim.geometry import wrap_angle
from sim.robot import CameraSpec
from tng_studio.learning.recogniser import Features, FeatureSettings, Recogniser, RecogniserSettings, describe
from tng_studio.navigation.propose.samples import Samples
from tng_studio.store import ProjectStore

MIN_INLIERS = 14  # homography inliers for two frames to show the same place (the recogniser's floor is 10)
# Views of one place from metres apart: more keypoints over more pyramid levels than the recogniser uses.
MATCH_FEATURES = FeatureSettings(n_features=500, n_levels=6)
DEFAULT_DEPTH_M = 6.5  # forward metres per unit of spread when a project has too few pairs to calibrate it (office: 5.6-7.1)
HFOV_DEG = CameraSpec().hfov_deg  # the robot camera's horizontal field of view


@dataclass(frozen=True)
class Pair:
    a: int  # sample index in trajectory A
    b: int  # sample index in trajectory B
    inliers: int
    yaw: float  # radians: B's camera heading minus A's, from the homography's image shift
    spread: float  # log of how much wider B's inliers spread than A's: > 0 when B is nearer the scene (ahead)


def _sample_features(store: ProjectStore, smp: Samples, k: int, settings: FeatureSettings) -> Features:
    """The keypoints of sample ``k``, described once and kept on the samples."""
    f = smp.features[k]
    if f is None:
        f = describe(store.load_image(smp.frames[k].image), settings)
        smp.features[k] = f
    return f


def verify(store: ProjectStore, A: Samples, B: Samples, a: int, b: int, settings: RecogniserSettings) -> Pair | None:
    fa = _sample_features(store, A, a, settings.features)
    fb = _sample_features(store, B, b, settings.features)
    if fa.count < MIN_INLIERS or fb.count < MIN_INLIERS:
        return None
    m = Recogniser([fb], settings).match(fa)
    if not m.score.accepted or m.score.inliers < MIN_INLIERS:
        return None
    return Pair(a, b, m.score.inliers, m.turn(HFOV_DEG) or 0.0, m.spread() or 0.0)


@dataclass(frozen=True)
class ViewModel:
    """How two views of one place match, calibrated on the project's own passes: pairs of samples
    of one pass on a straight stretch, whose offset odometry gives."""

    depth_m: float  # forward metres per unit of :attr:`Pair.spread`
    pairs: int  # calibration pairs that matched


OFFSET_RANGE = (0.6, 3.0)  # metres between the calibration pairs' views


def calibrate_views(store: ProjectStore, samples: Sequence[Samples], settings: RecogniserSettings, limit: int = 240) -> ViewModel:
    """The :class:`ViewModel` of a project: how far ahead a matched view is, in metres per unit of
    spread (checked against the simulator's ground truth: docs/results/design-choices.md). Inliers
    are not used to tell look-alike places from one place: they do not separate them."""
    got: list[tuple[float, float]] = []  # (metres ahead, spread)
    per = max(1, limit // max(1, len(samples)))
    for smp in samples:
        mine = 0
        for k in range(0, len(smp.frames), 2):
            if mine >= per:
                break
            for j in range(k + 1, min(k + 6, len(smp.frames))):
                if smp.pass_ids[j] != smp.pass_ids[k]:
                    break
                fa, fb = smp.frames[k], smp.frames[j]
                ahead = fb.odom_distance - fa.odom_distance
                if abs(wrap_angle(fb.odom_theta - fa.odom_theta)) > math.radians(5) or not OFFSET_RANGE[0] <= ahead <= OFFSET_RANGE[1]:
                    continue
                pr = verify(store, smp, smp, k, j, settings)
                if pr is not None:
                    got.append((ahead, pr.spread))
                    mine += 1
    arr = np.array(got, float).reshape(-1, 2)
    den = float(np.sum(arr[:, 1] ** 2))
    depth = float(np.clip(np.sum(arr[:, 0] * arr[:, 1]) / den, 2.0, 30.0)) if len(arr) >= 10 and den > 0 else DEFAULT_DEPTH_M
    return ViewModel(depth, len(arr))
