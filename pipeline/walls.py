"""The tour's interior wall thickness, from the placed rooms themselves.

A hypothesis through a wall (rotation case 180: a door, or an opening with wall on both
sides of it) puts the far room one wall thickness behind the near one, and the hypotheses
stage assumes a typical interior wall for annotated doors (``hypotheses.WALL_THICKNESS_M``)
and none for openings, which are often no wall at all. Homes differ (0.10 to 0.20 m and
more), and the error adds up along every chain of rooms. Once the rooms are placed, walls of
neighbouring rooms that face each other measure the wall's thickness: between two bedrooms
off one hallway, say, the gap is set by where their doors lie along the hallway, not by the
assumption. A gap that the assumption itself sets (two rooms joined through that wall) says
nothing, since it moves one for one with the assumed thickness.

So the floor is placed at the prior thickness ``t0`` and at ``t0 + PROBE_STEP_M``. Each
facing wall pair's gap moves by ``d`` times the step (``d`` 1 for a gap the offsets set, 0
for one they do not, anything between where cycles share the correction), so the gap at
thickness ``t`` is ``g0 + d (t - t0)``, and the thickness that makes it ``t`` solves
``(1 - d) t = g0 - d t0``. Weighted by each pair's overlap, a robust fit (Tukey's biweight
from the weighted median: a gap beside a closet, or between rooms placed wrong, is not a
wall's thickness) gives the estimate. It replaces the prior where the walls that agree with
it are enough: ``sum(overlap (1 - d)^2)`` at least ``MIN_EVIDENCE_M`` meters of facing
wall, from at least ``MIN_PAIRS`` pairs of panos.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import shapely

from pipeline import conventions as cv
from pipeline.data import RoomLayout
from pipeline.hypotheses import Hypotheses, through_wall
from pipeline.posegraph import PoseGraphResult

#: Outlines are simplified to this before their walls are taken (per-column layouts).
SIMPLIFY_M = 0.03
MIN_SEGMENT_M = 0.4
MIN_OVERLAP_M = 0.3
#: Facing walls this far apart may be one wall's two faces (thinner: no wall, a split
#: of one open space; thicker: something between the rooms).
GAP_RANGE_M = (0.04, 0.40)
PARALLEL_COS = float(np.cos(np.deg2rad(5.0)))
PROBE_STEP_M = 0.05
#: A facing gap this far from the fit (meters) counts for nothing.
TUKEY_M = 0.04
#: The estimate replaces the prior where the facing walls that agree with it add up to
#: this many meters (each weighted by how little the offsets set its gap), from at least
#: ``MIN_PAIRS`` pairs of panos.
MIN_EVIDENCE_M = 1.5
MIN_PAIRS = 2
THICKNESS_RANGE_M = (0.05, 0.35)


@dataclass(frozen=True)
class WallThickness:
    """What was measured, for the report."""

    prior_m: float
    used_m: float
    estimate_m: float | None  # None: no facing walls measured anything
    evidence_m: float
    facing_walls: int

    def as_dict(self) -> dict:
        return {
            "prior_m": round(self.prior_m, 4),
            "used_m": round(self.used_m, 4),
            "estimate_m": None if self.estimate_m is None else round(self.estimate_m, 4),
            "evidence_m": round(self.evidence_m, 3),
            "facing_walls": self.facing_walls,
        }


def wall_segments(layout: RoomLayout) -> np.ndarray:
    """(k, 2, 2) the room's walls of at least ``MIN_SEGMENT_M``, counter-clockwise, so each
    wall's outward normal is its direction turned clockwise."""
    shape = shapely.Polygon(layout.polygon).simplify(SIMPLIFY_M)
    if not isinstance(shape, shapely.Polygon) or shape.is_empty:
        return np.zeros((0, 2, 2))
    ring = np.asarray(shapely.geometry.polygon.orient(shape, 1.0).exterior.coords)
    segments = np.stack([ring[:-1], ring[1:]], axis=1)
    length = np.linalg.norm(segments[:, 1] - segments[:, 0], axis=1)
    return segments[length >= MIN_SEGMENT_M]


