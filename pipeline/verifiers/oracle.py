"""The oracle verifier: right or wrong from ground truth, by SALVe's definition of a right
alignment (the method's upper bound, and the labels everything else is trained and scored
on)."""

from __future__ import annotations

import numpy as np

from pipeline import conventions as cv
from pipeline.data import Tour, TourError
from pipeline.hypotheses import Hypotheses

#: The SALVe paper's edge threshold: the oracle's scores are 0 or 1, any cut between works.
PAPER_THRESHOLD = 0.93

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


def true_relative_poses(hypotheses: Hypotheses, tour: Tour) -> np.ndarray | None:
    gt = tour.ground_truth
    if gt is None or any(pid not in gt.wTi for pid in hypotheses.pano_ids):
        return None
    wTi = np.array([gt.wTi[pid] for pid in hypotheses.pano_ids])
    return cv.between(wTi[hypotheses.pano_a], wTi[hypotheses.pano_b])


def hypothesis_labels(hypotheses: Hypotheses, tour: Tour) -> np.ndarray | None:
    aTb_true = true_relative_poses(hypotheses, tour)
    if aTb_true is None:
        return None
    return oracle_labels(hypotheses.aTb, aTb_true, hypotheses.wdo_type, tour.camera_height_m)


class OracleVerifier:
    """Right or wrong from ground truth: the method's upper bound."""

    name = "oracle"
    default_threshold = PAPER_THRESHOLD

    def score(self, hypotheses, tour, bevs, progress=None) -> np.ndarray:
        labels = hypothesis_labels(hypotheses, tour)
        if labels is None:
            raise TourError(
                f"{tour.root / 'zind_data.json'}: verifier=oracle needs ground-truth poses of every pano"
            )
        if progress is not None:
            progress(1.0)
        return labels.astype(np.float64)
