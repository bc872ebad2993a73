"""The recogniser's settings: how keypoints are found (:class:`FeatureSettings`) and how a frame is
matched against a snapshot and accepted (:class:`RecogniserSettings`), each checked when made.

Defaults and why (the sweep behind them is in docs/results/design-choices.md):

- **Upscaling 2x** (``working_width`` 320 for the 160x120 camera) keeps ORB's 31 px patch, the
  size its BRIEF test pattern was learned at, while the patch covers 15 camera pixels, so a frame
  still yields enough corners away from the border; a 31 px patch at 160 px finds too few.
- **Patch 31**: smaller patches match repeated floor, door and sign texture more often.
- **200 keypoints**: more add weaker corners, which sit on repeated texture, and matching costs grow
  with the product of the keypoint counts.
- **3 pyramid levels** (scale 1.2): one level loses frames seen from a little further away; more
  levels cost more to describe and match more unrelated frames.
- **FAST threshold 10** grey levels: low enough that dim (evening) frames still give more corners
  than the 200 kept (the strongest by Harris score); a higher threshold starves them.
- **Corner angle >= 45 degrees** (find-object's ``Homography/minAngle``, off there by default):
  repeated straight texture gives degenerate homographies (points along one baseboard map onto
  another and the projected frame folds); true views of the place keep their corners square.
- **USAC_FAST** rather than ``cv2.RANSAC``: as many or more inliers in a fraction of the time;
  ``ransac_method`` selects either, or RHO (fastest, fewer inliers).
- **min_inliers 10 is a floor, not a threshold**: it is find-object's default, but buildings repeat
  doors, signs and baseboards, so some frames elsewhere reach it. :func:`~.calibration.calibrate` raises it to the
  worst negative of a recording plus a margin; the false fires left after that are single frames,
  so a navigator that waits for two consecutive fires is safer still.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

import cv2

from tng_studio.errors import TngError

MIN_HOMOGRAPHY_MATCHES = 4  # a homography has 8 degrees of freedom: 4 point pairs

RansacMethod = Literal["usac_fast", "ransac", "usac_accurate", "rho"]
RANSAC_FLAGS: dict[str, int] = {
    "usac_fast": cv2.USAC_FAST,
    "ransac": cv2.RANSAC,
    "usac_accurate": cv2.USAC_ACCURATE,
    "rho": cv2.RHO,
}


class RecogniserError(TngError):
    """Bad input to the recogniser (an image, a setting, saved metadata); the message names the
    value and the fix."""


def check_range(owner: str, name: str, value: float, lo: float, hi: float, unit: str = "", integer: bool = False) -> None:
    """Raise a :class:`RecogniserError` naming ``owner.name`` and the allowed range."""
    kind_ok = (
        isinstance(value, int) and not isinstance(value, bool)
        if integer
        else isinstance(value, int | float) and not isinstance(value, bool)
    )
    if not kind_ok or not (lo <= value <= hi):  # NaN fails the comparison too
        what = "an integer" if integer else "a number"
        suffix = f" {unit}" if unit else ""
        raise RecogniserError(f"{owner}.{name}={value!r}: expected {what} from {lo} to {hi}{suffix}")


@dataclass(frozen=True)
class FeatureSettings:
    """How keypoints are found and described. Recognisers that share these settings can share
    one :func:`describe` pass per frame."""

    working_width: int = 320  # pixels: frames are resized to this width first (160 -> 2x upscale)
    n_features: int = 200  # keypoints kept per image, strongest Harris score first
    scale_factor: float = 1.2  # ORB pyramid: image size ratio between levels
    n_levels: int = 3  # ORB pyramid levels
    edge_threshold: int = 31  # pixels at the working resolution: border where no corner is kept
    patch_size: int = 31  # pixels at the working resolution: the BRIEF patch
    fast_threshold: int = 10  # grey levels: FAST corner contrast

    def __post_init__(self) -> None:
        owner = "FeatureSettings"
        check_range(owner, "working_width", self.working_width, 64, 2048, "pixels", integer=True)
        check_range(owner, "n_features", self.n_features, 10, 5000, "keypoints", integer=True)
        check_range(owner, "scale_factor", self.scale_factor, 1.01, 2.0)
        check_range(owner, "n_levels", self.n_levels, 1, 8, "levels", integer=True)
        check_range(owner, "patch_size", self.patch_size, 7, 63, "pixels", integer=True)
        check_range(owner, "edge_threshold", self.edge_threshold, 1, 63, "pixels", integer=True)
        check_range(owner, "fast_threshold", self.fast_threshold, 1, 100, "grey levels", integer=True)


@dataclass(frozen=True)
class RecogniserSettings:
    """Matching and acceptance settings, with find-object's defaults where it has one
    (ratio 0.8, RANSAC reprojection 3 px, at least 10 inliers)."""

    features: FeatureSettings = field(default_factory=FeatureSettings)
    ratio: float = 0.8  # Lowe's ratio test: best Hamming distance < ratio * second best
    ransac_px: float = 3.0  # pixels at the working resolution (1.5 px of a 160-px-wide camera)
    ransac_method: RansacMethod = "usac_fast"
    ransac_confidence: float = 0.995
    ransac_max_iters: int = 2000
    min_inliers: int = 10  # homography inliers to accept a snapshot (find-object: >= 4, default 10)
    min_inlier_ratio: float = 0.3  # inliers / ratio-test matches
    min_corner_angle_deg: float = 45.0  # smallest corner angle of the projected frame; 0 disables

    def __post_init__(self) -> None:
        owner = "RecogniserSettings"
        if not isinstance(self.features, FeatureSettings):
            raise RecogniserError(f"{owner}.features={self.features!r}: expected a FeatureSettings")
        if isinstance(self.ratio, bool) or not (isinstance(self.ratio, int | float) and 0.0 < self.ratio <= 1.0):
            raise RecogniserError(f"{owner}.ratio={self.ratio!r}: expected a number in (0, 1] (Lowe's ratio; find-object uses 0.8)")
        check_range(owner, "ransac_px", self.ransac_px, 0.1, 50.0, "pixels")
        if self.ransac_method not in RANSAC_FLAGS:
            raise RecogniserError(f"{owner}.ransac_method={self.ransac_method!r}: expected one of {', '.join(RANSAC_FLAGS)}")
        check_range(owner, "ransac_confidence", self.ransac_confidence, 0.5, 0.9999)
        check_range(owner, "ransac_max_iters", self.ransac_max_iters, 10, 100000, "iterations", integer=True)
        check_range(owner, "min_inliers", self.min_inliers, MIN_HOMOGRAPHY_MATCHES, 10000, "inliers", integer=True)
        check_range(owner, "min_inlier_ratio", self.min_inlier_ratio, 0.0, 1.0)
        check_range(owner, "min_corner_angle_deg", self.min_corner_angle_deg, 0.0, 90.0, "degrees")

    def to_dict(self) -> dict[str, Any]:
        """JSON-able: plain numbers and strings, the feature settings nested under ``features``."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> RecogniserSettings:
        """Inverse of :meth:`to_dict`; missing keys take their defaults, unknown keys are refused."""
        if not isinstance(data, Mapping):
            raise RecogniserError(f"recogniser settings: expected a mapping, got {type(data).__name__}")
        values = dict(data)
        features = values.pop("features", {})
        if not isinstance(features, Mapping):
            raise RecogniserError(f"recogniser settings: 'features' must be a mapping, got {type(features).__name__}")
        refuse_unknown("recogniser settings", values, cls)
        refuse_unknown("recogniser settings.features", features, FeatureSettings)
        return cls(features=FeatureSettings(**features), **values)


def refuse_unknown(what: str, values: Mapping[str, Any], cls: type) -> None:
    known = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(values) - known)
    if unknown:
        raise RecogniserError(f"{what}: unknown key(s) {', '.join(unknown)}; known: {', '.join(sorted(known))}")
