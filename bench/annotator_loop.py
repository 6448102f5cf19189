"""How much annotation fixes a floorplan: an ideal annotator's decisions fed back to the pose graph.

Takes finished ``reconstruct`` outputs of tours with ground truth and simulates an annotator
who gives the true verdict (SALVe's tolerances, ``verifiers.oracle.hypothesis_labels``) on alignments
in the order the service offers them (``GET /alignments?order=review``,
``export.review_order``): taking turns, those the floor used, most doubtful first, and those
that would join a group left apart at a place the floor allows (``join_rank``); then the
rest, best first. For comparison, ``--order doubt`` leaves out the joins (the used ones,
then the rest, best first) and ``--order impact`` puts first the floor's expected change (the
chance the floor got an alignment wrong times the panos its decision would move). After
every 10 decisions they go back through ``run.apply_decisions`` and the stages from the
assembly on, as
``panoplan reconstruct --resume --decisions`` and the service's re-solve do, and the result
is scored. Prints localization and floorplan IoU against the number of decisions and writes
``annotator_loop.json`` and ``annotator_loop.png``.

    python bench/annotator_loop.py bench/out/zind/gt+onnx bench/out/zind/horizon_net+onnx \\
        --tour ../shared/benchmark/zind_sample/000
    python bench/annotator_loop.py bench/out/e2e_val20     # synthetic_end_to_end.py outputs
    python bench/annotator_loop.py bench/out/zind/gt+onnx --tour ../shared/benchmark/zind_sample/000 \\
        --budgets 0 --target-iou 0.90    # how many decisions bring the floor to IoU 0.90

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

from bench.posegraph_sweep import finished_runs  # noqa: E402
from pipeline import posegraph  # noqa: E402
from pipeline.evaluate import evaluate_outputs  # noqa: E402
from pipeline.export import alignment_id, review_order  # noqa: E402
from pipeline.run import RESOLVED_STAGES, Workspace, apply_decisions, run_stage  # noqa: E402
from pipeline.verifiers.oracle import hypothesis_labels  # noqa: E402

MAX_DECISIONS = 600


def impact_order(alignments: list[dict]) -> list[dict]:
    """The order to compare with: the floor's expected change first, the chance the floor
    got an alignment wrong (1 - score for one it used, its score for one it did not) times
    the panos its decision would move (``impact``); then the review order."""

    def key(a: dict) -> float:
        doubt = 1.0 - a["score"] if a["accepted"] else a["score"]
        return -doubt * a.get("impact", 0)

    return sorted(review_order(alignments), key=key)


def doubt_order(alignments: list[dict]) -> list[dict]:
    """The review order without the joins, to compare with: the used alignments, most
    doubtful first, then the rest, best first."""
    return review_order([{**a, "join_rank": None} for a in alignments])


ORDERS = {"review": review_order, "doubt": doubt_order, "impact": impact_order}


def to_review(
    out: Path, index_of: dict[str, int], decided: np.ndarray, order: str = "review"
) -> list[int]:
    """Undecided hypotheses of the run's alignments.json in that order."""
    alignments = json.loads((out / "alignments.json").read_text())
    return [k for a in ORDERS[order](alignments) if not decided[k := index_of[a["id"]]]]


def annotate(
    out: Path,
    tour_dir: Path,
    budgets: list[int],
    target_iou: float | None = None,
    order: str = "review",
) -> list[dict]:
    """Decide in batches of 10 (re-solving after each) up to the largest budget, scoring
    the floor at each budget; with ``target_iou``, go on until the floor reaches it (or
    nothing is left to review) and add a row for that point."""
    rows = []
    with tempfile.TemporaryDirectory() as scratch:
        copy = Path(scratch) / out.name
        shutil.copytree(out, copy)
        workspace = Workspace(copy)
        options = workspace.load("options")
        labels = hypothesis_labels(workspace.load("hypotheses"), workspace.load("layout"))
        if labels is None:
            raise SystemExit(f"{tour_dir}: no ground-truth poses to answer as an annotator")
        index_of = {alignment_id(k): k for k in range(len(labels))}
        decisions = np.zeros(len(labels), dtype=np.int8)

        def score(asked: int | None) -> dict:
            report = evaluate_outputs(copy, tour_dir / "zind_data.json")
            row = {
                "run": str(out),
                "layouts": options.layouts,
                "order": order,
                "decisions_asked": asked,
                "decisions": int((decisions != 0).sum()),
                "rejected": int((decisions == posegraph.REJECT).sum()),
                "localized_pct": report.poses.localized_percent,
                "iou": report.floorplan.iou,
            }
            print(
                f"{out.name}: {row['decisions']:4d} decisions ({row['rejected']} rejections)  "
                f"localized {row['localized_pct']:5.1f} %  IoU {row['iou']:.3f}",
                flush=True,
            )
            return row

        def decide(count: int) -> bool:
            """One batch of at most ``count`` decisions and a re-solve; False: none left."""
            queue = to_review(copy, index_of, decisions != 0, order)
            if not queue:
                return False
            for k in queue[: max(1, min(10, count))]:
                decisions[k] = posegraph.ACCEPT if labels[k] else posegraph.REJECT
            apply_decisions(workspace, decisions.copy())
            for stage in RESOLVED_STAGES:
                run_stage(stage, tour_dir, workspace, options)
            return True

        left = True
        for budget in budgets:
            while left and (decisions != 0).sum() < budget:
                left = decide(budget - int((decisions != 0).sum()))
            rows.append(score(budget))
        if target_iou is not None:
            reached = rows[-1]
            while reached["iou"] < target_iou and left and reached["decisions"] < MAX_DECISIONS:
                left = decide(10)
                reached = score(None)
            reached["target_iou"] = target_iou
            reached["reached"] = reached["iou"] >= target_iou
            rows.append(reached)
            verdict = "reached" if reached["reached"] else "not reached"
            print(
                f"{out.name}: IoU {target_iou} {verdict} after {reached['decisions']} decisions "
                f"({order} order)"
            )
    return rows


