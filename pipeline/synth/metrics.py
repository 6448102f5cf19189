"""Per-pano layout metrics used to calibrate the layout-noise model: 2D IoU and W/D/O F1."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from shapely.geometry import Polygon

from pipeline.data import RoomLayout
from pipeline.synth import project


def polygon_iou(a: np.ndarray, b: np.ndarray) -> float:
    pa, pb = Polygon(a).buffer(0), Polygon(b).buffer(0)
    union = pa.union(pb).area
    return float(pa.intersection(pb).area / union) if union > 0 else 0.0


def extent_iou(a: tuple[float, float], b: tuple[float, float]) -> float:
    """1D IoU of two column extents [u_start, u_end] on the circle (u_end < u_start wraps)."""
    sa, la = a[0], (a[1] - a[0]) % 1.0
    sb, lb = b[0], (b[1] - b[0]) % 1.0
    inter = 0.0
    for shift in (-1.0, 0.0, 1.0):
        s = sb + shift
        inter = max(inter, min(sa + la, s + lb) - max(sa, s))
    inter = max(inter, 0.0)
    union = la + lb - inter
    return inter / union if union > 0 else 0.0


def layout_extents(layout: RoomLayout) -> dict[str, list[tuple[float, float]]]:
    out: dict[str, list[tuple[float, float]]] = {"door": [], "window": [], "opening": []}
    for w in layout.wdos:
        out[w.kind].append(project.wdo_extent(w.start, w.end))
    return out


@dataclass
class Counts:
    tp: int = 0
    fp: int = 0
    fn: int = 0

    @property
    def f1(self) -> float:
        denominator = 2 * self.tp + self.fp + self.fn
        return 2 * self.tp / denominator if denominator else float("nan")


@dataclass
class WdoScore:
    by_kind: dict[str, Counts] = field(
        default_factory=lambda: {k: Counts() for k in ("door", "window", "opening")}
    )

    def add(self, predicted: dict, truth: dict, threshold: float = 0.7) -> None:
        """Greedy one-to-one matching by IoU, per type; a match needs IoU >= threshold."""
        for kind, counts in self.by_kind.items():
            pred, gt = list(predicted.get(kind, [])), list(truth.get(kind, []))
            pairs = sorted(
                ((extent_iou(p, g), i, j) for i, p in enumerate(pred) for j, g in enumerate(gt)),
                reverse=True,
            )
            used_p, used_g, tp = set(), set(), 0
            for iou, i, j in pairs:
                if iou < threshold:
                    break
                if i in used_p or j in used_g:
                    continue
                used_p.add(i)
                used_g.add(j)
                tp += 1
            counts.tp += tp
            counts.fp += len(pred) - tp
            counts.fn += len(gt) - tp
