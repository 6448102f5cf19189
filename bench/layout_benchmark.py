"""The layout model's figures: real panoramas of the benchmark tour, held-out synthetic homes, speed.

    python bench/layout_benchmark.py [--model models/layout.onnx] [--config configs/layout.json]
                                     [--json bench/out/layout_benchmark.json] [--sheet PNG]

* Benchmark tour (``../shared/benchmark/zind_sample/000``, measurement only): every
  pano through ``predict_layouts`` (what ``--layouts model`` runs), against ZInD's
  ``layout_raw`` in the same camera-height units: 2D IoU per pano (mean / median) and
  W/D/O F1 at 1D IoU 0.7 with ``bench/calibrate_noise.py``'s matching; the SALVe
  authors' HorizonNet predictions (``horizon_net/``, trained on ZInD) beside it.
* Held-out synthetic homes (the config's ``val`` split, never trained on): the same
  figures against their exact ground truth, as rendered and with the photographs'
  clutter painted on (``pipeline.training.clutter``, the seed training chooses epochs by).
* Speed on this machine: the layout stage of the 32 panos (decode, resize, onnxruntime,
  post-processing) and onnxruntime alone per 1024x512 pano.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "2")

import cv2  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline import conventions as cv  # noqa: E402
from pipeline.files import atomic_write_json  # noqa: E402
from pipeline.layout import room_layout_from_horizon_net_document  # noqa: E402
from pipeline.layout_model import (  # noqa: E402
    DEFAULT_MODEL,
    TEST_VIEWS,
    LayoutModel,
    _wdo_extents,
    decode_columns,
    horizon_net_document,
    predict_layouts,
)
from pipeline.synth import metrics, project  # noqa: E402
from pipeline.tour import list_panos, load_tour  # noqa: E402
from pipeline.training import clutter, layout_data  # noqa: E402
from pipeline.training.config import load_config  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
BENCHMARK = ROOT / ".." / "shared" / "benchmark" / "zind_sample" / "000"


def summary(name: str, ious: list[float], score: metrics.WdoScore) -> dict:
    f1 = {k: round(score.by_kind[k].f1, 3) for k in cv.WDO_TYPES}
    counts = {k: score.by_kind[k].tp + score.by_kind[k].fn for k in cv.WDO_TYPES}
    print(
        f"{name:<34} panos {len(ious):4d}  2D IoU mean {np.mean(ious):.3f} median "
        f"{np.median(ious):.3f}  F1@0.7 doors {f1['door']:.2f} windows {f1['window']:.2f} "
        f"openings {f1['opening']:.2f}  (GT d/w/o {counts['door']}/{counts['window']}/"
        f"{counts['opening']})",
        flush=True,
    )
    return {
        "panos": len(ious),
        "iou_mean": round(float(np.mean(ious)), 4),
        "iou_median": round(float(np.median(ious)), 4),
        "f1_at_0.7": f1,
        "gt_counts": counts,
    }


def real_tour(benchmark: Path, model_path: Path, sheet: Path | None) -> dict | None:
    if not (benchmark / "zind_data.json").is_file():
        print(f"benchmark tour: {benchmark} is absent; real-panorama figures skipped")
        return None
    gt = load_tour(benchmark, layouts="gt")
    hn = load_tour(benchmark, layouts="horizon_net")
    panos = list_panos(benchmark)
    start = time.perf_counter()
    documents = predict_layouts(panos, gt.camera_height_m, model_path)
    stage_seconds = time.perf_counter() - start
    ious, score, hn_ious, hn_score, found = [], metrics.WdoScore(), [], metrics.WdoScore(), 0
    for pano in panos:
        truth = gt.layouts[pano.pano_id]
        document = documents[pano.pano_id]
        found += bool(document["predictions"]["room_found"])
        predicted = room_layout_from_horizon_net_document(
            document, Path(pano.pano_id), pano.pano_id, gt.camera_height_m, 2.5
        )
        ious.append(metrics.polygon_iou(predicted.polygon, truth.polygon))
        score.add(metrics.layout_extents(predicted), metrics.layout_extents(truth))
        reference = hn.layouts[pano.pano_id]
        hn_ious.append(metrics.polygon_iou(reference.polygon, truth.polygon))
        hn_score.add(metrics.layout_extents(reference), metrics.layout_extents(truth))
    out = {
        "model": summary("benchmark tour, layout model", ious, score),
        "horizon_net": summary("benchmark tour, SALVe's HorizonNet", hn_ious, hn_score),
        "rooms_found": found,
        "layout_stage_seconds": round(stage_seconds, 2),
        "per_pano_iou": {p.pano_id: round(i, 3) for p, i in zip(panos, ious, strict=True)},
    }
    print(
        f"layout stage, {len(panos)} panos ({panos[0].width}x{panos[0].height} JPEG): "
        f"{stage_seconds:.2f} s; rooms found {found}/{len(panos)}"
    )
    if sheet is not None:
        contact_sheet(panos, documents, gt, sheet)
    return out


WDO_COLOURS = {"door": (255, 80, 0), "window": (0, 220, 255), "opening": (255, 0, 255)}


def draw_prediction(
    image: np.ndarray, document: dict, truth_rows: np.ndarray, title: str
) -> np.ndarray:
    """A pano (BGR, any 2:1 size) at 1024x512 with the model's floor boundary (green), its
    W/D/O (door blue, window yellow, opening magenta) and the true boundary (red)."""
    image = cv2.resize(image, (1024, 512), interpolation=cv2.INTER_AREA)
    predictions = document["predictions"]
    rows = np.asarray(predictions["room_shape"]["raw_predictions"]["floor_boundary"])
    for values, colour in ((truth_rows, (0, 0, 255)), (rows, (0, 255, 0))):
        points = np.stack([np.arange(1024), np.clip(values, 0, 511)], axis=1).astype(np.int32)
        cv2.polylines(image, [points], False, colour, 2)
    for kind, extents in predictions["wall_features"].items():
        for u0, u1 in extents:
            c0, c1 = int(u0 * 1024), int(u1 * 1024)
            spans = [(c0, c1)] if c1 >= c0 else [(c0, 1023), (0, c1)]
            for a, b in spans:
                cv2.rectangle(image, (a, 490), (b, 505), WDO_COLOURS[kind], -1)
    cv2.putText(image, title, (8, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.7, (255, 255, 255), 2)
    return cv2.resize(image, (768, 384), interpolation=cv2.INTER_AREA)


def write_sheet(tiles: list[np.ndarray], path: Path) -> None:
    rows_of_tiles = [np.hstack(tiles[k : k + 2]) for k in range(0, len(tiles) - 1, 2)]
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), np.vstack(rows_of_tiles))
    print(f"contact sheet -> {path}")


def contact_sheet(panos, documents: dict, gt, path: Path, count: int = 8) -> None:
    """Real panoramas with the model's layout and ZInD's layout_raw (kept out of git: ZInD's
    license forbids committing its data)."""
    tiles = []
    for pano in panos[:count]:
        polygon = gt.layouts[pano.pano_id].polygon
        truth = project.boundary_rows(polygon, gt.camera_height_m, 1024, 512)
        image = cv2.imread(str(pano.image_path))
        tiles.append(draw_prediction(image, documents[pano.pano_id], truth, pano.pano_id))
    write_sheet(tiles, path)


def heldout(config: Path, model_path: Path, sheet: Path | None) -> dict:
    data = load_config(config)["data"]
    layout_data.build(data, ("val",))
    split = layout_data.load(data, "val")
    model = LayoutModel.load(model_path)
    single = heldout_views(model, split, ((False, 0),), "held-out synthetic, one view")
    name = f"held-out synthetic, {len(TEST_VIEWS)} views"
    out = heldout_views(model, split, TEST_VIEWS, name, sheet)
    out["one_view"] = single
    cluttered = {**split, "images": clutter.cluttered_split(split, clutter.HELDOUT_SEED)}
    out["cluttered"] = heldout_views(
        model, cluttered, TEST_VIEWS, f"held-out synthetic, cluttered, {len(TEST_VIEWS)} views"
    )
    return out


def heldout_views(
    model: LayoutModel, split: dict, views: tuple, name: str, sheet: Path | None = None
) -> dict:
    """The layout model on the held-out homes, its outputs averaged over ``views``."""
    tiles: list[np.ndarray] = []
    offsets = np.concatenate([[0], np.cumsum(split["polygon_sizes"])])
    ious, raw_ious, score, found = [], [], metrics.WdoScore(), 0
    for k in range(len(split["images"])):
        rgb = split["images"][k].astype(np.float32) / 255.0
        columns = model.run(np.ascontiguousarray(rgb.transpose(2, 0, 1))[None], views)[0]
        height = float(split["camera_height_m"][k])
        decoded = decode_columns(columns, height, float(rgb.mean(axis=2).std()))
        found += decoded.room_found
        document = horizon_net_document(decoded, height)
        predicted = room_layout_from_horizon_net_document(
            document, Path(str(k)), str(k), height, 2.5
        )
        truth = split["polygon_points"][offsets[k] : offsets[k + 1]].astype(np.float64)
        ious.append(metrics.polygon_iou(predicted.polygon, truth))
        raw_ious.append(metrics.polygon_iou(decoded.raw_polygon, truth))
        truth_extents = {
            kind: [tuple(e) for e in v] for kind, v in _wdo_extents(split["wdo"][k]).items()
        }
        score.add(metrics.layout_extents(predicted), truth_extents)
        if sheet is not None and k % 22 == 0 and len(tiles) < 8:
            rows = project.boundary_rows(truth, height, 1024, 512)
            title = f"held-out home {split['home_seed'][k]} IoU {ious[-1]:.2f}"
            image = split["images"][k][..., ::-1].copy()
            tiles.append(draw_prediction(image, document, rows, title))
    out = summary(name, ious, score)
    if sheet is not None:
        write_sheet(tiles, sheet)
    out["rooms_found"] = found
    out["iou_mean_network_boundary"] = round(float(np.mean(raw_ious)), 4)
    print(
        f"{name}: rooms found {found}/{len(ious)} (each pano shows a room); network boundary "
        f"without the wall fit: IoU mean {np.mean(raw_ious):.3f}"
    )
    return out


def no_room_images(model_path: Path) -> dict:
    """Images in which there is no room to find: each should be refused (room_found False)."""
    model = LayoutModel.load(model_path)
    rng = np.random.default_rng(7)
    cases = {
        "black": np.zeros((512, 1024, 3), np.uint8),
        "white": np.full((512, 1024, 3), 255, np.uint8),
        "grey": np.full((512, 1024, 3), 128, np.uint8),
        "noise": rng.integers(0, 256, (512, 1024, 3), dtype=np.uint8),
        "sky and lawn": np.concatenate(
            [np.full((256, 1024, 3), (230, 180, 120), np.uint8),
             np.full((256, 1024, 3), (40, 140, 60), np.uint8)]
        ),
    }  # fmt: skip
    refused = {}
    for name, image in cases.items():
        prepared, spread = model.prepare(image)
        decoded = decode_columns(model.run(prepared[None])[0], 1.45, spread)
        refused[name] = not decoded.room_found
    print(
        f"no-room images refused: {sum(refused.values())}/{len(refused)} "
        + " ".join(f"{k}={'refused' if v else 'ACCEPTED'}" for k, v in refused.items())
    )
    return refused


def speed(model_path: Path, repeats: int = 20) -> dict:
    model = LayoutModel.load(model_path, threads=2)
    rng = np.random.default_rng(0)
    image = rng.integers(0, 255, (512, 1024, 3), dtype=np.uint8)
    times = []
    for _ in range(repeats + 2):
        start = time.perf_counter()
        prepared, spread = model.prepare(image)
        columns = model.run(prepared[None])[0]
        horizon_net_document(decode_columns(columns, 1.45, spread), 1.45)
        times.append(time.perf_counter() - start)
    per = float(np.median(times[2:]))
    print(
        f"one 1024x512 pano (resize, onnxruntime, post-processing), 2 threads: {per * 1000:.0f} ms"
    )
    return {"seconds_per_pano_1024x512": round(per, 4)}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path, default=DEFAULT_MODEL)
    parser.add_argument("--config", type=Path, default=ROOT / "configs" / "layout.json")
    parser.add_argument("--benchmark", type=Path, default=BENCHMARK)
    parser.add_argument(
        "--json", type=Path, default=ROOT / "bench" / "out" / "layout_benchmark.json"
    )
    parser.add_argument("--sheet", type=Path, default=ROOT / "bench" / "out" / "layout_sheet.png")
    parser.add_argument(
        "--heldout-sheet", type=Path, default=ROOT / "bench" / "out" / "layout_heldout_sheet.png"
    )
    parser.add_argument("--skip-heldout", action="store_true")
    parser.add_argument(
        "--update-card",
        action="store_true",
        help="write the figures into the model's card (benchmark_tour, benchmark_heldout, "
        "benchmark_speed)",
    )
    args = parser.parse_args()
    cv2.setNumThreads(2)
    results = {"speed": speed(args.model), "no_room_images": no_room_images(args.model)}
    results["benchmark_tour"] = real_tour(args.benchmark, args.model, args.sheet)
    if not args.skip_heldout:
        results["heldout_synthetic"] = heldout(args.config, args.model, args.heldout_sheet)
    print(
        "targets: tour 2D IoU mean >= 0.75, median >= 0.85; F1 doors >= 0.60, windows >= 0.55, "
        "openings >= 0.40; held-out IoU mean >= 0.92; layout stage <= 16 s; <= 0.5 s per pano"
    )
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(results, indent=1) + "\n")
    if args.update_card:
        card_path = args.model.with_suffix(".json")
        card = json.loads(card_path.read_text())
        tour = results["benchmark_tour"]
        if tour is not None:
            card["benchmark_tour"] = {
                "tour": "ZInD public sample tour 000 (32 real panoramas; measurement only)",
                "against": "ZInD layout_raw",
                **{k: v for k, v in tour.items() if k != "per_pano_iou"},
            }
        if "heldout_synthetic" in results:
            card["benchmark_heldout"] = results["heldout_synthetic"]
        card["benchmark_speed"] = results["speed"]
        atomic_write_json(card_path, card)
        print(f"figures written into {card_path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
