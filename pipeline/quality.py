"""How far a floorplan can be trusted, read off the floorplan itself (no ground truth).

A capture app must tell a doubtful floorplan without looking at it. Measured here:

* ``placed_share``: panos in the largest component, over all panos;
* ``overlap_share``: area where two rooms of one component overlap, over the floor's area
  (rooms stand side by side in a real home: a wrong alignment puts one over another);
* ``windows_into_rooms``: windows whose outside lies inside another placed room;
* ``doors_into_walls``: doors and openings whose other side lies inside another placed
  room that has no door or opening there;
* ``weakest_edge``: the lowest verifier score among the alignments the pose graph used.

The verdict is ``poor``, ``doubtful`` or ``good`` by the rules in ``VERDICT_RULES``, each
broken rule a warning. The limits were chosen on synthetic validation floors
(``bench/floor_assembly.py --split val``): they separate floors drawn with IoU >= 0.8 from
those below 0.5.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from enum import StrEnum

import numpy as np
import shapely

from pipeline import conventions as cv
from pipeline.assemble import DOOR_MATCH_M, INTERIOR_INSET_M, wdo_probes
from pipeline.data import RoomLayout
from pipeline.posegraph import PoseGraphResult
from pipeline.stitch import Floorplan


class Verdict(StrEnum):
    GOOD = "good"
    DOUBTFUL = "doubtful"
    POOR = "poor"


#: (measure, comparison, limit, verdict when broken, warning)
VERDICT_RULES = (
    ("placed_share", "<", 0.5, Verdict.POOR, "fewer than half of the panos are in one floor"),
    ("overlap_share", ">", 0.10, Verdict.POOR, "rooms overlap over {value:.0%} of the floor"),
    ("placed_share", "<", 0.9, Verdict.DOUBTFUL, "{value:.0%} of the panos are in one floor"),
    ("overlap_share", ">", 0.03, Verdict.DOUBTFUL, "rooms overlap over {value:.0%} of the floor"),
    ("windows_into_rooms", ">", 0, Verdict.DOUBTFUL, "{value} window(s) open into another room"),
    ("doors_into_walls", ">", 1, Verdict.DOUBTFUL, "{value} door(s) open into another room's wall"),
)


@dataclass
class Quality:
    verdict: Verdict
    placed_share: float
    components: int
    overlap_m2: float
    overlap_share: float
    windows_into_rooms: int
    doors_into_walls: int
    weakest_edge: float | None
    warnings: list[str] = field(default_factory=list)

    def to_dict(self) -> dict:
        out = asdict(self)
        out["verdict"] = str(self.verdict)
        return out


def _overlap(floorplan: Floorplan) -> tuple[float, float]:
    """Pairwise overlap area of the rooms within each component, and its share of the floor."""
    overlap, floor = 0.0, 0.0
    for component, union in floorplan.floors.items():
        shapes = [r.shape for r in floorplan.rooms if r.component == component]
        floor += float(union.area)
        tree = shapely.STRtree(shapes)
        for i, j in zip(*tree.query(shapes, predicate="intersects"), strict=True):
            if i < j:
                overlap += float(shapes[i].intersection(shapes[j]).area)
    return overlap, overlap / floor if floor > 0 else 0.0


def _wall_crossings(
    layouts: dict[str, RoomLayout], poses: PoseGraphResult, floorplan: Floorplan
) -> tuple[int, int]:
    """Windows into other rooms, and doors into other rooms' walls, over the placed panos."""
    windows = doors = 0
    rooms = {r.room: r for r in floorplan.rooms}
    # simplified to 1 cm first: per-column outlines make the inset 14x slower
    interiors = {r.room: r.shape.simplify(0.01).buffer(-INTERIOR_INSET_M) for r in floorplan.rooms}
    # per placed pano, its W/D/O centres and probes in its component's frame
    probes = {}
    for pano in floorplan.room_of:
        centre, probe, passage = wdo_probes(layouts[pano])
        wTi = poses.wTi[pano]
        probes[pano] = (cv.transform_points(wTi, centre), cv.transform_points(wTi, probe), passage)
    # every door and opening of every room
    passages: dict[int, list[np.ndarray]] = {}
    for pano, room in floorplan.room_of.items():
        centre, _, passage = probes[pano]
        passages.setdefault(room, []).append(centre[passage])
    passage_centres = {room: np.concatenate(c) for room, c in passages.items()}
    for pano, room in floorplan.room_of.items():
        component = rooms[room].component
        others = [r for r in floorplan.rooms if r.component == component and r.room != room]
        centre, probe, passage = probes[pano]
        if not others or not len(probe):
            continue
        for k in range(len(probe)):
            for other in others:
                if not shapely.contains_xy(interiors[other.room], probe[k, 0], probe[k, 1]):
                    continue
                if not passage[k]:
                    windows += 1
                else:
                    near = passage_centres.get(other.room, np.zeros((0, 2)))
                    if not len(near) or np.hypot(*(near - centre[k]).T).min() > DOOR_MATCH_M:
                        doors += 1
                break
    return windows, doors


def assess(
    layouts: dict[str, RoomLayout],
    poses: PoseGraphResult,
    floorplan: Floorplan,
    scores: np.ndarray,
) -> Quality:
    """The quality of one reconstruction (see the module's docstring)."""
    n = max(len(poses.pano_ids), 1)
    largest = len(poses.components[0]) if poses.components else 0
    overlap_m2, overlap_share = _overlap(floorplan)
    windows, doors = _wall_crossings(layouts, poses, floorplan)
    weakest = [float(scores[e.hypotheses].max()) for e in poses.edges if len(e.hypotheses)]
    quality = Quality(
        verdict=Verdict.GOOD,
        placed_share=round(largest / n, 4),
        components=len(poses.components),
        overlap_m2=round(overlap_m2, 3),
        overlap_share=round(overlap_share, 4),
        windows_into_rooms=windows,
        doors_into_walls=doors,
        weakest_edge=round(min(weakest), 4) if weakest else None,
    )
    severity = {Verdict.GOOD: 0, Verdict.DOUBTFUL: 1, Verdict.POOR: 2}
    shown: set[str] = set()
    for measure, comparison, limit, verdict, warning in VERDICT_RULES:
        value = getattr(quality, measure)
        broken = value < limit if comparison == "<" else value > limit
        if not broken:
            continue
        if severity[verdict] > severity[quality.verdict]:
            quality.verdict = verdict
        if measure not in shown:  # one warning per measure, the most severe
            shown.add(measure)
            quality.warnings.append(warning.format(value=value))
    return quality
