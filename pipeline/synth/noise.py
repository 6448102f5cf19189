"""Layout noise: HorizonNet-like errors on top of a pano's exact ground truth.

What real predictions get wrong (measured on the benchmark tour, see
``bench/calibrate_noise.py``), and how it is imitated here, ``level`` scaling
every rate and spread (1 = calibrated, 0 = exact):

* Most rooms are nearly right (IoU 0.9-0.98): a global depth scale error, corners
  moved in proportion to their distance, now and then a corner missed (cut off),
  column-wise jitter that is smooth along the image and a bias that grows with distance.
* About one pano in five is grossly wrong (IoU 0.02-0.55): the floor is followed
  through an opening into the neighbouring room, or the room is stretched or shrunk.
  Through the openings of a room the boundary often runs on into the room beyond.
* W/D/O are missed, mislabelled (door <-> opening), split, merged, invented, and
  their column extents jittered; a fifth of the detections overlap their truth by
  less than 0.7.
"""

from __future__ import annotations

import math

import numpy as np
from shapely.geometry import Polygon
from shapely.ops import unary_union

from pipeline import conventions as cv
from pipeline.synth import project, writer
from pipeline.synth.home import Home, clean_ring

W, H = writer.HN_WIDTH, writer.HN_HEIGHT

# rates at level 1 (per pano, per corner or per object)
P_GROSS = 0.12
P_CORNER_MISSED = 0.035
CORNER_SIGMA_REL = 0.015  # corner displacement, fraction of its distance
SCALE_SIGMA = 0.022
P_SEE_THROUGH_OPENING = 0.35
JITTER_PX = 0.8
P_MISS = {"door": 0.14, "window": 0.27, "opening": 0.31}
P_RELABEL = {"door": ("opening", 0.04), "opening": ("door", 0.10), "window": ("door", 0.02)}
P_SPLIT = 0.04
P_MERGE = 0.5
EXTENT_SIGMA_REL = 0.07  # end jitter, fraction of the object's angular width
INVENTED_PER_PANO = {"door": 0.40, "window": 0.25, "opening": 0.35}
INVENTED_WIDTH_M = {"door": (0.7, 1.0), "window": (0.6, 1.8), "opening": (1.2, 3.0)}


def _opening_neighbourhood(truth: writer.PanoTruth, home: Home) -> np.ndarray | None:
    """The room merged with the rooms it opens onto (pano frame), or None without openings."""
    if truth.space_polygon is not None:  # a capture from a doorway: it sees its own space
        return None
    room = truth.room
    group = {room}
    for w in home.wdos:
        if w.kind == "opening" and room in w.rooms and len(w.rooms) == 2:
            group |= set(w.rooms)
    if len(group) == 1:
        return None
    t = home.wall_thickness_m
    merged = unary_union([home.rooms[k].cell for k in sorted(group)]).buffer(
        -t / 2, join_style=2, mitre_limit=10.0
    )
    if merged.geom_type != "Polygon":
        return None
    return cv.transform_points(cv.inverse(truth.wTi), clean_ring(merged))


def _smooth_noise(rng: np.random.Generator, n: int, sigma: float, waves: int = 6) -> np.ndarray:
    """A random smooth periodic function over the columns, standard deviation ~ sigma."""
    x = np.arange(n) / n * 2 * math.pi
    out = np.zeros(n)
    for k in range(1, waves + 1):
        out += rng.normal(0, 1) / k * np.sin(k * x + rng.uniform(0, 2 * math.pi))
    scale = np.std(out)
    return out * (sigma / scale if scale > 0 else 0.0)


def _distort_polygon(rng: np.random.Generator, polygon: np.ndarray, level: float) -> np.ndarray:
    poly = np.array(polygon, dtype=np.float64)
    # a missed corner: the wall is drawn straight across it
    keep = rng.random(len(poly)) >= P_CORNER_MISSED * level
    if keep.sum() >= 3 and not keep.all():
        candidate = poly[keep]
        if Polygon(candidate).is_valid and Polygon(candidate).contains(
            Polygon([(0, 0), (1e-3, 0), (0, 1e-3)]).centroid
        ):
            poly = candidate
    distance = np.hypot(poly[:, 0], poly[:, 1])[:, None]
    poly = poly + rng.normal(0, CORNER_SIGMA_REL * level, poly.shape) * distance
    return poly * math.exp(rng.normal(0, SCALE_SIGMA * level))


def _gross(rng: np.random.Generator, polygon: np.ndarray, merged: np.ndarray | None) -> np.ndarray:
    """A badly wrong room: followed through an opening, or stretched or shrunk."""
    if merged is not None and rng.random() < 0.6:
        return merged
    angle = rng.uniform(0, math.pi)
    c, s = math.cos(angle), math.sin(angle)
    rotation = np.array([[c, -s], [s, c]])
    if rng.random() < 0.7:
        scales = np.array([rng.uniform(1.6, 3.5), rng.uniform(0.9, 1.4)])
    else:
        scales = np.array([rng.uniform(0.35, 0.7), rng.uniform(0.8, 1.1)])
    return ((polygon @ rotation) * scales) @ rotation.T


def _extent_columns(extent: tuple[float, float]) -> np.ndarray:
    u0, u1 = extent
    span = (u1 - u0) % 1.0
    cols = np.arange(int(math.floor(u0 * W)), int(math.ceil((u0 + span) * W)) + 1)
    return np.mod(cols, W)


