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

One module a job: :mod:`~tng_studio.learning.recogniser.settings` (the settings, their defaults and
why), :mod:`~tng_studio.learning.recogniser.keypoints` (step 1),
:mod:`~tng_studio.learning.recogniser.matcher` (steps 2-4: the ratio test, the homography and its
checks, in :class:`Recogniser`), :mod:`~tng_studio.learning.recogniser.results` (what it reports)
and :mod:`~tng_studio.learning.recogniser.calibration` (thresholds learned from a recording). Import
from ``tng_studio.learning.recogniser``.

Units: image sizes and point coordinates in pixels (points at the working resolution), counts of
keypoints / matches / inliers, angles in degrees, times in milliseconds.
"""

from __future__ import annotations

from tng_studio.learning.recogniser.calibration import calibrate
from tng_studio.learning.recogniser.keypoints import DESCRIPTOR_BYTES, Features, describe
from tng_studio.learning.recogniser.matcher import FORMAT, MIN_SNAPSHOT_KEYPOINTS, Recogniser
from tng_studio.learning.recogniser.results import Calibration, Confirmation, Decision, PairMatch, SnapshotScore
from tng_studio.learning.recogniser.settings import (
    MIN_HOMOGRAPHY_MATCHES,
    FeatureSettings,
    RansacMethod,
    RecogniserError,
    RecogniserSettings,
)

__all__ = [
    "DESCRIPTOR_BYTES",
    "FORMAT",
    "MIN_HOMOGRAPHY_MATCHES",
    "MIN_SNAPSHOT_KEYPOINTS",
    "Calibration",
    "Confirmation",
    "Decision",
    "FeatureSettings",
    "Features",
    "PairMatch",
    "RansacMethod",
    "Recogniser",
    "RecogniserError",
    "RecogniserSettings",
    "SnapshotScore",
    "calibrate",
    "describe",
]
