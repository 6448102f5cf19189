"""Does the ceiling boundary mend the floor boundary? The layout model's floor distances
blended with those its ceiling boundary implies, per column.

    python bench/layout_ceiling_fusion.py [--model models/layout.onnx] [--config configs/layout.json]

The shipped post-processing reads the room from the floor boundary alone and the ceiling
boundary only for the ceiling height. Here each column's floor distance d_f is blended
with the ceiling's, d_c = (H - h) / tan(elevation) (H the room's ceiling height as
``decode_columns`` estimates it, h the camera height), in log distance: a fixed weight on
the ceiling, a weight growing with the floor boundary's own uncertainty, or the ceiling's
distance only where it is farther (or nearer) than the floor's by a margin. Held-out
synthetic homes (as rendered and with the photographs' clutter) choose; the benchmark
tour's real panoramas are measured beside them when present.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "2")

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pipeline import conventions as cv  # noqa: E402
from pipeline.layout import boundary_confidence, room_layout_from_horizon_net_document  # noqa: E402
from pipeline.layout_model import (  # noqa: E402
    DEFAULT_MODEL,
    HN_HEIGHT,
    LayoutModel,
    _ceiling_height,
    decode_columns,
    horizon_net_document,
)
from pipeline.synth.metrics import polygon_iou  # noqa: E402
from pipeline.tour import list_panos, load_tour, read_image  # noqa: E402
from pipeline.training import clutter, layout_data  # noqa: E402
from pipeline.training.config import load_config  # noqa: E402

BENCHMARK = ROOT / ".." / "shared" / "benchmark" / "zind_sample" / "000"
VARIANTS = (
    [("none", 0.0)]
    + [("weight", w) for w in (0.25, 0.5, 0.75, 1.0)]
    + [("uncertainty", s) for s in (2.0, 4.0, 8.0)]
    + [(kind, m) for kind in ("farther", "nearer") for m in (0.1, 0.3)]
)


def blended(columns: np.ndarray, camera_height_m: float, kind: str, value: float) -> np.ndarray:
    """The column outputs with the floor boundary row replaced by the blend."""
    columns = columns.copy()
    h = camera_height_m
    floor_v = np.clip(columns[0].astype(np.float64), 0.5 + 1e-3, 1.0)
    ceiling_v = np.clip(columns[2].astype(np.float64), 0.0, 0.5 - 1e-3)
    uncertainty_px = np.sqrt(2.0) * np.exp(columns[1].astype(np.float64)) * HN_HEIGHT
    log_floor = np.log(h / np.tan(np.maximum(-cv.row_to_elevation(floor_v), np.deg2rad(0.5))))
    confidence = boundary_confidence(np.exp(log_floor), h, uncertainty_px * np.pi / HN_HEIGHT)
    height = _ceiling_height(floor_v, ceiling_v, h, confidence)
    elevation = np.maximum(cv.row_to_elevation(ceiling_v), np.deg2rad(0.5))
    log_ceiling = np.log((height - h) / np.tan(elevation))
    weight = {
        "none": lambda: 0.0,
        "weight": lambda: value,
        "uncertainty": lambda: uncertainty_px**2 / (uncertainty_px**2 + value**2),
        "farther": lambda: (log_ceiling > log_floor + value).astype(float),
        "nearer": lambda: (log_ceiling < log_floor - value).astype(float),
    }[kind]()
    distance = np.exp((1 - weight) * log_floor + weight * log_ceiling)
    columns[0] = cv.elevation_to_row(-np.arctan(h / distance))
    return columns


def ious(columns, heights, truths, spreads, kind: str, value: float) -> np.ndarray:
    out = []
    for k, (output, height) in enumerate(zip(columns, heights, strict=True)):
        decoded = decode_columns(blended(output, height, kind, value), height, spreads[k])
        document = horizon_net_document(decoded, height)
        layout = room_layout_from_horizon_net_document(document, Path(str(k)), str(k), height, 2.5)
        out.append(polygon_iou(layout.polygon, np.asarray(truths[k], np.float64)))
    return np.array(out)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path, default=DEFAULT_MODEL)
    parser.add_argument("--config", type=Path, default=ROOT / "configs" / "layout.json")
    args = parser.parse_args()
    model = LayoutModel.load(args.model)
    data = load_config(args.config)["data"]
    layout_data.build(data, ("val",))
    split = layout_data.load(data, "val")
    offsets = np.concatenate([[0], np.cumsum(split["polygon_sizes"])])
    truths = [split["polygon_points"][offsets[k] : offsets[k + 1]] for k in range(len(offsets) - 1)]
    heights = [float(h) for h in split["camera_height_m"]]

    def run(images: np.ndarray) -> np.ndarray:
        x = images.astype(np.float32).transpose(0, 3, 1, 2) / 255.0
        return np.concatenate(
            [model.run(np.ascontiguousarray(x[k : k + 8])) for k in range(0, len(x), 8)]
        )

    sets = {
        "held-out": (run(split["images"]), heights, truths, [None] * len(truths)),
        "held-out cluttered": (
            run(clutter.cluttered_split(split, clutter.HELDOUT_SEED)), heights, truths,
            [None] * len(truths),
        ),
    }  # fmt: skip
    if (BENCHMARK / "zind_data.json").is_file():
        gt = load_tour(BENCHMARK, layouts="gt")
        panos = list_panos(BENCHMARK)
        prepared = [model.prepare(read_image(pano)) for pano in panos]
        columns = np.concatenate(
            [
                model.run(np.stack([x for x, _ in prepared[k : k + 8]]))
                for k in range(0, len(prepared), 8)
            ]
        )
        sets["benchmark tour (measured only)"] = (
            columns, [gt.camera_height_m] * len(panos),
            [gt.layouts[p.pano_id].polygon for p in panos], [s for _, s in prepared],
        )  # fmt: skip
    print("2D IoU mean / median per blend: " + "; ".join(sets))
    for kind, value in VARIANTS:
        figures = [ious(*values, kind, value) for values in sets.values()]
        print(
            f"{kind:>12} {value:4.2f}  "
            + "  ".join(f"{np.mean(f):.3f} / {np.median(f):.3f}" for f in figures),
            flush=True,
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
