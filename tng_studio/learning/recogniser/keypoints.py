"""Keypoints of one image: the RGB frame turned grey and resized to the settings' working width,
then OpenCV ORB's FAST corners with their rotated-BRIEF binary descriptors (256 bits), computed once
per frame and shared by every recogniser with the same :class:`FeatureSettings`."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from tng_studio.learning.recogniser.settings import FeatureSettings, RecogniserError

DESCRIPTOR_BYTES = 32  # ORB's rotated BRIEF: 256 binary tests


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
