"""The geometric verifier: a learning-free score of each alignment hypothesis.

Per hypothesis, pano b's layout is placed in pano a's frame and compared with a's:

* ``iou``: overlap of the two room shapes (same room: high; across a wall: ~0).
* ``penetration_a`` / ``penetration_b``: the share of one contour lying deep inside the
  other's free space (walls cutting through a room the other camera sees empty).
* ``camera_in_other``: how many of the two cameras stand inside the other's room.
* ``wall_agreement``: the share of b's contour within 0.15 m of a's contour.
* ``wdo_matches`` / ``wdo_clashes``: other W/D/O of b landing on a W/D/O of a of the same /
  another type.
* ``floor_ncc`` / ``ceiling_ncc``: normalised cross-correlation of the overlapping BEV
  textures, and ``bev_overlap``, the overlapping share.
* ``width_ratio`` of the matched pair.
* ``door_view_ncc``: across a wall, each camera sees a wedge of the other room's floor
  through the door or opening; its texture there must match what the other pano saw of its
  own floor (NCC, both ways, averaged).

The score is a logistic function of these features, one set of weights per rotation case.
The weights (``WEIGHTS``) are fitted by ``bench/calibrate_geometric.py`` on the project's own
synthetic tours (never on ZInD); they are constants here, so nothing is learned at run time.
"""

from __future__ import annotations

from collections.abc import Callable

import cv2
import numpy as np
import shapely
from shapely.geometry import Polygon

from pipeline import bev as bev_lib
from pipeline import conventions as cv
from pipeline.bev import PanoBEV
from pipeline.data import Tour
from pipeline.hypotheses import Hypotheses
from pipeline.layout import sample_contour

RESOLUTION_M = 0.05
SIZE = int(bev_lib.EXTENT_M / RESOLUTION_M)
WDO_MATCH_DISTANCE_M = 0.3
WALL_AGREEMENT_M = 0.15
PENETRATION_DEPTH_M = 0.25
CONTOUR_SAMPLES = 96

FEATURES = (
    "iou",
    "penetration_a",
    "penetration_b",
    "camera_in_other",
    "wall_agreement",
    "wdo_matches",
    "wdo_clashes",
    "floor_ncc",
    "ceiling_ncc",
    "bev_overlap",
    "width_ratio",
    "door_view_ncc",
)

#: Logistic weights per rotation case: bias first, then one per feature (FEATURES order).
#: Fitted by `python bench/calibrate_geometric.py --tours 16` on synthetic tours (12 to fit,
#: 4 held out: precision 0.97 / recall 0.56 at 0.9, 0.99 / 0.49 at 0.95 on the held-out ones).
WEIGHTS = {
    0: np.array(
        [
            -6.429,
            1.584,
            -2.734,
            -0.904,
            0.651,
            2.308,
            1.094,
            0.532,
            3.629,
            1.924,
            0.908,
            0.280,
            0.000,
        ]
    ),
    180: np.array(
        [
            -14.057,
            6.321,
            -10.074,
            -12.972,
            -2.688,
            4.512,
            -2.487,
            0.355,
            4.664,
            -1.038,
            3.695,
            13.708,
            3.836,
        ]
    ),
}


def normalized_cross_correlation(a: np.ndarray, b: np.ndarray, mask: np.ndarray) -> float:
    """NCC of two grey images over a mask; 0 when fewer than 200 pixels overlap."""
    if int(mask.sum()) < 200:
        return 0.0
    x = a[mask].astype(np.float64)
    y = b[mask].astype(np.float64)
    x -= x.mean()
    y -= y.mean()
    denominator = np.sqrt((x * x).sum() * (y * y).sum())
    return float((x * y).sum() / denominator) if denominator > 1e-9 else 0.0


