"""Stage "verify": every alignment hypothesis scored by the chosen verifier
(:mod:`pipeline.verifiers`), with the edge threshold that goes with its scores."""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from pipeline.bev import PanoBEV
from pipeline.data import Tour
from pipeline.hypotheses import Hypotheses
from pipeline.verifiers import Progress, Verifier
from pipeline.verifiers.oracle import hypothesis_labels


@dataclass
class ScoredHypotheses:
    scores: np.ndarray  # (n,) in [0, 1]
    threshold: float
    verifier: str
    seconds: float
    labels: np.ndarray | None = None  # oracle labels where ground truth is known
    extras: dict = field(default_factory=dict)


def score_hypotheses(
    verifier: Verifier,
    hypotheses: Hypotheses,
    tour: Tour,
    bevs: Mapping[str, PanoBEV],
    threshold: float | None = None,
    progress: Progress | None = None,
) -> ScoredHypotheses:
    start = time.perf_counter()
    scores = verifier.score(hypotheses, tour, bevs, progress) if len(hypotheses) else np.zeros(0)
    seconds = time.perf_counter() - start
    return ScoredHypotheses(
        scores=np.clip(scores, 0.0, 1.0),
        threshold=verifier.default_threshold if threshold is None else threshold,
        verifier=verifier.name,
        seconds=seconds,
        labels=hypothesis_labels(hypotheses, tour),
    )


def join_scored(parts: list[ScoredHypotheses]) -> ScoredHypotheses:
    labels = [p.labels for p in parts]
    return ScoredHypotheses(
        scores=np.concatenate([p.scores for p in parts]) if parts else np.zeros(0),
        threshold=parts[0].threshold,
        verifier=parts[0].verifier,
        seconds=sum(p.seconds for p in parts),
        labels=None if any(x is None for x in labels) else np.concatenate(labels),
    )
