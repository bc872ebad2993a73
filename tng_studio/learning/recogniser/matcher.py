"""The recogniser of one place (:class:`Recogniser`): a frame's keypoints matched against each
snapshot image (Lowe's ratio test on Hamming distances), a RANSAC homography between the matched
points, and the checks that accept it (inliers, inlier ratio, the projected frame's corner angles).
Saved as JSON metadata naming its snapshot images (:meth:`Recogniser.to_dict`)."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import cv2
import numpy as np

from tng_studio.learning.place_gate import FeatureGate
from tng_studio.learning.recogniser.keypoints import Features, describe
from tng_studio.learning.recogniser.results import Calibration, Decision, PairMatch, SnapshotScore
from tng_studio.learning.recogniser.settings import MIN_HOMOGRAPHY_MATCHES, RANSAC_FLAGS, RecogniserError, RecogniserSettings

FORMAT = "tng-recogniser/1"
MIN_SNAPSHOT_KEYPOINTS = 10  # the default min_inliers: fewer keypoints cannot show a place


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


class Recogniser:
    """Recognises one place from a few snapshot images (typically 3-9).

    Build it with :meth:`from_images` (or :func:`~tng_studio.learning.recogniser.calibration.calibrate`);
    the snapshot features are computed once there. Per frame, call :meth:`describe` once and
    :meth:`check_features` on every recogniser that shares the feature settings, or :meth:`check`
    for both in one call.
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
            RANSAC_FLAGS[s.ransac_method],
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