def _facing(seg_p: np.ndarray, seg_q: np.ndarray) -> list[tuple[int, int, float, float]]:
    """(i, j, gap, overlap) for q's walls that face p's across at most ``GAP_RANGE_M``."""
    if not len(seg_p) or not len(seg_q):
        return []
    start = seg_p[:, 0]
    direction = seg_p[:, 1] - start
    length = np.linalg.norm(direction, axis=1)
    unit = direction / length[:, None]
    normal = np.column_stack([unit[:, 1], -unit[:, 0]])  # outward for counter-clockwise rooms
    q_dir = seg_q[:, 1] - seg_q[:, 0]
    q_unit = q_dir / np.linalg.norm(q_dir, axis=1)[:, None]
    # (i, j): antiparallel, i.e. the two rooms on either side of one wall
    antiparallel = unit @ q_unit.T < -PARALLEL_COS
    relative = seg_q[None, :, :, :] - start[:, None, None, :]  # (i, j, end, xy)
    across = np.einsum("ijex,ix->ije", relative, normal)
    along = np.einsum("ijex,ix->ije", relative, unit)
    gap = across.mean(axis=2)
    overlap = np.minimum(along.max(axis=2), length[:, None]) - np.maximum(along.min(axis=2), 0.0)
    keep = (
        antiparallel
        & (gap >= GAP_RANGE_M[0])
        & (gap <= GAP_RANGE_M[1])
        & (overlap >= MIN_OVERLAP_M)
        # both ends of q's wall on the far side of p's, not a wall that crosses it
        & (across.min(axis=2) > 0.0)
    )
    return [
        (int(i), int(j), float(gap[i, j]), float(overlap[i, j]))
        for i, j in zip(*np.nonzero(keep), strict=True)
    ]


def _world(segments: np.ndarray, pose: np.ndarray) -> np.ndarray:
    if not len(segments):
        return segments
    return cv.transform_points(pose, segments.reshape(-1, 2)).reshape(-1, 2, 2)


def facing_walls(
    segments: list[np.ndarray], poses: dict[int, np.ndarray], component_of: dict[int, int]
) -> dict[tuple[int, int, int, int], tuple[float, float]]:
    """Facing wall pairs of panos placed together: ``(p, i, q, j) -> (gap, overlap)``."""
    placed = sorted(poses)
    world = {p: _world(segments[p], poses[p]) for p in placed}
    boxes = {
        p: (w.reshape(-1, 2).min(axis=0), w.reshape(-1, 2).max(axis=0))
        for p, w in world.items()
        if len(w)
    }
    out = {}
    for k, p in enumerate(placed):
        for q in placed[k + 1 :]:
            if component_of[p] != component_of[q] or p not in boxes or q not in boxes:
                continue
            (lo_p, hi_p), (lo_q, hi_q) = boxes[p], boxes[q]
            if np.any(lo_p - GAP_RANGE_M[1] > hi_q) or np.any(lo_q - GAP_RANGE_M[1] > hi_p):
                continue
            for i, j, gap, overlap in _facing(world[p], world[q]):
                out[(p, i, q, j)] = (gap, overlap)
    return out


