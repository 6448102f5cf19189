"""Stage "verify": every alignment hypothesis scored by the chosen verifier
(:mod:`pipeline.verifiers`), with the edge threshold that goes with its scores.

A hypothesis that puts one room's walls deep in the other's free floor
(``posegraph.RoomShapes.clash``, the test the assembly and the pose graph refuse such a
placement by) is refuted by the layouts alone: it scores 0 without running the verifier,
which would score it near 0 anyway. The oracle, which knows the truth, scores every one.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from pipeline.bev import PanoBEV
from pipeline.data import Tour
from pipeline.hypotheses import Hypotheses
from pipeline.posegraph import RoomShapes
from pipeline.verifiers import Progress, Verifier
from pipeline.verifiers.oracle import hypothesis_labels


@dataclass
class ScoredHypotheses:
    scores: np.ndarray  # (n,) in [0, 1]
    threshold: float
    verifier: str
    seconds: float
    labels: np.ndarray | None = None  # oracle labels where ground truth is known
    #: (n,) bool: refuted by the layouts' free space, scored 0 without the verifier
    refuted: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))


def score_hypotheses(
    verifier: Verifier,
    hypotheses: Hypotheses,
    tour: Tour,
    bevs: Mapping[str, PanoBEV],
    threshold: float | None = None,
    progress: Progress | None = None,
) -> ScoredHypotheses:
    start = time.perf_counter()
    refuted = np.zeros(len(hypotheses), bool)
    if verifier.name != "oracle" and tour is not None:
        refuted = clashing(hypotheses, tour)
    scores = np.zeros(len(hypotheses))
    kept = np.flatnonzero(~refuted)
    if len(kept):
        scores[kept] = verifier.score(hypotheses.subset(kept), tour, bevs, progress)
    seconds = time.perf_counter() - start
    return ScoredHypotheses(
        scores=np.clip(scores, 0.0, 1.0),
        threshold=verifier.default_threshold if threshold is None else threshold,
        verifier=verifier.name,
        seconds=seconds,
        labels=hypothesis_labels(hypotheses, tour),
        refuted=refuted,
    )


def clashing(hypotheses: Hypotheses, tour: Tour) -> np.ndarray:
    """(n,) bool: the hypotheses whose two rooms clash at their pose (``RoomShapes.clash``)."""
    shapes = RoomShapes.of([tour.layouts[pano_id] for pano_id in hypotheses.pano_ids])
    return np.fromiter(
        (
            shapes.clash(int(a), int(b), aTb)
            for a, b, aTb in zip(hypotheses.pano_a, hypotheses.pano_b, hypotheses.aTb, strict=True)
        ),
        bool,
        count=len(hypotheses),
    )


def join_scored(parts: list[ScoredHypotheses]) -> ScoredHypotheses:
    labels = [p.labels for p in parts]
    return ScoredHypotheses(
        scores=np.concatenate([p.scores for p in parts]) if parts else np.zeros(0),
        threshold=parts[0].threshold,
        verifier=parts[0].verifier,
        seconds=sum(p.seconds for p in parts),
        labels=None if any(x is None for x in labels) else np.concatenate(labels),
        refuted=np.concatenate([p.refuted for p in parts]) if parts else np.zeros(0, bool),
    )
