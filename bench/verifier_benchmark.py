"""Benchmark of the shipped learned verifier: speed (warping included) and accuracy vs oracle labels.

    python bench/verifier_benchmark.py [--tour ../shared/benchmark/zind_sample/000] [--model FILE]

For each layout source (GT and HorizonNet W/D/O) of the tour: hypotheses as the
pipeline generates them, BEVs, then ``OnnxVerifier.score`` timed (BEV warps and
ONNX inference, batched, in memory), and precision / recall / F1 / mean accuracy
at the model card's threshold beside the oracle labels, broken down by W/D/O type
and rotation case (0: same room, 180: across a wall). The ZInD tour is for
evaluation only: nothing here feeds back into training or the threshold. Without
the benchmark data a synthetic tour is generated and used instead (say so).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "2")

import cv2  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from pipeline.bev import render_tour_bevs  # noqa: E402
from pipeline.hypotheses import generate  # noqa: E402
from pipeline.tour import load_tour  # noqa: E402
from pipeline.training.metrics import at_threshold, average_precision  # noqa: E402
from pipeline.verifiers import DEFAULT_MODEL  # noqa: E402
from pipeline.verifiers.onnx import OnnxVerifier  # noqa: E402
from pipeline.verifiers.oracle import hypothesis_labels  # noqa: E402

PAPER = {"precision": 0.85, "recall": 0.91, "mean_accuracy": 0.95}
DEFAULT_TOUR = Path(__file__).resolve().parent.parent.parent / "shared/benchmark/zind_sample/000"


def run_source(tour_dir: Path, source: str, verifier: OnnxVerifier) -> dict:
    tour = load_tour(tour_dir, layouts=source)
    hypotheses = generate(tour.pano_ids, tour.layouts)
    start = time.perf_counter()
    bevs = render_tour_bevs(tour)
    bev_seconds = time.perf_counter() - start
    verifier.score(hypotheses.subset(np.arange(min(64, len(hypotheses)))), tour, bevs)  # warm-up
    start = time.perf_counter()
    scores = verifier.score(hypotheses, tour, bevs)
    score_seconds = time.perf_counter() - start
    labels = hypothesis_labels(hypotheses, tour)
    threshold = verifier.classification_threshold  # the card's PR-curve operating point
    result = {
        "source": source,
        "panos": len(tour.pano_ids),
        "hypotheses": len(hypotheses),
        "bev_seconds": round(bev_seconds, 2),
        "score_seconds": round(score_seconds, 2),
        "hypotheses_per_second": round(len(hypotheses) / max(score_seconds, 1e-9), 1),
    }
    if labels is None:
        return result
    result["threshold"] = threshold
    result["all"] = at_threshold(labels, scores, threshold)
    result["all"]["average_precision"] = round(average_precision(labels, scores), 4)
    result["by_type"] = {}
    for kind in ("door", "window", "opening"):
        for case in (0, 180):
            mask = (hypotheses.wdo_type == kind) & (hypotheses.rotation_case == case)
            if mask.any():
                result["by_type"][f"{kind}/{case}"] = at_threshold(
                    labels[mask], scores[mask], threshold
                )
    accepted = scores >= threshold
    ids = hypotheses.pano_ids
    result["false_positives"] = [
        f"{ids[hypotheses.pano_a[k]]}-{ids[hypotheses.pano_b[k]]} {hypotheses.wdo_type[k]}/"
        f"{hypotheses.rotation_case[k]} p={scores[k]:.3f}"
        for k in np.flatnonzero(accepted & ~labels)[np.argsort(-scores[accepted & ~labels])]
    ][:25]
    return result


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tour", type=Path, default=DEFAULT_TOUR)
    parser.add_argument("--model", type=Path, default=DEFAULT_MODEL)
    parser.add_argument("--json", type=Path, default=None, help="also write the results here")
    args = parser.parse_args(argv)
    cv2.setNumThreads(int(os.environ["OMP_NUM_THREADS"]))
    verifier = OnnxVerifier(args.model)
    card = verifier.card
    print(f"model {args.model} ({args.model.stat().st_size / 1e6:.1f} MB), input "
          f"{len(card.channels)} views {card.size}px @ {card.resolution_m} m, "
          f"threshold {card.threshold} (pose-graph edges: {verifier.default_threshold}), "
          f"OMP_NUM_THREADS={os.environ['OMP_NUM_THREADS']}")  # fmt: skip
    tour_dir = args.tour
    scratch = None
    if not (tour_dir / "zind_data.json").is_file():
        from pipeline.synth.generate import SynthOptions, generate_tour

        print(f"{tour_dir}: benchmark data absent; using a generated synthetic tour instead")
        scratch = tempfile.TemporaryDirectory()
        tour_dir = Path(scratch.name) / "tour"
        generate_tour(tour_dir, SynthOptions(seed=424242, rooms=10, layout_noise=1.0))
    results = [run_source(tour_dir, source, verifier) for source in ("gt", "horizon_net")]
    for r in results:
        print(f"\n== {r['source']} layouts: {r['panos']} panos, {r['hypotheses']} hypotheses")
        print(f"speed: {r['hypotheses_per_second']:.0f} hypotheses/s (warping + ONNX, "
              f"{r['score_seconds']:.2f} s); BEV rendering {r['bev_seconds']:.2f} s")  # fmt: skip
        if "all" not in r:
            continue
        m = r["all"]
        print(f"threshold {r['threshold']}: precision {m['precision']:.3f}  recall {m['recall']:.3f}"
              f"  F1 {m['f1']:.3f}  mean accuracy {m['mean_accuracy']:.3f}  AP "
              f"{m['average_precision']:.3f}  (accepted {m['accepted']}, positives {m['positives']})"
              f"   paper (ResNet-152, GT W/D/O): precision 0.85 recall 0.91 mean acc 0.95")  # fmt: skip
        print(f"{'type/case':<14}{'hyp':>6}{'pos':>5}{'acc':>5}{'P':>7}{'R':>7}")
        for key, t in r["by_type"].items():
            print(f"{key:<14}{t['hypotheses']:>6}{t['positives']:>5}{t['accepted']:>5}"
                  f"{t['precision']:>7.3f}{t['recall']:>7.3f}")  # fmt: skip
        if r["false_positives"]:
            print("false positives (highest first): " + "; ".join(r["false_positives"][:10]))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(results, indent=2))
    if scratch is not None:
        scratch.cleanup()


if __name__ == "__main__":
    main()
