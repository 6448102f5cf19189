"""How much annotation fixes a floorplan: an ideal annotator's decisions fed back to the pose graph.

Takes finished ``reconstruct`` outputs of tours with ground truth and simulates an annotator
who reviews alignments and gives the true verdict (SALVe's tolerances, ``verify.hypothesis_labels``):
first the ones the pose graph used, the most doubtful (lightest) pair edge first (a wrong
edge there moves rooms), then the rest by score. After every batch of reviews the decisions go back through
``run.apply_decisions`` and the posegraph, stitch and export stages, as
``panoplan reconstruct --resume --decisions`` and the service's re-solve do, and the result
is scored. Prints localization and floorplan IoU against the number of decisions and writes
``annotator_loop.json`` and ``annotator_loop.png``.

    python bench/annotator_loop.py bench/out/zind/gt+onnx bench/out/zind/horizon_net+onnx \\
        --tour ../shared/benchmark/zind_sample/000

Runs in a scratch copy; the outputs given are not changed.
"""

from __future__ import annotations

import argparse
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
from pipeline.run import RESOLVED_STAGES, Workspace, apply_decisions, run_stage  # noqa: E402
from pipeline.verify import hypothesis_labels  # noqa: E402


def review_order(workspace: Workspace, decided: np.ndarray) -> list[int]:
    """Undecided hypotheses in the order the annotator looks at them."""
    poses = workspace.load("posegraph")
    scores = workspace.load("verify").scores
    used = [
        int(k)
        for edge in sorted(poses.edges, key=lambda e: e.weight)
        for k in edge.hypotheses
        if not decided[k]
    ]
    rest = [int(k) for k in np.argsort(-scores, kind="stable") if not decided[k] and k not in used]
    return used + rest


def annotate(out: Path, tour_dir: Path, budgets: list[int]) -> list[dict]:
    rows = []
    with tempfile.TemporaryDirectory() as scratch:
        copy = Path(scratch) / out.name
        shutil.copytree(out, copy)
        workspace = Workspace(copy)
        options = workspace.load("options")
        labels = hypothesis_labels(workspace.load("hypotheses"), workspace.load("layout"))
        if labels is None:
            raise SystemExit(f"{tour_dir}: no ground-truth poses to answer as an annotator")
        decisions = np.zeros(len(labels), dtype=np.int8)
        for budget in budgets:
            while (decisions != 0).sum() < budget:
                order = review_order(workspace, decisions != 0)
                if not order:
                    break
                # a batch: what the annotator reviews before the floorplan is re-solved
                for k in order[: max(1, min(10, budget - int((decisions != 0).sum())))]:
                    decisions[k] = posegraph.ACCEPT if labels[k] else posegraph.REJECT
                apply_decisions(workspace, decisions.copy())
                for stage in RESOLVED_STAGES:
                    run_stage(stage, tour_dir, workspace, options)
            report = evaluate_outputs(copy, tour_dir / "zind_data.json")
            rows.append(
                {
                    "run": str(out),
                    "layouts": options.layouts,
                    "decisions": int((decisions != 0).sum()),
                    "rejected": int((decisions == posegraph.REJECT).sum()),
                    "localized_pct": report.poses.localized_percent,
                    "iou": report.floorplan.iou,
                }
            )
            row = rows[-1]
            print(
                f"{out.name}: {row['decisions']:4d} decisions ({row['rejected']} rejections)  "
                f"localized {row['localized_pct']:5.1f} %  IoU {row['iou']:.3f}",
                flush=True,
            )
    return rows


def plot(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, (left, right) = plt.subplots(1, 2, figsize=(10, 4))
    for run in dict.fromkeys(r["run"] for r in rows):
        part = [r for r in rows if r["run"] == run]
        x = [r["decisions"] for r in part]
        left.plot(x, [r["iou"] for r in part], marker="o", label=Path(run).name)
        right.plot(x, [r["localized_pct"] for r in part], marker="o", label=Path(run).name)
    left.set(xlabel="annotator decisions", ylabel="floorplan IoU", ylim=(0, 1))
    right.set(xlabel="annotator decisions", ylabel="localized panos, %", ylim=(0, 105))
    for axes in (left, right):
        axes.grid(alpha=0.3)
        axes.legend(fontsize=8)
    figure.suptitle("An ideal annotator's decisions fed back to the pose graph")
    figure.tight_layout()
    figure.savefig(path, dpi=110)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", type=Path, nargs="+", help="reconstruct output directories")
    parser.add_argument("--tour", type=Path, required=True, help="the tour they were run on")
    parser.add_argument("--budgets", type=int, nargs="+", default=[0, 5, 10, 20, 40, 80])
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "out" / "annotator_loop")
    args = parser.parse_args()
    rows = [row for run in args.runs for row in annotate(run, args.tour, sorted(args.budgets))]
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "annotator_loop.json").write_text(json.dumps(rows, indent=1) + "\n")
    plot(rows, args.out / "annotator_loop.png")
    print(f"wrote {args.out / 'annotator_loop.json'} and {args.out / 'annotator_loop.png'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
