"""The tour's wall thickness, measured by the placed rooms' facing walls."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pipeline import conventions as cv
from pipeline import walls
from pipeline.data import WDO, RoomLayout
from pipeline.hypotheses import WALL_THICKNESS_M, generate, through_wall
from pipeline.posegraph import estimate_poses
from pipeline.tour import load_tour
from pipeline.verifiers.oracle import hypothesis_labels
from tests.scenes import ScenePano, SceneRoom, SceneWDO, write_tour

WALL_M = 0.2  # thicker than the prior
PRIOR_M = WALL_THICKNESS_M[("gt", "door")]


def _hallway_scene(opening: bool = False) -> tuple[list[SceneRoom], list[ScenePano]]:
    """A hallway (y in [0, 1.5]) with four bedrooms side by side on its north side, each
    through its own door in a 0.2 m wall, and 0.2 m walls between them. With ``opening``,
    the second bedroom's door is an archway instead."""
    top = 1.5 + WALL_M
    spans = [(0.0, 2.9), (3.1, 5.9), (6.1, 8.9), (9.1, 12.0)]
    hallway = SceneRoom("room_01", [(0, 0), (12, 0), (12, 1.5), (0, 1.5)])
    rooms, panos = [hallway], []
    for k, (x0, x1) in enumerate(spans):
        kind = "opening" if opening and k == 1 else "door"
        middle = 0.5 * (x0 + x1)
        hallway.wdos.append(SceneWDO(kind, ((middle + 0.45, 1.5), (middle - 0.45, 1.5))))
        name = f"room_{k + 2:02d}"
        rooms.append(
            SceneRoom(
                name,
                [(x0, top), (x1, top), (x1, 5), (x0, 5)],
                [SceneWDO(kind, ((middle - 0.45, top), (middle + 0.45, top)))],
            )
        )
        panos.append(
            ScenePano(f"floor_01_partial_{name}_pano_{k + 3}", name, cv.pose(middle, 3.3, k - 1.5))
        )
    panos[:0] = [
        ScenePano("floor_01_partial_room_01_pano_1", "room_01", cv.pose(3.0, 0.75, 0.3)),
        ScenePano("floor_01_partial_room_01_pano_2", "room_01", cv.pose(9.0, 0.7, -0.4)),
    ]
    return rooms, panos


def _place(tour):
    """The pose graph of the right hypotheses (oracle labels), refitting the walls."""
    hypotheses = generate(tour.pano_ids, tour.layouts)
    right = hypothesis_labels(hypotheses, tour)

    def place(chosen, final):
        return estimate_poses(
            tour.pano_ids, chosen, right.astype(float), 0.5, selected=right.astype(bool)
        )

    return walls.place_fitting_walls(hypotheses, tour.layouts, place), hypotheses


def _pair_error(result, tour, a: str, b: str) -> float:
    estimated = cv.between(result.wTi[a], result.wTi[b])
    true = cv.between(tour.ground_truth.wTi[a], tour.ground_truth.wTi[b])
    return float(np.linalg.norm(estimated[:2] - true[:2]))


@pytest.mark.parametrize("opening", [False, True])
def test_bedrooms_off_one_hallway_measure_their_wall(tmp_path: Path, opening: bool):
    rooms, panos = _hallway_scene(opening)
    tour = load_tour(write_tour(tmp_path, rooms, panos), layouts="gt")
    result, _ = _place(tour)

    # the bedrooms' walls are 0.2 m apart whatever the doors assume: three pairs measure it
    assert result.wall_thickness["used_m"] == pytest.approx(WALL_M, abs=0.005)
    assert result.wall_thickness["evidence_m"] >= walls.MIN_EVIDENCE_M
    # each bedroom sits a whole wall behind the hallway, not the prior's 0.12 m
    for bedroom in panos[2:]:
        assert _pair_error(result, tour, panos[0].pano_id, bedroom.pano_id) < 0.01


