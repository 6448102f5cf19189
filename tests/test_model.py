"""The shipped learned verifier: its card, and its scores on a synthetic tour it never saw.

No ZInD data and no torch: onnxruntime only, on a tour generated here from a
seed outside the training and validation ranges of the card's recipe.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from pipeline.bev import render_tour_bevs
from pipeline.files import file_sha256
from pipeline.hypotheses import generate
from pipeline.synth.generate import SynthOptions, generate_tour
from pipeline.tour import load_tour
from pipeline.verifiers import DEFAULT_MODEL
from pipeline.verifiers.inputs import geometry_inputs, verifier_inputs
from pipeline.verifiers.onnx import OnnxVerifier
from pipeline.verifiers.oracle import hypothesis_labels

ROOT = Path(__file__).resolve().parent.parent
TEST_SEED = 987_654


@pytest.fixture(scope="module")
def verifier() -> OnnxVerifier:
    assert DEFAULT_MODEL.is_file(), f"{DEFAULT_MODEL}: the shipped verifier model is missing"
    return OnnxVerifier(DEFAULT_MODEL)


@pytest.fixture(scope="module")
def card() -> dict:
    return json.loads(DEFAULT_MODEL.with_suffix(".json").read_text())


def test_card_matches_model_and_training_config(verifier, card):
    assert card["sha256"] == file_sha256(DEFAULT_MODEL)
    config = json.loads((ROOT / "configs" / "verifier.json").read_text())
    assert card["input"] == config["input"]
    assert 0.0 < card["threshold"] < 1.0 and verifier.classification_threshold == card["threshold"]
    # Pose-graph edges use the card's end-to-end threshold when it sets one.
    edge = card.get("edge_threshold", {"value": card["threshold"]})["value"]
    assert 0.0 < edge < 1.0 and verifier.default_threshold == edge
    assert DEFAULT_MODEL.stat().st_size <= 25e6
    assert card["model"]["parameters"] <= 5_000_000
    assert card["model"]["flops_per_sample"] <= 1e9
    assert card["equivalence"]["max_abs_probability_diff"] < 1e-4
    seeds = card["recipe"]["train_tour_seeds"] + card["recipe"]["val_tour_seeds"]
    assert not min(seeds) <= TEST_SEED <= max(seeds), "the test tour must be unseen"


def test_scores_right_alignments_high_and_wrong_ones_low(verifier, tmp_path):
    tour_dir = tmp_path / "tour"
    generate_tour(tour_dir, SynthOptions(seed=TEST_SEED, rooms=5, panos_per_room=(2, 2)))
    tour = load_tour(tour_dir, layouts="gt")
    hypotheses = generate(tour.pano_ids, tour.layouts)
    labels = hypothesis_labels(hypotheses, tour)
    assert labels.sum() >= 5 and (~labels).sum() >= 50
    bevs = render_tour_bevs(tour)
    scores = verifier.score(hypotheses, tour, bevs)
    accepted = scores >= verifier.classification_threshold
    recall = accepted[labels].mean()
    false_positive_rate = accepted[~labels].mean()
    # Ranking: the chance that a right alignment outscores a wrong one (0.5 at random).
    auc = (scores[labels][:, None] > scores[~labels][None, :]).mean()
    # A random scorer accepts right and wrong alike: recall == false positive rate.
    # Shipped model (v15) on this tour: recall 0.86, false positive rate 0.011, AUC 0.997
    # (v14 gave 0.82 / 0.000 / 0.994, v4 0.82 / 0.000 / 0.997, v1 0.50 / 0.000 / 0.976).
    assert recall >= 0.6, (recall, false_positive_rate)
    assert false_positive_rate <= 0.03, (recall, false_positive_rate)
    assert auc >= 0.9, auc
    assert np.all((scores >= 0) & (scores <= 1))

    # score() maps the views' bytes through a lookup table; score_inputs() takes the [0, 1]
    # views that training sees. Both must give the model the same numbers.
    part = hypotheses.subset(np.arange(40))
    views = verifier_inputs(part, bevs, verifier.card.size, verifier.card.resolution_m,
                            verifier.card.channels, layouts=tour.layouts)  # fmt: skip
    geometry = geometry_inputs(part, tour, bevs, verifier.card.geometry_features)
    assert np.array_equal(verifier.score_inputs(views, geometry), scores[:40])
