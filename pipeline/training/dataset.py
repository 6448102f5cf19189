"""Training data for the learned verifier: synthetic tours -> cached verifier inputs.

Every tour is rendered once with noisy HorizonNet-format predictions beside its
exact ground truth, so one rendering gives two hypothesis sets: from the GT
layouts (``zind_data.json``) and from the noisy predicted layouts
(``horizon_net/``). Hypotheses, oracle labels and inputs come from the pipeline's
own functions (``hypotheses.generate``, ``verifiers.oracle.hypothesis_labels``,
``verifiers.inputs.verifier_inputs``): the model is trained on exactly what inference sees.

With a ``geometry`` entry in the input spec, each sample also keeps its
``verifiers.inputs.geometry_inputs`` (the geometric verifier's features), the model's second input.

Each tour is cached as ``<cache_dir>/<split>/tour_<seed>.npz`` (uint8 inputs,
labels, metadata) and its rendered tour directory deleted; an existing file is
skipped, so an interrupted run resumes. No torch here.

* Training tours keep every positive, hard negatives (same pano pair as a
  positive, or a pose near the true one) and random negatives up to
  ``negatives_per_positive`` per positive, plus perturbed copies of each positive:
  a jittered one inside SALVe's tolerances (a positive) and a near miss just
  outside them (a hard negative).
* Validation tours keep every hypothesis as the pipeline generates it, so
  precision and recall are measured at the real class balance.

``python -m pipeline.training.dataset --config configs/verifier.json [--split val]``
"""

from __future__ import annotations

import argparse
import os
import shutil
import time
from multiprocessing import Pool
from pathlib import Path

import numpy as np

from pipeline import conventions as cv
from pipeline.bev import render_tour_bevs
from pipeline.hypotheses import Hypotheses, generate
from pipeline.parallel import opencv_threads
from pipeline.tour import load_tour
from pipeline.training.config import load_config
from pipeline.verifiers.inputs import geometry_inputs, verifier_inputs
from pipeline.verifiers.oracle import (
    ROTATION_TOLERANCE_DEG,
    TRANSLATION_TOLERANCE,
    oracle_labels,
    tolerance_share,
    true_relative_poses,
)

SOURCES = ("gt", "horizon_net")
# Kinds of sample (the ``kind`` row of a cached tour).
NATURAL, JITTERED, NEAR_MISS = 0, 1, 2


def tour_seeds(data: dict) -> dict[str, list[int]]:
    """Seeds of the training and validation tours: disjoint, split by tour."""
    first = int(data["first_seed"])
    n_train, n_val = int(data["train_tours"]), int(data["val_tours"])
    # The held-out tours follow the training ones unless the config places them.
    first_val = int(data.get("val_first_seed", first + n_train))
    train = list(range(first, first + n_train))
    # More training tours from a second, separate seed range (``extra_train``), so a
    # larger run keeps the same held-out tours and reuses the first run's cache; and
    # tours drawn as hard as real homes (``zind_like_train``).
    train += [*_seed_range(data, "extra_train"), *_seed_range(data, "zind_like_train")]
    val = list(range(first_val, first_val + n_val))
    assert not set(train) & set(val), "training and held-out tours must be disjoint"
    return {"train": train, "val": val}


def _seed_range(data: dict, key: str) -> range:
    """The seeds of ``data[key]`` (first seed and count), none where it is not set."""
    extra = data.get(key)
    if not extra:
        return range(0)
    return range(int(extra["first_seed"]), int(extra["first_seed"]) + int(extra["tours"]))


def synth_options(seed: int, data: dict):
    from pipeline.synth.generate import SynthOptions, zind_like

    # Per-tour variety (size, furniture, noise level) drawn from the tour's seed.
    rng = np.random.default_rng([seed, 77])
    rooms = int(rng.integers(data["rooms"][0], data["rooms"][1] + 1))
    options = SynthOptions(
        seed=seed,
        rooms=rooms,
        panos_per_room=tuple(data["panos_per_room"]),
        width=int(data["width"]),
        height=int(data["height"]),
        furnished=bool(rng.random() < float(data["furnished_fraction"])),
        layout_noise=float(rng.uniform(*data["layout_noise"])),
        room_lighting=bool(data.get("room_lighting", False))
        or bool(rng.random() < float(data.get("room_lighting_share", 0.0))),
        doorway_share=float(data.get("doorway_share", 0.0)),
        small_closet_share=float(data.get("small_closet_share", 0.0)),
    )
    # ``zind_like_train`` tours: every other setting of the recipe, floors as hard as real homes
    return zind_like(options) if seed in _seed_range(data, "zind_like_train") else options


