"""The whole-floor assembly: hand-made floors where the pairwise scores prefer a wrong
alignment and the floor refutes it."""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
import pytest

from pipeline import conventions as cv
from pipeline.assemble import Assembler, AssembleSettings, assemble, evidence_weights
from pipeline.data import WDO, RoomLayout
from pipeline.export import review_order
from pipeline.hypotheses import Hypotheses
from pipeline.posegraph import ACCEPT, PoseGraphResult, estimate_poses
from pipeline.quality import Verdict, assess
from pipeline.stitch import stitch_floorplan
from tests.scenes import hypotheses_from_edges


def _room(half_x: float, half_y: float, wdos: list[WDO] = ()) -> RoomLayout:
    """A rectangular room centred on its pano."""
    polygon = np.array([[-half_x, -half_y], [half_x, -half_y], [half_x, half_y], [-half_x, half_y]])
    return RoomLayout("p", polygon, np.ones(4), list(wdos), 1.5, 2.6, "gt")


def _hypotheses(pano_ids: list[str], edges: list[tuple[int, int, np.ndarray]]) -> Hypotheses:
    """Door hypotheses across a wall (rotation case 180), 1.5 m from the cameras."""
    return hypotheses_from_edges(pano_ids, edges, rotation_case=180, wdo_range_m=1.5)


def _row_of_rooms(count: int, width: float = 4.0, wall: float = 0.2):
    """Rooms side by side along x, a pano at each centre: their true poses."""
    return np.array([cv.pose(k * (width + wall), 0.0, 0.0) for k in range(count)])


def _placed_right(result, truth: np.ndarray, hypotheses: Hypotheses, members: list[int]):
    """Do the chosen hypotheses place ``members`` as ``truth`` does (one group)?"""
    group = next(g for g in result.groups if members[0] in g)
    assert set(members) <= set(group)
    poses = result.poses
    for p in members:
        expected = cv.between(truth[members[0]], truth[p])
        found = cv.between(poses[members[0]], poses[p])
        assert np.allclose(found, expected, atol=1e-6), (p, found, expected)


def test_a_room_in_another_rooms_free_floor_is_refuted():
    # Rooms a, b (4 m) and c (2.4 m) in a row. The best-scored hypothesis is wrong: it puts
    # c inside a, its walls deep in a's free floor. a-b and b-c, scored lower, place c
    # where it is.
    pano_ids = ["a", "b", "c"]
    truth = np.array([cv.pose(0, 0, 0), cv.pose(4.2, 0, 0), cv.pose(7.6, 0, 0)])
    layouts = [_room(2.0, 1.5), _room(2.0, 1.5), _room(1.2, 1.5)]
    right = [(0, 1, cv.between(truth[0], truth[1])), (1, 2, cv.between(truth[1], truth[2]))]
    wrong = (0, 2, cv.pose(0.1, 0.0, 0.0))
    hypotheses = _hypotheses(pano_ids, [*right, wrong])
    scores = np.array([0.9, 0.9, 0.99])
    result = assemble(pano_ids, hypotheses, scores, layouts)
    assert result.selected.tolist() == [True, True, False]
    _placed_right(result, truth, hypotheses, [0, 1, 2])


