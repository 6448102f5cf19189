"""Frames, yaw, units and camera height: defined here once, used everywhere.

See docs/conventions.md for the diagram. In short:

* Units are meters; angles are radians inside the code and degrees only at the
  output boundary (``yaw_deg``).
* World frame: right-handed, x to the right, y up as drawn on the PNG.
* Pano frame: origin at the camera, +x forward (the viewing direction of the
  centre column u = W/2), +y 90 degrees counter-clockwise from forward (left).
* Image: normalised column ``u`` in [0, 1) grows to the right, which turns
  *clockwise* seen from above; azimuth ``theta`` (counter-clockwise from
  forward) is ``2*pi*(0.5 - u)``. Normalised row ``v`` in [0, 1] grows
  downwards; elevation ``phi`` is ``pi*(0.5 - v)``. Pixel (col, row) has its
  centre at ``u = (col + 0.5) / W``, ``v = (row + 0.5) / H``.
* Poses follow GTSFM's naming: ``wTi`` is pano i's pose in the world,
  ``aTb`` is pano b's pose in pano a's frame. A pose is an ``(x, y, yaw)``
  array; ``compose(aTb, bTc) == aTc``.
* ZInD stores pano-local coordinates in a left-handed frame (+y forward, +x to
  the *left*, units of camera height) and its floor frame is left-handed too.
  ``zind_*`` functions are the only place that converts; a reflection
  (x, y) -> (y, x) makes both right-handed, so a drawing of ours matches
  ZInD's own floor-plan image up to a rotation, never its mirror.
"""

from __future__ import annotations

import math

import numpy as np

#: Used when neither ``--camera-height-m`` nor a calibration in the tour gives one.
#: 1.45 m is the median metric camera height of ZInD's tripod captures.
DEFAULT_CAMERA_HEIGHT_M = 1.45
#: Floor-to-ceiling height used when a layout gives none.
DEFAULT_CEILING_HEIGHT_M = 2.5

WDO_TYPES = ("door", "window", "opening")


# ---------------------------------------------------------------- image <-> rays


def column_to_azimuth(u: np.ndarray | float) -> np.ndarray:
    """Normalised column u in [0, 1) -> azimuth (radians, CCW from forward)."""
    return 2.0 * np.pi * (0.5 - np.asarray(u, dtype=np.float64))


def azimuth_to_column(theta: np.ndarray | float) -> np.ndarray:
    """Azimuth (radians, CCW from forward) -> normalised column u in [0, 1)."""
    return np.mod(0.5 - np.asarray(theta, dtype=np.float64) / (2.0 * np.pi), 1.0)


def row_to_elevation(v: np.ndarray | float) -> np.ndarray:
    """Normalised row v in [0, 1] (0 = top) -> elevation (radians, up positive)."""
    return np.pi * (0.5 - np.asarray(v, dtype=np.float64))


def elevation_to_row(phi: np.ndarray | float) -> np.ndarray:
    return 0.5 - np.asarray(phi, dtype=np.float64) / np.pi


def floor_points_from_boundary(u: np.ndarray, v: np.ndarray, camera_height_m: float) -> np.ndarray:
    """Floor-wall boundary (u, v) -> points on the floor plane in the pano frame (meters).

    Rows at or above the horizon have no floor intersection; they are clipped to
    a small depression angle, which puts them far away (and low confidence).
    """
    theta = column_to_azimuth(u)
    depression = np.maximum(-row_to_elevation(v), np.deg2rad(0.5))
    distance = camera_height_m / np.tan(depression)
    return np.stack([distance * np.cos(theta), distance * np.sin(theta)], axis=-1)


def floor_points_to_boundary(points: np.ndarray, camera_height_m: float):
    """Points on the floor plane (pano frame, meters) -> normalised (u, v)."""
    points = np.asarray(points, dtype=np.float64)
    theta = np.arctan2(points[..., 1], points[..., 0])
    distance = np.hypot(points[..., 0], points[..., 1])
    phi = -np.arctan2(camera_height_m, distance)
    return azimuth_to_column(theta), elevation_to_row(phi)


# ---------------------------------------------------------------- SE(2) poses


def pose(x: float, y: float, yaw: float) -> np.ndarray:
    return np.array([x, y, yaw], dtype=np.float64)


def wrap_angle(angle: np.ndarray | float) -> np.ndarray:
    """Wrap to [-pi, pi)."""
    return np.mod(np.asarray(angle) + np.pi, 2.0 * np.pi) - np.pi


def rotation_matrix(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s], [s, c]])