def _perturbed(
    hypotheses: Hypotheses,
    aTb_true: np.ndarray,
    camera_height_m: float,
    rng: np.random.Generator,
    near_miss: bool,
    jitter_share: float = 0.4,
    near_miss_share: tuple[float, float] = (1.3, 3.0),
) -> Hypotheses:
    """Copies of (positive) hypotheses moved inside (jitter) or just outside (near miss) tolerance.

    A jittered copy moves each of yaw, x and y by up to ``jitter_share`` of its tolerance; a
    near miss takes the rotation or the translation ``near_miss_share`` times outside it.
    """
    n = len(hypotheses)
    out = hypotheses.subset(np.arange(n))
    tolerance = np.deg2rad([ROTATION_TOLERANCE_DEG[str(t)] for t in hypotheses.wdo_type])
    limit = TRANSLATION_TOLERANCE * camera_height_m
    if near_miss:
        # Either the rotation or the translation leaves the tolerance, near_miss_share times.
        rotate = rng.random(n) < 0.5
        yaw = np.where(
            rotate, rng.choice([-1, 1], n) * tolerance * rng.uniform(*near_miss_share, n), 0.0
        )
        step = np.where(rotate, 0.0, limit * rng.uniform(*near_miss_share, n))
        angle = rng.uniform(-np.pi, np.pi, n)
        shift = np.column_stack([np.cos(angle), np.sin(angle)])
        # Make the L-infinity norm exactly ``step``.
        shift = shift / np.max(np.abs(shift), axis=1, keepdims=True) * step[:, None]
    else:
        yaw = rng.uniform(-jitter_share, jitter_share, n) * tolerance
        shift = rng.uniform(-jitter_share, jitter_share, (n, 2)) * limit
    out.aTb = aTb_true + np.column_stack([shift, yaw])
    out.aTb[:, 2] = cv.wrap_angle(out.aTb[:, 2])
    return out