def test_two_rooms_laid_across_each_other_are_refuted_where_layouts_are_annotated():
    # Rooms a and b (4 x 3 m) side by side, c (3 x 3 m) beyond b. The best-scored
    # hypothesis is wrong: it lays c over a's far end, 0.8 m deep. No wall stands deep in
    # the other's floor over 30 % of its length (the clash test), but a quarter of c's
    # floor is a's: annotated rooms do not overlap so.
    pano_ids = ["a", "b", "c"]
    truth = np.array([cv.pose(0, 0, 0), cv.pose(4.2, 0, 0), cv.pose(7.9, 0, 0)])
    layouts = [_room(2.0, 1.5), _room(2.0, 1.5), _room(1.5, 1.5)]
    right = [(0, 1, cv.between(truth[0], truth[1])), (1, 2, cv.between(truth[1], truth[2]))]
    wrong = (0, 2, cv.pose(-2.7, 0.0, 0.0))
    hypotheses = _hypotheses(pano_ids, [*right, wrong])
    scores = np.array([0.95, 0.95, 0.99])
    result = assemble(pano_ids, hypotheses, scores, layouts)
    assert result.selected.tolist() == [True, True, False]
    _placed_right(result, truth, hypotheses, [0, 1, 2])
    # without the overlap's limit the wrong one wins: the clash test alone lets it through
    unlimited = AssembleSettings(annotated={**AssembleSettings().annotated, "overlap_share": 1.0})
    result = assemble(pano_ids, hypotheses, scores, layouts, settings=unlimited)
    assert result.selected.tolist() == [True, False, True]


def test_a_cycle_of_agreeing_alignments_beats_a_stronger_lone_one():
    # Four rooms in a 2x2 block; every right alignment (four sides and both diagonals
    # through the block's corner doors) scores 0.9. A wrong one, 0.97, puts d far away
    # (clear of every room, so the clash test alone cannot refute it). The cycles agree.
    pano_ids = ["a", "b", "c", "d"]
    truth = np.array(
        [cv.pose(0, 0, 0), cv.pose(4.2, 0, 0), cv.pose(0, 3.2, 0), cv.pose(4.2, 3.2, 0)]
    )
    layouts = [_room(2.0, 1.5) for _ in pano_ids]
    pairs = [(0, 1), (0, 2), (1, 3), (2, 3), (0, 3), (1, 2)]
    right = [(i, j, cv.between(truth[i], truth[j])) for i, j in pairs]
    wrong = (0, 3, cv.pose(-9.0, 0.0, np.pi / 2))
    hypotheses = _hypotheses(pano_ids, [*right, wrong])
    scores = np.array([0.9] * len(right) + [0.97])
    result = assemble(pano_ids, hypotheses, scores, layouts)
    assert not result.selected[-1]
    assert result.selected[:-1].all()
    _placed_right(result, truth, hypotheses, [0, 1, 2, 3])
    # the threshold's way keeps the wrong, stronger edge
    threshold_way = estimate_poses(pano_ids, hypotheses, scores, threshold=0.9)
    assert threshold_way.accepted[-1]


def test_one_door_claimed_by_two_rooms():
    # A hallway h with two doors; rooms r1 and r2 behind them. Each room's hypotheses fit
    # both doors (one door width); the scores put both rooms behind door 1. Only one room
    # fits there: the floor gives door 2 to the other.
    pano_ids = ["h", "r1", "r2"]
    truth = np.array([cv.pose(0, 0, 0), cv.pose(-2.0, 2.7, 0), cv.pose(2.3, 2.7, 0)])
    layouts = [_room(4.5, 1.0), _room(2.0, 1.5), _room(2.0, 1.5)]
    behind_door_1 = cv.between(truth[0], truth[1])
    behind_door_2 = cv.between(truth[0], truth[2])
    edges = [
        (0, 1, behind_door_1),  # right
        (0, 1, behind_door_2),  # wrong
        (0, 2, behind_door_1),  # wrong, the best scored
        (0, 2, behind_door_2),  # right
    ]
    hypotheses = _hypotheses(pano_ids, edges)
    scores = np.array([0.95, 0.85, 0.97, 0.9])
    result = assemble(pano_ids, hypotheses, scores, layouts)
    assert len(result.groups) == 1
    # one room per door, whichever the scores preferred
    placed = {tuple(np.round(cv.between(result.poses[0], result.poses[k])[:2], 3)) for k in (1, 2)}
    assert len(placed) == 2
    assert result.selected.sum() == 2


