"""A first look for the keypoint recognisers, on features the control step already has.

Every control step runs the encoder once (its pooled features feed the controller and the
classifier). Keypoint matching costs more than both heads together (ORB describe ~2 ms, matching
and RANSAC ~0.5-2 ms per recogniser), yet on almost every frame of a route the answer is "not
here". The gate answers that from the pooled features: a frame whose features are far from every
snapshot image's is refused without keypoints; the rest go on to :meth:`Recogniser.check_features`.

The features are centred on the mean of the route elsewhere (the negatives) before the cosine:
pooled features are ReLU6 outputs, all non-negative, so raw cosines of unrelated views are high.
The threshold is set from the recording, like the recogniser's inlier threshold, so that it never
refuses a frame the recogniser was calibrated to fire on: the least similar of the positive frames
that fire on keypoints, minus ``margin``. The gate therefore changes what a step costs, not what the
recogniser decides on the recording; the share of the route it lets through is reported
(``negatives_passed``).

Measured on the office's T1 four-way crossing (tests/test_recogniser.py's scene: 54 positives, 45 of
them firing; 60 negatives; a held-out pass and the same poses in the evening variation), cosine of
the least similar firing positive / threshold / share of negatives let through / held-out elsewhere
let through / evening fires kept:

==============================  =====  =========  ========  ========  =============
centring                        least  threshold  negative  held-out  evening fires
==============================  =====  =========  ========  ========  =============
none (raw cosine)               0.744  0.694      0.81      0.86      -
all frames' mean                0.200  0.150      0.19      0.24      -
negatives' mean, margin 0.05    0.394  0.344      0.09      0.07      33 of 34
negatives' mean, margin 0.10    0.394  0.294      0.17      0.10      34 of 34
negatives' mean, margin 0.15    0.394  0.244      0.26      0.24      34 of 34
==============================  =====  =========  ========  ========  =============

Hence centring on the negatives and a margin of 0.10: every evening fire is kept, and about nine
frames in ten elsewhere skip keypoints.

**Exemplars.** The recogniser job also passes each positive's pass (``groups``): the firing
positives join the snapshots as exemplars of the place, and the threshold is measured leave one
pass out (each positive against the snapshots and the other passes' exemplars), as a new pass
meets them. On the office project from ``record --all --passes 3`` (20 edges), vertex T1's four
out-edge gates, with snapshots only, let 80 % of a held-out pass's frames through to keypoints
(``benchmarks.step``: mean step 2.74x the bare encoder); with exemplars 37 % (2.16x and 1.84x in two
runs), with the same held-out recogniser metrics (20 of 20 edges found, 1 false fire in 206 m;
on another office project, the same before the gate existed); 12.7 % of all held-out recogniser
checks went on to keypoints.

Units: similarities are cosines in [-1, 1]; fractions in [0, 1].
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from tng_studio.errors import TngError

MARGIN = 0.10  # cosine below the least similar firing positive that still passes (module notes)


class GateError(TngError):
    """Bad input to the feature gate; the message names the value and the fix."""


def _unit_rows(x: np.ndarray) -> np.ndarray:
    norms = np.linalg.norm(x, axis=1, keepdims=True)
    return (x / np.maximum(norms, 1e-12)).astype(np.float32)


@dataclass(frozen=True)
class FeatureGate:
    """Refuses frames whose pooled features are unlike every snapshot's (see the module notes)."""

    encoder: str  # the encoder id whose pooled features the gate was calibrated on
    center: np.ndarray  # (D,) the mean pooled feature of the route elsewhere, subtracted first
    vectors: np.ndarray  # (k, D) unit rows: the centred snapshot features
    threshold: float  # a frame passes when its best cosine to a snapshot is at least this
    positive_min: float  # the least similar positive frame that fires on keypoints (cosine)
    negatives_passed: float  # share of the calibration's negative frames that pass (fraction)

    def similarity(self, pooled: np.ndarray) -> float:
        """Best cosine between the frame's centred features and a snapshot's."""
        v = np.asarray(pooled, np.float32).reshape(-1)
        if v.shape != self.center.shape:
            raise GateError(f"feature gate: got {v.size} features, expected {self.center.size} (encoder {self.encoder})")
        v = v - self.center
        n = float(np.linalg.norm(v))
        return float((self.vectors @ v).max() / n) if n > 0 else -1.0

    def passes(self, pooled: np.ndarray) -> tuple[bool, float]:
        s = self.similarity(pooled)
        return s >= self.threshold, s

    def summary(self) -> str:
        return (
            f"feature gate {self.threshold:.2f} (least similar firing positive {self.positive_min:.2f} - margin); "
            f"{100 * self.negatives_passed:.0f}% of the route elsewhere goes on to keypoints"
        )

    def to_dict(self) -> dict[str, Any]:
        return {
            "encoder": self.encoder,
            "center": self.center.astype(np.float32).tolist(),
            "vectors": self.vectors.astype(np.float32).tolist(),
            "threshold": self.threshold,
            "positive_min": self.positive_min,
            "negatives_passed": self.negatives_passed,
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> FeatureGate:
        try:
            center = np.asarray(data["center"], np.float32)
            vectors = np.asarray(data["vectors"], np.float32)
            gate = cls(
                str(data["encoder"]),
                center,
                vectors,
                float(data["threshold"]),
                float(data["positive_min"]),
                float(data["negatives_passed"]),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise GateError(f"feature gate: missing or malformed field ({exc}); train the recognisers again") from exc
        if center.ndim != 1 or vectors.ndim != 2 or vectors.shape[1] != center.shape[0] or len(vectors) == 0:
            raise GateError(f"feature gate: center {center.shape} and vectors {vectors.shape} do not fit; train the recognisers again")
        return gate


def calibrate_gate(
    encoder: str,
    snapshots: np.ndarray,
    positives: np.ndarray,
    negatives: np.ndarray,
    fired: np.ndarray | None = None,
    groups: np.ndarray | None = None,
    margin: float = MARGIN,
) -> FeatureGate:
    """A gate from pooled features (rows) of the snapshot images kept by the recogniser, of the
    positive frames (the place on other passes) and of the negative frames (the route elsewhere).
    ``fired`` marks the positives that fire on keypoints (default: all); the threshold keeps them.

    With ``groups`` (the pass of each positive), the firing positives join the snapshots as
    exemplars of the place, and each positive's similarity is measured against the snapshots and the
    exemplars of the *other* passes only — as a new pass will meet them. Without, the snapshots alone."""
    for name, x in (("snapshots", snapshots), ("positives", positives), ("negatives", negatives)):
        if not isinstance(x, np.ndarray) or x.ndim != 2 or len(x) == 0:
            got = getattr(x, "shape", type(x).__name__)
            raise GateError(f"calibrate_gate: {name} must be a non-empty (N, D) array of pooled features, got {got}")
    if not 0.0 <= margin <= 1.0:
        raise GateError(f"calibrate_gate: margin={margin!r}: expected a cosine from 0 to 1 (default {MARGIN})")
    keep = np.ones(len(positives), bool) if fired is None else np.asarray(fired, bool)
    if keep.shape != (len(positives),) or not keep.any():
        raise GateError(f"calibrate_gate: fired must mark at least one of the {len(positives)} positives, got {keep.sum()} of {keep.size}")
    if groups is not None and np.shape(groups) != (len(positives),):
        raise GateError(
            f"calibrate_gate: groups must name the pass of each of the {len(positives)} positives, got shape {np.shape(groups)}"
        )
    center = negatives.mean(axis=0).astype(np.float32)
    snaps = _unit_rows(snapshots - center)
    pos = _unit_rows(positives[keep] - center)
    if groups is None:
        vectors = snaps
        positive_sim = (pos @ snaps.T).max(axis=1)
    else:
        g = np.asarray(groups)[keep]
        vectors = np.concatenate([snaps, pos])
        others = np.where(g[:, None] != g[None, :], pos @ pos.T, -1.0)  # exemplars of other passes only
        positive_sim = np.maximum((pos @ snaps.T).max(axis=1), others.max(axis=1))
    positive_min = float(positive_sim.min())
    threshold = positive_min - margin
    passed = float(np.mean((_unit_rows(negatives - center) @ vectors.T).max(axis=1) >= threshold))
    return FeatureGate(encoder, center, vectors, round(threshold, 4), round(positive_min, 4), round(passed, 4))