def means(rows: list[dict]) -> dict[str, list[tuple[int, int, float, float]]]:
    """Per layout source: (decisions asked, runs, mean localized %, mean IoU) per budget."""
    out: dict[str, list[tuple[int, int, float, float]]] = {}
    for layouts in dict.fromkeys(r["layouts"] for r in rows):
        asked = [r["decisions_asked"] for r in rows if r["decisions_asked"] is not None]
        for budget in dict.fromkeys(asked):
            part = [r for r in rows if r["layouts"] == layouts and r["decisions_asked"] == budget]
            localized = float(np.mean([r["localized_pct"] for r in part]))
            iou = float(np.mean([r["iou"] for r in part]))
            out.setdefault(layouts, []).append((budget, len(part), localized, iou))
    return out


def summary(rows: list[dict]) -> None:
    """The means, where there are several runs."""
    for layouts, points in means(rows).items():
        for budget, runs, localized, iou in points:
            if runs > 1:
                print(
                    f"{layouts}: up to {budget:4d} decisions ({runs} runs): localized "
                    f"{localized:5.1f} %  IoU {iou:.3f}"
                )


def plot(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, (left, right) = plt.subplots(1, 2, figsize=(10, 4))
    for layouts, points in means(rows).items():
        budgets, runs, localized, iou = zip(*points, strict=True)
        label = f"{layouts} layouts" + (f" (mean of {runs[0]} runs)" if runs[0] > 1 else "")
        left.plot(budgets, iou, marker="o", label=label)
        right.plot(budgets, localized, marker="o", label=label)
    left.set(xlabel="annotator decisions (at most)", ylabel="floorplan IoU", ylim=(0, 1))
    right.set(xlabel="annotator decisions (at most)", ylabel="localized panos, %", ylim=(0, 105))
    for axes in (left, right):
        axes.grid(alpha=0.3)
        axes.legend(fontsize=8)
    figure.suptitle("An ideal annotator's decisions fed back to the pose graph")
    figure.tight_layout()
    figure.savefig(path, dpi=110)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", type=Path, nargs="+", help="synthetic_end_to_end.py --out dirs")
    parser.add_argument("--tour", type=Path, help="the runs are reconstruct outputs of this tour")
    parser.add_argument("--budgets", type=int, nargs="+", default=[0, 5, 10, 20, 40, 80])
    parser.add_argument(
        "--target-iou",
        type=float,
        help="after the budgets, go on deciding until the floor reaches this IoU "
        f"(at most {MAX_DECISIONS} decisions) and say how many it took",
    )
    parser.add_argument("--order", choices=list(ORDERS), default="review")
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "out" / "annotator_loop")
    args = parser.parse_args()
    outs = finished_runs(args.runs, args.tour)
    if not outs:
        parser.error(f"no out_* directories under {[str(r) for r in args.runs]}")
    rows = [
        row
        for out, tour in outs
        for row in annotate(out, tour, sorted(args.budgets), args.target_iou, args.order)
    ]
    summary(rows)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "annotator_loop.json").write_text(json.dumps(rows, indent=1) + "\n")
    plot(rows, args.out / "annotator_loop.png")
    print(f"wrote {args.out / 'annotator_loop.json'} and {args.out / 'annotator_loop.png'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
