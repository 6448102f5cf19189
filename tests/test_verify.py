"""Verifiers: the ONNX runner (with a tiny model built here) and the geometric verifier."""

from __future__ import annotations

import json

import cv2
import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper

from pipeline import bev as bev_lib
from pipeline import conventions as cv
from pipeline.bev import PanoBEV
from pipeline.data import ModelError
from pipeline.files import file_sha256
from pipeline.hypotheses import Hypotheses
from pipeline.verifiers.inputs import verifier_inputs
from pipeline.verifiers.onnx import OnnxVerifier

SIZE = 32
RESOLUTION = 0.25


def _agreement_model(path, size=SIZE):
    """p(match) = sigmoid(40 * (0.08 - mean |floor_a - floor_b|)): high when the views agree."""
    inputs = helper.make_tensor_value_info("bev", TensorProto.FLOAT, ["n", 6, size, size])
    output = helper.make_tensor_value_info("p", TensorProto.FLOAT, ["n"])
    constants = [
        helper.make_tensor("s0", TensorProto.INT64, [1], [0]),
        helper.make_tensor("s3", TensorProto.INT64, [1], [3]),
        helper.make_tensor("s6", TensorProto.INT64, [1], [6]),
        helper.make_tensor("axis", TensorProto.INT64, [1], [1]),
        helper.make_tensor("tau", TensorProto.FLOAT, [], [0.08]),
        helper.make_tensor("gain", TensorProto.FLOAT, [], [40.0]),
    ]
    nodes = [
        helper.make_node("Slice", ["bev", "s0", "s3", "axis"], ["a"]),
        helper.make_node("Slice", ["bev", "s3", "s6", "axis"], ["b"]),
        helper.make_node("Sub", ["a", "b"], ["d"]),
        helper.make_node("Abs", ["d"], ["ad"]),
        helper.make_node("ReduceMean", ["ad"], ["m"], axes=[1, 2, 3], keepdims=0),
        helper.make_node("Sub", ["tau", "m"], ["margin"]),
        helper.make_node("Mul", ["gain", "margin"], ["logit"]),
        helper.make_node("Sigmoid", ["logit"], ["p"]),
    ]
    graph = helper.make_graph(nodes, "agreement", [inputs], [output], initializer=constants)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)])
    model.ir_version = 8
    onnx.checker.check_model(model)
    onnx.save(model, path)


def _write_card(model_path, size=SIZE, sha=None):
    card = {
        "sha256": sha or file_sha256(model_path),
        "input": {
            "name": "bev",
            "size": size,
            "resolution_m": RESOLUTION,
            "channels": ["floor_a", "floor_b"],
        },
        "threshold": 0.5,
    }
    model_path.with_suffix(".json").write_text(json.dumps(card))


def _scene_bevs():
    """Pano a's floor is a random texture; pano b's is the same floor seen from b."""
    rng = np.random.default_rng(0)
    texture = cv2.resize(
        rng.integers(0, 255, (25, 25, 3), dtype=np.uint8), (500, 500), interpolation=cv2.INTER_CUBIC
    )
    mask = np.full((500, 500), 255, np.uint8)
    aTb = cv.pose(0.8, -0.5, np.deg2rad(40))
    floor_b = bev_lib.warp_to(texture, cv.inverse(aTb), 0.02, 500, 0.02)
    bevs = {
        "a": PanoBEV(texture, mask, texture, mask),
        "b": PanoBEV(floor_b, mask, floor_b, mask),
    }
    wrong = cv.compose(aTb, cv.pose(1.0, 0.6, np.deg2rad(30)))
    n = 2
    hypotheses = Hypotheses(
        ["a", "b"], np.zeros(n, int), np.ones(n, int), np.array(["door", "door"]), np.zeros(n, int),
        np.zeros(n, int), np.zeros(n, int), np.array([aTb, wrong]), np.zeros(n), np.ones(n),
    )  # fmt: skip
    return bevs, hypotheses


def test_onnx_runner_scores_the_right_alignment_high(tmp_path):
    model = tmp_path / "verifier.onnx"
    _agreement_model(model)
    _write_card(model)
    bevs, hypotheses = _scene_bevs()
    scores = OnnxVerifier(model, batch_size=1).score(hypotheses, None, bevs)
    assert scores[0] > 0.8 and scores[1] < 0.1, scores


