"""Alignment verifiers: the probability that each hypothesis is right.

One interface, :class:`Verifier` (``score(hypotheses, tour, bevs) -> probabilities``, and
the edge threshold that goes with its scores), three implementations:

* ``oracle`` (:mod:`pipeline.verifiers.oracle`): labels from ground truth, SALVe's tolerances.
* ``geometric`` (:mod:`pipeline.verifiers.geometric`): no learning at run time; free-space
  penetration, layout overlap, W/D/O agreement and cross-correlation of the overlapping
  floor and ceiling BEVs.
* ``onnx`` (:mod:`pipeline.verifiers.onnx`): a learned model run with onnxruntime, fed by
  :mod:`pipeline.verifiers.inputs`, which training uses too.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Protocol

import numpy as np

from pipeline.bev import PanoBEV
from pipeline.data import Tour
from pipeline.hypotheses import Hypotheses
from pipeline.options import ReconstructOptions

DEFAULT_MODEL = Path(__file__).resolve().parents[2] / "models" / "verifier.onnx"

Progress = Callable[[float], None]


class Verifier(Protocol):
    name: str
    default_threshold: float

    def score(
        self,
        hypotheses: Hypotheses,
        tour: Tour,
        bevs: Mapping[str, PanoBEV],
        progress: Progress | None = None,
    ) -> np.ndarray: ...


def default_verifier_name(options: ReconstructOptions, default_model: Path = DEFAULT_MODEL) -> str:
    """``onnx`` when a model is named or the shipped one is present, else ``geometric``."""
    return "onnx" if options.model is not None or default_model.is_file() else "geometric"


def make_verifier(options: ReconstructOptions, threads: int | None = None) -> Verifier:
    """The options' verifier; ``threads``: a learned model's onnxruntime threads (default:
    ``OMP_NUM_THREADS``, else every core)."""
    name = options.verifier or default_verifier_name(options)
    if name == "oracle":
        from pipeline.verifiers.oracle import OracleVerifier

        return OracleVerifier()
    if name == "geometric":
        from pipeline.verifiers.geometric import GeometricVerifier

        return GeometricVerifier()
    from pipeline.verifiers.onnx import OnnxVerifier

    return OnnxVerifier(Path(options.model) if options.model else DEFAULT_MODEL, threads=threads)
