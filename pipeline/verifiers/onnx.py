"""The learned verifier: a model file run with onnxruntime on the CPU, in batches. Its model
card (``<model>.json``) gives the input spec, the operating threshold and the sha256 of the
file."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from pipeline.data import ModelError
from pipeline.files import file_sha256
from pipeline.verifiers.inputs import GEOMETRY_INPUTS, geometry_inputs, verifier_inputs


@dataclass(frozen=True)
class ModelCard:
    """What the pipeline needs to know about a verifier model (``models/verifier.json``)."""

    path: Path
    sha256: str
    input_name: str
    size: int
    resolution_m: float
    channels: list[str]  # e.g. ["floor_a", "floor_b", "ceiling_a", "ceiling_b"], 3 each (RGB)
    mean: float
    std: float
    threshold: float  # classification: the operating point on the held-out PR curve
    door_resolution_m: float | None = None  # for door_* channels
    geometry_name: str | None = None  # the second input, when the model takes one
    geometry_features: tuple[str, ...] = ()
    #: The minimum score for a pose-graph edge, when the card sets one apart from
    #: ``threshold``: chosen end to end on held-out tours, where the pose graph's cluster and
    #: cycle checks drop many false positives, so a lower cut localizes more.
    edge_threshold: float | None = None

    @staticmethod
    def read(model_path: Path) -> ModelCard:
        card_path = model_path.with_suffix(".json")
        if not card_path.is_file():
            raise ModelError(
                f"{card_path}: model card missing; a verifier model needs its card beside it"
            )
        try:
            card = json.loads(card_path.read_text())
            spec = card["input"]
            geometry = spec.get("geometry")
            return ModelCard(
                path=model_path,
                sha256=card["sha256"],
                input_name=spec["name"],
                size=int(spec["size"]),
                resolution_m=float(spec["resolution_m"]),
                channels=list(spec["channels"]),
                mean=float(spec.get("mean", 0.0)),
                std=float(spec.get("std", 1.0)),
                threshold=float(card.get("threshold", 0.5)),
                door_resolution_m=(
                    float(spec["door_resolution_m"]) if "door_resolution_m" in spec else None
                ),
                geometry_name=None if geometry is None else str(geometry["name"]),
                geometry_features=() if geometry is None else tuple(geometry["features"]),
                edge_threshold=(
                    float(card["edge_threshold"]["value"]) if "edge_threshold" in card else None
                ),
            )
        except (json.JSONDecodeError, KeyError, TypeError, ValueError) as error:
            raise ModelError(f"{card_path}: malformed model card ({error!r})") from None


class OnnxVerifier:
    """A learned verifier run with onnxruntime on the CPU, in batches."""

    name = "onnx"

    def __init__(self, model_path: Path, batch_size: int = 64, threads: int | None = None):
        import onnxruntime as ort

        model_path = Path(model_path)
        if not model_path.is_file():
            raise ModelError(f"{model_path}: verifier model not found")
        self.card = ModelCard.read(model_path)
        actual = file_sha256(model_path)
        if actual != self.card.sha256:
            raise ModelError(
                f"{model_path}: sha256 {actual[:12]}... does not match its model card ({self.card.sha256[:12]}...); "
                "the model file and its card belong together"
            )
        options = ort.SessionOptions()
        threads = (
            threads if threads is not None else int(os.environ.get("OMP_NUM_THREADS", "0") or 0)
        )
        options.intra_op_num_threads = threads
        options.inter_op_num_threads = 1
        self.session = ort.InferenceSession(
            str(model_path), options, providers=["CPUExecutionProvider"]
        )
        inputs = self.session.get_inputs()
        model_input = inputs[0]
        expected_channels = sum(1 if "mask" in c else 3 for c in self.card.channels)
        shape = model_input.shape
        if (
            model_input.name != self.card.input_name
            or len(shape) != 4
            or shape[1] != expected_channels
            or shape[2] != self.card.size
            or shape[3] != self.card.size
        ):
            raise ModelError(
                f"{model_path}: input {model_input.name}{shape} does not match its card "
                f"({self.card.input_name}, {expected_channels} channels, {self.card.size}x{self.card.size})"
            )
        self._check_geometry_input(model_path, inputs)
        self.classification_threshold = self.card.threshold
        self.default_threshold = (
            self.card.threshold if self.card.edge_threshold is None else self.card.edge_threshold
        )
        self.batch_size = batch_size
        # uint8 pixel -> the model's input value, computed as score_inputs computes it: one
        # lookup instead of four passes over every batch.
        scaled = np.arange(256, dtype=np.float32) / np.float32(255.0)
        self._normalised = (scaled - self.card.mean) / self.card.std

    def _check_geometry_input(self, model_path: Path, inputs: list) -> None:
        """The card's geometry spec, this pipeline's features and the model's second input agree."""
        card = self.card
        if card.geometry_name is None:
            if len(inputs) != 1:
                raise ModelError(f"{model_path}: the model takes {len(inputs)} inputs, its card 1")
            return
        unknown = [name for name in card.geometry_features if name not in GEOMETRY_INPUTS]
        if unknown or not card.geometry_features:
            raise ModelError(
                f"{model_path}: its card's geometry features {unknown or '[]'} are not among "
                f"this pipeline's {list(GEOMETRY_INPUTS)}; retrain or use a matching model"
            )
        width = len(card.geometry_features)
        shape = inputs[1].shape if len(inputs) == 2 else None
        if shape is None or inputs[1].name != card.geometry_name or shape[1] != width:
            raise ModelError(
                f"{model_path}: second input {None if shape is None else (inputs[1].name, shape)} "
                f"does not match its card ({card.geometry_name}, {width} features)"
            )

    def score(self, hypotheses, tour, bevs, progress=None) -> np.ndarray:
        n = len(hypotheses)
        scores = np.zeros(n)
        geometry = None
        if self.card.geometry_name is not None:
            # All at once: the per-pano preparation (room shapes, downsampled views) is then
            # done once per call, not once per batch.
            geometry = geometry_inputs(hypotheses, tour, bevs, self.card.geometry_features)
        views: dict = {}  # each pano's downsampled planes and own views, for every batch
        for start in range(0, n, self.batch_size):
            index = np.arange(start, min(start + self.batch_size, n))
            inputs = verifier_inputs(
                hypotheses.subset(index),
                bevs,
                self.card.size,
                self.card.resolution_m,
                self.card.channels,
                layouts=None if tour is None else tour.layouts,
                door_resolution_m=self.card.door_resolution_m,
                cache=views,
                raw=True,
            )
            # cv2.LUT (on a 2-D view of the block) is the same lookup, several times faster
            normalised = cv2.LUT(inputs.reshape(-1, inputs.shape[-1]), self._normalised)
            feeds = {self.card.input_name: normalised.reshape(inputs.shape)}
            if geometry is not None:
                feeds[self.card.geometry_name] = geometry[index]
            scores[index] = _softmax_match(self.session.run(None, feeds)[0])
            if progress is not None:
                progress(index[-1] / n)
        return scores

    def score_inputs(self, views: np.ndarray, geometry: np.ndarray | None = None) -> np.ndarray:
        """p(match) of prepared inputs: views (n, C, size, size) in [0, 1] as
        ``verifier_inputs`` makes them, and the card's geometry features (n, F)."""
        feeds = {self.card.input_name: (views - self.card.mean) / self.card.std}
        if self.card.geometry_name is not None:
            if geometry is None or len(geometry) != len(views):
                raise ValueError(
                    f"the model takes {self.card.geometry_name} ({len(self.card.geometry_features)} "
                    "features) for every view; give one row per view"
                )
            feeds[self.card.geometry_name] = geometry
        return _softmax_match(self.session.run(None, feeds)[0])


def _softmax_match(logits: np.ndarray) -> np.ndarray:
    """Probability of class 1 (match) from (n, 2) logits, or (n,) / (n, 1) probabilities."""
    logits = np.asarray(logits, dtype=np.float64)
    if logits.ndim == 2 and logits.shape[1] == 2:
        shifted = logits - logits.max(axis=1, keepdims=True)
        exp = np.exp(shifted)
        return exp[:, 1] / exp.sum(axis=1)
    return logits.reshape(-1)