def test_a_room_joined_only_by_low_scores_is_placed_where_the_floor_leaves_it_room():
    # Rooms a, b, c in a row. c's two alignments to b (its door and a window beside it)
    # score 0.3 and 0.25, below any threshold, and nothing contradicts them: the floor has
    # one place for c, and c is placed there.
    pano_ids = ["a", "b", "c"]
    truth = _row_of_rooms(3)
    layouts = [_room(2.0, 1.5) for _ in pano_ids]
    b_c = cv.between(truth[1], truth[2])
    edges = [(0, 1, cv.between(truth[0], truth[1])), (1, 2, b_c), (1, 2, b_c)]
    scores = np.array([0.95, 0.3, 0.25])
    result = assemble(pano_ids, _hypotheses(pano_ids, edges), scores, layouts)
    assert result.completed == 1 and len(result.groups) == 1
    _placed_right(result, truth, _hypotheses(pano_ids, edges), [0, 1, 2])
    # the pass is a setting of its own where layouts are annotated, as the others are
    off = AssembleSettings(annotated={"complete": False})
    kept_apart = assemble(pano_ids, _hypotheses(pano_ids, edges), scores, layouts, off)
    assert kept_apart.completed == 0 and len(kept_apart.groups) == 2
    # one such alignment alone is not enough: often the only match left is a wrong one
    alone = assemble(pano_ids, _hypotheses(pano_ids, edges[:2]), scores[:2], layouts)
    assert alone.completed == 0 and len(alone.groups) == 2
    # where the floor leaves c two places, c stays apart
    edges.append((1, 2, cv.pose(0.0, 3.2, 0.0)))
    scores = np.array([0.95, 0.3, 0.25, 0.3])
    apart = assemble(pano_ids, _hypotheses(pano_ids, edges), scores, layouts)
    assert apart.completed == 0 and len(apart.groups) == 2


def test_a_place_out_only_by_a_window_into_a_wall_keeps_predicted_rooms_apart():
    # The completion scene, with a window in c's far wall and a third place for c, beside a,
    # where that window would look into a's room. With predicted layouts the place still
    # counts: the floor does not leave c one place, and c stays apart. Where layouts are
    # annotated such places do not count, and c is joined at its one clear place.
    pano_ids = ["a", "b", "c"]
    truth = _row_of_rooms(3)
    window = WDO("window", np.array([2.0, -0.5]), np.array([2.0, 0.5]))
    b_c = cv.between(truth[1], truth[2])
    edges = [(0, 1, cv.between(truth[0], truth[1])), (1, 2, b_c), (1, 2, b_c)]
    edges.append((0, 2, cv.pose(-4.2, 0.0, 0.0)))  # c west of a: its window into a's room
    scores = np.array([0.95, 0.3, 0.25, 0.1])
    for source, joined in (("horizon_net", False), ("gt", True)):
        layouts = [_room(2.0, 1.5), _room(2.0, 1.5), _room(2.0, 1.5, [window])]
        layouts = [replace(layout, source=source) for layout in layouts]
        result = assemble(pano_ids, _hypotheses(pano_ids, edges), scores, layouts)
        assert (result.completed == 1) == joined, source
        assert len(result.groups) == (1 if joined else 2), source
        if joined:
            _placed_right(result, truth, _hypotheses(pano_ids, edges), [0, 1, 2])