def _select_training(
    hypotheses: Hypotheses,
    labels: np.ndarray,
    aTb_true: np.ndarray,
    camera_height_m: float,
    negatives_per_positive: int,
    rng: np.random.Generator,
) -> np.ndarray:
    positives = np.flatnonzero(labels)
    negatives = np.flatnonzero(~labels)
    pairs = set(zip(hypotheses.pano_a[positives], hypotheses.pano_b[positives], strict=True))
    same_pair = np.array(
        [(hypotheses.pano_a[k], hypotheses.pano_b[k]) in pairs for k in negatives], bool
    )
    error_t = np.max(np.abs(hypotheses.aTb[negatives, :2] - aTb_true[negatives, :2]), axis=1)
    error_r = np.abs(cv.wrap_angle(hypotheses.aTb[negatives, 2] - aTb_true[negatives, 2]))
    near = (error_t < 1.5 * camera_height_m) & (error_r < np.deg2rad(30))
    hard = negatives[same_pair | near]
    easy = negatives[~(same_pair | near)]
    budget = negatives_per_positive * max(len(positives), 4)
    hard = rng.permutation(hard)[: (2 * budget) // 3]
    easy = rng.permutation(easy)[: max(0, budget - len(hard))]
    return np.sort(np.concatenate([positives, hard, easy]).astype(int))


def build_tour(seed: int, split: str, config: dict) -> Path:
    """Render one tour and cache its samples; returns the cache file."""
    from pipeline.synth.generate import generate_tour

    data, spec = config["data"], config["input"]
    out = Path(data["cache_dir"]) / split / f"tour_{seed}.npz"
    if out.is_file():
        return out
    out.parent.mkdir(parents=True, exist_ok=True)
    tour_dir = Path(data["cache_dir"]) / "tours" / f"tour_{seed}"
    if not (tour_dir / "zind_data.json").is_file():  # a tour rendered beforehand is reused
        generate_tour(tour_dir, synth_options(seed, data))
    rng = np.random.default_rng([seed, 91])
    rows: dict[str, list[np.ndarray]] = {
        k: []
        for k in (
            "x", "geometry", "y", "tolerance_share", "source", "kind", "wdo_type",
            "rotation_case", "pair",
        )
    }  # fmt: skip
    jitter = float(data.get("jitter_share", 0.4))
    near_miss_share = tuple(float(v) for v in data.get("near_miss_share", (1.3, 3.0)))
    for source_index, source in enumerate(SOURCES):
        tour = load_tour(tour_dir, layouts=source)
        hypotheses = generate(tour.pano_ids, tour.layouts)
        if not len(hypotheses):
            continue
        labels = oracle_labels_of(hypotheses, tour)
        aTb_true = true_relative_poses(hypotheses, tour)
        height = tour.camera_height_m
        # Each part: hypotheses, labels, kind of sample, the true relative poses.
        parts: list[tuple[Hypotheses, np.ndarray, int, np.ndarray]] = []
        if split == "train":
            keep = _select_training(
                hypotheses, labels, aTb_true, height, int(data["negatives_per_positive"]), rng
            )
            parts.append((hypotheses.subset(keep), labels[keep], NATURAL, aTb_true[keep]))
            positives = np.flatnonzero(labels)
            for _ in range(int(data["perturbed_per_positive"])):
                for kind, near_miss in ((JITTERED, False), (NEAR_MISS, True)):
                    moved = _perturbed(
                        hypotheses.subset(positives),
                        aTb_true[positives],
                        height,
                        rng,
                        near_miss,
                        jitter,
                        near_miss_share,
                    )
                    moved_labels = oracle_labels(
                        moved.aTb, aTb_true[positives], moved.wdo_type, height
                    )
                    parts.append((moved, moved_labels, kind, aTb_true[positives]))
        else:
            parts.append((hypotheses, labels, NATURAL, aTb_true))
        bevs = render_tour_bevs(tour)
        for part, part_labels, kind, part_true in parts:
            if not len(part):
                continue
            x = verifier_inputs(part, bevs, int(spec["size"]), float(spec["resolution_m"]),
                                list(spec["channels"]), layouts=tour.layouts,
                                door_resolution_m=spec.get("door_resolution_m"))  # fmt: skip
            rows["x"].append(np.round(x * 255.0).astype(np.uint8))
            if "geometry" in spec:
                names = tuple(spec["geometry"]["features"])
                rows["geometry"].append(geometry_inputs(part, tour, bevs, names))
            rows["y"].append(part_labels.astype(bool))
            rows["tolerance_share"].append(
                tolerance_share(part.aTb, part_true, part.wdo_type, height).astype(np.float32)
            )
            rows["source"].append(np.full(len(part), source_index, np.int8))
            rows["kind"].append(np.full(len(part), kind, np.int8))
            rows["wdo_type"].append(part.wdo_type.astype("<U7"))
            rows["rotation_case"].append(part.rotation_case.astype(np.int16))
            rows["pair"].append(np.column_stack([part.pano_a, part.pano_b]).astype(np.int16))
    arrays = {k: np.concatenate(v) for k, v in rows.items() if v}
    tmp = out.with_name(f".{out.name}.tmp.npz")
    np.savez(tmp, seed=seed, **arrays)
    os.replace(tmp, out)
    shutil.rmtree(tour_dir, ignore_errors=True)
    return out


def oracle_labels_of(hypotheses: Hypotheses, tour) -> np.ndarray:
    from pipeline.verifiers.oracle import hypothesis_labels

    labels = hypothesis_labels(hypotheses, tour)
    assert labels is not None, "synthetic tours always carry ground truth"
    return labels


def _work(job: tuple[int, str, dict]) -> str:
    seed, split, config = job
    try:
        return str(build_tour(seed, split, config))
    except Exception as error:  # one bad tour must not stop the run
        return f"tour {seed}: failed ({error!r})"


def build_all(
    config: dict, log=print, splits: tuple[str, ...] = ("val", "train")
) -> dict[str, list[Path]]:
    data = config["data"]
    seeds = {split: s for split, s in tour_seeds(data).items() if split in splits}
    jobs = [(s, split, config) for split in splits for s in seeds[split]]
    start = time.perf_counter()
    # one OpenCV thread per worker, set before the fork (see parallel.opencv_threads)
    with (
        opencv_threads(1),
        Pool(int(data.get("workers", 1)), initializer=os.nice, initargs=(5,)) as pool,
    ):
        for k, message in enumerate(pool.imap_unordered(_work, jobs), 1):
            if k % 10 == 0 or "failed" in message:
                log(f"data {k}/{len(jobs)} tours, {time.perf_counter() - start:.0f} s: {message}")
    root = Path(data["cache_dir"])
    return {
        split: [root / split / f"tour_{s}.npz" for s in seeds[split]
                if (root / split / f"tour_{s}.npz").is_file()]
        for split in seeds
    }  # fmt: skip


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", type=Path, default=Path("configs/verifier.json"))
    parser.add_argument("--split", choices=("val", "train"), help="only this split (default: both)")
    args = parser.parse_args(argv)
    splits = (args.split,) if args.split else ("val", "train")
    files = build_all(load_config(args.config), splits=splits)
    print({k: len(v) for k, v in files.items()})


if __name__ == "__main__":
    main()
