"""The layout post-processing's constants, chosen on held-out synthetic homes.

    python bench/layout_postprocess_sweep.py [--model models/layout.onnx] [--config configs/layout.json]

Runs the model once over the config's held-out homes (never the benchmark tour), then
decodes its column outputs with every combination of the ``PostProcessing`` settings
below and prints the mean / median 2D IoU of each, best first, beside the defaults.
A ``fit_min_iou`` above 1 never keeps the wall fit (the per-column boundary alone); a
``snap_deg`` of 0 never imposes right angles.
"""

from __future__ import annotations

import argparse
import itertools
import json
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

ROOT = Path(__file__).resolve().parents[1]
GRID = {
    "snap_deg": (0.0, 4.0, 8.0, 12.0),
    "corner_threshold": (0.3, 0.5, 0.7),
    "fit_min_iou": (0.8, 0.85, 0.9, 0.93, 1.01),
}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path, default=DEFAULT_MODEL)
    parser.add_argument("--config", type=Path, default=ROOT / "configs" / "layout.json")
    args = parser.parse_args()
    data = json.loads(args.config.read_text())["data"]
    layout_data.build(data, ("val",))
    split = layout_data.load(data, "val")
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
