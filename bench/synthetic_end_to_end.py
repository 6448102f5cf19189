"""End to end on held-out synthetic tours: localization and IoU per verifier.

    python bench/synthetic_end_to_end.py [--config configs/verifier.json] [--tours 6] [--split test]
        [--verifiers geometric onnx] [--model FILE] [--out bench/out/synthetic_e2e]

The tours are ``--tours`` test tours: drawn exactly as the training data was
(``pipeline.training.dataset.synth_options``) from the seeds that follow the config's
held-out (validation) tours, so neither training nor the choice of epoch and threshold
saw them (``--split val`` takes the validation tours instead). Unlike the ZInD sample
tour they may be used to compare verifiers and choose settings. Each tour is
reconstructed with GT and with noisy (HorizonNet-like) layouts, through
``pipeline.run.reconstruct``, and scored by ``pipeline.evaluate.evaluate_outputs``.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "2")

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from pipeline.evaluate import evaluate_outputs  # noqa: E402
from pipeline.files import atomic_write_json  # noqa: E402
from pipeline.options import ReconstructOptions  # noqa: E402
from pipeline.run import reconstruct  # noqa: E402
from pipeline.synth.generate import generate_tour  # noqa: E402
from pipeline.training.config import load_config  # noqa: E402
from pipeline.training.dataset import synth_options, tour_seeds  # noqa: E402


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", type=Path, default=ROOT / "configs" / "verifier.json")
    parser.add_argument("--tours", type=int, default=6)
    parser.add_argument("--split", choices=["test", "val"], default="test")
    parser.add_argument("--verifiers", nargs="+", default=["geometric", "onnx"])
    parser.add_argument("--model", type=Path, help="model for verifier onnx (default: shipped)")
    parser.add_argument(
        "--thresholds", nargs="+", type=float, help="edge thresholds (default: the verifier's)"
    )
    parser.add_argument(
        "--assembly",
        choices=["floor", "threshold"],
        help="how alignments are chosen (default: the product's default; --thresholds and "
        "--choose-edge-threshold mean threshold, where the edge threshold decides)",
    )
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "out" / "synthetic_e2e")
    parser.add_argument(
        "--choose-edge-threshold",
        type=Path,
        metavar="CARD",
        help="with --split val and several --thresholds: write the chosen pose-graph edge "
        "threshold into this model card (rule: EDGE_THRESHOLD_RULE)",
    )
    args = parser.parse_args()
    if args.assembly is None:
        args.assembly = "threshold" if args.thresholds or args.choose_edge_threshold else "floor"
    data = load_config(args.config)["data"]
    val = tour_seeds(data)["val"]
    first = val[0] if args.split == "val" else val[-1] + 1
    seeds = list(range(first, first + args.tours))
    settings = list(
        itertools.product(("gt", "horizon_net"), args.verifiers, args.thresholds or [None])
    )
    rows = []
    for seed in seeds:
        tour = args.out / f"tour_{seed}"
        if not (tour / "zind_data.json").is_file():
            generate_tour(tour, synth_options(seed, data))
        for layouts, verifier, threshold in settings:
            out = (
                args.out
                / f"out_{seed}_{layouts}_{verifier}_{threshold or 'default'}_{args.assembly}"
            )
            options = ReconstructOptions(
                layouts=layouts,
                verifier=verifier,
                model=str(args.model) if verifier == "onnx" and args.model else None,
                threshold=threshold,
                assembly=args.assembly,
            )
            start = time.perf_counter()
            reconstruct(tour, out, options)
            seconds = time.perf_counter() - start
            report = evaluate_outputs(out, tour / "zind_data.json")
            overall = report.verifier.overall if report.verifier else None
            row = {
                "seed": seed,
                "layouts": layouts,
                "verifier": verifier,
                "threshold": threshold,
                "panos": report.poses.panos,
                "localized_pct": report.poses.localized_percent,
                "rotation_deg_median": report.poses.rotation_error_deg_median,
                "iou": report.floorplan.iou,
                "precision": None if overall is None else overall.precision,
                "recall": None if overall is None else overall.recall,
                "seconds": round(seconds, 1),
            }
            rows.append(row)
            print(json.dumps(row), flush=True)
    print(f"\nmeans over {len(seeds)} {args.split} tours (seeds {seeds[0]}-{seeds[-1]}):")
    for setting in settings:
        part = [r for r in rows if (r["layouts"], r["verifier"], r["threshold"]) == setting]

        def mean(key: str, part: list = part) -> float:
            values = [r[key] for r in part if r[key] is not None]
            return float(np.mean(values)) if values else float("nan")

        layouts, verifier, threshold = setting
        print(
            f"{layouts:12s} {verifier:10s} threshold {threshold or 'default'!s:8s} "
            f"localized {mean('localized_pct'):5.1f} %  IoU {mean('iou'):.3f}  "
            f"median rot. {mean('rotation_deg_median'):.2f} deg  "
            f"precision {mean('precision'):.3f}  recall {mean('recall'):.3f}"
        )
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "results.json").write_text(json.dumps(rows, indent=1) + "\n")
    if args.choose_edge_threshold:
        if args.split != "val" or not args.thresholds or args.verifiers != ["onnx"]:
            parser.error(
                "--choose-edge-threshold needs --split val --verifiers onnx --thresholds ..."
            )
        choose_edge_threshold(args.choose_edge_threshold, rows, seeds, sys.argv[1:])
    return 0


EDGE_THRESHOLD_RULE = (
    "the highest threshold whose floorplan IoU, averaged over GT and noisy layouts on the "
    "validation tours, is within 0.02 of the best (fewer wrong edges when IoU is tied)"
)


def choose_edge_threshold(card_path: Path, rows: list[dict], seeds: list[int], argv) -> None:
    thresholds = sorted({r["threshold"] for r in rows})
    mean_iou = {
        t: float(np.mean([r["iou"] for r in rows if r["threshold"] == t])) for t in thresholds
    }
    best = max(mean_iou.values())
    chosen = max(t for t in thresholds if mean_iou[t] >= best - 0.02)
    card = json.loads(card_path.read_text())
    card["edge_threshold"] = {
        "value": chosen,
        "rule": EDGE_THRESHOLD_RULE,
        "command": "python bench/synthetic_end_to_end.py " + " ".join(argv),
        "validation_tours": [seeds[0], seeds[-1]],
        "mean_iou_by_threshold": {str(t): round(v, 4) for t, v in mean_iou.items()},
    }
    atomic_write_json(card_path, card)
    print(f"edge threshold {chosen} written to {card_path} (mean IoU {mean_iou[chosen]:.3f})")


if __name__ == "__main__":
    raise SystemExit(main())
