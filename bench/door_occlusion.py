"""What hides the view through the door for right cross-wall door hypotheses (diagnosis).

    python bench/door_occlusion.py [--config configs/verifier.json] [--tours 10] [--model FILE]

Renders the config's first held-out synthetic tours again, this time with the renderer's
semantic label images (``render.label_image``: own floor, floor seen through a door, wall,
door leaf, furniture, ...), scores their GT-layout hypotheses with the model, and for every
right door hypothesis across a wall (rotation case 180) measures, per camera, what its
image shows through the matched door: the pixels whose floor point lies 0-3 m beyond the
door (``door_view_mask``'s depth), by label. It prints the recall at the card's threshold
by how much each camera sees of the other room's floor, and the label shares of found and
missed hypotheses, and, per pair of rooms joined by a right cross-wall hypothesis (door or
opening), whether at least one of them passes the card's and the pose graph's thresholds:
a missed hypothesis costs a join only when every other one between the two rooms is
missed too. The tours are the held-out ones of training: nothing here trains or
chooses anything. Rendered tours are cached under ``--out``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "2")

import cv2  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from pipeline import conventions as cv  # noqa: E402
from pipeline.bev import render_tour_bevs  # noqa: E402
from pipeline.data import WDO  # noqa: E402
from pipeline.hypotheses import generate  # noqa: E402
from pipeline.synth.generate import generate_tour  # noqa: E402
from pipeline.synth.render import LABEL_CODES  # noqa: E402
from pipeline.tour import load_tour  # noqa: E402
from pipeline.training.config import load_config
from pipeline.training.dataset import synth_options, tour_seeds  # noqa: E402
from pipeline.verifiers import DEFAULT_MODEL  # noqa: E402
from pipeline.verifiers.geometric import DOOR_VIEW_DEPTH_M  # noqa: E402
from pipeline.verifiers.onnx import OnnxVerifier  # noqa: E402
from pipeline.verifiers.oracle import hypothesis_labels  # noqa: E402

#: A camera "sees through" the door when this share of its through-door pixels is floor.
SEES_FLOOR = 0.5


def through_door_labels(labels: np.ndarray, wdo: WDO, camera_height_m: float) -> dict:
    """Label shares of the image pixels that look through ``wdo`` (pano frame) at floor
    0 to DOOR_VIEW_DEPTH_M beyond it, and their count."""
    height, width = labels.shape
    start, end = wdo.start, wdo.end
    first = np.arctan2(start[1], start[0])
    span = cv.wrap_angle(np.arctan2(end[1], end[0]) - first)
    # Every image column between the door's two ends (the shorter way round).
    u = cv.azimuth_to_column(first + np.linspace(0.0, span, 4 * width))
    columns = np.unique(np.floor(u * width).astype(int) % width)
    theta = cv.column_to_azimuth((columns + 0.5) / width)
    rays = np.stack([np.cos(theta), np.sin(theta)], axis=1)
    along = end - start
    denom = rays[:, 0] * along[1] - rays[:, 1] * along[0]
    with np.errstate(divide="ignore", invalid="ignore"):
        door_distance = (start[0] * along[1] - start[1] * along[0]) / denom  # along each ray
        depression = -cv.row_to_elevation((np.arange(height) + 0.5) / height)
        floor_distance = np.where(depression > 0, camera_height_m / np.tan(depression), np.inf)
    beyond = (floor_distance[:, None] > door_distance[None]) & (
        floor_distance[:, None] < door_distance[None] + DOOR_VIEW_DEPTH_M
    )
    seen = labels[:, columns][beyond]
    shares = {
        name: float(np.mean(seen == code)) if seen.size else 0.0
        for name, code in LABEL_CODES.items()
    }
    return {**shares, "pixels": int(seen.size)}


def measure_tour(
    seed: int, config: dict, out: Path, verifier: OnnxVerifier
) -> tuple[list[dict], list[dict]]:
    """The tour's right door/180 hypotheses with what their cameras see through the door,
    and per pair of rooms joined by a right cross-wall hypothesis, its best such score."""
    tour_dir = out / f"tour_{seed}"
    if not (tour_dir / "zind_data.json").is_file():
        options = synth_options(seed, config["data"])
        options.labels = True
        generate_tour(tour_dir, options)
    tour = load_tour(tour_dir, layouts="gt")
    hypotheses = generate(tour.pano_ids, tour.layouts)
    right = hypothesis_labels(hypotheses, tour)
    scores = verifier.score(hypotheses, tour, render_tour_bevs(tour))
    # Room pairs: does any right hypothesis across their wall (door or opening) score well?
    room = np.array([tour.ground_truth.room_of[pid] for pid in hypotheses.pano_ids])
    cross = right & (hypotheses.rotation_case == 180)
    first, second = room[hypotheses.pano_a], room[hypotheses.pano_b]
    pair = np.where(
        first < second, np.char.add(first, "|" + second), np.char.add(second, "|" + first)
    )
    room_pairs = [
        {"seed": seed, "rooms": str(key), "best_score": float(scores[cross & (pair == key)].max())}
        for key in np.unique(pair[cross])
    ]
    labels = {
        pid: cv2.imread(str(tour_dir / "labels" / f"{pid}.png"), cv2.IMREAD_GRAYSCALE)
        for pid in tour.pano_ids
    }
    seen: dict[tuple[str, int], dict] = {}  # per pano and door: many hypotheses share one

    def through(pano: int, wdo: int) -> dict:
        pid = hypotheses.pano_ids[pano]
        if (pid, wdo) not in seen:
            door = tour.layouts[pid].wdos[wdo]
            seen[pid, wdo] = through_door_labels(labels[pid], door, tour.camera_height_m)
        return seen[pid, wdo]

    rows = []
    for k in np.flatnonzero(cross & (hypotheses.wdo_type == "door")):
        sides = [
            through(int(hypotheses.pano_a[k]), int(hypotheses.wdo_a[k])),
            through(int(hypotheses.pano_b[k]), int(hypotheses.wdo_b[k])),
        ]
        rows.append({"seed": seed, "score": float(scores[k]), "sides": sides})
    return rows, room_pairs


def summarise(rows: list[dict], threshold: float) -> dict:
    found = np.array([r["score"] >= threshold for r in rows])
    floor = np.array([[s["other_floor"] for s in r["sides"]] for r in rows])
    clear = (floor > SEES_FLOOR).sum(axis=1)  # cameras that see through the door
    by_view = {}
    for count, name in ((2, "both cameras"), (1, "one camera"), (0, "neither")):
        subset = clear == count
        by_view[name] = {
            "hypotheses": int(subset.sum()),
            "recall": round(float(found[subset].mean()), 3) if subset.any() else None,
        }
    shares = {}
    for name, subset in (("found", found), ("missed", ~found)):
        sides = [s for r, keep in zip(rows, subset, strict=True) if keep for s in r["sides"]]
        shares[name] = {
            label: round(float(np.mean([s[label] for s in sides])), 3) if sides else None
            for label in ("other_floor", "door_leaf", "furniture", "wall", "own_floor")
        }
        leaf_blocked = [
            max(s["door_leaf"] for s in r["sides"]) > SEES_FLOOR
            for r, keep in zip(rows, subset, strict=True)
            if keep
        ]
        shares[name]["a camera half hidden by the leaf"] = (
            round(float(np.mean(leaf_blocked)), 3) if leaf_blocked else None
        )
    return {
        "hypotheses": len(rows),
        "recall": round(float(found.mean()), 3) if len(rows) else None,
        "threshold": threshold,
        "by_view": by_view,
        "through_door_shares": shares,
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--config", type=Path, default=Path("configs/verifier.json"))
    parser.add_argument("--tours", type=int, default=10, help="the first N held-out tours")
    parser.add_argument("--model", type=Path, default=DEFAULT_MODEL)
    parser.add_argument("--out", type=Path, default=Path("bench/out/door_occlusion"))
    args = parser.parse_args(argv)
    config = load_config(args.config)
    verifier = OnnxVerifier(args.model, threads=int(os.environ["OMP_NUM_THREADS"]))
    rows: list[dict] = []
    room_pairs: list[dict] = []
    seeds = tour_seeds(config["data"])["val"][: args.tours]
    for i, seed in enumerate(seeds):
        tour_rows, tour_pairs = measure_tour(seed, config, args.out, verifier)
        rows += tour_rows
        room_pairs += tour_pairs
        print(f"tour {seed} ({i + 1}/{len(seeds)}): {len(rows)} right cross-wall doors", flush=True)
    summary = summarise(rows, verifier.classification_threshold)
    best = np.array([p["best_score"] for p in room_pairs])
    thresholds = {"card": verifier.classification_threshold, "edge": verifier.default_threshold}
    summary["room_pairs"] = {
        "pairs": len(best),
        **{
            f"found_at_{k} ({t})": round(float(np.mean(best >= t)), 3)
            for k, t in thresholds.items()
        },
    }
    summary.update({"model": str(args.model), "tours": seeds})
    args.out.mkdir(parents=True, exist_ok=True)
    document = {**summary, "rows": rows, "room_pairs_rows": room_pairs}
    (args.out / "summary.json").write_text(json.dumps(document, indent=1))
    print(
        f"\nright door/180 hypotheses, GT layouts, {len(seeds)} held-out tours: "
        f"{summary['hypotheses']}, recall {summary['recall']} at {summary['threshold']}"
    )
    print(f"cameras that see the other room's floor through the door (> {SEES_FLOOR:.0%} of it):")
    for name, row in summary["by_view"].items():
        print(f"  {name:13s} {row['hypotheses']:4d} hypotheses, recall {row['recall']}")
    print("what the cameras see through the door (mean share over both cameras):")
    for name, row in summary["through_door_shares"].items():
        print(f"  {name:7s} " + ", ".join(f"{k} {v}" for k, v in row.items()))
    print(
        f"room pairs joined by a right cross-wall hypothesis (door or opening): "
        f"{summary['room_pairs']['pairs']}; share with one found: "
        + ", ".join(f"{k} {v}" for k, v in summary["room_pairs"].items() if k != "pairs")
    )


if __name__ == "__main__":
    main()
