"""Stage "hypotheses": relative-pose hypotheses from every pair of same-type W/D/O.

For panos a and b and a W/D/O of each of the same type, pano b is placed so
that its W/D/O centre lands on a's:

* rotation case 0: b's W/D/O direction maps onto a's, so both interiors lie on
  the same side (same room). Windows only take this case.
* rotation case 180: the direction is reversed, b looks from the other side of
  the wall (doors and openings).

The rotation is then refined to agree with the dominant axes of the two
layouts when they disagree by at most 15 degrees.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from pipeline import conventions as cv
from pipeline.data import RoomLayout

WIDTH_RATIO_RANGE = (0.65, 1.0)
MAX_AXIS_CORRECTION_RAD = np.deg2rad(15.0)
AXIS_KAPPA = 20.0
AXIS_REFINE_RAD = np.deg2rad(4.0)
#: Across a wall (rotation case 180) the two rooms' doors lie on opposite faces of
#: the wall. Annotated layouts trace wall faces, so b is pushed back by a typical
#: interior wall (2x4 studs and drywall, about 0.12 m). Openings are often no wall
#: at all (one open space split into partial rooms) and predicted layouts carry
#: their own boundary bias, so those get no offset. A prior: the posegraph stage
#: measures the tour's own (``pipeline.walls``).
WALL_THICKNESS_M = {("gt", "door"): 0.12}
#: An annotated opening with this much of its wall on both sides, in both rooms, is a
#: passage through a wall, not the line between two parts of one open space.
WALL_BESIDE_OPENING_M = 0.15


@dataclass
class Hypotheses:
    """Struct of arrays, one row per hypothesis; ``aTb`` is pano b's pose in pano a's frame."""

    pano_ids: list[str]
    pano_a: np.ndarray  # (n,) int index into pano_ids
    pano_b: np.ndarray
    wdo_type: np.ndarray  # (n,) str
    wdo_a: np.ndarray  # (n,) index of the W/D/O in pano a's layout
    wdo_b: np.ndarray
    rotation_case: np.ndarray  # (n,) 0 or 180
    aTb: np.ndarray  # (n, 3)
    wdo_angle_b: np.ndarray  # (n,) direction of b's W/D/O (start -> end) in b's frame, radians
    wdo_range: np.ndarray  # (n,) RMS distance of the two matched W/D/O from their cameras, m

    ROWS = (
        "pano_a", "pano_b", "wdo_type", "wdo_a", "wdo_b", "rotation_case", "aTb", "wdo_angle_b",
        "wdo_range",
    )  # fmt: skip

    def __len__(self) -> int:
        return len(self.pano_a)

    def subset(self, index: np.ndarray) -> Hypotheses:
        return Hypotheses(self.pano_ids, *(getattr(self, name)[index] for name in self.ROWS))

    @staticmethod
    def empty(pano_ids: list[str]) -> Hypotheses:
        int_rows = [np.zeros(0, int)] * 2
        return Hypotheses(
            pano_ids,
            *int_rows,
            np.zeros(0, "<U7"),
            *int_rows,
            np.zeros(0, int),
            np.zeros((0, 3)),
            np.zeros(0),
            np.zeros(0),
        )

    @staticmethod
    def concatenate(parts: list[Hypotheses], pano_ids: list[str]) -> Hypotheses:
        if not parts:
            return Hypotheses.empty(pano_ids)
        return Hypotheses(
            pano_ids,
            *(np.concatenate([getattr(p, name) for p in parts]) for name in Hypotheses.ROWS),
        )


def dominant_axis(polygon: np.ndarray, weights: np.ndarray | None = None, step: int = 8) -> float:
    """The layout's dominant wall direction modulo 90 degrees (radians in [-pi/4, pi/4)).

    The mode, not the mean (an angled wall or a noisy boundary biases a mean), of
    the directions of chords spanning ``step`` vertices (edges, for annotated
    polygons with few vertices), each weighted by its length and confidence,
    folded modulo 90 degrees with a von Mises kernel; then refined to the
    weighted circular mean of the chords within a few degrees of that mode.
    """
    step = 1 if len(polygon) < 4 * step else step
    chords = np.roll(polygon, -step, axis=0) - polygon
    weight = np.hypot(chords[:, 0], chords[:, 1])
    if weights is not None:
        weight = weight * np.minimum(weights, np.roll(weights, -step))
    angles = np.arctan2(chords[:, 1], chords[:, 0])
    grid = np.deg2rad(np.arange(-45.0, 45.0, 0.25))
    density = (
        weight[None, :]
        * np.exp(AXIS_KAPPA * (np.cos(4.0 * (angles[None, :] - grid[:, None])) - 1.0))
    ).sum(1)
    mode = grid[np.argmax(density)]
    near = np.abs(_wrap_quarter(angles - mode)) < AXIS_REFINE_RAD
    refined = mode + np.angle(np.sum(weight[near] * np.exp(4j * (angles[near] - mode)))) / 4.0
    return float(_wrap_quarter(refined))


def _wrap_quarter(angle: np.ndarray) -> np.ndarray:
    """Wrap to [-pi/4, pi/4)."""
    return np.mod(angle + np.pi / 4, np.pi / 2) - np.pi / 4


def pair_hypotheses(
    index_a: int,
    layout_a: RoomLayout,
    axis_a: float,
    index_b: int,
    layout_b: RoomLayout,
    axis_b: float,
) -> Hypotheses | None:
    """Every hypothesis between two panos (vectorised over their W/D/O pairs)."""
    rows = []
    for i, wa in enumerate(layout_a.wdos):
        for j, wb in enumerate(layout_b.wdos):
            if wa.kind != wb.kind:
                continue
            ratio = min(wa.width, wb.width) / max(wa.width, wb.width)
            if not WIDTH_RATIO_RANGE[0] <= ratio <= WIDTH_RATIO_RANGE[1]:
                continue
            cases = (0,) if wa.kind == "window" else (0, 180)
            for case in cases:
                rows.append((i, j, case, wa.kind))
    if not rows:
        return None
    wdo_a = np.array([r[0] for r in rows])
    wdo_b = np.array([r[1] for r in rows])
    case = np.array([r[2] for r in rows])
    kinds = np.array([r[3] for r in rows])
    start_a = np.array([layout_a.wdos[i].start for i in wdo_a])
    end_a = np.array([layout_a.wdos[i].end for i in wdo_a])
    start_b = np.array([layout_b.wdos[j].start for j in wdo_b])
    end_b = np.array([layout_b.wdos[j].end for j in wdo_b])
    dir_a = end_a - start_a
    dir_b = end_b - start_b
    yaw = np.arctan2(dir_a[:, 1], dir_a[:, 0]) - np.arctan2(dir_b[:, 1], dir_b[:, 0])
    yaw = yaw + np.deg2rad(case)
    # Dominant axes: the walls of b, rotated by yaw, should be parallel to a's.
    correction = _wrap_quarter(axis_a - (axis_b + yaw))
    yaw = cv.wrap_angle(
        yaw + np.where(np.abs(correction) <= MAX_AXIS_CORRECTION_RAD, correction, 0.0)
    )
    centre_a = 0.5 * (start_a + end_a)
    centre_b = 0.5 * (start_b + end_b)
    c, s = np.cos(yaw), np.sin(yaw)
    rotated_b = np.stack(
        [c * centre_b[:, 0] - s * centre_b[:, 1], s * centre_b[:, 0] + c * centre_b[:, 1]], 1
    )
    # b's W/D/O centre sits on the far face of the wall for case 180: outwards from a.
    same_source = layout_a.source == layout_b.source
    thickness = np.array(
        [WALL_THICKNESS_M.get((layout_a.source, k), 0.0) if same_source else 0.0 for k in kinds]
    )
    length_a = np.maximum(np.linalg.norm(dir_a, axis=1, keepdims=True), 1e-9)
    outward_a = np.column_stack([dir_a[:, 1], -dir_a[:, 0]]) / length_a
    translation = (
        centre_a - rotated_b + np.where(case[:, None] == 180, thickness[:, None] * outward_a, 0.0)
    )
    n = len(rows)
    return Hypotheses(
        [],
        np.full(n, index_a),
        np.full(n, index_b),
        kinds,
        wdo_a,
        wdo_b,
        case,
        np.column_stack([translation, yaw]),
        np.arctan2(dir_b[:, 1], dir_b[:, 0]),
        np.sqrt(0.5 * (np.sum(centre_a**2, axis=1) + np.sum(centre_b**2, axis=1))),
    )


def generate(
    pano_ids: list[str],
    layouts: dict[str, RoomLayout],
    progress: Callable[[float], None] | None = None,
) -> Hypotheses:
    """All hypotheses for every unordered pair of panos (a before b in ``pano_ids``)."""
    axes = {pid: dominant_axis(layouts[pid].polygon, layouts[pid].confidence) for pid in pano_ids}
    parts = []
    n = len(pano_ids)
    for ia in range(n):
        for ib in range(ia + 1, n):
            a, b = pano_ids[ia], pano_ids[ib]
            part = pair_hypotheses(ia, layouts[a], axes[a], ib, layouts[b], axes[b])
            if part is not None:
                parts.append(part)
        if progress is not None:
            progress((ia + 1) / n)
    return Hypotheses.concatenate(parts, list(pano_ids))


def _wall_beside(layout: RoomLayout, wdo) -> bool:
    """Does ``wdo`` lie on one edge of the room's outline that goes on past both its ends?"""
    start, end = np.asarray(wdo.start, float), np.asarray(wdo.end, float)
    ring = np.vstack([layout.polygon, layout.polygon[:1]])
    for p, q in zip(ring[:-1], ring[1:], strict=True):
        length = float(np.linalg.norm(q - p))
        if length < 1e-6:
            continue
        unit = (q - p) / length
        normal = np.array([-unit[1], unit[0]])
        if max(abs((start - p) @ normal), abs((end - p) @ normal)) > 0.05:
            continue
        along = sorted(((start - p) @ unit, (end - p) @ unit))
        if along[0] >= WALL_BESIDE_OPENING_M and along[1] <= length - WALL_BESIDE_OPENING_M:
            return True
    return False


