"""Scoring a finished reconstruction against ZInD ground truth: the SALVe paper's metrics.

:func:`evaluate_outputs` reads ``OUT_DIR/floorplan.geojson``, ``OUT_DIR/alignments.json`` and
(optionally) ``OUT_DIR/report.json`` as ``docs/outputs.md`` defines them, and a
ZInD-format ``zind_data.json``. The metrics:

* **Localization %**: the share of the outputs' panos (every one must be in the ground truth)
  that are in component 0.
* **Pose errors** of component 0 after a Sim(2) alignment (rotation, translation, scale) of
  the estimated poses to the ground truth. The alignment is fitted in a RANSAC loop: 1000
  hypotheses, each a closed-form Umeyama fit of the positions of a random 2/3 of the panos
  (seeded); the hypothesis with the lowest total error over *all* panos of component 0 wins,
  where total error = sum of translation errors (m) + sum of rotation errors (rad), i.e. 1 rad
  weighs as much as 1 m. A component of 1 or 2 panos is fitted once with all of its panos (a
  2/3 subset of it would be a single pano, which fixes no rotation or scale); a single pano
  (or panos at one point) gets scale 1 and the rotation that matches its yaw.
  Translation errors are in meters: our world is metric, and ``zind_ground_truth`` has
  already multiplied ZInD coordinates by ``scale_meters_per_coordinate``.
* **Floorplan IoU** of component 0's ``floor`` polygons, moved by the fitted Sim(2), against
  the union of the ground-truth ``layout_complete`` polygons of the outputs' panos, each placed
  at its GT pose. ``iou`` is on a 10 cm raster: a cell counts as covered when its *centre* is
  inside the geometry (shapely ``contains_xy`` on a common grid). That is unbiased, where
  ``cv2.fillPoly`` also fills every cell an edge touches (about +5% area on a 7 x 3 m room at
  10 cm). ``iou_exact`` is the polygon IoU computed by shapely, for comparison.
* **Verifier** precision / recall / F1 / mean accuracy (mean of the accuracies on GT positives
  and GT negatives) of the alignment hypotheses: ground-truth labels from
  :func:`pipeline.verifiers.oracle.oracle_labels` with the GT relative pose ``between(wTa, wTb)`` and
  pano a's GT camera height; predicted positive = ``score >= threshold``, the threshold coming
  from ``report.json`` (key ``threshold``, 0.93 when absent). Overall and per W/D/O type.

Metrics that are undefined (no pano localized, no predicted positive, ...) are ``None``.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import shapely
from shapely import affinity
from shapely.geometry import Polygon, shape
from shapely.geometry.base import BaseGeometry

from pipeline import conventions as cv
from pipeline.data import GroundTruth, TourError
from pipeline.geometry import union, valid_polygonal
from pipeline.tour import read_zind, zind_ground_truth
from pipeline.verifiers.oracle import oracle_labels

DEFAULT_THRESHOLD = 0.93
RANSAC_HYPOTHESES = 1000
RANSAC_SUBSET_FRACTION = 2.0 / 3.0
IOU_RESOLUTION_M = 0.10


class EvaluationError(TourError):
    """Outputs or ground truth that cannot be scored; the message names the file and pano."""


# ---------------------------------------------------------------- results


@dataclass(frozen=True)
class Sim2:
    """p_gt = scale * R(rotation) * p_est + translation; yaw_gt = yaw_est + rotation."""

    scale: float
    rotation: float  # radians
    translation: tuple[float, float]

    def apply_points(self, points: np.ndarray) -> np.ndarray:
        c, s = math.cos(self.rotation), math.sin(self.rotation)
        linear = self.scale * np.array([[c, -s], [s, c]])
        return np.asarray(points, dtype=np.float64) @ linear.T + np.asarray(self.translation)

    def apply_geometry(self, geometry: BaseGeometry) -> BaseGeometry:
        c, s = self.scale * math.cos(self.rotation), self.scale * math.sin(self.rotation)
        tx, ty = self.translation
        return affinity.affine_transform(geometry, [c, -s, s, c, tx, ty])


@dataclass(frozen=True)
class PanoError:
    pano_id: str
    rotation_error_deg: float
    translation_error_m: float


@dataclass
class PoseMetrics:
    panos: int  # the outputs' panos (all in the ground truth)
    localized: int  # panos in component 0
    localized_percent: float
    component_sizes: list[int]
    rotation_error_deg_mean: float | None
    rotation_error_deg_median: float | None
    translation_error_m_mean: float | None
    translation_error_m_median: float | None
    per_pano: list[PanoError]
    alignment: Sim2 | None  # estimated -> GT world; None when nothing is localized
    ransac_hypotheses: int  # 0 when fitted once with all panos


@dataclass
class FloorplanMetrics:
    iou: float  # on the raster; 0 when component 0 has no floor
    iou_exact: float
    resolution_m: float
    estimated_area_m2: float  # after the Sim(2), i.e. in GT meters
    ground_truth_area_m2: float


@dataclass
class ClassificationMetrics:
    hypotheses: int
    positives: int  # right according to the oracle
    negatives: int
    predicted_positives: int  # score >= threshold
    true_positives: int
    false_positives: int
    false_negatives: int
    true_negatives: int
    accepted: int  # used by the pose graph
    accepted_right: int
    precision: float | None
    recall: float | None
    f1: float | None
    mean_accuracy: float | None


@dataclass
class VerifierMetrics:
    threshold: float
    threshold_source: str  # "report.json" | "default" | "argument"
    overall: ClassificationMetrics
    by_type: dict[str, ClassificationMetrics]


@dataclass
class EvaluationReport:
    out_dir: str
    ground_truth: str
    poses: PoseMetrics
    floorplan: FloorplanMetrics
    verifier: VerifierMetrics
    warnings: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-ready values (for ``panoplan evaluate --json``)."""
        return _json_ready(asdict(self))


