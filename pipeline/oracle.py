"""Ground-truth labels of alignment hypotheses: SALVe's definition of a right alignment."""

from __future__ import annotations

import numpy as np

from pipeline import conventions as cv

#: Largest rotation error (degrees) of a right alignment, by W/D/O type.
ROTATION_TOLERANCE_DEG = {"door": 7.0, "window": 7.0, "opening": 9.0}
#: Largest translation error of a right alignment, in camera heights, L-infinity.
TRANSLATION_TOLERANCE = 0.35


def _pose_errors(
    aTb_estimated: np.ndarray,
    aTb_true: np.ndarray,
    wdo_types: np.ndarray | list[str],
    camera_height_m: float | np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rotation error (deg), its tolerance (deg) and the translation error (camera heights)."""
    aTb_estimated = np.asarray(aTb_estimated, dtype=np.float64).reshape(-1, 3)
    aTb_true = np.asarray(aTb_true, dtype=np.float64).reshape(-1, 3)
    types = np.asarray(wdo_types)
    rotation_error = np.abs(np.rad2deg(cv.wrap_angle(aTb_estimated[:, 2] - aTb_true[:, 2])))
    tolerance = np.array([ROTATION_TOLERANCE_DEG[str(t)] for t in types], dtype=np.float64)
    translation_error = np.max(np.abs(aTb_estimated[:, :2] - aTb_true[:, :2]), axis=1)
    translation_error = translation_error / np.asarray(camera_height_m, dtype=np.float64)
    return rotation_error, tolerance, translation_error


def oracle_labels(
    aTb_estimated: np.ndarray,
    aTb_true: np.ndarray,
    wdo_types: np.ndarray | list[str],
    camera_height_m: float | np.ndarray,
) -> np.ndarray:
    """True where an estimated relative pose is within SALVe's tolerances of the true one.

    Rotation: |yaw error| < 7 deg (doors, windows) or < 9 deg (openings).
    Translation: max(|dx|, |dy|) < 0.35 camera heights, in pano a's frame.
    """
    rotation, tolerance, translation = _pose_errors(
        aTb_estimated, aTb_true, wdo_types, camera_height_m
    )
    return (rotation < tolerance) & (translation < TRANSLATION_TOLERANCE)


def tolerance_share(
    aTb_estimated: np.ndarray,
    aTb_true: np.ndarray,
    wdo_types: np.ndarray | list[str],
    camera_height_m: float | np.ndarray,
) -> np.ndarray:
    """How far each pose is from the truth, as a share of the tolerances: the larger of
    rotation error / its tolerance and translation error / TRANSLATION_TOLERANCE. Under 1
    for a right alignment (``oracle_labels`` decides at the boundary itself)."""
    rotation, tolerance, translation = _pose_errors(
        aTb_estimated, aTb_true, wdo_types, camera_height_m
    )
    return np.maximum(rotation / tolerance, translation / TRANSLATION_TOLERANCE)
