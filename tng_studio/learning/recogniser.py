"""A find-object-style place recogniser: the paper's intersection classifier ``h_ij`` and its
goal-reaching function ``r``, learned from a few snapshot images of one place.

Pipeline (one ORB pass per camera frame, then a cheap test per recogniser):

1. **Features** (:func:`describe`): the RGB frame is turned grey and resized to
   ``working_width`` pixels (the 160x120 camera is upscaled 2x to 320x240), then OpenCV ORB finds
   FAST corners and computes their rotated-BRIEF binary descriptors (256 bits).
2. **Matching**: for every snapshot image, each frame descriptor's two nearest snapshot
   descriptors by Hamming distance (brute force, ``k = 2``) and Lowe's ratio test
   (``best < ratio * second``, default 0.8).
3. **Geometry**: a RANSAC homography (``cv2.findHomography``, 3 px reprojection threshold at the
   working resolution) between the matched points. A snapshot is *accepted* when the homography
   has at least ``min_inliers`` inliers, an inlier ratio (inliers / ratio-test matches) of at
   least ``min_inlier_ratio``, and maps the frame's rectangle to a convex quadrilateral whose
   corner angles are all at least ``min_corner_angle_deg`` (find-object's ``Homography/minAngle``).
4. The frame matches the place if any snapshot is accepted; the :class:`Decision` reports the
   best snapshot, and every refusal says why ("7 inliers of 43 matches (snapshot 1), need 12").

A recogniser trained by the recogniser job also carries a feature gate
(:mod:`tng_studio.learning.place_gate`): :meth:`Recogniser.screen` refuses, from the control step's
pooled encoder features alone, frames that look nothing like the place, before step 1.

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
  doors, signs and baseboards, so some frames elsewhere reach it. :func:`calibrate` raises it to the
  worst negative of a recording plus a margin; the false fires left after that are single frames,
  so a navigator that waits for two consecutive fires is safer still.

Units: image sizes and point coordinates in pixels (points at the working resolution), counts of
keypoints / matches / inliers, angles in degrees, times in milliseconds.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import cv2
import numpy as np

from tng_studio.errors import TngError
from tng_studio.learning.place_gate import FeatureGate

FORMAT = "tng-recogniser/1"
DESCRIPTOR_BYTES = 32  # ORB's rotated BRIEF: 256 binary tests
MIN_HOMOGRAPHY_MATCHES = 4  # a homography has 8 degrees of freedom: 4 point pairs
MIN_SNAPSHOT_KEYPOINTS = 10  # the default min_inliers: fewer keypoints cannot show a place

RansacMethod = Literal["usac_fast", "ransac", "usac_accurate", "rho"]
_RANSAC_FLAGS: dict[str, int] = {
    "usac_fast": cv2.USAC_FAST,
    "ransac": cv2.RANSAC,
    "usac_accurate": cv2.USAC_ACCURATE,
    "rho": cv2.RHO,
}


class RecogniserError(TngError):
    """Bad input to the recogniser (an image, a setting, saved metadata); the message names the
    value and the fix."""


def _check_range(owner: str, name: str, value: float, lo: float, hi: float, unit: str = "", integer: bool = False) -> None:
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
        _check_range(owner, "working_width", self.working_width, 64, 2048, "pixels", integer=True)
        _check_range(owner, "n_features", self.n_features, 10, 5000, "keypoints", integer=True)
        _check_range(owner, "scale_factor", self.scale_factor, 1.01, 2.0)
        _check_range(owner, "n_levels", self.n_levels, 1, 8, "levels", integer=True)
        _check_range(owner, "patch_size", self.patch_size, 7, 63, "pixels", integer=True)
        _check_range(owner, "edge_threshold", self.edge_threshold, 1, 63, "pixels", integer=True)
        _check_range(owner, "fast_threshold", self.fast_threshold, 1, 100, "grey levels", integer=True)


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
        _check_range(owner, "ransac_px", self.ransac_px, 0.1, 50.0, "pixels")
        if self.ransac_method not in _RANSAC_FLAGS:
            raise RecogniserError(f"{owner}.ransac_method={self.ransac_method!r}: expected one of {', '.join(_RANSAC_FLAGS)}")
        _check_range(owner, "ransac_confidence", self.ransac_confidence, 0.5, 0.9999)
        _check_range(owner, "ransac_max_iters", self.ransac_max_iters, 10, 100000, "iterations", integer=True)
        _check_range(owner, "min_inliers", self.min_inliers, MIN_HOMOGRAPHY_MATCHES, 10000, "inliers", integer=True)
        _check_range(owner, "min_inlier_ratio", self.min_inlier_ratio, 0.0, 1.0)
        _check_range(owner, "min_corner_angle_deg", self.min_corner_angle_deg, 0.0, 90.0, "degrees")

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
        _refuse_unknown("recogniser settings", values, cls)
        _refuse_unknown("recogniser settings.features", features, FeatureSettings)
        return cls(features=FeatureSettings(**features), **values)


def _refuse_unknown(what: str, values: Mapping[str, Any], cls: type) -> None:
    known = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(values) - known)
    if unknown:
        raise RecogniserError(f"{what}: unknown key(s) {', '.join(unknown)}; known: {', '.join(sorted(known))}")


# ---- features -------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Features:
    """Keypoints of one image: positions in working-resolution pixels and ORB descriptors."""

    points: np.ndarray  # (N, 2) float32, x and y in pixels of the working-resolution image
    descriptors: np.ndarray  # (N, 32) uint8, 256-bit binary descriptors
    size: tuple[int, int]  # (width, height) of the working-resolution image, pixels
    settings: FeatureSettings

    @property
    def count(self) -> int:
        """Number of keypoints."""
        return int(self.points.shape[0])


def _as_grey(image: np.ndarray) -> np.ndarray:
    if not isinstance(image, np.ndarray):
        raise RecogniserError(f"image: expected a numpy array, got {type(image).__name__}")
    if image.dtype != np.uint8:
        raise RecogniserError(f"image: expected uint8 pixels, got {image.dtype}; convert with (img * 255).astype(np.uint8) or similar")
    if image.ndim == 3 and image.shape[2] == 3:
        grey = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    elif image.ndim == 2:
        grey = image
    else:
        raise RecogniserError(f"image: expected (height, width, 3) RGB or (height, width) grey, got shape {image.shape}")
    if min(grey.shape) < 16:
        raise RecogniserError(f"image: {grey.shape[1]}x{grey.shape[0]} pixels is too small; expected at least 16x16")
    return grey


def describe(image: np.ndarray, settings: FeatureSettings | None = None) -> Features:
    """ORB keypoints and descriptors of an RGB (or grey) uint8 image, computed once per frame and
    shared by every recogniser with the same :class:`FeatureSettings`."""
    settings = settings or FeatureSettings()
    grey = _as_grey(image)
    h, w = grey.shape
    scale = settings.working_width / w
    size = (settings.working_width, max(1, round(h * scale)))
    if size != (w, h):
        grey = cv2.resize(grey, size, interpolation=cv2.INTER_LINEAR)
    # A detector costs about a microsecond to create: making one per call keeps this function
    # free of shared state (and thread-safe).
    orb = cv2.ORB.create(
        nfeatures=settings.n_features,
        scaleFactor=settings.scale_factor,
        nlevels=settings.n_levels,
        edgeThreshold=settings.edge_threshold,
        firstLevel=0,
        WTA_K=2,
        scoreType=cv2.ORB_HARRIS_SCORE,
        patchSize=settings.patch_size,
        fastThreshold=settings.fast_threshold,
    )
    keypoints, descriptors = orb.detectAndCompute(grey, None)
    if descriptors is None or not keypoints:
        return Features(np.zeros((0, 2), np.float32), np.zeros((0, DESCRIPTOR_BYTES), np.uint8), size, settings)
    points = np.array([kp.pt for kp in keypoints], dtype=np.float32).reshape(-1, 2)
    return Features(points, np.ascontiguousarray(descriptors), size, settings)


def _smallest_corner_angle(homography: np.ndarray, size: tuple[int, int]) -> float:
    """Smallest interior angle, in degrees, of the frame's rectangle (``size`` pixels) mapped by
    ``homography``; 0 when the mapped quadrilateral is not convex or crosses the horizon (the
    homography folds the frame, which happens when the inliers are nearly collinear)."""
    w, h = size
    corners = np.array([[0.0, 0.0, 1.0], [w, 0.0, 1.0], [w, h, 1.0], [0.0, h, 1.0]])
    mapped = corners @ np.asarray(homography, dtype=np.float64).T
    z = mapped[:, 2]
    if not (np.all(z > 1e-12) or np.all(z < -1e-12)):
        return 0.0
    pts = mapped[:, :2] / z[:, None]
    to_next = np.roll(pts, -1, axis=0) - pts
    to_prev = np.roll(pts, 1, axis=0) - pts
    turn = to_next[:, 0] * to_prev[:, 1] - to_next[:, 1] * to_prev[:, 0]
    if not (np.all(turn > 0) or np.all(turn < 0)):
        return 0.0
    lengths = np.linalg.norm(to_next, axis=1) * np.linalg.norm(to_prev, axis=1)
    if np.any(lengths <= 1e-12):
        return 0.0
    cosines = np.clip(np.sum(to_next * to_prev, axis=1) / lengths, -1.0, 1.0)
    return float(np.degrees(np.arccos(cosines)).min())


# ---- decisions --------------------------------------------------------------------------------


@dataclass(frozen=True)
class SnapshotScore:
    """How one snapshot image matched a frame."""

    snapshot: int  # index into the recogniser's snapshots
    matches: int  # ratio-test matches (count)
    inliers: int  # homography inliers (count); 0 when the homography was not tried
    corner_angle_deg: float  # smallest corner angle of the frame projected by the homography; 0 if folded or none
    accepted: bool
    reason: str

    @property
    def inlier_ratio(self) -> float:
        return self.inliers / self.matches if self.matches else 0.0


@dataclass(frozen=True, eq=False)
class PairMatch:
    """One frame against one snapshot image: the score, the homography (frame to snapshot pixels,
    None when none was found) and the inlier point pairs at the working resolution."""

    score: SnapshotScore
    homography: np.ndarray | None
    frame_points: np.ndarray  # (K, 2)
    snapshot_points: np.ndarray  # (K, 2)
    width: int = 0  # of the working-resolution image, pixels
    height: int = 0

    def spread(self, hfov_deg: float | None = None) -> float | None:
        """How much larger the inliers spread in the snapshot than in the frame (log of the ratio
        of their median distances from their centroid): above 0 when the frame's camera stands
        further back from what both see than the snapshot's, about 0 where the snapshot was taken.
        None without inliers. Given the camera's horizontal field of view, the frame's inliers are
        first turned to the snapshot camera's heading (:meth:`turn`): a frame turned from it
        spreads its points wider towards one side, which would read as nearer the more it is
        turned."""
        if len(self.frame_points) == 0:
            return None
        frame = self.frame_points if hfov_deg is None else self._turned_to_snapshot(hfov_deg)
        ra = np.median(np.linalg.norm(frame - frame.mean(axis=0), axis=1))
        rb = np.median(np.linalg.norm(self.snapshot_points - self.snapshot_points.mean(axis=0), axis=1))
        return float(np.log(max(rb, 1e-3) / max(ra, 1e-3)))

    def spread_if(self, min_inliers: int, hfov_deg: float | None = None) -> float | None:
        """:meth:`spread`, or None with fewer than ``min_inliers`` inliers (too few to measure it)."""
        return self.spread(hfov_deg) if len(self.frame_points) >= min_inliers else None

    def _turned_to_snapshot(self, hfov_deg: float) -> np.ndarray:
        """The frame's inlier points as a camera at the frame's place, turned to the snapshot's
        heading, would see them: each point's bearing turned by :meth:`turn`, its height scaled
        by how much nearer or further it then lies along the camera's axis. Without the image's
        size, the points as they are."""
        turn = self.turn(hfov_deg)
        if turn is None or self.height <= 0:
            return self.frame_points
        f = 0.5 * self.width / np.tan(np.radians(hfov_deg) / 2)
        cx, cy = self.width / 2, self.height / 2
        bearing = np.arctan((self.frame_points[:, 0] - cx) / f)
        turned = np.clip(bearing + turn, -1.5, 1.5)
        x = cx + f * np.tan(turned)
        y = cy + (self.frame_points[:, 1] - cy) * np.cos(bearing) / np.cos(turned)
        return np.stack([x, y], axis=1)

    def turn(self, hfov_deg: float) -> float | None:
        """Radians the snapshot's camera is turned left of the frame's (counter-clockwise, as a
        heading), from where the inliers sit in each image; None without inliers. A camera of
        horizontal field of view ``hfov_deg``; checked against true headings: r = 0.98."""
        if len(self.frame_points) == 0 or self.width <= 0:
            return None
        f = 0.5 * self.width / np.tan(np.radians(hfov_deg) / 2)
        cx = self.width / 2
        xa = np.arctan((self.frame_points[:, 0] - cx) / f)
        xb = np.arctan((self.snapshot_points[:, 0] - cx) / f)
        return float(np.median(xb - xa))


@dataclass(frozen=True)
class Decision:
    """Whether a frame shows the recogniser's place, with the numbers and the reason."""

    fired: bool
    inliers: int  # of the best snapshot (count)
    matches: int  # ratio-test matches of the best snapshot (count)
    best_snapshot: int | None  # index of the snapshot reported; None when the image had too few keypoints
    inlier_ratio: float  # inliers / matches of the best snapshot
    reason: str  # "fired: 31 inliers of 52 matches (snapshot 2)" or why not
    keypoints: int = 0  # keypoints in the frame (count)
    scores: tuple[SnapshotScore, ...] = ()  # every snapshot, in snapshot order