def _json_ready(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _json_ready(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_ready(v) for v in value]
    if isinstance(value, float | np.floating):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    return value


# ---------------------------------------------------------------- reading outputs


@dataclass
class EstimatedPano:
    pano_id: str
    wTi: np.ndarray | None  # (x, y, yaw rad) in its component's frame; None if not localized
    component: int | None


@dataclass
class Alignments:
    pano_a: list[str]
    pano_b: list[str]
    wdo_type: np.ndarray  # (M,) str
    aTb: np.ndarray  # (M, 3)
    score: np.ndarray  # (M,)
    accepted: np.ndarray  # (M,) bool


def _read_json(path: Path) -> Any:
    if not path.is_file():
        raise EvaluationError(
            f"{path}: missing; evaluate needs a finished reconstruction's outputs"
        )
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as error:
        raise EvaluationError(f"{path}: not valid JSON ({error})") from None


def read_floorplan(path: Path) -> tuple[list[EstimatedPano], dict[int, BaseGeometry]]:
    """Pano features and the floor geometry of each component from a floorplan.geojson."""
    data = _read_json(path)
    if not isinstance(data, dict) or not isinstance(data.get("features"), list):
        raise EvaluationError(f"{path}: not a GeoJSON FeatureCollection (no 'features' list)")
    panos: dict[str, EstimatedPano] = {}
    floors: dict[int, list[BaseGeometry]] = {}
    for index, feature in enumerate(data["features"]):
        props = (feature or {}).get("properties") or {}
        kind = props.get("kind")
        geometry = feature.get("geometry")
        if kind == "pano":
            pano_id = props.get("pano_id")
            if not isinstance(pano_id, str):
                raise EvaluationError(f"{path}: feature {index} (pano) has no pano_id")
            if pano_id in panos:
                raise EvaluationError(f"{path}: pano {pano_id} appears twice")
            component = props.get("component")
            wTi = None
            if geometry is not None and component is not None:
                try:
                    x, y = geometry["coordinates"][:2]
                    wTi = cv.pose(float(x), float(y), math.radians(float(props["yaw_deg"])))
                except (KeyError, TypeError, ValueError):
                    raise EvaluationError(
                        f"{path}: pano {pano_id}: needs Point coordinates and a numeric yaw_deg"
                    ) from None
            panos[pano_id] = EstimatedPano(
                pano_id, wTi, int(component) if wTi is not None else None
            )
        elif kind == "floor" and geometry is not None:
            try:
                floors.setdefault(int(props["component"]), []).append(
                    valid_polygonal(shape(geometry))
                )
            except (KeyError, TypeError, ValueError, AttributeError) as error:
                raise EvaluationError(f"{path}: feature {index} (floor): {error}") from None
    return list(panos.values()), {c: union(g) for c, g in floors.items()}


def read_alignments(path: Path) -> Alignments:
    data = _read_json(path)
    if not isinstance(data, list):
        raise EvaluationError(f"{path}: expected a list of alignment hypotheses")
    pano_a, pano_b, types, poses, scores, accepted = [], [], [], [], [], []
    for index, item in enumerate(data):
        try:
            pose = item["relative_pose"]
            poses.append((float(pose["x"]), float(pose["y"]), math.radians(float(pose["yaw_deg"]))))
            pano_a.append(str(item["pano_a"]))
            pano_b.append(str(item["pano_b"]))
            types.append(str(item["wdo_type"]))
            scores.append(float(item["score"]))
            accepted.append(bool(item.get("accepted", False)))
        except (KeyError, TypeError, ValueError) as error:
            raise EvaluationError(f"{path}: hypothesis {index} is malformed ({error!r})") from None
        if types[-1] not in cv.WDO_TYPES:
            raise EvaluationError(
                f"{path}: hypothesis {index}: wdo_type '{types[-1]}' is not one of "
                f"{', '.join(cv.WDO_TYPES)}"
            )
    return Alignments(
        pano_a,
        pano_b,
        np.asarray(types, dtype=str),
        np.asarray(poses, dtype=np.float64).reshape(-1, 3),
        np.asarray(scores, dtype=np.float64),
        np.asarray(accepted, dtype=bool),
    )


def read_threshold(out_dir: Path) -> tuple[float, str]:
    path = out_dir / "report.json"
    if not path.is_file():
        return DEFAULT_THRESHOLD, "default"
    report = _read_json(path)
    value = report.get("threshold") if isinstance(report, dict) else None
    if value is None:
        return DEFAULT_THRESHOLD, "default"
    return float(value), "report.json"


# ---------------------------------------------------------------- Sim(2) fitting


def fit_sim2(
    est_xy: np.ndarray, gt_xy: np.ndarray, est_yaw: np.ndarray, gt_yaw: np.ndarray, weights=None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Closed-form (Umeyama) Sim(2) fits, one per row of ``weights`` (H, N) of 0/1.

    Returns scale (H,), rotation (H,) in radians and translation (H, 2) such that
    gt ~ scale * R(rotation) @ est + translation. Degenerate rows (the weighted estimated
    positions coincide, e.g. one pano) get scale 1 and the circular mean of the yaw offsets.
    """
    est_xy, gt_xy = np.asarray(est_xy, np.float64), np.asarray(gt_xy, np.float64)
    n = len(est_xy)
    w = np.ones((1, n)) if weights is None else np.asarray(weights, dtype=np.float64)
    total = w.sum(axis=1)
    mu_est = (w @ est_xy) / total[:, None]
    mu_gt = (w @ gt_xy) / total[:, None]
    src = est_xy[None] - mu_est[:, None]  # (H, N, 2)
    dst = gt_xy[None] - mu_gt[:, None]
    dot = np.sum(w * np.sum(src * dst, axis=2), axis=1)
    cross = np.sum(w * (src[..., 0] * dst[..., 1] - src[..., 1] * dst[..., 0]), axis=1)
    variance = np.sum(w * np.sum(src * src, axis=2), axis=1)
    # In 2D the optimal rotation is the angle of sum(src conj * dst): never a reflection.
    rotation = np.arctan2(cross, dot)
    degenerate = variance <= 1e-12 * np.maximum(total, 1.0)
    scale = np.where(degenerate, 1.0, np.hypot(dot, cross) / np.where(degenerate, 1.0, variance))
    offset = cv.wrap_angle(np.asarray(gt_yaw) - np.asarray(est_yaw))
    yaw_rotation = np.arctan2(w @ np.sin(offset), w @ np.cos(offset))
    rotation = np.where(degenerate, yaw_rotation, rotation)
    c, s = np.cos(rotation), np.sin(rotation)
    rotated_mu = np.stack(
        [c * mu_est[:, 0] - s * mu_est[:, 1], s * mu_est[:, 0] + c * mu_est[:, 1]], 1
    )
    translation = mu_gt - scale[:, None] * rotated_mu
    return scale, rotation, translation


def _errors(
    scale: np.ndarray,
    rotation: np.ndarray,
    translation: np.ndarray,
    est: np.ndarray,
    gt: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Rotation (rad) and translation (m) errors (H, N) of every pano under every fit."""
    c, s = np.cos(rotation)[:, None], np.sin(rotation)[:, None]
    x = scale[:, None] * (c * est[None, :, 0] - s * est[None, :, 1]) + translation[:, :1]
    y = scale[:, None] * (s * est[None, :, 0] + c * est[None, :, 1]) + translation[:, 1:]
    translation_error = np.hypot(x - gt[None, :, 0], y - gt[None, :, 1])
    rotation_error = np.abs(cv.wrap_angle(gt[None, :, 2] - est[None, :, 2] - rotation[:, None]))
    return rotation_error, translation_error


def ransac_sim2(
    est: np.ndarray, gt: np.ndarray, seed: int = 0, hypotheses: int = RANSAC_HYPOTHESES
) -> tuple[Sim2, np.ndarray, np.ndarray, int]:
    """Sim(2) from estimated to GT poses (N, 3), robust to a minority of badly placed panos.

    Returns the fit, each pano's rotation error (deg) and translation error (m) under it, and
    the number of RANSAC hypotheses tried (0: fitted once with all panos).
    """
    est, gt = np.asarray(est, np.float64), np.asarray(gt, np.float64)
    n = len(est)
    subset = round(n * RANSAC_SUBSET_FRACTION)
    if n <= 2 or subset < 2:
        weights = np.ones((1, n))
        hypotheses = 0
    else:
        rng = np.random.default_rng(seed)
        # A random subset per row: the `subset` smallest of N uniform draws.
        order = np.argsort(rng.random((hypotheses, n)), axis=1)[:, :subset]
        weights = np.zeros((hypotheses, n))
        np.put_along_axis(weights, order, 1.0, axis=1)
    scale, rotation, translation = fit_sim2(est[:, :2], gt[:, :2], est[:, 2], gt[:, 2], weights)
    rotation_error, translation_error = _errors(scale, rotation, translation, est, gt)
    best = int(np.argmin(rotation_error.sum(axis=1) + translation_error.sum(axis=1)))
    fit = Sim2(float(scale[best]), float(rotation[best]), tuple(map(float, translation[best])))
    return fit, np.rad2deg(rotation_error[best]), translation_error[best], hypotheses


# ---------------------------------------------------------------- floorplan IoU


def raster_iou(a: BaseGeometry, b: BaseGeometry, resolution: float = IOU_RESOLUTION_M) -> float:
    """IoU of two areas on a common grid; a cell is covered when its centre is inside."""
    if a.is_empty and b.is_empty:
        return 0.0
    minx, miny, maxx, maxy = shapely.total_bounds([a, b])
    # Grid lines on multiples of the resolution, so axis-aligned walls at round coordinates
    # fall between cell centres and raster areas equal the exact ones.
    x0, y0 = math.floor(minx / resolution) * resolution, math.floor(miny / resolution) * resolution
    cols = max(1, math.ceil((maxx - x0) / resolution))
    rows = max(1, math.ceil((maxy - y0) / resolution))
    xs = x0 + (np.arange(cols) + 0.5) * resolution
    ys = y0 + (np.arange(rows) + 0.5) * resolution
    gx, gy = np.meshgrid(xs, ys)
    in_a = shapely.contains_xy(a, gx, gy) if not a.is_empty else np.zeros(gx.shape, bool)
    in_b = shapely.contains_xy(b, gx, gy) if not b.is_empty else np.zeros(gx.shape, bool)
    either = np.count_nonzero(in_a | in_b)
    return float(np.count_nonzero(in_a & in_b) / either) if either else 0.0


def exact_iou(a: BaseGeometry, b: BaseGeometry) -> float:
    union_area = shapely.union(a, b).area
    return float(shapely.intersection(a, b).area / union_area) if union_area > 0 else 0.0


def ground_truth_floor(gt: GroundTruth, pano_ids: list[str]) -> BaseGeometry:
    # made valid first: a self-touching ZInD polygon would break the union
    rooms = [valid_polygonal(Polygon(gt.complete_rooms[p])) for p in pano_ids]
    return union(rooms)


# ---------------------------------------------------------------- verifier metrics


def classification_metrics(
    labels: np.ndarray, predicted: np.ndarray, accepted: np.ndarray
) -> ClassificationMetrics:
    labels, predicted, accepted = (np.asarray(v, dtype=bool) for v in (labels, predicted, accepted))
    tp = int(np.count_nonzero(labels & predicted))
    fp = int(np.count_nonzero(~labels & predicted))
    fn = int(np.count_nonzero(labels & ~predicted))
    tn = int(np.count_nonzero(~labels & ~predicted))
    precision = tp / (tp + fp) if tp + fp else None
    recall = tp / (tp + fn) if tp + fn else None
    # 2TP / (2TP + FP + FN) equals 2PR / (P + R) and stays defined (0) with no predicted positive.
    f1 = 2 * tp / (2 * tp + fp + fn) if tp + fp + fn else None
    true_negative_rate = tn / (tn + fp) if tn + fp else None
    # Mean of the per-class accuracies; with one class only, that class's accuracy.
    rates = [r for r in (recall, true_negative_rate) if r is not None]
    return ClassificationMetrics(
        hypotheses=int(labels.size),
        positives=tp + fn,
        negatives=tn + fp,
        predicted_positives=tp + fp,
        true_positives=tp,
        false_positives=fp,
        false_negatives=fn,
        true_negatives=tn,
        accepted=int(np.count_nonzero(accepted)),
        accepted_right=int(np.count_nonzero(accepted & labels)),
        precision=precision,
        recall=recall,
        f1=f1,
        mean_accuracy=float(np.mean(rates)) if rates else None,
    )


def verifier_metrics(
    alignments: Alignments, gt: GroundTruth, threshold: float, threshold_source: str
) -> VerifierMetrics:
    if len(alignments.score):
        wTa = np.stack([gt.wTi[p] for p in alignments.pano_a])
        wTb = np.stack([gt.wTi[p] for p in alignments.pano_b])
        heights = np.array([gt.camera_height_m[p] for p in alignments.pano_a])
        labels = oracle_labels(alignments.aTb, cv.between(wTa, wTb), alignments.wdo_type, heights)
    else:
        labels = np.zeros(0, dtype=bool)
    predicted = alignments.score >= threshold
    by_type = {}
    for kind in cv.WDO_TYPES:
        mask = alignments.wdo_type == kind
        by_type[kind] = classification_metrics(
            labels[mask], predicted[mask], alignments.accepted[mask]
        )
    return VerifierMetrics(
        threshold=threshold,
        threshold_source=threshold_source,
        overall=classification_metrics(labels, predicted, alignments.accepted),
        by_type=by_type,
    )


# ---------------------------------------------------------------- the whole evaluation


def _median(values: np.ndarray) -> float | None:
    return float(np.median(values)) if len(values) else None


def _mean(values: np.ndarray) -> float | None:
    return float(np.mean(values)) if len(values) else None


def evaluate_outputs(
    out_dir: Path, gt_path: Path, seed: int = 0, threshold: float | None = None
) -> EvaluationReport:
    """Score ``out_dir`` (a reconstruction's outputs) against the ZInD json at ``gt_path``.

    ``threshold`` overrides the verifier threshold of ``report.json``.
    """
    out_dir, gt_path = Path(out_dir), Path(gt_path)
    geojson_path = out_dir / "floorplan.geojson"
    alignments_path = out_dir / "alignments.json"
    panos, floors = read_floorplan(geojson_path)
    alignments = read_alignments(alignments_path)
    if threshold is None:
        threshold, threshold_source = read_threshold(out_dir)
    else:
        threshold_source = "argument"

    pano_ids = [p.pano_id for p in panos]
    if not gt_path.is_file():
        raise EvaluationError(f"{gt_path}: missing; --gt needs a ZInD zind_data.json")
    gt = zind_ground_truth(
        read_zind(gt_path), gt_path, set(pano_ids) | set(alignments.pano_a) | set(alignments.pano_b)
    )
    for source, names in (
        (geojson_path, pano_ids),
        (alignments_path, alignments.pano_a + alignments.pano_b),
    ):
        missing = sorted(set(names) - set(gt.wTi))
        if missing:
            raise EvaluationError(
                f"{source}: pano(s) {', '.join(missing)} not in the ground truth {gt_path}"
            )
    warnings = []
    if not panos:
        warnings.append(f"{geojson_path}: no pano features")

    # Component 0 is the largest by contract; its panos are the localized ones.
    sizes: dict[int, int] = {}
    for p in panos:
        if p.component is not None:
            sizes[p.component] = sizes.get(p.component, 0) + 1
    localized = [p for p in panos if p.component == 0]
    if sizes and sizes.get(0, 0) < max(sizes.values()):
        warnings.append("component 0 is not the largest component, as outputs.md requires")

    if localized:
        est = np.stack([p.wTi for p in localized])
        truth = np.stack([gt.wTi[p.pano_id] for p in localized])
        alignment, rotation_error, translation_error, tried = ransac_sim2(est, truth, seed=seed)
    else:
        alignment, tried = None, 0
        rotation_error = translation_error = np.zeros(0)
    poses = PoseMetrics(
        panos=len(panos),
        localized=len(localized),
        localized_percent=100.0 * len(localized) / len(panos) if panos else 0.0,
        component_sizes=[sizes[c] for c in sorted(sizes)],
        rotation_error_deg_mean=_mean(rotation_error),
        rotation_error_deg_median=_median(rotation_error),
        translation_error_m_mean=_mean(translation_error),
        translation_error_m_median=_median(translation_error),
        per_pano=[
            PanoError(p.pano_id, float(r), float(t))
            for p, r, t in zip(localized, rotation_error, translation_error, strict=True)
        ],
        alignment=alignment,
        ransac_hypotheses=tried,
    )

    truth_floor = ground_truth_floor(gt, pano_ids) if pano_ids else Polygon()
    estimated_floor = floors.get(0, Polygon())
    if alignment is None or estimated_floor.is_empty:
        estimated_floor = Polygon()
        if 0 in floors and alignment is None:
            warnings.append("component 0 has a floor but no localized pano; IoU counted as 0")
    else:
        estimated_floor = alignment.apply_geometry(estimated_floor)
    floorplan = FloorplanMetrics(
        iou=raster_iou(estimated_floor, truth_floor),
        iou_exact=exact_iou(estimated_floor, truth_floor),
        resolution_m=IOU_RESOLUTION_M,
        estimated_area_m2=float(estimated_floor.area),
        ground_truth_area_m2=float(truth_floor.area),
    )

    return EvaluationReport(
        out_dir=str(out_dir),
        ground_truth=str(gt_path),
        poses=poses,
        floorplan=floorplan,
        verifier=verifier_metrics(alignments, gt, threshold, threshold_source),
        warnings=warnings,
    )


# ---------------------------------------------------------------- terminal table


def _fmt(value: float | None, digits: int = 3) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def format_report(report: EvaluationReport) -> str:
    """A readable summary table for the terminal."""
    p, f, v = report.poses, report.floorplan, report.verifier
    lines = [
        f"outputs      {report.out_dir}",
        f"ground truth {report.ground_truth}",
        "",
        f"{'metric':<28}{'mean':>10}{'median':>10}",
        f"{'localized':<28}{f'{p.localized}/{p.panos}':>10}{f'{p.localized_percent:.1f}%':>10}",
        f"{'rotation error (deg)':<28}{_fmt(p.rotation_error_deg_mean):>10}"
        f"{_fmt(p.rotation_error_deg_median):>10}",
        f"{'translation error (m)':<28}{_fmt(p.translation_error_m_mean):>10}"
        f"{_fmt(p.translation_error_m_median):>10}",
        f"{'floorplan IoU (10 cm raster)':<28}{_fmt(f.iou):>10}",
        f"{'floorplan IoU (exact)':<28}{_fmt(f.iou_exact):>10}",
        f"components: {p.component_sizes}",
    ]
    if p.alignment is not None:
        a = p.alignment
        lines.append(
            f"Sim(2) to GT: scale {a.scale:.4f}, rotation {math.degrees(a.rotation):.2f} deg, "
            f"translation ({a.translation[0]:.2f}, {a.translation[1]:.2f}) m, "
            f"{p.ransac_hypotheses or 'no'} RANSAC hypotheses"
        )
    lines += [
        "",
        f"verifier at threshold {v.threshold:g} ({v.threshold_source})",
        f"{'type':<10}{'hyp':>7}{'right':>7}{'pred+':>7}{'TP':>6}{'FP':>6}{'FN':>6}"
        f"{'prec':>7}{'recall':>7}{'F1':>7}{'m.acc':>7}{'acc':>6}{'acc+':>6}",
    ]
    for name, m in [("all", v.overall), *v.by_type.items()]:
        lines.append(
            f"{name:<10}{m.hypotheses:>7}{m.positives:>7}{m.predicted_positives:>7}"
            f"{m.true_positives:>6}{m.false_positives:>6}{m.false_negatives:>6}"
            f"{_fmt(m.precision, 2):>7}{_fmt(m.recall, 2):>7}{_fmt(m.f1, 2):>7}"
            f"{_fmt(m.mean_accuracy, 2):>7}{m.accepted:>6}{m.accepted_right:>6}"
        )
    lines.append(
        "right: oracle says right; pred+: score >= threshold; m.acc: mean of the accuracies on"
        " right and wrong; acc: accepted by the pose graph; acc+: accepted and right"
    )
    lines += [f"warning: {w}" for w in report.warnings]
    return "\n".join(lines)