def test_the_places_the_floor_allows_a_room_left_apart_are_ranked_for_review():
    # Rooms a, b, c in a row; c is left apart: its right alignment to b scores 0.2, a wrong
    # one clear of every room 0.05, and the best scored (0.6) puts c inside b. The two
    # places the floor allows are offered to an annotator, the more evident first, right
    # after the alignments the floor used; the refuted one only after them.
    pano_ids = ["a", "b", "c"]
    truth = _row_of_rooms(3)
    layouts = [_room(2.0, 1.5) for _ in pano_ids]
    edges = [
        (0, 1, cv.between(truth[0], truth[1])),
        (1, 2, cv.between(truth[1], truth[2])),
        (1, 2, cv.pose(0.0, 3.2, 0.0)),
        (1, 2, cv.pose(0.8, 0.8, 0.0)),
    ]
    scores = np.array([0.95, 0.2, 0.05, 0.6])
    result = assemble(pano_ids, _hypotheses(pano_ids, edges), scores, layouts)
    assert len(result.groups) == 2
    assert result.join_rank.tolist() == [-1, 0, 1, -1]
    assert any("1 of 3 panos are left apart" in n and "2 alignment(s)" in n for n in result.notes)
    alignments = [
        {"id": str(k), "score": float(scores[k]), "accepted": bool(result.selected[k]),
         "join_rank": None if result.join_rank[k] < 0 else int(result.join_rank[k])}
        for k in range(len(scores))
    ]  # fmt: skip
    assert [a["id"] for a in review_order(alignments)] == ["0", "1", "2", "3"]
    # one group: nothing left to join
    joined = assemble(pano_ids, _hypotheses(pano_ids, edges[:2]), np.array([0.95, 0.9]), layouts)
    assert len(joined.groups) == 1 and (joined.join_rank == -1).all()


def _three_views_of_a_room(doors: bool):
    """Pano a in its room and room r (3 m x 3 m, beyond a's wall at x = 2) seen from three
    panos r1-r3, with every alignment between r's panos and from a to each of them; with
    ``doors`` they all go through one door of each room (each layout's W/D/O 0), and each
    room has an archway into the other 1 m from it along the wall (W/D/O 1)."""
    pano_ids = ["a", "r1", "r2", "r3"]
    truth = np.array(
        [cv.pose(0, 0, 0), cv.pose(3.7, 0, 0), cv.pose(4.5, 0.8, 0), cv.pose(4.5, -0.8, 0)]
    )
    door_a = WDO("door", np.array([2.0, -0.45]), np.array([2.0, 0.45]))
    arch_a = WDO("opening", np.array([2.0, 0.7]), np.array([2.0, 1.3]))
    layouts = [_room(2.0, 1.5, [door_a, arch_a] if doors else [])]
    for k in (1, 2, 3):  # r's room from 2.2 to 5.2 along x, its door in the wall at 2.2
        at = truth[k][:2]
        polygon = np.array([[2.2, -1.5], [5.2, -1.5], [5.2, 1.5], [2.2, 1.5]]) - at
        door = WDO("door", np.array([2.2, 0.45]) - at, np.array([2.2, -0.45]) - at)
        arch = WDO("opening", np.array([2.2, 1.3]) - at, np.array([2.2, 0.7]) - at)
        wdos = [door, arch] if doors else []
        layouts.append(RoomLayout("p", polygon, np.ones(4), wdos, 1.5, 2.6, "gt"))
    edges = [(i, j, cv.between(truth[i], truth[j])) for i, j in [(1, 2), (1, 3), (2, 3)]]
    edges += [(0, k, cv.between(truth[0], truth[k])) for k in (1, 2, 3)]
    return pano_ids, truth, layouts, _hypotheses(pano_ids, edges)


def test_the_search_returns_the_best_arrangement_it_held():
    # Room r has three panos, joined to each other by confident alignments (0.95); a's
    # alignment to r1 scores 0.8, those to r2 and r3 0.2 each, every hypothesis counted.
    # Merged whole, the floor counts the two doubts against the one confident view
    # (objective 2.21 - 0.35); r apart from a scores 2.21. A beam that took a-r1 first can
    # still merge on to the whole floor, one that holds r apart cannot merge further:
    # the search must still return the better of the two.
    pano_ids, _, layouts, hypotheses = _three_views_of_a_room(doors=False)
    scores = np.array([0.95, 0.95, 0.95, 0.8, 0.2, 0.2])
    settings = AssembleSettings(complete=False, annotated={})
    result = assemble(pano_ids, hypotheses, scores, layouts, settings)
    assert sorted(map(sorted, result.groups)) == [[0], [1, 2, 3]]
    assert result.objective == pytest.approx(3 * evidence_weights(np.array([0.95]), settings)[0])