def test_verifier_inputs_are_the_aligned_views(tmp_path):
    bevs, hypotheses = _scene_bevs()
    inputs = verifier_inputs(hypotheses, bevs, SIZE, RESOLUTION, ["floor_a", "floor_b"])
    assert inputs.shape == (2, 6, SIZE, SIZE) and inputs.dtype == np.float32
    # Under the right pose b's warped floor equals a's away from the border.
    inner = slice(4, SIZE - 8)
    right = np.abs(inputs[0, :3, inner, inner] - inputs[0, 3:, inner, inner]).mean()
    wrong = np.abs(inputs[1, :3, inner, inner] - inputs[1, 3:, inner, inner]).mean()
    assert right < 0.03 < wrong


def test_model_card_mismatches_are_refused(tmp_path):
    model = tmp_path / "verifier.onnx"
    _agreement_model(model)
    _write_card(model, sha="0" * 64)
    with pytest.raises(ModelError, match="sha256"):
        OnnxVerifier(model)
    _write_card(model, size=64)
    with pytest.raises(ModelError, match="does not match its card"):
        OnnxVerifier(model)
    model.with_suffix(".json").unlink()
    with pytest.raises(ModelError, match="model card missing"):
        OnnxVerifier(model)


def test_geometric_verifier_ranks_right_alignments_first(tmp_path):
    from pipeline import bev
    from pipeline.hypotheses import generate
    from pipeline.tour import load_tour
    from pipeline.verifiers.geometric import FEATURES, GeometricVerifier, geometric_features
    from pipeline.verifiers.oracle import hypothesis_labels
    from tests.scenes import two_room_scene, write_tour

    rooms, panos = two_room_scene()
    tour = load_tour(write_tour(tmp_path / "tour", rooms, panos), "gt")
    hypotheses = generate(tour.pano_ids, tour.layouts)
    bevs = bev.render_tour_bevs(tour)
    scores = GeometricVerifier().score(hypotheses, tour, bevs)
    labels = hypothesis_labels(hypotheses, tour)
    for pair in {(a, b) for a, b in zip(hypotheses.pano_a, hypotheses.pano_b, strict=True)}:
        rows = (hypotheses.pano_a == pair[0]) & (hypotheses.pano_b == pair[1])
        assert scores[rows & labels].min() > scores[rows & ~labels].max() + 0.05
    features = geometric_features(hypotheses, tour, bevs)
    iou = features[:, FEATURES.index("iou")]
    same_room_right = labels & (hypotheses.rotation_case == 0)
    np.testing.assert_allclose(
        iou[same_room_right], 1.0, atol=0.02
    )  # the same room, placed exactly
    assert (iou[labels & (hypotheses.rotation_case == 180)] < 0.01).all()  # rooms side by side


def _geometry_model(path, size=SIZE, features=16):
    """Two inputs, like a model with a geometry input; p(match) = sigmoid(20 * (iou - 0.5))."""
    bev_input = helper.make_tensor_value_info("bev", TensorProto.FLOAT, ["n", 6, size, size])
    geometry = helper.make_tensor_value_info("geometry", TensorProto.FLOAT, ["n", features])
    output = helper.make_tensor_value_info("p", TensorProto.FLOAT, ["n"])
    constants = [
        helper.make_tensor("s0", TensorProto.INT64, [1], [0]),
        helper.make_tensor("s1", TensorProto.INT64, [1], [1]),
        helper.make_tensor("axis", TensorProto.INT64, [1], [1]),
        helper.make_tensor("half", TensorProto.FLOAT, [], [0.5]),
        helper.make_tensor("gain", TensorProto.FLOAT, [], [20.0]),
    ]
    nodes = [
        helper.make_node("Slice", ["geometry", "s0", "s1", "axis"], ["iou"]),
        helper.make_node("Sub", ["iou", "half"], ["margin"]),
        helper.make_node("Mul", ["gain", "margin"], ["logit2d"]),
        helper.make_node("Squeeze", ["logit2d", "s1"], ["flat"]),
        helper.make_node("Sigmoid", ["flat"], ["p"]),
    ]
    graph = helper.make_graph(nodes, "geometry", [bev_input, geometry], [output], constants)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)])
    model.ir_version = 8
    onnx.save(model, path)


