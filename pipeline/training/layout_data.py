"""Training data for the layout model: synthetic homes -> panoramas with per-column targets.

Each home of ``panoplan synth`` is rendered pano by pano (no tour directory is
written) and every render is reduced to the model's input size. Its targets are
per image column, from the pano's exact ground truth:

* ``floor_v`` / ``ceiling_v``: normalised row of the floor-wall and ceiling-wall
  boundary of the pano's own room (``pipeline.synth.project`` ray-casts the room
  polygon; the ceiling follows a sloped ceiling's plane);
* ``corner``: a Gaussian bump of one column at every visible wall-wall corner;
* ``wdo``: 0 none, then ``1 + WDO_TYPES.index(kind)`` where a door, window or
  opening of the room is seen.

Each pano also keeps its renderer label image (``render.LABEL_CODES``: floor, ceiling,
wall, window, door leaf, furniture) at the input size, so training can recolour and
retexture each kind of surface on its own (domain randomisation).

Homes are cached in shards ``<cache_dir>/<split>/shard_<first seed>.npz``; an existing
shard is skipped, so an interrupted build resumes. The room polygons of the held-out
split are kept (flat, with offsets) for the 2D IoU that ``bench/layout_benchmark.py`` reports.

``python -m pipeline.training.layout_data --config configs/layout.json``
"""

from __future__ import annotations

import argparse
import json
import os
import time
from dataclasses import dataclass
from multiprocessing import Pool
from pathlib import Path

import cv2
import numpy as np

from pipeline import conventions as cv
from pipeline.files import atomic_write_bytes
from pipeline.parallel import opencv_threads
from pipeline.synth import project, render, writer
from pipeline.synth.home import GenOptions, generate_home
from pipeline.synth.scene import build_scene
from pipeline.training.config import load_config

CORNER_SIGMA_COLUMNS = 1.0
SPLITS = ("train", "val")


@dataclass
class ColumnTargets:
    floor_v: np.ndarray  # (W,) float32
    ceiling_v: np.ndarray  # (W,) float32
    corner: np.ndarray  # (W,) float32 in [0, 1]
    wdo: np.ndarray  # (W,) int8