def _noisy_boundary(
    rng: np.random.Generator, truth: writer.PanoTruth, home: Home, level: float
) -> tuple[np.ndarray, np.ndarray]:
    h = truth.camera_height_m
    theta = project.column_azimuths(W)
    merged = _opening_neighbourhood(truth, home)
    gross = rng.random() < P_GROSS * level
    seen, _ = truth.seen
    shape = _gross(rng, seen, merged) if gross else seen
    distance = project.ray_distances(_distort_polygon(rng, shape, level), theta)
    # through the room's openings the floor often seems to run on into the next room
    if merged is not None:
        far = project.ray_distances(merged, theta)
        for w in truth.wdos:
            if w.kind == "opening" and rng.random() < P_SEE_THROUGH_OPENING * level:
                cols = _extent_columns(project.wdo_extent(w.start, w.end))
                distance[cols] = np.maximum(distance[cols], far[cols])
    distance = np.where(np.isfinite(distance), distance, 30.0)
    # depth bias growing with distance, smooth along the image
    distance = distance * (
        1.0 + _smooth_noise(rng, W, 0.02 * level) * np.minimum(distance / 3.0, 3.0)
    )
    points = np.stack([distance * np.cos(theta), distance * np.sin(theta)], axis=1)
    _, v = cv.floor_points_to_boundary(points, h)
    exact = v * H - 0.5
    rows = exact + _smooth_noise(rng, W, JITTER_PX * level, 24) + rng.normal(0, 0.3 * level, W)
    rows = np.clip(rows, H / 2 + 1.0, H - 1.0)
    clean = project.boundary_rows(seen, h, W, H)
    error = np.abs(rows - clean)
    uncertainty = (
        1.4 + 0.9 * rng.random() + 0.25 * np.minimum(error, 40.0) + np.abs(rng.normal(0, 0.3, W))
    )
    if gross:
        uncertainty += rng.uniform(1.0, 8.0)
    return rows, uncertainty


def _jitter_extent(rng: np.random.Generator, extent: tuple[float, float], level: float):
    u0, u1 = extent
    span = (u1 - u0) % 1.0
    sigma = EXTENT_SIGMA_REL * level * span + 0.001 * level
    a = u0 + rng.normal(0, sigma)
    b = u0 + span + rng.normal(0, sigma)
    if b - a < 0.004:
        b = a + 0.004
    return (a % 1.0, b % 1.0)


def _noisy_features(
    rng: np.random.Generator, truth: writer.PanoTruth, rows: np.ndarray, level: float
) -> dict[str, list[list[float]]]:
    detections: list[tuple[str, tuple[float, float]]] = []
    polygon, wdos = truth.seen
    for w in wdos:
        seen = project.visible_part(polygon, w.start, w.end)
        if seen is None:
            continue
        if rng.random() < P_MISS[w.kind] * level:
            continue
        kind = w.kind
        other, p = P_RELABEL[kind]
        if rng.random() < p * level:
            kind = other
        extent = _jitter_extent(rng, project.wdo_extent(*seen), level)
        if rng.random() < P_SPLIT * level:
            u0, u1 = extent
            span = (u1 - u0) % 1.0
            cut = rng.uniform(0.3, 0.7) * span
            gap = 0.1 * span
            detections.append((kind, (u0, (u0 + cut - gap / 2) % 1.0)))
            detections.append((kind, ((u0 + cut + gap / 2) % 1.0, u1)))
        else:
            detections.append((kind, extent))
    # invented objects on the predicted walls
    for kind, rate in INVENTED_PER_PANO.items():
        for _ in range(rng.poisson(rate * level)):
            col = int(rng.integers(W))
            v = (rows[col] + 0.5) / H
            distance = truth.camera_height_m / max(math.tan(-float(cv.row_to_elevation(v))), 1e-3)
            width = rng.uniform(*INVENTED_WIDTH_M[kind])
            span = min(2 * math.atan2(width / 2, distance) / (2 * math.pi), 0.3)
            u0 = (col + 0.5) / W
            detections.append((kind, (u0, (u0 + span) % 1.0)))
    # neighbouring objects of one type are often merged into one
    detections.sort(key=lambda d: d[1][0])
    merged: list[tuple[str, tuple[float, float]]] = []
    for kind, extent in detections:
        if merged and merged[-1][0] == kind:
            prev = merged[-1][1]
            gap = (extent[0] - prev[1]) % 1.0
            if gap < 0.02 and rng.random() < P_MERGE * level:
                merged[-1] = (kind, (prev[0], extent[1]))
                continue
        merged.append((kind, extent))
    features: dict[str, list[list[float]]] = {"window": [], "door": [], "opening": []}
    for kind, (u0, u1) in merged:
        features[kind].append([float(u0), float(u1)])
    return features


def noisy_prediction(
    truth: writer.PanoTruth, home: Home, level: float, rng: np.random.Generator
) -> writer.Prediction:
    """A HorizonNet-format prediction with realistic errors; ``level`` 1 is calibrated."""
    rows, uncertainty = _noisy_boundary(rng, truth, home, level)
    features = _noisy_features(rng, truth, rows, level)
    # corners: where the predicted boundary bends most, as HorizonNet's peak picking does
    exact = writer.exact_prediction(truth)
    corners = []
    for k in range(0, len(exact.corners), 2):
        u = exact.corners[k][0]
        if rng.random() < P_CORNER_MISSED * level:
            continue
        col = int(u * W) % W
        v_floor = (rows[col] + 0.5) / H
        corners += [[u, 1.0 - v_floor], [u, v_floor]]
    return writer.Prediction(rows, uncertainty, corners, features)