def test_an_archway_through_a_wall_is_told_from_a_split_of_one_space(tmp_path: Path):
    rooms, panos = _hallway_scene(opening=True)
    tour = load_tour(write_tour(tmp_path, rooms, panos), layouts="gt")
    hypotheses = generate(tour.pano_ids, tour.layouts)
    crossing = through_wall(hypotheses, tour.layouts)
    kinds = {str(hypotheses.wdo_type[k]) for k in crossing.rows}
    assert kinds == {"door", "opening"} and crossing.prior_m == PRIOR_M
    assert set(crossing.assumed_m[hypotheses.wdo_type[crossing.rows] == "opening"]) == {0.0}

    # an opening as wide as its wall (two parts of one open room) is no wall
    layout = RoomLayout(
        "p", np.array([[0, 0], [3, 0], [3, 2], [0, 2]], float), np.ones(4),
        [WDO("opening", np.array([3.0, 0.0]), np.array([3.0, 2.0]))], 1.5, 2.6, "gt",
    )  # fmt: skip
    split = {"p": layout, "q": layout}
    assert not len(through_wall(generate(["p", "q"], split), split).rows)


@pytest.mark.parametrize("bedrooms", [1, 2])
def test_without_enough_independent_crossingthe_prior_stands(tmp_path: Path, bedrooms: int):
    """One bedroom: every facing gap is the doors' own offset; two: one pair of walls
    measures it, too few witnesses."""
    rooms, panos = _hallway_scene()
    rooms = rooms[: 1 + bedrooms]
    rooms[0].wdos = rooms[0].wdos[:bedrooms]
    panos = [p for p in panos if p.room in {r.name for r in rooms}]
    tour = load_tour(write_tour(tmp_path, rooms, panos), layouts="gt")
    result, _ = _place(tour)
    assert result.wall_thickness["used_m"] == PRIOR_M
    if bedrooms == 1:
        assert result.wall_thickness["evidence_m"] == 0.0


def test_fit_follows_the_crossingthat_agree():
    # three independent gaps of 0.18 m, two set by the offsets (slope 1), one beside a duct
    gap0 = np.array([0.18, 0.18, 0.181, PRIOR_M, PRIOR_M, 0.38])
    slope = np.array([0.0, 0.0, 0.0, 1.0, 1.0, 0.0])
    weight = np.array([2.0, 1.5, 1.0, 4.0, 4.0, 3.0])
    thickness, evidence, pairs = walls.fit(gap0, slope, weight, PRIOR_M)
    assert thickness == pytest.approx(0.18, abs=0.002)  # the duct counts for nothing
    assert evidence == pytest.approx(4.5) and pairs == 3
    # gaps the offsets set measure nothing
    assert walls.fit(gap0[3:5], slope[3:5], weight[3:5], PRIOR_M) == (PRIOR_M, 0.0, 0)
    # the walls of one pano pair are one witness
    one_pair = np.zeros((6, 2), int)
    assert walls.fit(gap0, slope, weight, PRIOR_M, one_pair)[2] == 1


def test_facing_crossingof_rooms_side_by_side():
    left = walls.wall_segments(_box_layout(0, 0, 3.9, 3))
    right = walls.wall_segments(_box_layout(4.1, 0, 8, 3))
    pairs = walls.facing_walls(
        [left, right], {0: cv.pose(0, 0, 0), 1: cv.pose(0, 0, 0)}, {0: 0, 1: 0}
    )
    assert [(round(gap, 3), round(overlap, 3)) for gap, overlap in pairs.values()] == [(0.2, 3.0)]
    # rooms in different components never face each other
    assert not walls.facing_walls(
        [left, right], {0: cv.pose(0, 0, 0), 1: cv.pose(0, 0, 0)}, {0: 0, 1: 1}
    )


def _box_layout(x0: float, y0: float, x1: float, y1: float) -> RoomLayout:
    polygon = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], float)
    return RoomLayout("p", polygon, np.ones(4), [], 1.5, 2.6, "gt")
