"""Projecting a room layout (pano frame, meters) into the image: floor boundary, corners, W/D/O.

The per-column maths only: frames and the image <-> ray conversion come from
``pipeline.conventions``.
"""

from __future__ import annotations

import numpy as np

from pipeline import conventions as cv


def ray_distances(polygon: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """Distance from the origin to the nearest polygon edge along each azimuth (inf if none)."""
    a = np.asarray(polygon, dtype=np.float64)
    b = np.roll(a, -1, axis=0)
    d = b - a
    r = np.stack([np.cos(theta), np.sin(theta)], axis=1)
    denom = r[:, :1] * d[None, :, 1] - r[:, 1:] * d[None, :, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (a[None, :, 0] * d[None, :, 1] - a[None, :, 1] * d[None, :, 0]) / denom
        s = (a[None, :, 0] * r[:, 1:] - a[None, :, 1] * r[:, :1]) / denom
    ok = (np.abs(denom) > 1e-12) & (t > 1e-9) & (s >= -1e-12) & (s <= 1 + 1e-12)
    return np.min(np.where(ok, t, np.inf), axis=1)


def column_azimuths(width: int) -> np.ndarray:
    return cv.column_to_azimuth((np.arange(width) + 0.5) / width)


def boundary_rows(
    polygon: np.ndarray, camera_height_m: float, width: int, height: int
) -> np.ndarray:
    """Floor-wall boundary of a room as a pixel row per column (row r has its centre at (r+0.5)/H)."""
    theta = column_azimuths(width)
    distance = ray_distances(polygon, theta)
    points = np.stack([distance * np.cos(theta), distance * np.sin(theta)], axis=1)
    _, v = cv.floor_points_to_boundary(points, camera_height_m)
    return v * height - 0.5


def visible(polygon: np.ndarray, points: np.ndarray, tol: float = 1e-3) -> np.ndarray:
    """Whether points on the room's boundary are seen from the camera (not behind a corner)."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    theta = np.arctan2(points[:, 1], points[:, 0])
    distance = np.hypot(points[:, 0], points[:, 1])
    return ray_distances(polygon, theta) >= distance - tol * np.maximum(distance, 1.0)


def visible_part(
    polygon: np.ndarray,
    start: np.ndarray,
    end: np.ndarray,
    samples: int = 128,
    margin_rad: float = 3 * 2 * np.pi / 1024,
) -> tuple[np.ndarray, np.ndarray] | None:
    """The longest stretch of a wall segment seen from the camera (a corner may hide the rest),
    or None when less than a fifth of it is seen."""
    t = np.linspace(0.0, 1.0, samples)
    points = start[None, :] + t[:, None] * (end - start)[None, :]
    seen = visible(polygon, points)
    if seen.all():
        return start, end
    best, run_start, best_span = None, None, (0, -1)
    for k, flag in enumerate(np.append(seen, False)):
        if flag and run_start is None:
            run_start = k
        elif not flag and run_start is not None:
            if k - 1 - run_start > best_span[1] - best_span[0]:
                best_span = (run_start, k - 1)
            run_start = None
    if best_span[1] - best_span[0] < 0.2 * (samples - 1):
        return best
    # pull an end that a corner cuts off a little inwards: a reader that interpolates the
    # per-column boundary must not land it on the occluding wall
    azimuth = np.unwrap(np.arctan2(points[:, 1], points[:, 0]))
    lo, hi = best_span
    if lo > 0:
        inside = np.abs(azimuth[lo : hi + 1] - azimuth[lo]) >= margin_rad
        lo = lo + int(np.argmax(inside)) if inside.any() else hi
    if hi < samples - 1:
        inside = np.abs(azimuth[lo : hi + 1] - azimuth[hi]) >= margin_rad
        hi = lo + int(np.nonzero(inside)[0][-1]) if inside.any() else lo
    if hi - lo < 0.2 * (samples - 1):
        return best
    return points[lo], points[hi]


def corners_uv(polygon: np.ndarray, camera_height_m: float) -> list[list[float]]:
    """Visible corners as HorizonNet writes them: [u, v_ceiling], [u, v_floor] pairs sorted by u.

    The SALVe HorizonNet mirrors the ceiling corner of each floor corner (v_c = 1 - v_f).
    """
    seen = visible(polygon, polygon)
    u, v = cv.floor_points_to_boundary(np.asarray(polygon)[seen], camera_height_m)
    out: list[list[float]] = []
    for k in np.argsort(u, kind="stable"):
        out.append([float(u[k]), float(1.0 - v[k])])
        out.append([float(u[k]), float(v[k])])
    return out


def wdo_extent(start: np.ndarray, end: np.ndarray) -> tuple[float, float]:
    """[u_start, u_end] of a wall segment: u_start is the left end in the image (may wrap)."""
    u, _ = cv.floor_points_to_boundary(np.array([start, end]), 1.0)
    u0, u1 = float(u[0]), float(u[1])
    if (u1 - u0) % 1.0 > 0.5:
        u0, u1 = u1, u0
    return u0, u1
