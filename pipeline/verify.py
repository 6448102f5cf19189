"""Stage "verify": the probability that each alignment hypothesis is right.

One interface, :class:`Verifier` (``score(hypotheses, tour, bevs) -> probabilities``),
three implementations:

* ``oracle``: labels from ground truth (SALVe's tolerances, ``pipeline.oracle``).
* ``geometric`` (``pipeline.geometric``): no learning at run time; free-space
  penetration, layout overlap, W/D/O agreement and cross-correlation of the
  overlapping floor and ceiling BEVs.
* ``onnx``: a verifier model file run with onnxruntime, batched; its model
  card (``<model>.json``) gives the input spec and the sha256 of the file.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import cv2
import numpy as np

from pipeline import bev as bev_lib
from pipeline import conventions as cv
from pipeline.bev import PanoBEV
from pipeline.data import Tour, TourError
from pipeline.files import file_sha256
from pipeline.geometric import (
    DOOR_VIEW_COLOUR_FEATURES,
    FEATURES,
    GeometricVerifier,
    geometric_features,
)
from pipeline.hypotheses import Hypotheses
from pipeline.options import ReconstructOptions
from pipeline.oracle import oracle_labels

PAPER_THRESHOLD = 0.93
DEFAULT_MODEL = Path(__file__).resolve().parent.parent / "models" / "verifier.onnx"

Progress = Callable[[float], None]


class Verifier(Protocol):
    name: str
    default_threshold: float

    def score(
        self,
        hypotheses: Hypotheses,
        tour: Tour,
        bevs: dict[str, PanoBEV],
        progress: Progress | None = None,
    ) -> np.ndarray: ...


@dataclass
class ScoredHypotheses:
    scores: np.ndarray  # (n,) in [0, 1]
    threshold: float
    verifier: str
    seconds: float
    labels: np.ndarray | None = None  # oracle labels where ground truth is known
    extras: dict = field(default_factory=dict)


def true_relative_poses(hypotheses: Hypotheses, tour: Tour) -> np.ndarray | None:
    gt = tour.ground_truth
    if gt is None or any(pid not in gt.wTi for pid in hypotheses.pano_ids):
        return None
    wTi = np.array([gt.wTi[pid] for pid in hypotheses.pano_ids])
    return cv.between(wTi[hypotheses.pano_a], wTi[hypotheses.pano_b])


def hypothesis_labels(hypotheses: Hypotheses, tour: Tour) -> np.ndarray | None:
    aTb_true = true_relative_poses(hypotheses, tour)
    if aTb_true is None:
        return None
    return oracle_labels(hypotheses.aTb, aTb_true, hypotheses.wdo_type, tour.camera_height_m)


# ------------------------------------------------------------------ oracle


class OracleVerifier:
    """Right or wrong from ground truth: the method's upper bound."""

    name = "oracle"
    default_threshold = PAPER_THRESHOLD

    def score(self, hypotheses, tour, bevs, progress=None) -> np.ndarray:
        labels = hypothesis_labels(hypotheses, tour)
        if labels is None:
            raise TourError(
                f"{tour.root / 'zind_data.json'}: verifier=oracle needs ground-truth poses of every pano"
            )
        if progress is not None:
            progress(1.0)
        return labels.astype(np.float64)


