"""Pose-graph optimisation: a known chain of poses with loop closures and one outlier edge."""

from __future__ import annotations

import numpy as np

from pipeline import conventions as cv
from pipeline.data import WDO, RoomLayout
from pipeline.posegraph import ACCEPT, REJECT, RoomShapes, estimate_poses
from tests.scenes import hypotheses_from_edges


def _aligned_errors(estimated: dict, truth: np.ndarray, pano_ids: list[str]):
    """Errors after moving the estimate's first pano onto the truth's (each component has its own frame)."""
    first = pano_ids[0]
    wTe = cv.compose(truth[0], cv.inverse(estimated[first]))
    placed = np.array([cv.compose(wTe, estimated[p]) for p in pano_ids])
    translation = np.linalg.norm(placed[:, :2] - truth[:, :2], axis=1)
    rotation = np.abs(cv.wrap_angle(placed[:, 2] - truth[:, 2]))
    return translation, rotation


def test_chain_with_loop_closures_and_one_outlier():
    rng = np.random.default_rng(3)
    n = 6
    pano_ids = [f"p{i}" for i in range(n)]
    truth = np.array([cv.pose(2.0 * i, 0.5 * np.sin(i), 0.4 * i) for i in range(n)])
    pairs = [(i, i + 1) for i in range(n - 1)] + [(0, 2), (1, 3), (2, 4), (3, 5), (0, 5)]
    edges = []
    for a, b in pairs:
        aTb = cv.between(truth[a], truth[b])
        noise = np.array([*rng.normal(0, 0.01, 2), rng.normal(0, np.deg2rad(0.2))])
        edges.append((a, b, aTb + noise))
    outlier = (1, 4, cv.compose(cv.between(truth[1], truth[4]), cv.pose(1.5, -1.0, np.deg2rad(25))))
    edges.append(outlier)
    hypotheses = hypotheses_from_edges(pano_ids, edges)
    result = estimate_poses(pano_ids, hypotheses, np.ones(len(edges)), threshold=0.5)

    assert result.components == [pano_ids]
    translation, rotation = _aligned_errors(result.wTi, truth, pano_ids)
    assert translation.max() < 0.05
    assert np.rad2deg(rotation.max()) < 0.5
    # The outlier is rejected, every good edge used; the graph error drops.
    assert not result.accepted[-1] and result.accepted[:-1].all()
    assert result.dropped_outliers == 1
    assert result.error_after < result.error_before


def test_components_largest_first_and_low_scores_ignored():
    pano_ids = ["a", "b", "c", "d", "e"]
    truth = np.array([cv.pose(i, 0, 0) for i in range(5)])
    edges = [(0, 1), (2, 3), (3, 4), (0, 4)]
    hypotheses = hypotheses_from_edges(
        pano_ids, [(a, b, cv.between(truth[a], truth[b])) for a, b in edges]
    )
    scores = np.array([0.99, 0.99, 0.99, 0.2])  # the (a, e) edge is below the threshold
    result = estimate_poses(pano_ids, hypotheses, scores, threshold=0.93)
    assert result.components == [["c", "d", "e"], ["a", "b"]]
    assert result.component_of == {"a": 1, "b": 1, "c": 0, "d": 0, "e": 0}
    np.testing.assert_allclose(cv.between(result.wTi["c"], result.wTi["e"]), [2, 0, 0], atol=1e-6)
    assert not result.accepted[3]


def test_nothing_verified_leaves_every_pano_alone():
    pano_ids = ["a", "b", "c"]
    hypotheses = hypotheses_from_edges(pano_ids, [(0, 1, cv.pose(1, 0, 0))])
    result = estimate_poses(pano_ids, hypotheses, np.array([0.1]), threshold=0.93)
    assert result.components == [["a"], ["b"], ["c"]]
    assert not result.accepted.any()


def _square_room(half: float) -> RoomLayout:
    polygon = np.array([[-half, -half], [half, -half], [half, half], [-half, half]])
    return RoomLayout("room", polygon, np.ones(4), [], 1.45, 2.5, "gt")


def test_a_join_that_puts_a_wall_through_free_floor_is_refused():
    # Three rooms in a row (a and b 6 m wide, c 4 m), each pano at its room's centre. The
    # heaviest edge is wrong: it puts c's whole room inside a's. Right edges a-b and b-c
    # place c where it is; only the clash test can tell them apart.
    pano_ids = ["a", "b", "c"]
    truth = np.array([cv.pose(0, 0, 0), cv.pose(6.2, 0, 0), cv.pose(11.4, 0, 0)])
    layouts = [_square_room(3.0), _square_room(3.0), _square_room(2.0)]
    right = [(0, 1, cv.between(truth[0], truth[1])), (1, 2, cv.between(truth[1], truth[2]))]
    wrong = (0, 2, cv.pose(0.0, 0.0, 0.0))
    hypotheses = hypotheses_from_edges(pano_ids, [*right, wrong])
    scores = np.array([0.9, 0.9, 0.99])

    blind = estimate_poses(pano_ids, hypotheses, scores, threshold=0.5)
    assert blind.accepted[2]  # without layouts the heaviest edge wins
    result = estimate_poses(
        pano_ids, hypotheses, scores, threshold=0.5, rooms=RoomShapes.of(layouts)
    )
    assert result.components == [pano_ids]
    assert result.accepted.tolist() == [True, True, False]
    assert result.refused_clashes == 1
    translation, rotation = _aligned_errors(result.wTi, truth, pano_ids)
    assert translation.max() < 1e-3 and rotation.max() < 1e-6