def _wdo_agreement(
    centres_a: np.ndarray,
    kinds_a: np.ndarray,
    centres_b: np.ndarray,
    kinds_b: np.ndarray,
    aTb: np.ndarray,
    skip_a: int,
    skip_b: int,
) -> tuple[int, int]:
    """Other W/D/O of b (centres and kinds in b's frame) landing on one of a's of the same /
    another type, the matched pair (``skip_a``, ``skip_b``) left out."""
    keep_a = np.arange(len(kinds_a)) != skip_a
    keep_b = np.arange(len(kinds_b)) != skip_b
    if not keep_a.any() or not keep_b.any():
        return 0, 0
    centres_a, kinds_a = centres_a[keep_a], kinds_a[keep_a]
    centres_b = cv.transform_points(aTb, centres_b[keep_b])
    close = np.linalg.norm(centres_a[:, None] - centres_b[None], axis=2) < WDO_MATCH_DISTANCE_M
    same = kinds_a[:, None] == kinds_b[keep_b][None]
    return int((close & same).any(axis=1).sum()), int((close & ~same).any(axis=1).sum())


DOOR_VIEW_DEPTH_M = 3.0
DOOR_VIEW_MIN_PIXELS = 80


def door_view_mask(wdo_start: np.ndarray, wdo_end: np.ndarray) -> np.ndarray:
    """Pixels (SIZE x SIZE grid, the pano's frame) of the wedge seen through a W/D/O."""
    far = [p + DOOR_VIEW_DEPTH_M * p / max(np.linalg.norm(p), 1e-6) for p in (wdo_start, wdo_end)]
    corners = np.array([wdo_start, far[0], far[1], wdo_end])
    transform = bev_lib.pixel_from_frame(SIZE, RESOLUTION_M)
    pixels = corners @ transform[:2, :2].T + transform[:2, 2]
    mask = np.zeros((SIZE, SIZE), np.uint8)
    cv2.fillPoly(mask, [np.round(pixels).astype(np.int32)], 1)
    return mask > 0


def _warp_window(
    view: np.ndarray,
    pose: np.ndarray,
    window: tuple[int, int, int, int],
    interpolation: int = cv2.INTER_LINEAR,
) -> np.ndarray:
    """``bev.warp_to`` on the SIZE grid at RESOLUTION_M, computed only inside (x, y, w, h)."""
    x, y, w, h = window
    matrix = bev_lib.warp_matrix(pose, view.shape[0], RESOLUTION_M, SIZE, RESOLUTION_M)
    matrix[:, 2] -= (x, y)
    return cv2.warpAffine(view, matrix, (w, h), flags=interpolation, borderValue=0)


def _door_view_ncc(floor_a, mask_b_in_a, floor_b_in_a, wedge_a) -> float | None:
    """NCC of a's floor texture and b's, where a looks through its W/D/O onto b's floor."""
    region = wedge_a & mask_b_in_a
    if region.sum() < DOOR_VIEW_MIN_PIXELS:
        return None
    return (
        normalized_cross_correlation(floor_a, floor_b_in_a, region) if region.sum() >= 200 else None
    )


#: Colour agreement through a door or opening (``door_view_colour=True``): texture
#: correlation misses the strongest cue, the other room's floor *material* (grey carpet
#: seen through the door of a wood-floored room). Per direction, over the wedge's pixels
#: that lie outside this pano's room and inside the other's: the median chroma distance
#: (CIELAB a*b*, /100), the median lightness difference (/100), the |log| ratio of mean
#: lightness (exposure differs per camera), the share of the wedge the other room fills,
#: and whether the view was seen at all (the others are 0 when not).
DOOR_VIEW_COLOUR_FEATURES = (
    "door_view_chroma",
    "door_view_lightness",
    "door_view_exposure",
    "door_view_fill",
    "door_view_seen",
)


def _door_view_colour(lab_this, mask_this, lab_other_in_this, mask_other_in_this, wedge):
    region = wedge & mask_other_in_this & ~mask_this
    if region.sum() < DOOR_VIEW_MIN_PIXELS // 2:
        return None
    this, other = lab_this[region], lab_other_in_this[region]
    return (
        float(np.median(np.linalg.norm(this[:, 1:] - other[:, 1:], axis=1))) / 100.0,
        float(np.median(np.abs(this[:, 0] - other[:, 0]))) / 100.0,
        abs(float(np.log((this[:, 0].mean() + 1.0) / (other[:, 0].mean() + 1.0)))),
        float(region.sum()) / max(float(wedge.sum()), 1.0),
        1.0,
    )