def test_onnx_runner_feeds_the_geometry_input(tmp_path):
    from pipeline import bev
    from pipeline.hypotheses import generate
    from pipeline.tour import load_tour
    from pipeline.verifiers.geometric import FEATURES, geometric_features
    from tests.scenes import two_room_scene, write_tour

    model = tmp_path / "verifier.onnx"
    _geometry_model(model)
    _write_card(model)
    # A two-input model whose card names no geometry input is refused.
    with pytest.raises(ModelError, match="2 inputs"):
        OnnxVerifier(model)
    card = json.loads(model.with_suffix(".json").read_text())
    names = [*FEATURES, "case_180", "door", "window", "opening"]
    card["input"]["geometry"] = {"name": "geometry", "features": names}
    model.with_suffix(".json").write_text(json.dumps(card))
    verifier = OnnxVerifier(model, batch_size=7)

    rooms, panos = two_room_scene()
    tour = load_tour(write_tour(tmp_path / "tour", rooms, panos), "gt")
    hypotheses = generate(tour.pano_ids, tour.layouts)
    bevs = bev.render_tour_bevs(tour)
    iou = geometric_features(hypotheses, tour, bevs)[:, FEATURES.index("iou")]
    expected = 1.0 / (1.0 + np.exp(-20.0 * (iou - 0.5)))
    np.testing.assert_allclose(verifier.score(hypotheses, tour, bevs), expected, atol=1e-5)

    # A card naming a feature this pipeline cannot compute is refused, naming it.
    card["input"]["geometry"]["features"] = ["iou", "sky_colour", *names[2:]]
    model.with_suffix(".json").write_text(json.dumps(card))
    with pytest.raises(ModelError, match="sky_colour"):
        OnnxVerifier(model)
    # One naming fewer features than the model takes is refused too.
    card["input"]["geometry"]["features"] = names[:-1]
    model.with_suffix(".json").write_text(json.dumps(card))
    with pytest.raises(ModelError, match="does not match its card"):
        OnnxVerifier(model)


def test_the_learned_verifier_is_the_default_when_its_model_is_present(tmp_path):
    from pipeline.options import ReconstructOptions
    from pipeline.verifiers import default_verifier_name

    model = tmp_path / "verifier.onnx"
    assert default_verifier_name(ReconstructOptions(), model) == "geometric"
    model.write_bytes(b"model")
    assert default_verifier_name(ReconstructOptions(), model) == "onnx"
    # A model named explicitly is meant to be used, shipped one or not.
    named = ReconstructOptions(model=str(tmp_path / "other.onnx"))
    assert default_verifier_name(named, tmp_path / "absent.onnx") == "onnx"


def _lab(rgb_linear: np.ndarray) -> np.ndarray:
    """(P, 3) linear RGB in [0, 1] -> OpenCV's 8-bit CIELAB, as the BEV floors give it."""
    srgb = np.where(
        rgb_linear <= 0.0031308, 12.92 * rgb_linear, 1.055 * rgb_linear ** (1 / 2.4) - 0.055
    )
    bgr = np.clip(np.round(srgb[:, ::-1] * 255), 0, 255).astype(np.uint8)[None]
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2LAB)[0].astype(np.float32)


