"""What breaks the layout model: held-out synthetic renders with one kind of photographs'
clutter at a time, and the benchmark tour's panoramas with one surface painted flat.

    python bench/layout_probes.py [--model models/layout.onnx] [--config configs/layout.json]

* Held-out synthetic homes (the config's ``val`` split; one view): 2D IoU mean / median as
  rendered, then with each part of ``pipeline.training.clutter`` alone (a fixed seed per
  pano), with another pano's ceiling pixels pasted over the pano's, with the nadir blacked
  out below fixed rows, and with all the clutter at once.
* Benchmark tour (measurement only, nothing is chosen by it): 2D IoU against ZInD's
  ``layout_raw`` as photographed, then with the floor, the ceiling, the walls or all three
  painted in one flat colour each (their median), the regions cut out by the true layout.
  How much each surface's real appearance costs, as the model reads it; an upper bound, as
  the flat paint also draws the true boundary as a colour edge.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "2")

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline import conventions as cv  # noqa: E402
from pipeline.layout import room_layout_from_horizon_net_document  # noqa: E402
from pipeline.layout_model import (  # noqa: E402
    DEFAULT_MODEL,
    LayoutModel,
    decode_columns,
    horizon_net_document,
)
from pipeline.synth import metrics, project  # noqa: E402
from pipeline.tour import list_panos, load_tour, read_image  # noqa: E402
from pipeline.training import clutter, layout_data  # noqa: E402
from pipeline.training.config import load_config  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
BENCHMARK = ROOT / ".." / "shared" / "benchmark" / "zind_sample" / "000"
ONE_VIEW = ((False, 0),)


def polygon_iou_of(
    model: LayoutModel, image: np.ndarray, height: float, truth: np.ndarray
) -> float:
    """One model input (H, W, 3 float in [0, 1]) -> 2D IoU of its room against ``truth``."""
    x = np.ascontiguousarray(image.transpose(2, 0, 1), dtype=np.float32)[None]
    decoded = decode_columns(model.run(x, ONE_VIEW)[0], height, float(image.mean(axis=2).std()))
    document = horizon_net_document(decoded, height)
    layout = room_layout_from_horizon_net_document(document, Path("probe"), "probe", height, 2.5)
    return metrics.polygon_iou(layout.polygon, truth)


def synthetic_probes(model: LayoutModel, config: Path) -> None:
    data = load_config(config)["data"]
    layout_data.build(data, ("val",))
    split = layout_data.load(data, "val")
    offsets = np.concatenate([[0], np.cumsum(split["polygon_sizes"])])
    h, w = split["images"].shape[1:3]

    def nadir_below(start: float) -> Callable:
        def paint(image, *_):
            image[int(h * start) :] = 0.07

        return paint

    def paste_ceiling(image: np.ndarray, other: int) -> None:
        """Another pano's ceiling pixels over this one: a ceiling line that belies the floor."""
        mask = split["labels"][other] == clutter.CEILING_CODE
        image[mask] = split["images"][other][mask].astype(np.float32) / 255.0

    def all_clutter(image, labels, floor_v, corner, rng) -> None:
        image[:] = clutter.add_clutter(image, labels, floor_v, corner, rng)

    def one(part: Callable) -> Callable:
        return lambda image, labels, floor_v, corner, rng: part(image, rng)

    probes: dict[str, Callable] = {
        "as rendered": lambda *_: None,
        "walls lit plane by plane": lambda image, labels, floor_v, corner, rng: (
            clutter._wall_planes(image, labels, corner, rng)
        ),
        "carpet grain (20 %)": lambda image, labels, floor_v, corner, rng: clutter._grain(
            image, np.isin(labels, clutter.FLOOR_CODES), 0.2, rng
        ),
        "ceiling grain (8 %)": lambda image, labels, floor_v, corner, rng: clutter._grain(
            image, labels == clutter.CEILING_CODE, 0.08, rng
        ),
        "lamps and fans": one(clutter._fixtures),
        "furniture at the walls": lambda image, labels, floor_v, corner, rng: clutter._furniture(
            image, floor_v, rng
        ),
        "nadir patch (random)": one(clutter._nadir),
        "ceiling pixels of another pano": lambda image, labels, floor_v, corner, rng: paste_ceiling(
            image, int(rng.integers(len(split["images"])))
        ),
        **{f"nadir black below row {s:.2f}": nadir_below(s) for s in (0.95, 0.93, 0.92, 0.91)},
        "all the clutter (add_clutter)": all_clutter,
    }
    print(f"held-out synthetic, {len(split['images'])} panos, one view: 2D IoU mean / median")
    for name, probe in probes.items():
        ious = []
        for k in range(len(split["images"])):
            image = split["images"][k].astype(np.float32) / 255.0
            probe(image, split["labels"][k], split["floor_v"][k], split["corner"][k],
                  np.random.default_rng([clutter.HELDOUT_SEED, k]))  # fmt: skip
            truth = split["polygon_points"][offsets[k] : offsets[k + 1]].astype(np.float64)
            ious.append(
                polygon_iou_of(
                    model, np.clip(image, 0, 1), float(split["camera_height_m"][k]), truth
                )
            )
        print(f"  {name:<32} {np.mean(ious):.3f} / {np.median(ious):.3f}", flush=True)


