"""Calibrate ``panoplan synth --layout-noise``: real HorizonNet errors vs synthetic ones.

Real: the SALVe HorizonNet predictions of the benchmark tour
(``../shared/benchmark/zind_sample/000/horizon_net``) against its ``layout_raw``.
Synthetic: ``noise.noisy_prediction`` on generated homes against their exact
ground truth, through the same HorizonNet reader. Both report the per-pano 2D IoU
(mean / median) and the W/D/O F1 at 1D IoU >= 0.7.

    python bench/calibrate_noise.py [--homes 40] [--levels 0.5 1 1.5]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline.layout import room_layout_from_horizon_net  # noqa: E402
from pipeline.synth import metrics, noise, writer  # noqa: E402
from pipeline.synth.home import GenOptions, generate_home  # noqa: E402
from pipeline.tour import load_tour  # noqa: E402

BENCHMARK = (
    Path(__file__).resolve().parents[1] / ".." / "shared" / "benchmark" / "zind_sample" / "000"
)
KINDS = ("door", "window", "opening")


def _line(name: str, ious: list[float], score: metrics.WdoScore) -> str:
    f1 = "  ".join(f"{k}s {score.by_kind[k].f1:.2f}" for k in KINDS)
    counts = "/".join(str(score.by_kind[k].tp + score.by_kind[k].fn) for k in KINDS)
    return (
        f"{name:<22} panos {len(ious):4d}  IoU mean {np.mean(ious):.3f} median {np.median(ious):.3f}"
        f"  F1@0.7: {f1}  (GT d/w/o {counts})"
    )


def real(benchmark: Path) -> str | None:
    if not (benchmark / "zind_data.json").is_file():
        return None
    gt = load_tour(benchmark, layouts="gt")
    hn = load_tour(benchmark, layouts="horizon_net")
    ious, score = [], metrics.WdoScore()
    for pano_id, truth in gt.layouts.items():
        predicted = hn.layouts[pano_id]
        ious.append(metrics.polygon_iou(predicted.polygon, truth.polygon))
        score.add(metrics.layout_extents(predicted), metrics.layout_extents(truth))
    return _line("real HorizonNet", ious, score)


def synthetic(level: float, homes: int, seed0: int = 1000) -> str:
    ious, score = [], metrics.WdoScore()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "p.json"
        for seed in range(seed0, seed0 + homes):
            home = generate_home(seed, GenOptions(rooms=4 + seed % 12))
            for k, truth in enumerate(writer.pano_truths(home)):
                rng = np.random.default_rng([seed, 3000 + k])
                if level > 0:
                    prediction = noise.noisy_prediction(truth, home, level, rng)
                else:
                    prediction = writer.exact_prediction(truth)
                path.write_text(writer.dumps(writer.horizon_net_json(prediction)))
                predicted = room_layout_from_horizon_net(
                    path, truth.stem, truth.camera_height_m, truth.ceiling_m
                )
                ious.append(metrics.polygon_iou(predicted.polygon, truth.polygon))
                gt_extents: dict[str, list] = {k: [] for k in KINDS}
                for w in truth.wdos:
                    gt_extents[w.kind].append(metrics.project.wdo_extent(w.start, w.end))
                score.add(metrics.layout_extents(predicted), gt_extents)
    return _line(f"synthetic level {level:g}", ious, score)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--homes", type=int, default=40)
    parser.add_argument("--levels", type=float, nargs="+", default=[0.0, 0.5, 1.0, 1.5])
    parser.add_argument("--benchmark", type=Path, default=BENCHMARK)
    parser.add_argument("--seed0", type=int, default=1000, help="first home seed")
    args = parser.parse_args()
    line = real(args.benchmark)
    print(line or f"real HorizonNet: {args.benchmark} is absent; only synthetic figures follow")
    print(
        f"{'target':<22}             IoU mean 0.785 median 0.914  F1@0.7: doors 0.79  windows 0.64  openings 0.59"
    )
    for level in args.levels:
        print(synthetic(level, args.homes, args.seed0))
    return 0


if __name__ == "__main__":
    sys.exit(main())