def test_one_door_seen_from_several_panos_counts_once_where_layouts_are_annotated():
    # The same floor, the alignments from a to r through one door. Annotated, the door is
    # one place and its best view (0.9) decides: r joins a. Predicted, every pano pair
    # counts, and the two doubts (0.2) outweigh the confident view.
    pano_ids, truth, layouts, hypotheses = _three_views_of_a_room(doors=True)
    scores = np.array([0.95, 0.95, 0.95, 0.9, 0.2, 0.2])
    settings = AssembleSettings(complete=False)
    annotated = assemble(pano_ids, hypotheses, scores, layouts, settings)
    assert len(annotated.groups) == 1
    _placed_right(annotated, truth, hypotheses, [0, 1, 2, 3])
    predicted_layouts = [replace(layout, source="horizon_net") for layout in layouts]
    predicted = assemble(pano_ids, hypotheses, scores, predicted_layouts, settings)
    assert sorted(map(sorted, predicted.groups)) == [[0], [1, 2, 3]]


def test_a_place_every_view_doubts_counts_nothing_beside_a_confirmed_one():
    # The same floor; a to r1 through the door (0.9), a to r2 and r3 through the archway
    # beside it, which both views doubt (0.2): two places. Annotated, the door confirms
    # the join and the archway, seen badly, says nothing against it; counted against it,
    # the doubted place would outweigh the door.
    pano_ids, truth, layouts, hypotheses = _three_views_of_a_room(doors=True)
    hypotheses.wdo_a[4:] = hypotheses.wdo_b[4:] = 1
    scores = np.array([0.95, 0.95, 0.95, 0.9, 0.2, 0.2])
    settings = AssembleSettings(complete=False)
    result = assemble(pano_ids, hypotheses, scores, layouts, settings)
    assert len(result.groups) == 1
    _placed_right(result, truth, hypotheses, [0, 1, 2, 3])
    counted = replace(
        settings, annotated={**settings.annotated, "doubts_beside_a_confirmed_place": True}
    )
    assert len(assemble(pano_ids, hypotheses, scores, layouts, counted).groups) == 2