def fit(
    gap0: np.ndarray,
    slope: np.ndarray,
    weight: np.ndarray,
    prior_m: float,
    pairs: np.ndarray | None = None,
) -> tuple[float, float, int]:
    """The thickness ``t`` with ``gap0 + slope (t - prior) = t`` for most facing walls:
    from the weighted median of what each implies, Tukey's biweight (a misplaced room's
    gap, or one beside a closet, counts for nothing, however far off). Its evidence
    ``sum(weight (1 - slope)^2)`` over the walls that agree, and how many pano pairs
    (``pairs``: (n, 2) the panos of each wall pair; default all different) they come from."""
    a = 1.0 - slope
    y = gap0 - slope * prior_m
    pairs = np.column_stack([np.arange(len(a))] * 2) if pairs is None else pairs
    informative = np.abs(a) >= 0.2
    if not informative.any():
        return prior_m, 0.0, 0
    implied = y[informative] / a[informative]
    order = np.argsort(implied)
    cumulative = np.cumsum((weight * a**2)[informative][order])
    t = float(implied[order][np.searchsorted(cumulative, 0.5 * cumulative[-1])])
    for _ in range(10):  # iteratively reweighted
        residual = y - a * t
        robust = weight * np.clip(1.0 - (residual / TUKEY_M) ** 2, 0.0, None) ** 2
        if np.sum(robust * a**2) <= 1e-12:
            break
        t = float(np.sum(robust * a * y) / np.sum(robust * a**2))
    agree = (np.abs(y - a * t) < TUKEY_M) & informative
    evidence = float(np.sum(weight[agree] * a[agree] ** 2))
    return t, evidence, len({tuple(pair) for pair in pairs[agree].tolist()})


def estimate(
    place: Callable[[float], tuple[dict[int, np.ndarray], dict[int, int]]],
    layouts: list[RoomLayout],
    prior_m: float,
) -> WallThickness:
    """The wall thickness that ``place`` (thickness -> poses and component per pano index)
    makes consistent with the facing walls of the placed rooms, or the prior."""
    segments = [wall_segments(layout) for layout in layouts]
    base = facing_walls(segments, *place(prior_m))
    moved = facing_walls(segments, *place(prior_m + PROBE_STEP_M)) if base else {}
    keys = sorted(set(base) & set(moved))
    if not keys:
        return WallThickness(prior_m, prior_m, None, 0.0, 0)
    gap0 = np.array([base[k][0] for k in keys])
    slope = (np.array([moved[k][0] for k in keys]) - gap0) / PROBE_STEP_M
    weight = np.array([base[k][1] for k in keys])
    pairs = np.array([(k[0], k[2]) for k in keys])
    thickness, evidence, agreeing = fit(gap0, slope, weight, prior_m, pairs)
    thickness = float(np.clip(thickness, *THICKNESS_RANGE_M))
    enough = evidence >= MIN_EVIDENCE_M and agreeing >= MIN_PAIRS
    used = thickness if enough else prior_m
    return WallThickness(prior_m, used, thickness, evidence, len(keys))


def place_fitting_walls(
    hypotheses: Hypotheses,
    layouts: dict[str, RoomLayout],
    place: Callable[[Hypotheses, bool], PoseGraphResult],
) -> PoseGraphResult:
    """``place`` (hypotheses, whether it is the final call -> the pose graph's result) run
    with the wall thickness the placed rooms measure; the prior where it cannot be
    measured. Without hypotheses through a wall, ``place`` as it is."""
    crossing = through_wall(hypotheses, layouts)
    if not len(crossing.rows):
        return place(hypotheses, True)
    index = {pid: i for i, pid in enumerate(hypotheses.pano_ids)}
    results: dict[float, PoseGraphResult] = {}

    def placed(thickness: float) -> tuple[dict[int, np.ndarray], dict[int, int]]:
        result = place(crossing.shifted(hypotheses, thickness), False)
        results[thickness] = result
        poses = {index[pid]: pose for pid, pose in result.wTi.items()}
        components = {index[pid]: c for pid, c in result.component_of.items() if c is not None}
        return poses, components

    measured = estimate(placed, [layouts[pid] for pid in hypotheses.pano_ids], crossing.prior_m)
    result = results.get(measured.used_m)
    if result is None:
        result = place(crossing.shifted(hypotheses, measured.used_m), True)
    result.wall_thickness = measured.as_dict()
    return result
