"""The shipped (or any) ONNX verifier on the held-out synthetic tours, run by onnxruntime.

    python bench/verifier_heldout.py [--config configs/verifier.json] [--model models/verifier.onnx]

Reads the held-out split that ``python -m pipeline.training.dataset --config CONFIG`` cached
(every hypothesis of the config's validation tours, at the real class balance), scores it
with onnxruntime through ``OnnxVerifier`` (the file's sha256 and input spec checked against
its card; its geometry features taken by name from a cache that may hold more), and prints
average precision, precision / recall / F1 at the card's threshold and the best recall
anywhere on the curve at precision >= 0.90, overall, by layout source and by W/D/O type and
rotation case; then the best recall at a few other precisions and, where the
cache holds each sample's ``tolerance_share``, the recall of right hypotheses by how far
their pose is from the truth. It reproduces the card's validation figures from the model
file itself, so a card and its model cannot drift apart unnoticed.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "2")

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from pipeline.training.config import load_config
from pipeline.training.dataset import SOURCES, tour_seeds  # noqa: E402
from pipeline.training.metrics import at_threshold, average_precision, pr_curve  # noqa: E402
from pipeline.training.train import load_split  # noqa: E402
from pipeline.verifiers import DEFAULT_MODEL  # noqa: E402
from pipeline.verifiers.onnx import OnnxVerifier  # noqa: E402

TARGET = 0.90
#: Precisions at which the best recall on the whole curve is printed.
PRECISIONS = (0.95, 0.90, 0.85, 0.80, 0.70, 0.50)


def heldout_scores(verifier: OnnxVerifier, split: dict[str, np.ndarray], batch: int = 512):
    """p(match) of every cached held-out sample (its uint8 views and geometry rows)."""
    scores = np.zeros(len(split["y"]))
    for start in range(0, len(scores), batch):
        rows = slice(start, start + batch)
        views = split["x"][rows].astype(np.float32) / 255.0
        geometry = split["geometry"][rows] if "geometry" in split else None
        scores[rows] = verifier.score_inputs(views, geometry)
    return scores


def recall_at_precision(y: np.ndarray, scores: np.ndarray, target: float) -> float:
    precision, recall, _ = pr_curve(y, scores)
    ok = precision >= target
    return float(recall[ok].max()) if ok.any() else 0.0


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--config", type=Path, default=Path("configs/verifier.json"))
    parser.add_argument("--model", type=Path, default=DEFAULT_MODEL)
    args = parser.parse_args(argv)
    config = load_config(args.config)
    verifier = OnnxVerifier(args.model)
    cached = list(config["input"].get("geometry", {}).get("features", []))
    wanted = list(verifier.card.geometry_features)
    missing_features = [name for name in wanted if name not in cached]
    if missing_features:
        sys.exit(
            f"{args.config}: its cache lacks {missing_features}, which {args.model}'s card "
            "names; give a config whose geometry features include the model's"
        )
    cache = Path(config["data"]["cache_dir"]) / "val"
    files = [cache / f"tour_{seed}.npz" for seed in tour_seeds(config["data"])["val"]]
    missing = [f.name for f in files if not f.is_file()]
    if missing:
        sys.exit(
            f"{cache}: {len(missing)} held-out tours not cached ({missing[0]}, ...); run "
            f"python -m pipeline.training.dataset --config {args.config}"
        )
    split = load_split(files)
    if "geometry" in split:  # the card's features, by name, from a cache that may hold more
        split["geometry"] = split["geometry"][:, [cached.index(name) for name in wanted]]
    scores = heldout_scores(verifier, split)
    y = split["y"].astype(bool)
    threshold = verifier.classification_threshold
    print(f"{args.model}: {len(files)} held-out tours, {len(y)} hypotheses, {int(y.sum())} right")
    print(f"{'subset':14s} {'hyp':>6s} {'right':>6s} {'AP':>6s} {'P':>6s} {'R':>6s} {'F1':>6s}"
          f"  R at P>={TARGET:.2f}")  # fmt: skip
    subsets = {"all": np.ones(len(y), bool)}
    subsets.update({source: split["source"] == i for i, source in enumerate(SOURCES)})
    for wdo_type in ("door", "window", "opening"):
        for case in (0, 180):
            subsets[f"{wdo_type}/{case}"] = (split["wdo_type"] == wdo_type) & (
                split["rotation_case"] == case
            )
    for name, rows in subsets.items():
        if not y[rows].any():
            continue
        at = at_threshold(y[rows], scores[rows], threshold)
        print(
            f"{name:14s} {int(rows.sum()):6d} {int(y[rows].sum()):6d} "
            f"{average_precision(y[rows], scores[rows]):6.3f} {at['precision']:6.3f} "
            f"{at['recall']:6.3f} {at['f1']:6.3f}  {recall_at_precision(y[rows], scores[rows], TARGET):.3f}"
        )
    print(f"(P, R and F1 at the card's threshold {threshold}; target P >= 0.90 and R >= 0.90)")
    print(
        "best recall anywhere on the curve at precision >= "
        + ", ".join(f"{p:.2f}: {recall_at_precision(y, scores, p):.3f}" for p in PRECISIONS)
    )
    if "tolerance_share" in split:
        print_recall_by_pose_error(split, scores, threshold)


#: Bins of a right hypothesis's pose error, as a share of SALVe's tolerances.
ERROR_BINS = (0.0, 0.25, 0.5, 0.75, 1.0)


def print_recall_by_pose_error(
    split: dict[str, np.ndarray], scores: np.ndarray, threshold: float
) -> None:
    """Recall of the right hypotheses by how far their pose is from the truth: a right one
    near the tolerance shows visibly misaligned views."""
    right = split["y"].astype(bool)
    share = split["tolerance_share"]
    print("\nright hypotheses by pose error (share of the tolerances), recall at the threshold")
    for i, source in enumerate(SOURCES):
        cells = []
        for low, high in zip(ERROR_BINS[:-1], ERROR_BINS[1:], strict=True):
            rows = right & (split["source"] == i) & (share >= low) & (share < high)
            recall = f"{np.mean(scores[rows] >= threshold):.3f}" if rows.any() else "  -  "
            cells.append(f"{low:.2f}-{high:.2f}: {int(rows.sum()):4d} right, R {recall}")
        print(f"{source:12s} " + " | ".join(cells))
        false = ~right & (split["source"] == i) & (scores >= threshold)
        print(
            f"{'':12s} false positives at the threshold: {int(false.sum())}, of them "
            f"{int((false & (share < 2.0)).sum())} within twice the tolerances"
        )


if __name__ == "__main__":
    main()