@dataclass(frozen=True)
class ThroughWall:
    """The cross-wall hypotheses whose rooms' layouts trace the wall's two faces."""

    rows: np.ndarray  # (k,) hypothesis indices
    assumed_m: np.ndarray  # (k,) the wall thickness each assumes now
    outward: np.ndarray  # (k, 2) pano a's outward wall normal at its W/D/O, in a's frame
    prior_m: float  # the thickness to assume without other evidence

    def shifted(self, hypotheses: Hypotheses, thickness_m: float) -> Hypotheses:
        """A copy of ``hypotheses`` whose rows through a wall assume it ``thickness_m``
        thick."""
        out = hypotheses.subset(np.arange(len(hypotheses)))  # a copy of every row
        out.aTb[self.rows, :2] += (thickness_m - self.assumed_m)[:, None] * self.outward
        return out


def through_wall(hypotheses: Hypotheses, layouts: dict[str, RoomLayout]) -> ThroughWall:
    """Doors of a layout source with a prior (``WALL_THICKNESS_M``) and that source's
    openings with wall on both sides in both rooms (``WALL_BESIDE_OPENING_M``)."""
    rows, assumed, outward = [], [], []
    prior = 0.0
    beside: dict[tuple[str, int], bool] = {}

    def in_wall(pid: str, index: int) -> bool:
        if (pid, index) not in beside:
            beside[(pid, index)] = _wall_beside(layouts[pid], layouts[pid].wdos[index])
        return beside[(pid, index)]

    for k in np.flatnonzero(hypotheses.rotation_case == 180):
        a = hypotheses.pano_ids[hypotheses.pano_a[k]]
        b = hypotheses.pano_ids[hypotheses.pano_b[k]]
        source, kind = layouts[a].source, str(hypotheses.wdo_type[k])
        if layouts[b].source != source or (source, "door") not in WALL_THICKNESS_M:
            continue
        if kind == "opening":
            if not (in_wall(a, hypotheses.wdo_a[k]) and in_wall(b, hypotheses.wdo_b[k])):
                continue
        elif kind != "door":
            continue
        wdo = layouts[a].wdos[hypotheses.wdo_a[k]]
        direction = np.asarray(wdo.end, float) - np.asarray(wdo.start, float)
        direction /= max(float(np.linalg.norm(direction)), 1e-9)
        rows.append(k)
        assumed.append(WALL_THICKNESS_M.get((source, kind), 0.0))
        outward.append((direction[1], -direction[0]))
        prior = max(prior, WALL_THICKNESS_M[(source, "door")])
    return ThroughWall(
        np.array(rows, int),
        np.array(assumed, float),
        np.array(outward, float).reshape(-1, 2),
        prior,
    )
