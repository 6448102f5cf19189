"""Alignment hypotheses and oracle labels on a hand-made two-room scene with known poses."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline import conventions as cv
from pipeline.data import WDO, RoomLayout
from pipeline.hypotheses import Hypotheses, dominant_axis, generate, pair_hypotheses
from pipeline.tour import load_tour
from pipeline.verifiers.oracle import (
    OracleVerifier,
    hypothesis_labels,
    oracle_labels,
    tolerance_share,
    true_relative_poses,
)
from tests.scenes import two_room_scene, write_tour


@pytest.fixture
def tour(tmp_path):
    rooms, panos = two_room_scene()
    return load_tour(write_tour(tmp_path / "tour", rooms, panos), layouts="gt")


def _index(tour, pano_id):
    return tour.pano_ids.index(pano_id)


def test_right_hypotheses_are_generated_and_labelled_right(tour):
    hypotheses = generate(tour.pano_ids, tour.layouts)
    truth = true_relative_poses(hypotheses, tour)
    labels = hypothesis_labels(hypotheses, tour)
    a = _index(tour, "floor_01_partial_room_01_pano_1")
    b = _index(tour, "floor_01_partial_room_02_pano_2")
    c = _index(tour, "floor_01_partial_room_01_pano_3")

    # Across the wall: the door, rotation case 180, lands within 2 cm and 0.1 deg of the truth.
    across = np.flatnonzero(
        ((hypotheses.pano_a == a) & (hypotheses.pano_b == b))
        & (hypotheses.wdo_type == "door")
        & (hypotheses.rotation_case == 180)
    )
    assert len(across) == 1
    k = across[0]
    assert np.linalg.norm(hypotheses.aTb[k, :2] - truth[k, :2]) < 0.02
    assert abs(cv.wrap_angle(hypotheses.aTb[k, 2] - truth[k, 2])) < np.deg2rad(0.1)
    assert labels[k]

    # Same room: door and window both give the exact relative pose (case 0).
    same_room = np.flatnonzero(
        (hypotheses.pano_a == a) & (hypotheses.pano_b == c) & (hypotheses.rotation_case == 0)
    )
    assert {str(t) for t in hypotheses.wdo_type[same_room]} == {"door", "window"}
    np.testing.assert_allclose(hypotheses.aTb[same_room], truth[same_room], atol=1e-6)
    assert labels[same_room].all()

    # The other rotation of the same W/D/O pair is wrong, and the oracle says so.
    flipped = np.flatnonzero(
        (hypotheses.pano_a == a) & (hypotheses.pano_b == c) & (hypotheses.wdo_type == "door")
        & (hypotheses.rotation_case == 180)
    )  # fmt: skip
    assert len(flipped) == 1 and not labels[flipped[0]]
    # Every hypothesis the oracle calls right really is within its tolerances.
    assert OracleVerifier().score(hypotheses, tour, {}).sum() == labels.sum() >= 4


def test_windows_align_only_within_a_room(tour):
    hypotheses = generate(tour.pano_ids, tour.layouts)
    windows = hypotheses.wdo_type == "window"
    assert windows.sum() == 3  # one window pair per pano pair
    assert set(hypotheses.rotation_case[windows]) == {0}
    assert set(hypotheses.rotation_case[hypotheses.wdo_type == "door"]) == {0, 180}


def test_width_ratio_prunes_pairs():
    def layout(pano_id: str, width: float) -> RoomLayout:
        square = np.array([[-2, -2], [2, -2], [2, 2], [-2, 2]], dtype=float)
        door = WDO("door", np.array([2.0, -width / 2]), np.array([2.0, width / 2]))
        return RoomLayout(pano_id, square, np.ones(4), [door], 1.5, 2.5, "gt")

    for width_b, expected in ((0.7, 2), (0.5, 0)):  # ratios 0.78 (kept) and 0.56 (pruned)
        pair = pair_hypotheses(0, layout("a", 0.9), 0.0, 1, layout("b", width_b), 0.0)
        assert (0 if pair is None else len(pair)) == expected


def test_oracle_tolerances():
    true = np.array([[1.0, 2.0, 0.5]] * 4)
    estimated = true.copy()
    estimated[1, 2] += np.deg2rad(8.0)  # too much for a door
    estimated[2, 2] += np.deg2rad(8.0)  # fine for an opening (< 9 deg)
    estimated[3, 0] += 0.36 * 1.5  # 0.36 camera heights: too far
    labels = oracle_labels(estimated, true, ["door", "door", "opening", "window"], 1.5)
    assert labels.tolist() == [True, False, True, False]
    # The same errors as shares of the tolerances: 8/7, 8/9 and 0.36/0.35 of them.
    share = tolerance_share(estimated, true, ["door", "door", "opening", "window"], 1.5)
    np.testing.assert_allclose(share, [0.0, 8 / 7, 8 / 9, 0.36 / 0.35])
    assert ((share < 1) == labels).all()


def test_dominant_axis_is_modulo_90_degrees():
    square = np.array([[0, 0], [2, 0], [2, 1], [0, 1]], dtype=float)
    for angle in (0.0, 10.0, 37.0, 80.0):
        rotation = cv.rotation_matrix(np.deg2rad(angle))
        axis = np.rad2deg(dominant_axis(square @ rotation.T))
        assert abs(((axis - angle) + 45) % 90 - 45) < 1e-6


def test_training_perturbations_stay_inside_or_outside_the_tolerances():
    from pipeline.training.dataset import _perturbed

    n = 400
    types = np.array(["door", "window", "opening", "door"] * (n // 4))
    true = np.column_stack([np.linspace(-2, 2, n), np.linspace(1, 3, n), np.linspace(-3, 3, n)])
    positives = Hypotheses(
        ["a", "b"], *(np.zeros(n, int),) * 2, types, *(np.zeros(n, int),) * 2,
        np.full(n, 180), true.copy(), np.zeros(n), np.ones(n),
    )  # fmt: skip
    rng = np.random.default_rng(0)
    for jitter, near_miss in ((0.4, (1.3, 3.0)), (0.9, (1.1, 3.0))):
        inside = _perturbed(positives, true, 1.5, rng, False, jitter, near_miss)
        outside = _perturbed(positives, true, 1.5, rng, True, jitter, near_miss)
        share_in = tolerance_share(inside.aTb, true, types, 1.5)
        share_out = tolerance_share(outside.aTb, true, types, 1.5)
        assert share_in.max() <= jitter and share_in.max() > 0.8 * jitter
        assert share_out.min() >= near_miss[0] - 1e-9 and share_out.max() <= near_miss[1] + 1e-9
        assert oracle_labels(inside.aTb, true, types, 1.5).all()
        assert not oracle_labels(outside.aTb, true, types, 1.5).any()