# ------------------------------------------------------------------ onnx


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
            raise TourError(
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
            raise TourError(f"{card_path}: malformed model card ({error!r})") from None


#: The optional second model input: per hypothesis, the geometric verifier's features
#: (layout overlap, free-space penetration, W/D/O agreement, BEV correlation) plus its
#: rotation case and W/D/O type, one-hot. What a 9.6 m, 0.15 m/px view shows only as a few
#: pixels (a wall cutting through the other room) is one number here. A model card names
#: the ones its model takes, in order; these are the names the pipeline can compute.
GEOMETRY_INPUTS = (*FEATURES, *DOOR_VIEW_COLOUR_FEATURES, "case_180", *cv.WDO_TYPES)


def geometry_inputs(
    hypotheses: Hypotheses, tour: Tour, bevs: dict[str, PanoBEV], names: tuple[str, ...]
) -> np.ndarray:
    """(n, len(names)) float32: the named GEOMETRY_INPUTS, in the order given."""
    unknown = [name for name in names if name not in GEOMETRY_INPUTS]
    if unknown:
        raise TourError(f"geometry inputs: unknown {unknown}; known: {list(GEOMETRY_INPUTS)}")
    colour = any(name in DOOR_VIEW_COLOUR_FEATURES for name in names)
    features = geometric_features(hypotheses, tour, bevs, door_view_colour=colour)
    columns = list(FEATURES) + (list(DOOR_VIEW_COLOUR_FEATURES) if colour else [])
    kinds = {"case_180": hypotheses.rotation_case == 180}
    kinds.update({t: hypotheses.wdo_type == t for t in cv.WDO_TYPES})
    table = np.zeros((len(hypotheses), len(names)), np.float32)
    for j, name in enumerate(names):
        table[:, j] = kinds[name] if name in kinds else features[:, columns.index(name)]
    return table


VIEWS = ("floor_a", "floor_b", "ceiling_a", "ceiling_b", "floor_mask_a", "floor_mask_b")
#: The same views, finer, on a crop centred on pano a's matched W/D/O (``door_resolution_m``).
DOOR_VIEWS = tuple(f"door_{view}" for view in VIEWS)
DEFAULT_DOOR_RESOLUTION_M = 0.05


def wdo_centres(hypotheses: Hypotheses, layouts: dict) -> np.ndarray:
    """(n, 2) centre of pano a's matched W/D/O, in pano a's frame (metres)."""
    ids = hypotheses.pano_ids
    out = np.zeros((len(hypotheses), 2))
    for k in range(len(hypotheses)):
        out[k] = layouts[ids[hypotheses.pano_a[k]]].wdos[int(hypotheses.wdo_a[k])].centre
    return out


def verifier_inputs(
    hypotheses: Hypotheses,
    bevs: dict[str, PanoBEV],
    size: int,
    resolution_m: float,
    channels: list[str],
    layouts: dict | None = None,
    door_resolution_m: float | None = None,
) -> np.ndarray:
    """(n, 3 * len(channels) or 1 per mask, size, size) float32 in [0, 1]: each hypothesis's aligned views.

    Views a are pano a's BEVs resampled to (size, resolution); views b are pano
    b's BEVs warped by aTb into a's frame. Colour views are RGB. ``door_*`` views
    are the same at ``door_resolution_m``, centred on pano a's matched W/D/O
    (its centre from ``layouts``, the tour's layouts, which they need).
    """
    unknown = [c for c in channels if c not in VIEWS + DOOR_VIEWS]
    if unknown:
        raise TourError(
            f"model card: unknown input channel(s) {unknown}; known: {list(VIEWS + DOOR_VIEWS)}"
        )
    door = any(c.startswith("door_") for c in channels)
    if door and layouts is None:
        raise TourError("verifier inputs: door_* channels need the tour's layouts")
    door_resolution = float(door_resolution_m or DEFAULT_DOOR_RESOLUTION_M)
    centres = wdo_centres(hypotheses, layouts) if door else None
    ids = hypotheses.pano_ids
    # Each pano's planes are first area-downsampled once to twice the output
    # resolution: warping the 0.02 m BEV straight to a coarse grid would alias its
    # texture (one source pixel in 7), and warping a small source is faster.
    small_cache: dict[tuple[str, str, float], np.ndarray] = {}
    own_cache: dict[tuple, np.ndarray] = {}

    def small(pano: str, attribute: str, work_resolution: float) -> np.ndarray:
        key = (pano, attribute, work_resolution)
        if key not in small_cache:
            bev = bevs[pano]
            source = getattr(bev, attribute)
            if work_resolution <= bev.resolution_m * 1.25:
                small_cache[key] = source  # already about as fine: no resampling
            else:
                side = max(1, int(round(source.shape[0] * bev.resolution_m / work_resolution)))
                small_cache[key] = cv2.resize(source, (side, side), interpolation=cv2.INTER_AREA)
        return small_cache[key]

    def warp(pano: str, attribute: str, pose: np.ndarray, resolution: float) -> np.ndarray:
        source = small(pano, attribute, resolution / 2.0)
        bev = bevs[pano]
        source_resolution = bev.resolution_m * getattr(bev, attribute).shape[0] / source.shape[0]
        return bev_lib.warp_to(source, pose, source_resolution, size, resolution)

    widths = [1 if "mask" in c else 3 for c in channels]
    offsets = np.cumsum([0, *widths])
    # Written in place into one uint8 block, scaled to float once: no per-row copies.
    out = np.empty((len(hypotheses), offsets[-1], size, size), np.uint8)
    for k in range(len(hypotheses)):
        a, b = ids[hypotheses.pano_a[k]], ids[hypotheses.pano_b[k]]
        for channel, start, width in zip(channels, offsets, widths, strict=False):
            fine = channel.startswith("door_")
            attribute, side = channel.removeprefix("door_").rsplit("_", 1)
            resolution = door_resolution if fine else resolution_m
            # A crop centred on c in a's frame is the frame a moved by c (no rotation).
            centre = centres[k] if fine else np.zeros(2)
            if side == "a":
                key = (a, attribute, int(hypotheses.wdo_a[k])) if fine else (a, attribute)
                if key not in own_cache:
                    own_cache[key] = warp(a, attribute, np.array([*-centre, 0.0]), resolution)
                view = own_cache[key]
            else:
                pose = np.array([*(hypotheses.aTb[k, :2] - centre), hypotheses.aTb[k, 2]])
                view = warp(b, attribute, pose, resolution)
            if width == 3:
                out[k, start : start + 3] = view[..., ::-1].transpose(2, 0, 1)
            else:
                out[k, start] = view
    if not len(hypotheses):
        return np.zeros((0, 0, size, size), np.float32)
    return out.astype(np.float32) / np.float32(255.0)


class OnnxVerifier:
    """A learned verifier run with onnxruntime on the CPU, in batches."""

    name = "onnx"

    def __init__(self, model_path: Path, batch_size: int = 64, threads: int | None = None):
        import onnxruntime as ort

        model_path = Path(model_path)
        if not model_path.is_file():
            raise TourError(f"{model_path}: verifier model not found")
        self.card = ModelCard.read(model_path)
        actual = file_sha256(model_path)
        if actual != self.card.sha256:
            raise TourError(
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
            raise TourError(
                f"{model_path}: input {model_input.name}{shape} does not match its card "
                f"({self.card.input_name}, {expected_channels} channels, {self.card.size}x{self.card.size})"
            )
        self._check_geometry_input(model_path, inputs)
        self.classification_threshold = self.card.threshold
        self.default_threshold = (
            self.card.threshold if self.card.edge_threshold is None else self.card.edge_threshold
        )
        self.batch_size = batch_size

    def _check_geometry_input(self, model_path: Path, inputs: list) -> None:
        """The card's geometry spec, this pipeline's features and the model's second input agree."""
        card = self.card
        if card.geometry_name is None:
            if len(inputs) != 1:
                raise TourError(f"{model_path}: the model takes {len(inputs)} inputs, its card 1")
            return
        unknown = [name for name in card.geometry_features if name not in GEOMETRY_INPUTS]
        if unknown or not card.geometry_features:
            raise TourError(
                f"{model_path}: its card's geometry features {unknown or '[]'} are not among "
                f"this pipeline's {list(GEOMETRY_INPUTS)}; retrain or use a matching model"
            )
        width = len(card.geometry_features)
        shape = inputs[1].shape if len(inputs) == 2 else None
        if shape is None or inputs[1].name != card.geometry_name or shape[1] != width:
            raise TourError(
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
            )
            scores[index] = self.score_inputs(inputs, None if geometry is None else geometry[index])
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


# ------------------------------------------------------------------ stage


def default_verifier_name(options: ReconstructOptions, default_model: Path = DEFAULT_MODEL) -> str:
    """``onnx`` when a model is named or the shipped one is present, else ``geometric``."""
    return "onnx" if options.model is not None or default_model.is_file() else "geometric"


def make_verifier(options: ReconstructOptions, tour: Tour | None = None) -> Verifier:
    name = options.verifier or default_verifier_name(options)
    if name == "oracle":
        return OracleVerifier()
    if name == "geometric":
        return GeometricVerifier()
    return OnnxVerifier(Path(options.model) if options.model else DEFAULT_MODEL)


def score_hypotheses(
    verifier: Verifier,
    hypotheses: Hypotheses,
    tour: Tour,
    bevs: dict[str, PanoBEV],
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