class Confirmation:
    """Debounces a recogniser: a place is *recognised* when the recogniser fires on ``frames``
    consecutive frames (an event, reported once per run of fires). The calibrated false fires left
    were single frames (module notes), so the navigator and the offline metrics switch on this."""

    def __init__(self, frames: int = 2) -> None:
        if not isinstance(frames, int) or isinstance(frames, bool) or frames < 1:
            raise RecogniserError(f"Confirmation.frames={frames!r}: expected a whole number of consecutive frames >= 1")
        self.frames = frames
        self.run = 0

    def update(self, fired: bool) -> bool:
        """Feed one frame's decision; True exactly once per run of ``frames`` consecutive fires."""
        self.run = self.run + 1 if fired else 0
        return self.run == self.frames

    def reset(self) -> None:
        self.run = 0


# ---- calibration ------------------------------------------------------------------------------


@dataclass(frozen=True)
class Calibration:
    """What :func:`calibrate` measured and chose. Inlier counts are each frame's best snapshot
    that passes the chosen inlier-ratio and corner-angle checks (0 if none does)."""

    positive_inliers: tuple[int, ...]  # per positive frame (count)
    negative_inliers: tuple[int, ...]  # per negative frame (count)
    negative_max: int  # the most inliers any negative frame reached (count)
    margin: int  # inliers added above negative_max (count)
    min_inliers: int  # chosen: max(floor, negative_max + margin)
    min_inlier_ratio: float  # chosen
    recall: float  # fraction of the positives that fire with the chosen settings
    kept: tuple[int, ...] = ()  # indices of the snapshot images kept, into the images given to calibrate
    offered: int = 0  # snapshot images given to calibrate (count)

    @property
    def positive_min(self) -> int:
        return min(self.positive_inliers) if self.positive_inliers else 0

    @property
    def positive_median(self) -> float:
        return float(np.median(self.positive_inliers)) if self.positive_inliers else 0.0

    @property
    def positive_max(self) -> int:
        return max(self.positive_inliers) if self.positive_inliers else 0

    def summary(self) -> str:
        """One line for logs and the UI."""
        n_pos = len(self.positive_inliers)
        kept = f"{len(self.kept)} of {self.offered} snapshot images; " if self.offered else ""
        return kept + (
            f"min_inliers {self.min_inliers} (worst of {len(self.negative_inliers)} negatives {self.negative_max} + margin {self.margin}), "
            f"min_inlier_ratio {self.min_inlier_ratio:.2f}; positives min/median/max "
            f"{self.positive_min}/{self.positive_median:g}/{self.positive_max}: {round(self.recall * n_pos)} of {n_pos} fire "
            f"(recall {self.recall:.2f})"
        )

    def to_dict(self) -> dict[str, Any]:
        data = dataclasses.asdict(self)
        data["positive_inliers"] = list(self.positive_inliers)
        data["negative_inliers"] = list(self.negative_inliers)
        data["kept"] = list(self.kept)
        return data

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Calibration:
        if not isinstance(data, Mapping):
            raise RecogniserError(f"recogniser calibration: expected a mapping, got {type(data).__name__}")
        _refuse_unknown("recogniser calibration", data, cls)
        try:
            return cls(
                positive_inliers=tuple(int(v) for v in data["positive_inliers"]),
                negative_inliers=tuple(int(v) for v in data["negative_inliers"]),
                negative_max=int(data["negative_max"]),
                margin=int(data["margin"]),
                min_inliers=int(data["min_inliers"]),
                min_inlier_ratio=float(data["min_inlier_ratio"]),
                recall=float(data["recall"]),
                kept=tuple(int(v) for v in data.get("kept", ())),
                offered=int(data.get("offered", 0)),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise RecogniserError(f"recogniser calibration: missing or malformed field ({exc}); save it again with to_dict()") from exc


# ---- the recogniser ---------------------------------------------------------------------------


class Recogniser:
    """Recognises one place from a few snapshot images (typically 3-9).

    Build it with :meth:`from_images` (or :func:`calibrate`); the snapshot features are computed
    once there. Per frame, call :meth:`describe` once and :meth:`check_features` on every
    recogniser that shares the feature settings, or :meth:`check` for both in one call.
    """

    def __init__(
        self,
        snapshots: Sequence[Features],
        settings: RecogniserSettings | None = None,
        names: Sequence[str] | None = None,
        calibration: Calibration | None = None,
        gate: FeatureGate | None = None,
    ) -> None:
        self.settings = settings or RecogniserSettings()
        self.snapshots = tuple(snapshots)
        self.names = tuple(names) if names is not None else None
        self.calibration = calibration
        self.gate = gate  # a first look on the encoder's pooled features (place_gate), or None
        if not self.snapshots:
            raise RecogniserError("recogniser: no snapshot images; give at least one image of the place (3-9 work well)")
        if self.names is not None and len(self.names) != len(self.snapshots):
            raise RecogniserError(f"recogniser: {len(self.names)} names for {len(self.snapshots)} snapshot images; give one name per image")
        for i, snap in enumerate(self.snapshots):
            if snap.settings != self.settings.features:
                raise RecogniserError(f"snapshot {i}: described with {snap.settings}, but the recogniser uses {self.settings.features}")
            # A snapshot with fewer keypoints than a *calibrated* threshold is kept (it just cannot fire
            # alone); one below the default floor shows too little of the place to be useful at all.
            if snap.count < min(self.settings.min_inliers, MIN_SNAPSHOT_KEYPOINTS):
                raise RecogniserError(
                    f"snapshot {i}: only {snap.count} keypoints, need at least {self.settings.min_inliers} "
                    "(a blank, dark or blurred view); choose another frame of the place"
                )

    @classmethod
    def from_images(
        cls,
        images: Sequence[np.ndarray],
        settings: RecogniserSettings | None = None,
        names: Sequence[str] | None = None,
    ) -> Recogniser:
        """A recogniser from RGB uint8 snapshot images. ``names`` (file paths or frame ids, one
        per image) are what :meth:`to_dict` saves, so the recogniser can be rebuilt later."""
        settings = settings or RecogniserSettings()
        return cls([describe(img, settings.features) for img in images], settings, names)

    def with_settings(self, settings: RecogniserSettings, calibration: Calibration | None = None) -> Recogniser:
        """The same snapshots with other matching settings (the feature settings must not change)."""
        if settings.features != self.settings.features:
            raise RecogniserError("with_settings: the feature settings differ; build a new recogniser with from_images")
        return Recogniser(self.snapshots, settings, self.names, calibration, self.gate)

    def with_gate(self, gate: FeatureGate | None) -> Recogniser:
        """The same recogniser with a feature gate (see :mod:`tng_studio.learning.place_gate`)."""
        return Recogniser(self.snapshots, self.settings, self.names, self.calibration, gate)

    # ---- per frame --------------------------------------------------------------------------

    def describe(self, image: np.ndarray) -> Features:
        """Keypoints of a frame with this recogniser's feature settings."""
        return describe(image, self.settings.features)

    def screen(self, pooled: np.ndarray | None) -> Decision | None:
        """The feature gate's first look at a frame from its pooled encoder features: a decision
        that does not fire (and says why) when the frame is unlike every snapshot, or None when
        keypoints must decide (no gate, no features given, or similar enough)."""
        if self.gate is None or pooled is None:
            return None
        ok, similarity = self.gate.passes(pooled)
        if ok:
            return None
        return Decision(
            False,
            0,
            0,
            None,
            0.0,
            f"unlike the place: feature similarity {similarity:.2f} < {self.gate.threshold:.2f}, keypoints not tried",
        )

    def check(self, image: np.ndarray) -> Decision:
        """Does ``image`` (RGB uint8) show the place?"""
        return self.check_features(self.describe(image))

    def check_features(self, features: Features, *, try_all: bool = False) -> Decision:
        """Does the frame described by ``features`` show the place?

        For speed, a homography is only tried for a snapshot that has enough ratio-test matches
        to fire and could beat the best snapshot that fired so far; ``try_all=True`` tries every
        snapshot with enough matches (for calibration and inspection). The decision is the same
        either way; only :attr:`Decision.scores` is more complete.
        """
        s = self.settings
        if features.settings != s.features:
            raise RecogniserError(
                "check_features: the frame was described with other feature settings; describe it with recogniser.describe(image) "
                "or describe(image, recogniser.settings.features)"
            )
        need = s.min_inliers
        if features.count < need:
            return Decision(False, 0, 0, None, 0.0, f"only {features.count} keypoints in the image, need at least {need}", features.count)
        matched = self._all_ratio_matches(features)
        order = sorted(range(len(self.snapshots)), key=lambda i: -len(matched[i][0]))
        scores: dict[int, SnapshotScore] = {}
        best_fired: SnapshotScore | None = None
        for i in order:
            src, dst = matched[i]
            m = len(src)
            if m < need:
                scores[i] = SnapshotScore(i, m, 0, 0.0, False, f"only {m} ratio-test matches (snapshot {i}), need {need} inliers")
            elif not try_all and best_fired is not None and m <= best_fired.inliers:
                # Inliers are a subset of the matches: this snapshot cannot beat the one that fired.
                scores[i] = SnapshotScore(i, m, 0, 0.0, False, f"not tried: {m} matches cannot beat {best_fired.inliers} inliers")
            else:
                scores[i] = self._geometry(i, src, dst, features.size)[0]
                if scores[i].accepted and (best_fired is None or scores[i].inliers > best_fired.inliers):
                    best_fired = scores[i]
        ordered = tuple(scores[i] for i in range(len(self.snapshots)))
        if best_fired is not None:
            b = best_fired
            return Decision(True, b.inliers, b.matches, b.snapshot, b.inlier_ratio, b.reason, features.count, ordered)
        if all(sc.matches == 0 for sc in ordered):
            return Decision(
                False,
                0,
                0,
                None,
                0.0,
                f"no ratio-test matches (ratio {s.ratio:g}) with any of {len(ordered)} snapshots for {features.count} keypoints",
                features.count,
                ordered,
            )
        b = max(ordered, key=lambda sc: (sc.inliers, sc.matches))
        return Decision(False, b.inliers, b.matches, b.snapshot, b.inlier_ratio, b.reason, features.count, ordered)

    def _all_ratio_matches(self, query: Features) -> list[tuple[np.ndarray, np.ndarray]]:
        """Matched point pairs (frame, snapshot) that pass Lowe's ratio test, for every snapshot.

        ``cv2.batchDistance`` with ``K=2`` is the brute-force Hamming 2-NN search of
        ``BFMatcher(NORM_HAMMING).knnMatch(k=2)`` returning arrays (no DMatch objects to unpack).
        One float32 matrix product of +/-1 bits against all snapshots at once is slower, the top-2
        selection included, so each snapshot is searched on its own."""
        empty = np.zeros((0, 2), np.float32)
        out = []
        for snap in self.snapshots:
            if query.count == 0 or snap.count < 2:
                out.append((empty, empty))
                continue
            dist, idx = cv2.batchDistance(query.descriptors, snap.descriptors, cv2.CV_32S, normType=cv2.NORM_HAMMING, K=2)
            keep = np.flatnonzero(dist[:, 0] < self.settings.ratio * dist[:, 1])
            out.append((query.points[keep], snap.points[idx[keep, 0]]))
        return out

    def _geometry(
        self, i: int, src: np.ndarray, dst: np.ndarray, size: tuple[int, int]
    ) -> tuple[SnapshotScore, np.ndarray | None, np.ndarray]:
        """The snapshot's score, its homography (frame to snapshot pixels; None when none was found)
        and the inlier mask over the ratio-test matches."""
        s = self.settings
        m = len(src)
        need = s.min_inliers
        homography, mask = cv2.findHomography(
            src,
            dst,
            _RANSAC_FLAGS[s.ransac_method],
            s.ransac_px,
            maxIters=s.ransac_max_iters,
            confidence=s.ransac_confidence,
        )
        if homography is None or mask is None or not np.all(np.isfinite(homography)):
            none = SnapshotScore(i, m, 0, 0.0, False, f"0 inliers of {m} matches (snapshot {i}): no homography found, need {need}")
            return none, None, np.zeros(m, bool)
        n = int(np.count_nonzero(mask))
        inl = mask.ravel().astype(bool)
        angle = _smallest_corner_angle(homography, size)
        head = f"{n} inliers of {m} matches (snapshot {i})"
        if n < need:
            return SnapshotScore(i, m, n, angle, False, f"{head}, need {need}"), homography, inl
        if n / m < s.min_inlier_ratio:
            return SnapshotScore(i, m, n, angle, False, f"{head} is a ratio of {n / m:.2f}, need {s.min_inlier_ratio:.2f}"), homography, inl
        if angle < s.min_corner_angle_deg:
            shape = "folds the frame" if angle == 0.0 else f"has a {angle:.0f} degree corner"
            refused = SnapshotScore(
                i, m, n, angle, False, f"{head} but the homography {shape}, need corners of at least {s.min_corner_angle_deg:g} degrees"
            )
            return refused, homography, inl
        return SnapshotScore(i, m, n, angle, True, f"fired: {head}"), homography, inl

    def match(self, features: Features, snapshot: int = 0) -> PairMatch:
        """How ``features`` match one snapshot image, with the homography and the inlier point
        pairs (for pictures and for the relative heading of two views)."""
        if features.settings != self.settings.features:
            raise RecogniserError("match: the frame was described with other feature settings")
        src, dst = self._all_ratio_matches(features)[snapshot]
        if len(src) < MIN_HOMOGRAPHY_MATCHES:
            score = SnapshotScore(snapshot, len(src), 0, 0.0, False, f"only {len(src)} ratio-test matches (snapshot {snapshot})")
            return PairMatch(score, None, src[:0], dst[:0], *features.size)
        score, homography, inl = self._geometry(snapshot, src, dst, features.size)
        return PairMatch(score, homography, src[inl], dst[inl], *features.size)

    # ---- saving -----------------------------------------------------------------------------

    def to_dict(self) -> dict[str, Any]:
        """JSON-able metadata: the settings, the snapshot image names and the calibration.
        Descriptors are not saved; :meth:`from_dict` recomputes them from the images."""
        if self.names is None:
            raise RecogniserError("to_dict: the snapshot images have no names; build the recogniser with names=[path or id per image]")
        return {
            "format": FORMAT,
            "snapshots": list(self.names),
            "settings": self.settings.to_dict(),
            "calibration": self.calibration.to_dict() if self.calibration else None,
            **({"gate": self.gate.to_dict()} if self.gate is not None else {}),
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], load_image: Callable[[str], np.ndarray]) -> Recogniser:
        """Rebuild a recogniser saved by :meth:`to_dict`; ``load_image(name)`` returns each
        snapshot image as RGB uint8 (e.g. ``ProjectStore.load_image``)."""
        if not isinstance(data, Mapping) or data.get("format") != FORMAT:
            got = data.get("format") if isinstance(data, Mapping) else type(data).__name__
            raise RecogniserError(f"recogniser metadata: format {got!r}, expected {FORMAT!r}; save it with Recogniser.to_dict()")
        names = data.get("snapshots")
        if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
            raise RecogniserError("recogniser metadata: 'snapshots' must be a list of image names")
        settings = RecogniserSettings.from_dict(data.get("settings", {}))
        calibration = Calibration.from_dict(data["calibration"]) if data.get("calibration") is not None else None
        gate = FeatureGate.from_dict(data["gate"]) if data.get("gate") is not None else None
        return cls([describe(load_image(n), settings.features) for n in names], settings, names, calibration, gate)


# ---- calibration from a recording ---------------------------------------------------------------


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
        _check_range("calibrate", "ratio_choices", r, 0.0, 1.0)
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
