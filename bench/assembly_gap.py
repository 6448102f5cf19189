"""Does the objective or the search hold the whole-floor assembly back?

Per cached floor of ``bench/floor_assembly.py`` (its verify outputs), the objective J of
three arrangements, each under the shipped settings:

- found: the shipped search (beam, then the completion pass);
- right merges only: the same beam with its candidates cut to the right clusters (a
  cluster's pose within SALVe's tolerances of the truth), no completion pass: the best
  arrangement the objective can reach through right merges by this search;
- truth: every pano at its true pose in one group (the objective's terms summed over every
  pair, with the constraints it breaks counted, not enforced).

Where "right merges only" scores above "found", the search gave up a better, right floor
for a worse one; where it scores below, the objective prefers the wrong floor.

    python bench/assembly_gap.py [--out bench/out/floors] [--split val] [--tours 20]
        [--layouts gt horizon_net]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "2")

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from pipeline import conventions as cv  # noqa: E402
from pipeline.assemble import Arrangement, Assembler, AssembleSettings  # noqa: E402
from pipeline.run import Workspace  # noqa: E402
from pipeline.verifiers.oracle import hypothesis_labels, oracle_labels  # noqa: E402

sys.path.insert(0, str(ROOT / "bench"))
from floor_assembly import TEST_FIRST_SEED, VAL_FIRST_SEED  # noqa: E402


def wrong_merges(state: Arrangement, right: np.ndarray) -> int:
    return int(sum(not right[k] for k in state.merges))


def placed_share(state: Arrangement) -> float:
    return float(np.bincount(state.group_of).max() / len(state.group_of))


def truth_objective(assembler: Assembler, wTi: np.ndarray) -> dict:
    """The objective's terms with every pano at its true pose, and the constraints broken."""
    n, settings = len(wTi), assembler.settings
    p, q = np.nonzero(np.triu(assembler.has_pair, 1))
    evidence = assembler.evidence.total(p, q, cv.between(wTi[p], wTi[q]), wTi, settings)
    doors = clashes = 0
    for a in range(n):
        for b in range(a + 1, n):
            aTb = cv.between(wTi[a], wTi[b])
            if np.hypot(*aTb[:2]) >= assembler.shapes.radius[a] + assembler.shapes.radius[b]:
                continue
            if assembler.shapes.clash(a, b, aTb):
                clashes += 1
                continue
            doors += assembler.doors.conflicts(a, b, aTb, settings.door_match_m)
    return {
        "objective": evidence - settings.door_penalty * doors,
        "evidence": evidence,
        "doors": doors,
        "clashes": clashes,
    }


def right_clusters(assembler: Assembler, hypotheses, tour) -> np.ndarray:
    """(clusters,) bool: a cluster is right where its seed pose is within SALVe's
    tolerances of the truth (each cluster's members agree with its seed)."""
    wTi = np.array([tour.ground_truth.wTi[pid] for pid in tour.pano_ids])
    a, b = assembler.cluster_a, assembler.cluster_b
    seed_pose = np.array([c.aTb for c in assembler.clusters])
    kinds = [hypotheses.wdo_type[c.members[0]] for c in assembler.clusters]
    return oracle_labels(seed_pose, cv.between(wTi[a], wTi[b]), kinds, tour.camera_height_m)


def floor_gap(base: Path, settings: AssembleSettings) -> dict:
    workspace = Workspace(base)
    tour = workspace.load("layout")
    hypotheses = workspace.load("hypotheses")
    scores = workspace.load("verify").scores
    layouts = [tour.layouts[pid] for pid in tour.pano_ids]
    labels = hypothesis_labels(hypotheses, tour)
    wTi = np.array([tour.ground_truth.wTi[pid] for pid in tour.pano_ids])

    found = Assembler(len(layouts), hypotheses, scores, layouts, settings)
    settings = found.settings  # as the tour's layouts have them
    right = right_clusters(found, hypotheses, tour)
    beam, _ = found.search(1e9)
    completed = found.complete(beam, deadline=float("inf"))

    oracle = Assembler(len(layouts), hypotheses, scores, layouts, settings)
    keep = right[oracle.candidates]
    oracle.candidates = oracle.candidates[keep]
    oracle.candidate_forced = oracle.candidate_forced[keep]
    right_only, _ = oracle.search(1e9)

    return {
        "hypotheses": len(scores),
        "right_hypotheses": int(labels.sum()),
        "found": round(completed.objective(settings), 3),
        "found_beam": round(beam.objective(settings), 3),
        "found_wrong_merges": wrong_merges(completed, right),
        "found_merges": len(completed.merges),
        "found_placed": round(placed_share(completed), 3),
        "right_only": round(right_only.objective(settings), 3),
        "right_only_merges": len(right_only.merges),
        "right_only_placed": round(placed_share(right_only), 3),
        "truth": {k: round(v, 3) for k, v in truth_objective(found, wTi).items()},
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "out" / "floors")
    parser.add_argument("--split", choices=["val", "test"], default="val")
    parser.add_argument("--tours", type=int, default=20)
    parser.add_argument("--layouts", nargs="+", default=["gt", "horizon_net"])
    parser.add_argument("--settings", type=json.loads, default={})
    args = parser.parse_args()
    settings = AssembleSettings(**args.settings)
    first = VAL_FIRST_SEED if args.split == "val" else TEST_FIRST_SEED
    for layouts in args.layouts:
        rows = []
        for seed in range(first, first + args.tours):
            base = args.out / f"run_{seed}_{layouts}"
            if not Workspace(base).done("verify"):
                continue
            row = {"seed": seed, "layouts": layouts} | floor_gap(base, settings)
            rows.append(row)
            print(json.dumps(row), flush=True)
        if not rows:
            continue
        found = np.array([r["found"] for r in rows])
        right_only = np.array([r["right_only"] for r in rows])
        truth = np.array([r["truth"]["objective"] for r in rows])
        print(
            f"{layouts}: {len(rows)} floors; J found median {np.median(found):.2f},"
            f" right merges only {np.median(right_only):.2f}, truth {np.median(truth):.2f};"
            f" right merges only > found on {int(np.sum(right_only > found))},"
            f" truth > found on {int(np.sum(truth > found))};"
            f" wrong merges found {sum(r['found_wrong_merges'] for r in rows)}"
            f" of {sum(r['found_merges'] for r in rows)}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