def geometric_features(
    hypotheses: Hypotheses,
    tour: Tour,
    bevs: dict[str, PanoBEV],
    progress: Callable[[float], None] | None = None,
    door_view_colour: bool = False,
) -> np.ndarray:
    """(n, len(FEATURES)) feature matrix; with ``door_view_colour``, then DOOR_VIEW_COLOUR_FEATURES."""
    ids = hypotheses.pano_ids
    shapes = {
        pid: shapely.make_valid(Polygon(tour.layouts[pid].polygon).simplify(0.02)) for pid in ids
    }
    samples = {pid: sample_contour(tour.layouts[pid].polygon, CONTOUR_SAMPLES)[0] for pid in ids}
    inner = {pid: shapes[pid].buffer(-PENETRATION_DEPTH_M) for pid in ids}
    boundaries = {pid: shapes[pid].boundary for pid in ids}
    for geometry in (*shapes.values(), *inner.values(), *boundaries.values()):
        shapely.prepare(geometry)  # each is tested against thousands of hypotheses
    wdo_centres = {
        pid: np.array([w.centre for w in tour.layouts[pid].wdos]).reshape(-1, 2) for pid in ids
    }
    wdo_kinds = {pid: np.array([w.kind for w in tour.layouts[pid].wdos]) for pid in ids}
    small = {}
    for pid in ids:
        if pid in bevs:
            small[pid] = (
                cv2.cvtColor(bev_lib.downsample(bevs[pid].floor, SIZE), cv2.COLOR_BGR2GRAY),
                cv2.cvtColor(bev_lib.downsample(bevs[pid].ceiling, SIZE), cv2.COLOR_BGR2GRAY),
                bev_lib.downsample(bevs[pid].floor_mask, SIZE) > 127,
            )
    lab = {}
    if door_view_colour:
        lab = {
            pid: cv2.cvtColor(bev_lib.downsample(bevs[pid].floor, SIZE), cv2.COLOR_BGR2LAB).astype(
                np.float32
            )
            for pid in small
        }
    extra = len(DOOR_VIEW_COLOUR_FEATURES) if door_view_colour else 0
    wedges: dict[tuple[str, int], tuple[tuple[int, int, int, int], np.ndarray]] = {}

    def door_wedge(pid: str, wdo_index: int):
        """Bounding box and pixels of the wedge a pano sees through one of its W/D/O, once each."""
        key = (pid, wdo_index)
        if key not in wedges:
            wdo = tour.layouts[pid].wdos[wdo_index]
            mask = door_view_mask(wdo.start, wdo.end)
            x, y, w, h = cv2.boundingRect(mask.astype(np.uint8))
            wedges[key] = ((x, y, w, h), mask[y : y + h, x : x + w])
        return wedges[key]

    features = np.zeros((len(hypotheses), len(FEATURES) + extra))
    for k in range(len(hypotheses)):
        a, b = ids[hypotheses.pano_a[k]], ids[hypotheses.pano_b[k]]
        aTb = hypotheses.aTb[k]
        c, s = np.cos(aTb[2]), np.sin(aTb[2])
        shape_a = shapes[a]
        shape_b = shapely.affinity.affine_transform(shapes[b], [c, -s, s, c, aTb[0], aTb[1]])
        inner_b = shapely.affinity.affine_transform(inner[b], [c, -s, s, c, aTb[0], aTb[1]])
        inter = shape_a.intersection(shape_b).area
        union = shape_a.union(shape_b).area
        contour_b = cv.transform_points(aTb, samples[b])
        contour_a = samples[a]
        penetration_a = float(shapely.contains_xy(inner_b, contour_a[:, 0], contour_a[:, 1]).mean())
        penetration_b = float(
            shapely.contains_xy(inner[a], contour_b[:, 0], contour_b[:, 1]).mean()
        )
        camera_in_other = float(shapely.contains_xy(shape_a, aTb[0], aTb[1])) + float(
            shapely.contains_xy(shape_b, 0.0, 0.0)
        )
        wall_agreement = float(
            (shapely.distance(boundaries[a], shapely.points(contour_b)) < WALL_AGREEMENT_M).mean()
        )
        matches, clashes = _wdo_agreement(
            wdo_centres[a],
            wdo_kinds[a],
            wdo_centres[b],
            wdo_kinds[b],
            aTb,
            hypotheses.wdo_a[k],
            hypotheses.wdo_b[k],
        )
        floor_ncc = ceiling_ncc = overlap = 0.0
        if a in small and b in small:
            floor_a, ceiling_a, mask_a = small[a]
            floor_b, ceiling_b, mask_b = small[b]
            warped_mask = (
                bev_lib.warp_to(
                    mask_b.view(np.uint8),
                    aTb,
                    RESOLUTION_M,
                    SIZE,
                    RESOLUTION_M,
                    cv2.INTER_NEAREST,
                )
                > 0
            )
            both = mask_a & warped_mask
            overlap = float(both.sum()) / max(float(mask_a.sum()), 1.0)
            if both.sum() >= 200:
                floor_ncc = normalized_cross_correlation(
                    floor_a, bev_lib.warp_to(floor_b, aTb, RESOLUTION_M, SIZE, RESOLUTION_M), both
                )
                ceiling_ncc = normalized_cross_correlation(
                    ceiling_a,
                    bev_lib.warp_to(ceiling_b, aTb, RESOLUTION_M, SIZE, RESOLUTION_M),
                    both,
                )
        wa = tour.layouts[a].wdos[hypotheses.wdo_a[k]]
        wb = tour.layouts[b].wdos[hypotheses.wdo_b[k]]
        door_view = 0.0
        colour = np.zeros(extra)
        if a in small and b in small and hypotheses.rotation_case[k] == 180:
            bTa = cv.inverse(aTb)
            views, colours = [], []
            sides = ((a, b, aTb, int(hypotheses.wdo_a[k])), (b, a, bTa, int(hypotheses.wdo_b[k])))
            for this, other, pose_, wdo_index in sides:
                # Only the wedge's bounding box matters: warp just that window.
                (x, y, w, h), wedge = door_wedge(this, wdo_index)
                if w == 0 or h == 0:
                    continue
                window = (slice(y, y + h), slice(x, x + w))
                floor_other, _, mask_other = small[other]
                warped_floor = _warp_window(floor_other, pose_, (x, y, w, h))
                warped_mask = (
                    _warp_window(mask_other.view(np.uint8), pose_, (x, y, w, h), cv2.INTER_NEAREST)
                    > 0
                )
                value = _door_view_ncc(small[this][0][window], warped_mask, warped_floor, wedge)
                if value is not None:
                    views.append(value)
                if door_view_colour:
                    lab_other = _warp_window(lab[other], pose_, (x, y, w, h))
                    seen = _door_view_colour(
                        lab[this][window], small[this][2][window], lab_other, warped_mask, wedge
                    )
                    if seen is not None:
                        colours.append(seen)
            door_view = float(np.mean(views)) if views else 0.0
            if colours:
                colour = np.mean(colours, axis=0)
        features[k, : len(FEATURES)] = (
            inter / union if union > 0 else 0.0,
            penetration_a,
            penetration_b,
            camera_in_other,
            wall_agreement,
            matches,
            clashes,
            floor_ncc,
            ceiling_ncc,
            overlap,
            min(wa.width, wb.width) / max(wa.width, wb.width),
            door_view,
        )
        features[k, len(FEATURES) :] = colour
        if progress is not None and k % 256 == 0:
            progress(k / max(len(hypotheses), 1))
    return features


def logistic_scores(
    features: np.ndarray, rotation_case: np.ndarray, weights: dict = WEIGHTS
) -> np.ndarray:
    scores = np.zeros(len(features))
    for case, w in weights.items():
        rows = rotation_case == case
        logit = w[0] + features[rows] @ w[1:]
        scores[rows] = 1.0 / (1.0 + np.exp(-logit))
    return scores


class GeometricVerifier:
    """Layout geometry and BEV texture agreement, combined by fixed logistic weights."""

    name = "geometric"
    # The lowest cut with precision >= 0.95 on the held-out synthetic tours (see WEIGHTS).
    default_threshold = 0.9

    def score(self, hypotheses, tour, bevs, progress=None) -> np.ndarray:
        return logistic_scores(
            geometric_features(hypotheses, tour, bevs, progress), hypotheses.rotation_case
        )
