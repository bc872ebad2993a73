"""What a recogniser reports: how each snapshot matched a frame (:class:`SnapshotScore`,
:class:`PairMatch`), whether the frame shows the place and why (:class:`Decision`), two consecutive
fires as one recognition (:class:`Confirmation`), and what :func:`~tng_studio.learning.recogniser.calibrate`
measured and chose (:class:`Calibration`)."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from tng_studio.learning.recogniser.settings import RecogniserError, refuse_unknown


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
    were single frames (the settings' notes), so the navigator and the offline metrics switch on this."""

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


@dataclass(frozen=True)
class Calibration:
    """What :func:`~tng_studio.learning.recogniser.calibration.calibrate` measured and chose. Inlier
    counts are each frame's best snapshot that passes the chosen inlier-ratio and corner-angle checks
    (0 if none does)."""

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
        refuse_unknown("recogniser calibration", data, cls)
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