def test_two_way_door_colours_cancel_each_cameras_exposure_and_balance():
    """A camera exposes and balances for its own room: seen through a right door, the other
    room's floor differs one way by the two cameras' gains, and the two ways cancel."""
    from pipeline.verifiers.geometric import _door_view_colour, _two_way

    rng = np.random.default_rng(0)
    wood = np.clip(np.array([0.35, 0.22, 0.12]) * rng.uniform(0.8, 1.2, (300, 1)), 0, 1)
    carpet = np.clip(np.array([0.25, 0.25, 0.27]) * rng.uniform(0.8, 1.2, (300, 1)), 0, 1)
    tile = np.clip(np.array([0.6, 0.6, 0.55]) * rng.uniform(0.9, 1.1, (300, 1)), 0, 1)
    gain_a = np.array([1.6, 1.45, 1.2])  # a's room is dim and warm-lit: a opens up, cools
    gain_b = np.array([0.8, 0.85, 1.0])

    def direction(this_camera, other_camera, material):
        return _door_view_colour(_lab(material * this_camera), _lab(material * other_camera), 300)

    # Right: a sees b's carpet through the door, b sees a's wood.
    forward = direction(gain_a, gain_b, carpet)
    backward = direction(gain_b, gain_a, wood)
    exposure, lightness, chroma, both = _two_way(forward, backward)
    for one_way in (forward, backward):  # each way alone: far apart
        assert one_way.features[1] > 0.3 and one_way.features[2] > 0.2
    assert max(exposure, lightness) < 0.03 and both == 1.0
    # Chroma scales with lightness, so a gain shifts a*b* by more for a coloured floor.
    assert chroma < 0.5 * min(forward.features[0], backward.features[0])
    # Wrong: b's frame put where a sees tile through the door (another room's floor).
    wrong_forward = _door_view_colour(_lab(tile * gain_a), _lab(carpet * gain_b), 300)
    wrong = _two_way(wrong_forward, backward)
    assert wrong[0] > 0.2 and wrong[1] > 0.3


class _RecordingVerifier:
    """Scores whatever it is given 0.9 and keeps how many it was given."""

    name = "recording"
    default_threshold = 0.5

    def __init__(self):
        self.given: list[int] = []

    def score(self, hypotheses, tour, bevs, progress=None):
        self.given.append(len(hypotheses))
        return np.full(len(hypotheses), 0.9)


def test_hypotheses_whose_rooms_clash_score_zero_without_the_verifier(tmp_path):
    from pipeline.tour import load_tour
    from pipeline.verifiers.oracle import OracleVerifier
    from pipeline.verify import clashing, score_hypotheses
    from tests.scenes import hypotheses_from_edges, two_room_scene, write_tour

    rooms, panos = two_room_scene()  # room 1 [0, 4] x [0, 3], room 2 [4.12, 7.12] x [0, 3]
    tour = load_tour(write_tour(tmp_path / "tour", rooms, panos), "gt")
    a, b = (tour.pano_ids.index(pano.pano_id) for pano in panos[:2])
    wTa, wTb = panos[0].wTi, panos[1].wTi

    def room_2_moved(dx: float, dy: float, turn_deg: float = 0.0) -> np.ndarray:
        """Room 2 turned about its centre, then moved: pano b's pose in a's frame."""
        centre = cv.pose(5.62, 1.5, 0.0)
        move = cv.compose(cv.pose(dx, dy, np.deg2rad(turn_deg)), cv.inverse(centre))
        return cv.between(wTa, cv.compose(cv.compose(centre, move), wTb))

    hypotheses = hypotheses_from_edges(
        tour.pano_ids,
        [
            (a, b, cv.between(wTa, wTb)),  # the right one
            (a, b, room_2_moved(-3.6, 0.8)),  # room 2 in room 1, a wall across its floor
            (a, b, room_2_moved(-3.0, 1.0, 30.0)),  # turned, walls across each other's floor
            # room 2 over room 1 but each wall within 0.5 m of the other room's, or outside
            # it, over more than 70 % of its length: no clash (the test is for walls standing
            # deep in a floor, not for overlap)
            (a, b, room_2_moved(-2.5, 0.0)),
        ],
    )
    clash = clashing(hypotheses, tour)
    np.testing.assert_array_equal(clash, [False, True, True, False])

    verifier = _RecordingVerifier()
    scored = score_hypotheses(verifier, hypotheses, tour, bevs={})
    assert verifier.given == [2]  # the verifier saw only the two others
    np.testing.assert_array_equal(scored.refuted, clash)
    np.testing.assert_array_equal(scored.scores, [0.9, 0.0, 0.0, 0.9])
    np.testing.assert_array_equal(scored.labels, [True, False, False, False])

    # The oracle knows the truth: it scores every hypothesis.
    oracle = score_hypotheses(OracleVerifier(), hypotheses, tour, bevs={})
    assert not oracle.refuted.any()
    np.testing.assert_array_equal(oracle.scores, [1.0, 0.0, 0.0, 0.0])
