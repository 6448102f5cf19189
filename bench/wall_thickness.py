"""The wall thickness the pose graph fits against the true one, and what it does to the floorplan.

    python bench/wall_thickness.py [--split val|test] [--tours 20] [--zind-like]
        [--verifier oracle] [--out bench/out/walls]

Synthetic homes (interior walls 0.10-0.20 m thick, drawn from the seed; 6-10 rooms, or
ZInD-sized floors with ``--zind-like``), furnished or not, GT layouts, rendered at 512x256
for the oracle verifier (it needs no pixels) and at 1024x512 for the learned one. Each home runs once up to ``assemble``; the stages from
``posegraph`` on run three times (``ARMS``: no walls model, the prior, the thickness the
placed rooms measure, the shipped way), and each is scored by ``panoplan evaluate``'s library. Validation
seeds (VAL_FIRST_SEED...) chose ``pipeline.walls``' settings; test seeds are held out.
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

from pipeline import hypotheses, walls  # noqa: E402
from pipeline.evaluate import evaluate_outputs  # noqa: E402
from pipeline.options import ReconstructOptions  # noqa: E402
from pipeline.run import STAGES, Workspace, reconstruct, run_stage  # noqa: E402
from pipeline.state import load_state  # noqa: E402
from pipeline.synth.generate import SynthOptions, generate_tour, zind_like  # noqa: E402

VAL_FIRST_SEED = 740000
TEST_FIRST_SEED = 750000


def home_options(seed: int, zind_sized: bool, width: int) -> SynthOptions:
    rng = np.random.default_rng([seed, 77])
    options = SynthOptions(
        seed=seed,
        rooms=int(rng.integers(6, 11)),
        width=width,
        height=width // 2,
        furnished=bool(rng.random() < 0.6),
    )
    return zind_like(options) if zind_sized else options


#: How the pose graph's wall offsets are set: doors at the prior and openings at none
#: ("none": what the hypotheses assume), openings through a wall at the prior too
#: ("prior"), or both at the thickness the rooms measure ("fit", the shipped way).
ARMS = ("none", "prior", "fit")


def rerun(tour: Path, base: Path, out: Path, options: ReconstructOptions, arm: str) -> dict:
    """The stages from ``posegraph`` on, from ``base``'s earlier ones; scored."""
    workspace = Workspace.branch(Workspace(base), out, "posegraph")
    kept = walls.MIN_EVIDENCE_M, hypotheses.WALL_BESIDE_OPENING_M
    if arm != "fit":
        walls.MIN_EVIDENCE_M = float("inf")  # the prior always stands
    if arm == "none":
        hypotheses.WALL_BESIDE_OPENING_M = float("inf")  # no opening is through a wall
    try:
        for stage in STAGES[STAGES.index("posegraph") :]:
            run_stage(stage, tour, workspace, options)
    finally:
        walls.MIN_EVIDENCE_M, hypotheses.WALL_BESIDE_OPENING_M = kept
    report = evaluate_outputs(out, tour / "zind_data.json")
    thickness = load_state(workspace.path("posegraph")).wall_thickness or {}
    return {
        "iou": round(report.floorplan.iou, 4),
        "localized_pct": report.poses.localized_percent,
        "translation_m_mean": report.poses.translation_error_m_mean,
        **{k: thickness.get(k) for k in ("estimate_m", "used_m", "evidence_m", "facing_walls")},
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--split", choices=["val", "test"], default="val")
    parser.add_argument("--tours", type=int, default=20)
    parser.add_argument("--zind-like", action="store_true")
    parser.add_argument("--verifier", default="oracle")
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "out" / "walls")
    args = parser.parse_args()
    first = VAL_FIRST_SEED if args.split == "val" else TEST_FIRST_SEED
    first += 5000 * args.zind_like
    rows = []
    for seed in range(first, first + args.tours):
        # the learned verifier reads pixels at the size it was trained on; the oracle none
        width = 512 if args.verifier == "oracle" else 1024
        tour = args.out / f"tour_{seed}_{width}"
        truth_file = args.out / f"truth_{seed}_{width}.json"
        if not truth_file.is_file() or not (tour / "zind_data.json").is_file():
            result = generate_tour(tour, home_options(seed, args.zind_like, width))
            truth_file.write_text(json.dumps({"wall_m": result.home.wall_thickness_m}))
        true_m = json.loads(truth_file.read_text())["wall_m"]
        options = ReconstructOptions(layouts="gt", verifier=args.verifier)
        base = args.out / f"run_{seed}_{width}_{args.verifier}"
        if not Workspace(base).done("assemble"):
            reconstruct(tour, base, options)
        row = {"seed": seed, "true_m": round(true_m, 4)}
        for arm in ARMS:
            result = rerun(tour, base, args.out / f"eval_{seed}_{arm}", options, arm)
            row[f"iou_{arm}"] = result["iou"]
            row[f"translation_{arm}"] = result["translation_m_mean"]
            if arm == "fit":
                row |= {
                    k: result[k] for k in ("estimate_m", "used_m", "evidence_m", "facing_walls")
                }
        rows.append(row)
        print(json.dumps(row), flush=True)
    iou = {arm: np.array([r[f"iou_{arm}"] for r in rows]) for arm in ARMS}
    used = np.array([r["used_m"] or 0.12 for r in rows])
    true = np.array([r["true_m"] for r in rows])
    print(
        f"\n{args.split} homes {first}-{first + args.tours - 1} ({args.verifier}, GT layouts):"
        + "".join(
            f"\n  floorplan IoU, {arm:5s}: mean {iou[arm].mean():.4f} median"
            f" {np.median(iou[arm]):.4f} min {iou[arm].min():.4f}; mean translation error"
            f" {np.mean([r[f'translation_{arm}'] for r in rows]):.3f} m"
            for arm in ARMS
        )
        + f"\n  fit against none: better on {int((iou['fit'] > iou['none'] + 1e-4).sum())},"
        f" worse on {int((iou['fit'] < iou['none'] - 1e-4).sum())}"
        f"\n  |thickness used - true|: mean {np.abs(used - true).mean():.3f} m (prior's"
        f" {np.abs(0.12 - true).mean():.3f} m), fitted on {int((used != 0.12).sum())} of {len(rows)}"
    )
    args.out.mkdir(parents=True, exist_ok=True)
    name = f"results_{args.split}{'_zind' if args.zind_like else ''}_{args.verifier}.json"
    (args.out / name).write_text(json.dumps(rows, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
