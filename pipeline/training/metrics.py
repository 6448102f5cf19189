"""Precision / recall / threshold choice for the verifier (numpy only; the plot needs matplotlib)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def pr_curve(y: np.ndarray, scores: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Precision and recall when accepting scores >= each distinct threshold (descending)."""
    y = np.asarray(y, bool)
    order = np.argsort(-scores, kind="stable")
    sorted_scores, sorted_y = scores[order], y[order]
    # Last index of each distinct score: accepting everything down to it.
    last = np.flatnonzero(np.r_[sorted_scores[1:] != sorted_scores[:-1], True])
    tp = np.cumsum(sorted_y)[last]
    accepted = last + 1
    precision = tp / accepted
    recall = tp / max(int(y.sum()), 1)
    return precision, recall, sorted_scores[last]


def average_precision(y: np.ndarray, scores: np.ndarray) -> float:
    if not np.any(y):
        return float("nan")
    precision, recall, _ = pr_curve(y, scores)
    return float(np.sum(np.diff(np.r_[0.0, recall]) * precision))


def at_threshold(y: np.ndarray, scores: np.ndarray, threshold: float) -> dict:
    y = np.asarray(y, bool)
    accepted = scores >= threshold
    tp = int(np.sum(accepted & y))
    precision = tp / max(int(accepted.sum()), 1)
    recall = tp / max(int(y.sum()), 1)
    f1 = 2 * precision * recall / max(precision + recall, 1e-12)
    rates = [float(np.mean(accepted[y]))] if y.any() else []
    if (~y).any():
        rates.append(float(np.mean(~accepted[~y])))
    return {
        "precision": round(precision, 4),
        "recall": round(recall, 4),
        "f1": round(f1, 4),
        # Mean of the per-class accuracies, as pipeline.evaluate reports it.
        "mean_accuracy": round(float(np.mean(rates)), 4) if rates else None,
        "hypotheses": int(len(y)),
        "positives": int(y.sum()),
        "accepted": int(accepted.sum()),
    }


def choose_threshold(
    y: np.ndarray, scores: np.ndarray, target_precision: float
) -> tuple[float, str]:
    """The threshold of best F1 among those with precision >= target (best F1 if none)."""
    precision, recall, thresholds = pr_curve(y, scores)
    f1 = 2 * precision * recall / np.maximum(precision + recall, 1e-12)
    ok = precision >= target_precision
    if ok.any():
        k = int(np.argmax(np.where(ok, f1, -1.0)))
        return float(thresholds[k]), f"best F1 with validation precision >= {target_precision}"
    k = int(np.argmax(f1))
    return float(thresholds[k]), f"best F1 (no threshold reaches precision {target_precision})"


def summary(y: np.ndarray, scores: np.ndarray) -> dict:
    threshold, _ = choose_threshold(y, scores, 0.9)
    return {
        "average_precision": round(average_precision(y, scores), 4),
        "threshold": round(threshold, 4),
        **at_threshold(y, scores, threshold),
    }


def plot_pr_curve(
    y: np.ndarray,
    scores: np.ndarray,
    threshold: float,
    path: Path,
    groups: np.ndarray | None = None,
    group_names: tuple[str, ...] = (),
    title: str = "Verifier on held-out synthetic tours",
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 5), dpi=110)
    series = [("all", np.ones(len(y), bool))]
    if groups is not None:
        series += [(name, groups == k) for k, name in enumerate(group_names)]
    for name, mask in series:
        if not np.any(y[mask]):
            continue
        precision, recall, _ = pr_curve(y[mask], scores[mask])
        ap = average_precision(y[mask], scores[mask])
        ax.plot(recall, precision, label=f"{name} (AP {ap:.3f}, {int(y[mask].sum())} pos)")
        point = at_threshold(y[mask], scores[mask], threshold)
        ax.plot(point["recall"], point["precision"], "o", color=ax.lines[-1].get_color())
    ax.axhline(0.9, color="grey", lw=0.6, ls="--")
    ax.axvline(0.9, color="grey", lw=0.6, ls="--")
    ax.set_xlabel("recall")
    ax.set_ylabel("precision")
    ax.set_xlim(0, 1.01)
    ax.set_ylim(0, 1.01)
    ax.set_title(f"{title}\n(dots: operating threshold {threshold:.3f})", fontsize=10)
    ax.legend(loc="lower left", fontsize=8)
    ax.grid(alpha=0.3)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
