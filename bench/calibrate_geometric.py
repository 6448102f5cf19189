"""Fit the geometric verifier's logistic weights on the project's own synthetic tours.

Generates tours with `panoplan synth` (GT layouts and noisy HorizonNet-format layouts), runs
the pipeline's own layout / bev / hypotheses stages, labels every hypothesis with the oracle,
and fits one L2-regularised, class-balanced logistic regression per rotation case on the
features of `pipeline.verifiers.geometric`. Tours are split by tour into fit and held-out sets.
Prints the weights to paste into `pipeline/verifiers/geometric.py::WEIGHTS` and the held-out
precision / recall at the default threshold. Never reads ZInD data.

    python bench/calibrate_geometric.py [--tours 8] [--work bench/out/calibrate]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from pipeline import bev, hypotheses  # noqa: E402
from pipeline.synth.generate import SynthOptions, generate_tour  # noqa: E402
from pipeline.tour import load_tour  # noqa: E402
from pipeline.verifiers.geometric import FEATURES, geometric_features, logistic_scores  # noqa: E402
from pipeline.verifiers.oracle import hypothesis_labels  # noqa: E402


def tour_features(tour_dir: Path, layouts: str):
    tour = load_tour(tour_dir, layouts)
    hyps = hypotheses.generate(tour.pano_ids, tour.layouts)
    bevs = bev.render_tour_bevs(tour)
    return geometric_features(hyps, tour, bevs), hyps.rotation_case, hypothesis_labels(hyps, tour)


def fit_logistic(x: np.ndarray, y: np.ndarray, l2: float = 1e-2, steps: int = 3000) -> np.ndarray:
    """Class-balanced logistic regression by gradient descent on standardised features."""
    mean, std = x.mean(0), x.std(0) + 1e-9
    z = np.column_stack([np.ones(len(x)), (x - mean) / std])
    weight = np.where(y, 0.5 / max(y.mean(), 1e-9), 0.5 / max(1 - y.mean(), 1e-9))
    w = np.zeros(z.shape[1])
    for _ in range(steps):
        p = 1 / (1 + np.exp(-(z @ w)))
        gradient = z.T @ (weight * (p - y)) / len(y) + l2 * np.r_[0, w[1:]]
        w -= 0.5 * gradient
    # Back to raw feature units: logit = b + sum(w_i (x_i - m_i) / s_i).
    raw = w[1:] / std
    return np.r_[w[0] - (raw * mean).sum(), raw]


def precision_recall(scores, labels, threshold=0.5):
    predicted = scores >= threshold
    tp = int((predicted & labels).sum())
    return tp / max(int(predicted.sum()), 1), tp / max(int(labels.sum()), 1)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tours", type=int, default=8)
    parser.add_argument("--work", type=Path, default=ROOT / "bench" / "out" / "calibrate")
    args = parser.parse_args()
    rows = {"fit": [], "held_out": []}
    for index in range(args.tours):
        seed = 1000 + index
        tour_dir = args.work / f"tour_{seed}"
        if not (tour_dir / "zind_data.json").is_file():
            rooms = 5 + index % 6
            generate_tour(tour_dir, SynthOptions(seed=seed, rooms=rooms, layout_noise=1.0))
        split = "held_out" if index % 4 == 3 else "fit"
        for layouts in ("gt", "horizon_net"):
            rows[split].append(tour_features(tour_dir, layouts))
        print(f"tour {seed}: {split}")
    weights = {}
    for case in (0, 180):
        x = np.concatenate([f[c == case] for f, c, _ in rows["fit"]])
        y = np.concatenate([lab[c == case] for _, c, lab in rows["fit"]]).astype(float)
        weights[case] = fit_logistic(x, y)
        print(f"case {case}: {len(y)} hypotheses, {int(y.sum())} right")
    for split in ("fit", "held_out"):
        scores = np.concatenate([logistic_scores(f, c, weights) for f, c, _ in rows[split]])
        labels = np.concatenate([lab for _, _, lab in rows[split]])
        print(f"{split}: {len(labels)} hypotheses, {labels.sum()} right")
        for threshold in (0.5, 0.8, 0.9, 0.95, 0.98, 0.99, 0.995):
            precision, recall = precision_recall(scores, labels, threshold)
            print(f"  threshold {threshold}: precision {precision:.3f} recall {recall:.3f}")
    print("\nWEIGHTS = {  # bias, then", ", ".join(FEATURES))
    for case, w in weights.items():
        print(f"    {case}: np.array([{', '.join(f'{v:.3f}' for v in w)}]),")
    print("}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
