"""Pose-graph settings compared end to end on finished synthetic runs, without re-verifying.

Takes the outputs of ``bench/synthetic_end_to_end.py`` (each ``out_*`` directory keeps its
stage results in ``.work``), reruns the posegraph, stitch and export stages in a scratch
copy with other edge thresholds and clash-test settings, scores each with
``pipeline.evaluate`` and prints mean localization and floorplan IoU per layout source.
This is how the clash test's depth and share and the choice between thresholds were
compared (docs/experiments.md, "Thresholds and the pose graph"):

    python bench/synthetic_end_to_end.py --split val --tours 20 --verifiers onnx --out bench/out/e2e_val20
    python bench/posegraph_sweep.py bench/out/e2e_val20 --thresholds 0.35 0.5 --clash off 0.5:0.3

``--perfect-precision`` scores the oracle's wrong hypotheses 0 first: what the verifier's
recall alone would allow. ``--clash off`` is the pose graph without the test; ``DEPTH:SHARE`` sets
``RoomShapes.of(..., depth_m, share)``. With ``--tour`` the arguments are ``reconstruct``
output directories of that one tour instead (e.g. ``bench/out/zind/gt+onnx`` with
``--tour ../shared/benchmark/zind_sample/000``: an ablation, not a place to choose settings).
"""

from __future__ import annotations

import argparse
import itertools
import json
import shutil
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from pipeline import posegraph  # noqa: E402
from pipeline.evaluate import evaluate_outputs  # noqa: E402
from pipeline.run import Workspace, run_stage  # noqa: E402
from pipeline.verifiers.oracle import hypothesis_labels  # noqa: E402

#: What stitch and export read besides the pose graph.
KEPT_STAGES = ("layout", "hypotheses", "verify", "options", "timings")


def rerun(
    out: Path,
    tour_dir: Path,
    threshold: float,
    clash: tuple[float, float] | None,
    perfect_precision: bool = False,
) -> dict:
    """Localization and IoU of ``out``'s run with another edge threshold and clash setting;
    with ``perfect_precision`` the oracle's wrong hypotheses score 0 (a diagnosis: what the
    verifier's recall alone allows)."""
    source = Workspace(out)
    with tempfile.TemporaryDirectory() as scratch:
        workspace = Workspace(Path(scratch) / out.name)
        workspace.work_dir.mkdir(parents=True)
        for stage in KEPT_STAGES:
            shutil.copy(source.path(stage), workspace.path(stage))
        tour, hypotheses = workspace.load("layout"), workspace.load("hypotheses")
        scored = workspace.load("verify")
        scored.threshold = threshold
        if perfect_precision:
            scored.scores = np.where(hypothesis_labels(hypotheses, tour), scored.scores, 0.0)
        workspace.save("verify", scored)
        rooms = None
        if clash is not None:
            layouts = [tour.layouts[pid] for pid in tour.pano_ids]
            rooms = posegraph.RoomShapes.of(layouts, depth_m=clash[0], share=clash[1])
        poses = posegraph.estimate_poses(
            tour.pano_ids, hypotheses, scored.scores, threshold, rooms=rooms
        )
        workspace.save("posegraph", poses)
        options = workspace.load("options")
        for stage in ("stitch", "export"):
            run_stage(stage, tour_dir, workspace, options)
        report = evaluate_outputs(workspace.out_dir, tour_dir / "zind_data.json")
    return {
        "localized_pct": report.poses.localized_percent,
        "iou": report.floorplan.iou,
        "refused_clashes": poses.refused_clashes,
    }


def parse_clash(text: str) -> tuple[float, float] | None:
    if text == "off":
        return None
    try:
        depth, share = (float(x) for x in text.split(":"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--clash {text!r}: give off or DEPTH:SHARE") from None
    return depth, share


def finished_runs(runs: list[Path], tour: Path | None) -> list[tuple[Path, Path]]:
    """(output directory, its tour) pairs: ``runs`` are reconstruct outputs of ``tour``, or
    without it ``synthetic_end_to_end.py --out`` directories (``out_SEED_*`` beside
    ``tour_SEED``)."""
    if tour:
        return [(out, tour) for out in runs]
    return [
        (out, root / f"tour_{out.name.split('_')[1]}")
        for root in runs
        for out in sorted(root.glob("out_*"))
    ]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", type=Path, nargs="+", help="synthetic_end_to_end.py --out dirs")
    parser.add_argument("--tour", type=Path, help="the runs are reconstruct outputs of this tour")
    parser.add_argument("--thresholds", type=float, nargs="+", default=[0.35])
    parser.add_argument("--clash", type=parse_clash, nargs="+", default=[None, (0.5, 0.3)])
    parser.add_argument("--json", type=Path, help="also write every row here")
    parser.add_argument(
        "--perfect-precision",
        action="store_true",
        help="score the oracle's wrong hypotheses 0 (what the verifier's recall alone allows)",
    )
    args = parser.parse_args()
    outs = finished_runs(args.runs, args.tour)
    if not outs:
        parser.error(f"no out_* directories under {[str(r) for r in args.runs]}")
    rows = []
    for threshold, clash in itertools.product(args.thresholds, args.clash):
        for out, tour_dir in outs:
            layouts = Workspace(out).load("options").layouts
            row = rerun(out, tour_dir, threshold, clash, args.perfect_precision)
            rows.append({"run": str(out), "layouts": layouts, "threshold": threshold,
                         "clash": clash, **row})  # fmt: skip
        setting = [r for r in rows if r["threshold"] == threshold and r["clash"] == clash]
        summary = []
        for layouts in ("gt", "horizon_net"):
            part = [r for r in setting if r["layouts"] == layouts]
            if part:
                summary.append(
                    f"{layouts}: localized {np.mean([r['localized_pct'] for r in part]):5.1f} % "
                    f"IoU {np.mean([r['iou'] for r in part]):.3f} ({len(part)} runs)"
                )
        name = "off" if clash is None else f"depth {clash[0]} m, share {clash[1]}"
        print(f"threshold {threshold}  clash {name:22s}  " + "  ".join(summary), flush=True)
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