def real_probes(model: LayoutModel, benchmark: Path) -> None:
    if not (benchmark / "zind_data.json").is_file():
        print(f"benchmark tour: {benchmark} is absent; real-panorama probes skipped")
        return
    gt = load_tour(benchmark, layouts="gt")
    height = gt.camera_height_m
    panos = []
    for pano in list_panos(benchmark):
        image, _ = model.prepare(read_image(pano))
        image = image.transpose(1, 2, 0).copy()
        h, w = image.shape[:2]
        layout = gt.layouts[pano.pano_id]
        floor_rows = project.boundary_rows(layout.polygon, height, w, h)
        distance = project.ray_distances(layout.polygon, project.column_azimuths(w))
        ceiling_rows = (
            cv.elevation_to_row(np.arctan2(layout.ceiling_height_m - height, distance)) * h
        )
        rows = np.arange(h)[:, None] + 0.5
        floor = rows > floor_rows[None, :]
        ceiling = rows < ceiling_rows[None, :]
        regions = {"floor": floor, "ceiling": ceiling, "walls": ~floor & ~ceiling}
        panos.append((image, regions, layout.polygon))

    def flat(names: tuple[str, ...]) -> Callable:
        def paint(image, regions):
            for name in names:
                region = regions[name]
                sample = region.copy()
                sample[int(0.9 * len(sample)) :] = False  # not the nadir patch
                colour = np.median(image[sample], axis=0) if sample.any() else 0.5
                image[region] = colour

        return paint

    probes = {
        "as photographed": flat(()),
        "floor flat": flat(("floor",)),
        "ceiling flat": flat(("ceiling",)),
        "walls flat": flat(("walls",)),
        "all three flat": flat(("floor", "ceiling", "walls")),
    }
    print(f"benchmark tour, {len(panos)} real panoramas, one view: 2D IoU mean / median")
    for name, probe in probes.items():
        ious = []
        for image, regions, truth in panos:
            painted = image.copy()
            probe(painted, regions)
            ious.append(polygon_iou_of(model, painted, height, truth))
        print(f"  {name:<32} {np.mean(ious):.3f} / {np.median(ious):.3f}", flush=True)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path, default=DEFAULT_MODEL)
    parser.add_argument("--config", type=Path, default=ROOT / "configs" / "layout.json")
    parser.add_argument("--benchmark", type=Path, default=BENCHMARK)
    args = parser.parse_args()
    model = LayoutModel.load(args.model)
    synthetic_probes(model, args.config)
    real_probes(model, args.benchmark)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