def test_rooms_side_by_side_do_not_clash():
    # Two rooms across a 0.2 m wall: touching, not clashing, so the join is kept.
    pano_ids = ["a", "b"]
    edge = (0, 1, cv.pose(6.2, 0.0, 0.0))
    result = estimate_poses(
        pano_ids,
        hypotheses_from_edges(pano_ids, [edge]),
        np.array([0.9]),
        threshold=0.5,
        rooms=RoomShapes.of([_square_room(3.0), _square_room(3.0)]),
    )
    assert result.components == [pano_ids] and result.refused_clashes == 0


def test_an_opening_is_no_wall():
    # Pano b stands in an open-plan space: its layout closes the space with a virtual
    # boundary (an opening) that runs through the free floor pano a sees. Without the
    # opening that boundary would be a wall through a's floor and the join refused.
    pano_ids = ["a", "b"]
    polygon_a = np.array([[-3.0, -5.0], [3.0, -5.0], [3.0, 5.0], [-3.0, 5.0]])
    room_a = RoomLayout("a", polygon_a, np.ones(4), [], 1.45, 2.5, "gt")
    polygon_b = np.array([[1.5, -5.0], [3.0, -5.0], [3.0, 5.0], [1.5, 5.0]])
    opening = WDO("opening", np.array([1.5, 5.0]), np.array([1.5, -5.0]))
    hypotheses = hypotheses_from_edges(pano_ids, [(0, 1, cv.pose(0.0, 0.0, 0.0))])

    def join(wdos: list) -> int:
        room_b = RoomLayout("b", polygon_b, np.ones(4), wdos, 1.45, 2.5, "gt")
        result = estimate_poses(
            pano_ids,
            hypotheses,
            np.array([0.9]),
            threshold=0.5,
            rooms=RoomShapes.of([room_a, room_b]),
        )
        return result.refused_clashes

    assert join([]) == 1
    assert join([opening]) == 0


def test_an_annotators_decisions_override_the_verifier():
    # The three rooms in a row again, without layouts: the heaviest edge (wrong) puts c
    # inside a. Rejecting it leaves the right path; accepting a right edge that scored
    # below the threshold makes it an edge, joined first.
    pano_ids = ["a", "b", "c"]
    truth = np.array([cv.pose(0, 0, 0), cv.pose(6.2, 0, 0), cv.pose(11.4, 0, 0)])
    right = [(0, 1, cv.between(truth[0], truth[1])), (1, 2, cv.between(truth[1], truth[2]))]
    hypotheses = hypotheses_from_edges(pano_ids, [*right, (0, 2, cv.pose(0.0, 0.0, 0.0))])
    scores = np.array([0.9, 0.1, 0.99])

    blind = estimate_poses(pano_ids, hypotheses, scores, threshold=0.5)
    assert blind.accepted.tolist() == [True, False, True]
    decisions = np.array([0, ACCEPT, REJECT], dtype=np.int8)
    result = estimate_poses(pano_ids, hypotheses, scores, threshold=0.5, decisions=decisions)
    assert result.components == [pano_ids]
    assert result.accepted.tolist() == [True, True, False]
    translation, rotation = _aligned_errors(result.wTi, truth, pano_ids)
    assert translation.max() < 1e-3 and rotation.max() < 1e-6
    assert [e.forced for e in result.edges] == [False, True]


def test_an_accepted_edge_is_kept_through_a_clash():
    # The annotator's word stands even where the clash test would refuse the join.
    pano_ids = ["a", "b"]
    hypotheses = hypotheses_from_edges(pano_ids, [(0, 1, cv.pose(0.5, 0.0, 0.0))])
    rooms = RoomShapes.of([_square_room(3.0), _square_room(2.0)])
    refused = estimate_poses(pano_ids, hypotheses, np.array([0.9]), threshold=0.5, rooms=rooms)
    assert refused.refused_clashes == 1 and refused.components == [["a"], ["b"]]
    kept = estimate_poses(
        pano_ids,
        hypotheses,
        np.array([0.9]),
        threshold=0.5,
        rooms=rooms,
        decisions=np.array([ACCEPT], dtype=np.int8),
    )
    assert kept.components == [pano_ids] and kept.refused_clashes == 0
