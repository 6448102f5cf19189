"""Contact sheet: a tour's panoramas in a grid with the ground-truth layout drawn on them."""

from __future__ import annotations

import cv2
import numpy as np

from pipeline import conventions as cv
from pipeline.synth import project, writer

THUMB_WIDTH = 512
COLUMNS = 3
# BGR
GT_FLOOR = (60, 220, 60)
GT_CEILING = (220, 200, 40)
PREDICTED = (220, 60, 220)
WDO_COLOURS = {"door": (40, 40, 230), "window": (230, 140, 30), "opening": (30, 210, 230)}


def _polyline(image: np.ndarray, rows: np.ndarray, colour, thickness: int = 1) -> None:
    height, width = image.shape[:2]
    cols = (np.arange(len(rows)) + 0.5) * width / len(rows)
    ys = (np.asarray(rows) + 0.5) * height / (len(rows) / 2) - 0.5
    points = np.stack([cols, ys], axis=1)
    # break the line where it jumps (occlusions), so it is not drawn across the image
    breaks = np.nonzero(np.abs(np.diff(ys)) > height * 0.08)[0] + 1
    for piece in np.split(points, breaks):
        if len(piece) > 1:
            cv2.polylines(
                image,
                [np.round(piece * 4).astype(np.int32)],
                False,
                colour,
                thickness,
                cv2.LINE_AA,
                2,
            )


def draw_truth(
    image: np.ndarray, truth: writer.PanoTruth, prediction: writer.Prediction | None
) -> np.ndarray:
    out = image.copy()
    width = writer.HN_WIDTH
    theta = project.column_azimuths(width)
    polygon, wdos = truth.seen
    distance = project.ray_distances(polygon, theta)
    h = truth.camera_height_m
    floor_v = cv.elevation_to_row(-np.arctan2(h, distance))
    wall = np.stack([distance * np.cos(theta), distance * np.sin(theta)], axis=1)
    ceil_v = cv.elevation_to_row(np.arctan2(truth.ceiling_at(wall) - h, distance))
    half = writer.HN_HEIGHT
    _polyline(out, floor_v * half - 0.5, GT_FLOOR, 2)
    _polyline(out, ceil_v * half - 0.5, GT_CEILING, 1)
    if prediction is not None:
        _polyline(out, prediction.rows, PREDICTED, 1)
    H, W = out.shape[:2]
    for w in wdos:
        if not project.visible(polygon, 0.5 * (w.start + w.end))[0]:
            continue
        u0, u1 = project.wdo_extent(w.start, w.end)
        span = (u1 - u0) % 1.0
        us = (u0 + np.linspace(0, span, 32)) % 1.0
        points = np.stack([us, np.zeros(32)], axis=1)
        d = project.ray_distances(polygon, cv.column_to_azimuth(us))
        for z in (w.bottom_m, w.top_m):
            v = cv.elevation_to_row(np.arctan2(z - h, d))
            points = np.stack([us * W, v * H], axis=1)
            breaks = np.nonzero(np.abs(np.diff(us)) > 0.5)[0] + 1
            for piece in np.split(points, breaks):
                cv2.polylines(
                    out,
                    [np.round(piece).astype(np.int32)],
                    False,
                    WDO_COLOURS[w.kind],
                    2,
                    cv2.LINE_AA,
                )
    if prediction is not None:
        for kind, extents in prediction.features.items():
            for u0, u1 in extents:
                span = (u1 - u0) % 1.0
                x0, x1 = int(u0 * W), int((u0 + span) * W)
                for x in range(x0, x1 + 1, 2):
                    cv2.circle(out, (x % W, H - 6), 1, WDO_COLOURS[kind], -1)
    return out


def contact_sheet(
    images: list[np.ndarray],
    truths: list[writer.PanoTruth],
    predictions: list[writer.Prediction] | None = None,
) -> np.ndarray:
    """A PNG-ready BGR grid; each tile is a pano with its GT boundary (green floor, cyan ceiling),
    W/D/O outlines (red doors, blue windows, yellow openings) and, when given, the noisy
    HorizonNet boundary (magenta) and W/D/O extents (dots along the bottom)."""
    tiles = []
    for k, (image, truth) in enumerate(zip(images, truths, strict=True)):
        thumb = cv2.resize(image, (THUMB_WIDTH, THUMB_WIDTH // 2), interpolation=cv2.INTER_AREA)
        thumb = draw_truth(thumb, truth, predictions[k] if predictions else None)
        label = np.full((20, THUMB_WIDTH, 3), 255, dtype=np.uint8)
        cv2.putText(
            label,
            f"{truth.stem}  ({truth.label})",
            (4, 14),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.4,
            (0, 0, 0),
            1,
            cv2.LINE_AA,
        )
        tiles.append(np.vstack([label, thumb]))
    while len(tiles) % COLUMNS:
        tiles.append(np.full_like(tiles[0], 255))
    rows = [np.hstack(tiles[i : i + COLUMNS]) for i in range(0, len(tiles), COLUMNS)]
    return np.vstack(rows)