def _ray_hits(polygon: np.ndarray, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Where each column's ray leaves ``polygon``: distances (W,) and points (W, 2)."""
    distance = project.ray_distances(polygon, theta)
    return distance, np.stack([distance * np.cos(theta), distance * np.sin(theta)], axis=1)


def column_targets(truth: writer.PanoTruth, width: int) -> ColumnTargets:
    """Per-column targets of one pano from its ground truth (pano frame, meters)."""
    h = truth.camera_height_m
    theta = project.column_azimuths(width)
    distance, points = _ray_hits(truth.polygon, theta)
    _, floor_v = cv.floor_points_to_boundary(points, h)
    # the ceiling meets the walls, behind any built-in the layout follows
    if truth.wall_polygon is not None:
        distance, points = _ray_hits(truth.wall_polygon, theta)
    ceiling_z = truth.ceiling_at(points)
    ceiling_v = cv.elevation_to_row(np.arctan2(ceiling_z - h, distance))

    columns = np.arange(width)
    corner = np.zeros(width)
    seen = project.visible(truth.polygon, truth.polygon)
    corner_u, _ = cv.floor_points_to_boundary(truth.polygon[seen], h)
    for u in corner_u:
        offset = (columns + 0.5 - u * width + width / 2) % width - width / 2
        corner = np.maximum(corner, np.exp(-0.5 * (offset / CORNER_SIGMA_COLUMNS) ** 2))

    wdo = np.zeros(width, dtype=np.int8)
    centre_u = (columns + 0.5) / width
    for w in truth.wdos:
        part = project.visible_part(truth.polygon, w.start, w.end)
        if part is None:
            continue
        u0, u1 = project.wdo_extent(*part)
        inside = (centre_u - u0) % 1.0 <= (u1 - u0) % 1.0
        wdo[inside] = 1 + cv.WDO_TYPES.index(w.kind)
    return ColumnTargets(
        floor_v.astype(np.float32),
        ceiling_v.astype(np.float32),
        corner.astype(np.float32),
        wdo,
    )


def home_options(seed: int, data: dict) -> GenOptions:
    """Per-home variety (size, furniture) drawn from the home's seed."""
    rng = np.random.default_rng([seed, 91])
    lo, hi = data["rooms"]
    rooms = int(rng.integers(lo, hi + 1))
    furnished = bool(rng.random() < float(data["furnished_fraction"]))
    return GenOptions(
        rooms,
        tuple(data["panos_per_room"]),
        furnished,
        built_ins=bool(data.get("built_ins")),
        corridors=bool(data.get("corridors")),
    )


def render_home(seed: int, data: dict) -> dict[str, np.ndarray]:
    """Every pano of one home: input images (uint8 RGB) and their column targets."""
    home = generate_home(seed, home_options(seed, data))
    style = render.make_style(home)
    scene = build_scene(home, style.baseboard_m, style.leaf_colour)
    truths = writer.pano_truths(home)
    render_w, render_h = data["render_size"]
    in_w, in_h = data["input_size"]
    options = render.RenderOptions(render_w, render_h)
    images, labels, targets, polygons, heights = [], [], [], [], []
    for k, truth in enumerate(truths):
        rendered = render.render_pano(home, scene, style, k, options)
        bgr = rendered.image
        label = render.label_image(scene, rendered.hits, truth.room)
        labels.append(cv2.resize(label, (in_w, in_h), interpolation=cv2.INTER_NEAREST))
        quality = int(np.random.default_rng([seed, 2000 + k]).integers(70, 96))
        bgr = cv2.imdecode(np.frombuffer(render.encode_jpeg(bgr, quality), np.uint8), 1)
        small = cv2.resize(bgr, (in_w, in_h), interpolation=cv2.INTER_AREA)
        images.append(small[..., ::-1])
        targets.append(column_targets(truth, in_w))
        polygons.append(truth.polygon)
        heights.append(truth.camera_height_m)
    return {
        "images": np.stack(images),
        "labels": np.stack(labels),
        "floor_v": np.stack([t.floor_v for t in targets]),
        "ceiling_v": np.stack([t.ceiling_v for t in targets]),
        "corner": np.stack([t.corner for t in targets]),
        "wdo": np.stack([t.wdo for t in targets]),
        "camera_height_m": np.asarray(heights, dtype=np.float32),
        "polygon_points": np.concatenate(polygons).astype(np.float32),
        "polygon_sizes": np.asarray([len(p) for p in polygons], dtype=np.int32),
        "home_seed": np.full(len(truths), seed, dtype=np.int32),
    }


def split_seeds(data: dict) -> dict[str, list[int]]:
    first = int(data["first_seed"])
    train = list(range(first, first + int(data["train_homes"])))
    first_val = int(data["val_first_seed"])
    val = list(range(first_val, first_val + int(data["val_homes"])))
    assert not set(train) & set(val), "training and held-out homes must be disjoint"
    return {"train": train, "val": val}


def _merge(parts: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    return {key: np.concatenate([p[key] for p in parts]) for key in parts[0]}


def _build_shard(job: tuple[Path, list[int], dict]) -> tuple[Path, int, float]:
    path, seeds, data = job
    start = time.perf_counter()
    merged = _merge([render_home(seed, data) for seed in seeds])
    tmp = path.with_suffix(".tmp.npz")
    np.savez(tmp, **merged)
    os.replace(tmp, path)
    return path, len(merged["images"]), time.perf_counter() - start


def shard_paths(data: dict, split: str) -> list[tuple[Path, list[int]]]:
    seeds = split_seeds(data)[split]
    size = int(data["homes_per_shard"])
    root = Path(data["cache_dir"]) / split
    return [
        (root / f"shard_{seeds[k]}.npz", seeds[k : k + size]) for k in range(0, len(seeds), size)
    ]


def build(data: dict, splits: tuple[str, ...] = SPLITS) -> None:
    """Render every missing shard (resumable), ``data['workers']`` processes."""
    jobs = []
    for split in splits:
        for path, seeds in shard_paths(data, split):
            path.parent.mkdir(parents=True, exist_ok=True)
            if not path.is_file():
                jobs.append((path, seeds, data))
    if not jobs:
        return
    done = 0
    # one OpenCV thread per worker, set before the fork (see parallel.opencv_threads)
    with opencv_threads(1), Pool(int(data.get("workers", 2))) as pool:
        for path, count, seconds in pool.imap_unordered(_build_shard, jobs):
            done += 1
            print(
                f"[layout data] {done}/{len(jobs)} {path.parent.name}/{path.name}: "
                f"{count} panos in {seconds:.1f} s",
                flush=True,
            )
    recipe = Path(data["cache_dir"]) / "recipe.json"
    atomic_write_bytes(recipe, json.dumps(data, indent=1, sort_keys=True).encode())


def load(data: dict, split: str) -> dict[str, np.ndarray]:
    parts = []
    for path, _ in shard_paths(data, split):
        with np.load(path) as npz:
            parts.append({key: npz[key] for key in npz.files})
    return _merge(parts)


def main() -> int:
    parser = argparse.ArgumentParser(description="Build the layout model's cached training data.")
    parser.add_argument("--config", type=Path, default=Path("configs/layout.json"))
    parser.add_argument("--split", choices=SPLITS, action="append")
    args = parser.parse_args()
    data = load_config(args.config)["data"]
    build(data, tuple(args.split or SPLITS))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