def _random_floor(seed: int, n: int = 12):
    rng = np.random.default_rng(seed)
    truth = np.array([cv.pose(4.2 * (k % 4), 3.2 * (k // 4), 0.0) for k in range(n)])
    edges, scores = [], []
    for i in range(n):
        for j in range(i + 1, n):
            if np.hypot(*(truth[i][:2] - truth[j][:2])) < 5.5:
                edges.append((i, j, cv.between(truth[i], truth[j])))
                scores.append(rng.uniform(0.3, 1.0))
            for _ in range(2):  # wrong ones everywhere
                edges.append((i, j, cv.pose(*rng.uniform(-12, 12, 2), rng.uniform(-np.pi, np.pi))))
                scores.append(rng.uniform(0.0, 0.9))
    ids = [f"p{k}" for k in range(n)]
    return ids, _hypotheses(ids, edges), np.array(scores), [_room(2.0, 1.5) for _ in ids]


def test_the_search_is_deterministic_on_any_machine(monkeypatch):
    ids, hypotheses, scores, layouts = _random_floor(5)
    settings = AssembleSettings(beam_evaluations=40)  # the budget runs out on this floor
    first = assemble(ids, hypotheses, scores, layouts, settings)
    assert first.evaluations >= 40 and first.greedy_after_s is None and not first.notes
    # a machine five times slower: the work budget, not the clock, ends the beam
    merge_gain = Assembler.merge_gain

    def slow(self, state, k):  # noqa: ANN001
        started = time.perf_counter()
        result = merge_gain(self, state, k)
        time.sleep(4 * (time.perf_counter() - started))
        return result

    monkeypatch.setattr(Assembler, "merge_gain", slow)
    second = assemble(ids, hypotheses, scores, layouts, settings)
    assert np.array_equal(first.selected, second.selected)
    assert np.array_equal(first.poses, second.poses)
    assert first.groups == second.groups and first.evaluations == second.evaluations


def test_the_search_keeps_its_time_bound():
    # With no time at all the beam gives way to greedy merges at once, and says so.
    ids, hypotheses, scores, layouts = _random_floor(4)
    result = assemble(ids, hypotheses, scores, layouts, time_budget_s=0.0)
    assert result.greedy_after_s is not None and result.greedy_after_s < 0.5
    assert "time bound" in result.notes[0]
    assert result.selected.any()


def test_an_annotators_accept_is_merged_first_and_a_reject_never():
    pano_ids = ["a", "b", "c"]
    truth = _row_of_rooms(3)
    layouts = [_room(2.0, 1.5) for _ in pano_ids]
    right = [(0, 1, cv.between(truth[0], truth[1])), (1, 2, cv.between(truth[1], truth[2]))]
    wrong = (0, 2, cv.pose(0.1, 0.0, 0.0))
    hypotheses = _hypotheses(pano_ids, [*right, wrong])
    scores = np.array([0.8, 0.8, 0.99])
    decisions = np.array([0, -1, ACCEPT], dtype=np.int8)
    result = assemble(pano_ids, hypotheses, scores, layouts, decisions=decisions)
    assert result.selected[2] and not result.selected[1]


def test_settings_change_the_objective():
    # A lone alignment the verifier doubts (0.4) is no evidence with the default offsets
    # (0.5, or 0.8 for annotated layouts): the two panos stay apart unless the floor leaves them one place.
    pano_ids = ["a", "b"]
    hypotheses = _hypotheses(pano_ids, [(0, 1, cv.pose(4.2, 0, 0)), (0, 1, cv.pose(0, 3.2, 0))])
    layouts = [_room(2.0, 1.5), _room(2.0, 1.5)]
    scores = np.array([0.4, 0.4])
    assert len(assemble(pano_ids, hypotheses, scores, layouts).groups) == 2
    lenient = AssembleSettings(evidence_offset=0.3, annotated={})
    assert len(assemble(pano_ids, hypotheses, scores, layouts, lenient).groups) == 1


def _floorplan_of(layouts: list[RoomLayout], poses: np.ndarray):
    ids = [f"p{k}" for k in range(len(layouts))]
    placed = {pid: layout for pid, layout in zip(ids, layouts, strict=True)}
    result = PoseGraphResult(
        pano_ids=ids,
        components=[ids],
        wTi={pid: pose for pid, pose in zip(ids, poses, strict=True)},
        component_of={pid: 0 for pid in ids},
        accepted=np.zeros(0, bool),
        edges=[],
    )
    return placed, result, stitch_floorplan(placed, result)


def test_the_quality_verdict_flags_overlapping_rooms():
    # interior on the left of start -> end: the window's outside is +y
    window = WDO("window", np.array([2.0, 1.5]), np.array([1.0, 1.5]), 0.8, 2.0)
    layouts = [_room(2.0, 1.5, [window]), _room(2.0, 1.5, [window])]
    good = assess(*_floorplan_of(layouts, _row_of_rooms(2)), np.zeros(0))
    assert good.verdict == Verdict.GOOD and good.overlap_m2 < 1e-6 and not good.warnings
    # b shifted half a room onto a: they overlap, and a's window opens into b
    overlapping = np.array([cv.pose(0, 0, 0), cv.pose(2.0, 1.0, 0)])
    bad = assess(*_floorplan_of(layouts, overlapping), np.zeros(0))
    assert bad.verdict == Verdict.POOR
    assert bad.overlap_share > 0.1
    assert bad.windows_into_rooms >= 1
    assert any("overlap" in w for w in bad.warnings)
