"""What an annotator is shown: how much each decision would move, and in which order."""

from __future__ import annotations

import numpy as np

from pipeline import conventions as cv
from pipeline.export import decision_impact, review_order
from pipeline.posegraph import PoseGraphResult
from tests.scenes import hypotheses_from_edges


def test_impact_and_review_order():
    ids = ["a", "b", "c", "d"]
    wTi = {
        "a": cv.pose(0, 0, 0),
        "b": cv.pose(4, 0, 0),
        "c": cv.pose(8, 0, 0),
        "d": cv.pose(0, 0, 0),
    }
    right = {(i, j): cv.between(wTi[ids[i]], wTi[ids[j]]) for i in range(3) for j in range(3)}
    hypotheses = hypotheses_from_edges(
        ids,
        [
            (0, 1, right[0, 1]),  # h0, h2: the pair a-b, used twice
            (1, 2, right[1, 2]),  # h1: the only alignment holding c to the floor
            (0, 1, right[0, 1]),
            (2, 3, cv.pose(3, 0, 0)),  # h3: would join d, alone in its component
            (0, 2, cv.pose(2, 1, 1.0)),  # h4: contradicts the floor as drawn
            (0, 2, right[0, 2]),  # h5: agrees with it
            (0, 1, cv.pose(2, 1, 1.0)),  # h6: contradicts a pair that two alignments hold
        ],
    )
    poses = PoseGraphResult(
        pano_ids=ids,
        components=[["a", "b", "c"], ["d"]],
        wTi=wTi,
        component_of={"a": 0, "b": 0, "c": 0, "d": 1},
        accepted=np.array([True, True, True, False, False, False, False]),
        edges=[],
    )
    impact = decision_impact(hypotheses, poses)
    assert impact.tolist() == [0, 1, 0, 1, 1, 0, 0]
    scores = [0.95, 0.6, 0.9, 0.7, 0.2, 0.5, 0.8]
    items = [
        {"id": f"h{k}", "score": s, "accepted": bool(poses.accepted[k]), "impact": int(impact[k])}
        for k, s in enumerate(scores)
    ]
    # used, most doubtful first; then the rest, best first
    assert [a["id"] for a in review_order(items)] == ["h1", "h2", "h0", "h6", "h3", "h5", "h4"]
    # the joins a floor allows take turns with the used ones, best place first
    items[3]["join_rank"], items[4]["join_rank"] = 1, 0
    assert [a["id"] for a in review_order(items)] == ["h1", "h4", "h2", "h3", "h0", "h6", "h5"]
