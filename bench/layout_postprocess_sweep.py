"""The layout post-processing's constants, chosen on held-out synthetic homes.

    python bench/layout_postprocess_sweep.py [--model models/layout.onnx] [--config configs/layout.json]
    python bench/layout_postprocess_sweep.py --from-targets 0 0.5 1


Runs the model once over the config's held-out homes (never the benchmark tour), then
decodes its column outputs with every combination of the ``PostProcessing`` settings
below and prints the mean / median 2D IoU of each, best first, beside the defaults.
A ``fit_min_iou`` above 1 never keeps the wall fit (the per-column boundary alone); a
``snap_deg`` of 0 never imposes right angles.

``--from-targets NOISE...``: what the post-processing reaches from perfect network outputs
(the exact per-column targets, with Gaussian boundary noise of NOISE rows of the 128-row
input), with the default settings.
"""

from __future__ import annotations

import argparse
import itertools
import os
import sys
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "2")

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline.layout_model import (  # noqa: E402
    DEFAULT_MODEL,
    DEFAULT_POST_PROCESSING,
    LayoutModel,
    PostProcessing,
    decode_columns,
)
from pipeline.synth.metrics import polygon_iou  # noqa: E402
from pipeline.training import layout_data  # noqa: E402
from pipeline.training.config import load_config

ROOT = Path(__file__).resolve().parents[1]
GRID = {
    "snap_deg": (0.0, 4.0, 8.0, 12.0),
    "corner_threshold": (0.3, 0.5, 0.7),
    "fit_min_iou": (0.8, 0.85, 0.9, 0.93, 1.01),
}


def from_targets(split: dict, noise_rows: float) -> None:
    height = split["images"].shape[1]
    offsets = np.concatenate([[0], np.cumsum(split["polygon_sizes"])])
    rng = np.random.default_rng(0)
    raw, chosen, fitted = [], [], 0
    for k in range(len(split["images"])):
        width = split["floor_v"].shape[1]
        columns = np.zeros((8, width))
        columns[0] = split["floor_v"][k] + rng.normal(0.0, noise_rows / height, width)
        columns[1] = np.log(max(noise_rows, 0.3) / height)
        columns[2] = split["ceiling_v"][k]
        corner = np.clip(split["corner"][k], 1e-6, 1 - 1e-6)
        columns[3] = np.log(corner / (1 - corner))
        columns[4:8] = -10.0
        columns[4 + split["wdo"][k], np.arange(width)] = 10.0
        decoded = decode_columns(columns, float(split["camera_height_m"][k]))
        truth = split["polygon_points"][offsets[k] : offsets[k + 1]]
        raw.append(polygon_iou(decoded.raw_polygon, truth))
        chosen.append(polygon_iou(decoded.polygon, truth))
        fitted += decoded.fitted
    print(
        f"exact targets, boundary noise {noise_rows:g} rows: per-column IoU mean / median "
        f"{np.mean(raw):.3f} / {np.median(raw):.3f}; post-processed {np.mean(chosen):.3f} / "
        f"{np.median(chosen):.3f}; wall fit kept {fitted}/{len(raw)}"
    )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path, default=DEFAULT_MODEL)
    parser.add_argument("--config", type=Path, default=ROOT / "configs" / "layout.json")
    parser.add_argument("--from-targets", type=float, nargs="+", metavar="NOISE")
    args = parser.parse_args()
    data = load_config(args.config)["data"]
    layout_data.build(data, ("val",))
    split = layout_data.load(data, "val")
    if args.from_targets:
        for noise in args.from_targets:
            from_targets(split, noise)
        return 0
    model = LayoutModel.load(args.model)
    images = split["images"].astype(np.float32).transpose(0, 3, 1, 2) / 255.0
    columns = np.concatenate([model.run(images[k : k + 16]) for k in range(0, len(images), 16)])
    offsets = np.concatenate([[0], np.cumsum(split["polygon_sizes"])])
    truths = [split["polygon_points"][offsets[k] : offsets[k + 1]] for k in range(len(images))]
    rows = []
    for values in itertools.product(*GRID.values()):
        settings = PostProcessing(**dict(zip(GRID, values, strict=True)))
        ious = [
            polygon_iou(
                decode_columns(
                    columns[k], float(split["camera_height_m"][k]), None, settings
                ).polygon,
                truths[k],
            )
            for k in range(len(images))
        ]
        rows.append((float(np.mean(ious)), float(np.median(ious)), settings))
    rows.sort(key=lambda row: -row[0])
    print(f"{len(images)} held-out panos; mean / median 2D IoU per setting, best first:")
    for mean, median, settings in rows[:10]:
        print(f"  {mean:.4f} / {median:.4f}  {settings}")
    default = next(row for row in rows if row[2] == DEFAULT_POST_PROCESSING)
    print(f"default {default[0]:.4f} / {default[1]:.4f}  {DEFAULT_POST_PROCESSING}")
    never = [row for row in rows if row[2].fit_min_iou > 1.0]
    print(f"per-column boundary only (no wall fit): {never[0][0]:.4f} / {never[0][1]:.4f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