def _wrap(angle: float) -> float:
    """:func:`wrap_angle` of one float, without numpy's per-call overhead."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def compose(aTb: np.ndarray, bTc: np.ndarray) -> np.ndarray:
    """aTb * bTc = aTc; both may be (..., 3) arrays."""
    aTb = np.asarray(aTb, dtype=np.float64)
    bTc = np.asarray(bTc, dtype=np.float64)
    if aTb.shape == bTc.shape == (3,):
        # one pose each, the search's commonest call: plain floats are ten times faster
        x, y, yaw = aTb.tolist()
        u, v, turn = bTc.tolist()
        c, s = math.cos(yaw), math.sin(yaw)
        return np.array([x + c * u - s * v, y + s * u + c * v, _wrap(yaw + turn)])
    c, s = np.cos(aTb[..., 2]), np.sin(aTb[..., 2])
    # written into one array, not stacked: the search calls this on tiny arrays, often
    out = np.empty(np.broadcast_shapes(aTb.shape, bTc.shape))
    out[..., 0] = aTb[..., 0] + c * bTc[..., 0] - s * bTc[..., 1]
    out[..., 1] = aTb[..., 1] + s * bTc[..., 0] + c * bTc[..., 1]
    out[..., 2] = wrap_angle(aTb[..., 2] + bTc[..., 2])
    return out


def inverse(aTb: np.ndarray) -> np.ndarray:
    """(aTb)^-1 = bTa."""
    aTb = np.asarray(aTb, dtype=np.float64)
    if aTb.shape == (3,):
        x, y, yaw = aTb.tolist()
        c, s = math.cos(yaw), math.sin(yaw)
        return np.array([-(c * x + s * y), -(-s * x + c * y), _wrap(-yaw)])
    c, s = np.cos(aTb[..., 2]), np.sin(aTb[..., 2])
    out = np.empty(aTb.shape)
    out[..., 0] = -(c * aTb[..., 0] + s * aTb[..., 1])
    out[..., 1] = -(-s * aTb[..., 0] + c * aTb[..., 1])
    out[..., 2] = wrap_angle(-aTb[..., 2])
    return out


def between(wTa: np.ndarray, wTb: np.ndarray) -> np.ndarray:
    """aTb from two world poses."""
    return compose(inverse(wTa), wTb)


def transform_points(aTb: np.ndarray, points_b: np.ndarray) -> np.ndarray:
    """Points in frame b -> points in frame a."""
    points_b = np.asarray(points_b, dtype=np.float64)
    c, s = math.cos(aTb[2]), math.sin(aTb[2])
    rotation = np.array([[c, -s], [s, c]])
    return points_b @ rotation.T + aTb[:2]


def yaw_deg(p: np.ndarray) -> float:
    return float(np.rad2deg(wrap_angle(p[2])))


# ---------------------------------------------------------------- ZInD frames


def zind_local_to_pano(points_zind: np.ndarray, meters_per_unit: float) -> np.ndarray:
    """ZInD pano-local coordinates (left-handed, +y forward) -> our pano frame (meters)."""
    points_zind = np.asarray(points_zind, dtype=np.float64).reshape(-1, 2)
    return points_zind[:, ::-1] * meters_per_unit


def pano_to_zind_local(points_pano: np.ndarray, meters_per_unit: float) -> np.ndarray:
    """Inverse of :func:`zind_local_to_pano` (used by the synthetic-tour writer)."""
    points_pano = np.asarray(points_pano, dtype=np.float64).reshape(-1, 2)
    return points_pano[:, ::-1] / meters_per_unit


def zind_pose_to_world(
    rotation_deg: float, translation: tuple[float, float], scale_meters_per_coordinate: float
) -> np.ndarray:
    """A ZInD ``floor_plan_transformation`` -> wTi in our (right-handed, metric) world.

    ZInD: floor = R(rotation) * scale * local + translation, both frames left-handed.
    Reflecting both with (x, y) -> (y, x) turns R(a) into R(-a).
    """
    tx, ty = translation
    return pose(
        ty * scale_meters_per_coordinate,
        tx * scale_meters_per_coordinate,
        float(wrap_angle(-np.deg2rad(rotation_deg))),
    )


def world_to_zind_pose(wTi: np.ndarray, scale_meters_per_coordinate: float) -> dict:
    """Inverse of :func:`zind_pose_to_world`, without the local scale."""
    return {
        "rotation": float(-np.rad2deg(wTi[2])),
        "translation": [
            float(wTi[1] / scale_meters_per_coordinate),
            float(wTi[0] / scale_meters_per_coordinate),
        ],
    }


def zind_world_to_world(points_zind: np.ndarray, scale_meters_per_coordinate: float) -> np.ndarray:
    """ZInD floor coordinates -> our world frame (meters)."""
    points_zind = np.asarray(points_zind, dtype=np.float64).reshape(-1, 2)
    return points_zind[:, ::-1] * scale_meters_per_coordinate
