"""How the verifier scores views of a room from its doorway: the right hypotheses of panos
whose camera stands at or beyond their room's wall, against the other right hypotheses.

    python bench/doorway_scores.py RUN_DIR [RUN_DIR ...] [--threshold T]

Each RUN_DIR is the output of a reconstruction with GT layouts (``panoplan reconstruct
--layouts gt``, or ``bench/floor_assembly.py``'s ``run_<seed>_gt...`` folders), whose
``verify`` stage holds the oracle labels. A pano counts as taken from the doorway where its
camera stands outside its annotated room or within 0.1 m of its wall (synthetic cameras
otherwise stand at least 0.4 m inside). The threshold defaults to the shipped card's.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
from shapely.geometry import Point, Polygon

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from pipeline.run import Workspace  # noqa: E402
from pipeline.verifiers import DEFAULT_MODEL  # noqa: E402

WALL_MARGIN_M = 0.1


def right_scores(run: Path) -> tuple[np.ndarray, np.ndarray]:
    """(scores of the right hypotheses involving a doorway pano, those of the others)."""
    workspace = Workspace(run)
    tour, hypotheses, scored = (workspace.load(s) for s in ("layout", "hypotheses", "verify"))
    if scored.labels is None:
        raise SystemExit(f"{run}: its verify stage has no oracle labels (GT layouts needed)")
    doorway = np.array(
        [
            not Polygon(tour.layouts[pano_id].polygon).buffer(-WALL_MARGIN_M).contains(Point(0, 0))
            for pano_id in hypotheses.pano_ids
        ]
    )
    involved = doorway[hypotheses.pano_a] | doorway[hypotheses.pano_b]
    right = scored.labels.astype(bool)
    return scored.scores[right & involved], scored.scores[right & ~involved]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument("--threshold", type=float, default=None)
    args = parser.parse_args()
    threshold = args.threshold
    if threshold is None:
        threshold = json.loads(DEFAULT_MODEL.with_suffix(".json").read_text())["threshold"]
    parts = [right_scores(run) for run in args.runs]
    for name, scores in (
        ("doorway", np.concatenate([p[0] for p in parts])),
        ("others", np.concatenate([p[1] for p in parts])),
    ):
        if not len(scores):
            print(f"{name:8s} no right hypotheses")
            continue
        print(
            f"{name:8s} {len(scores):5d} right hypotheses, median score {np.median(scores):.3f},"
            f" {np.mean(scores >= threshold):.0%} at or above {threshold:.4f}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
