"""What the whole-floor assembly's merges are: its search replayed on cached floors.

    python bench/merge_replay.py [--out bench/out/floors] [--split val] [--tours 20]
        [--start 0] [--layouts gt horizon_net] [--settings '{...}']

Per floor of ``bench/floor_assembly.py`` (its cached ``verify`` outputs, ``run_<seed>_<layouts>``),
the shipped search (beam, then the completion pass) runs again, and its final arrangement's
merges are replayed in order, each scored by its gain in J at the time it was taken and
labelled right or wrong (its cluster's pose within SALVe's tolerances of the truth). Printed
per layout source: merges and wrong ones by W/D/O kind and rotation case, door/180 merges by
gain, and the completion pass's joins.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections import Counter
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "2")

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from pipeline.assemble import Arrangement, Assembler, AssembleSettings  # noqa: E402
from pipeline.run import Workspace  # noqa: E402

sys.path.insert(0, str(ROOT / "bench"))
from assembly_gap import right_clusters  # noqa: E402
from floor_assembly import TEST_FIRST_SEED, VAL_FIRST_SEED  # noqa: E402

GAIN_BINS = (0.0, 0.1, 0.35, 0.75)


def replay(base: Path, settings: AssembleSettings) -> list[dict]:
    """One row per merge of the final arrangement, in the order taken."""
    workspace = Workspace(base)
    tour = workspace.load("layout")
    hypotheses = workspace.load("hypotheses")
    scores = workspace.load("verify").scores
    layouts = [tour.layouts[pano_id] for pano_id in tour.pano_ids]
    assembler = Assembler(len(layouts), hypotheses, scores, layouts, settings)
    right = right_clusters(assembler, hypotheses, tour)
    beam, _ = assembler.search(float("inf"))
    final = assembler.complete(beam, float("inf")) if assembler.settings.complete else beam
    state = Arrangement(np.arange(len(layouts)), np.zeros((len(layouts), 3)))
    rows = []
    for order, k in enumerate(final.merges):
        cluster = assembler.clusters[k]
        sizes = [len(state.members(state.group_of[p])) for p in (cluster.a, cluster.b)]
        result = assembler.merge_gain(state, int(k))
        if result is None:  # an accepted merge's clash: the replay cannot follow it
            break
        first = cluster.members[0]
        rows.append(
            {
                "right": bool(right[k]),
                "kind": f"{hypotheses.wdo_type[first]}/{hypotheses.rotation_case[first]}",
                "gain": float(result[0]),
                "hypotheses": len(cluster.members),
                "smaller_group": min(sizes),
                "completion": order >= len(beam.merges),
            }
        )
        state = assembler.merged(state, int(k), result)
    return rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "out" / "floors")
    parser.add_argument("--split", choices=["val", "test"], default="val")
    parser.add_argument("--tours", type=int, default=20)
    parser.add_argument("--start", type=int, default=0)
    parser.add_argument("--layouts", nargs="+", default=["gt", "horizon_net"])
    parser.add_argument("--settings", type=json.loads, default={})
    args = parser.parse_args()
    settings = AssembleSettings(**args.settings)
    first = (VAL_FIRST_SEED if args.split == "val" else TEST_FIRST_SEED) + args.start
    for layouts in args.layouts:
        rows = []
        for seed in range(first, first + args.tours):
            base = args.out / f"run_{seed}_{layouts}"
            if Workspace(base).done("verify"):
                rows += replay(base, settings)
        if not rows:
            continue
        wrong = [r for r in rows if not r["right"]]
        print(f"{layouts}: {len(rows)} merges, {len(wrong)} wrong")
        total, bad = Counter(r["kind"] for r in rows), Counter(r["kind"] for r in wrong)
        for kind in sorted(total):
            print(f"  {kind:12s} {total[kind]:4d} merges, {bad[kind]:3d} wrong")
        single = sum(r["hypotheses"] == 1 for r in wrong)
        print(f"  wrong merges held by one hypothesis: {single} of {len(wrong)}")
        doors = [r for r in rows if r["kind"] == "door/180" and not r["completion"]]
        edges = (-np.inf, *GAIN_BINS[1:], np.inf)
        for low, high in zip(edges[:-1], edges[1:], strict=True):
            part = [r for r in doors if low < r["gain"] <= high]
            if part:
                print(
                    f"  door/180 merges gaining {max(low, 0.0):.2f}-{high:.2f}: {len(part):4d},"
                    f" {sum(not r['right'] for r in part):3d} wrong"
                )
        joins = [r for r in rows if r["completion"]]
        print(f"  completion pass joins: {len(joins)}, {sum(not r['right'] for r in joins)} wrong")
    return 0


if __name__ == "__main__":
    sys.exit(main())
