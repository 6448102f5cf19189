"""Stage "assemble": the whole floor chooses its alignments, not each pair alone.

Every hypothesis is a candidate. An *arrangement* places panos in groups (a pose per pano
in its group's frame); its objective is

    J(X) = sum over pano pairs (p, q) placed together of
               E_pq(X)              evidence: the weights w(s_h) of the hypotheses of (p, q)
                                    that agree with X (the pair's relative pose in X within
                                    ``agree_rotation_rad`` / ``agree_translation_m`` of h's)
             - door_penalty * D_pq(X)   a door, opening or window of one that opens into the
                                    other's room where that room has no door or opening
                                    (a door leads to one room, through its own door)
    subject to: no pair clashes (one pano's walls deep inside the other's free floor,
    ``posegraph.RoomShapes.clash``), and two panos whose rooms would be one room
    (IoU >= ONE_ROOM_IOU) have agreeing evidence.

``w(s)`` is the log-odds of s over those of ``evidence_offset``, divided by 4 and clipped
to [-1, 1] (``evidence_weights``): an agreeing hypothesis the verifier doubts counts
against X. Where every layout is annotated (``AssembleSettings.annotated``), a merge's
agreeing hypotheses count once per place (those whose W/D/O meet within ``place_m`` in the
merged floor: one door seen from several panos), by the largest weight, and a place every
view doubts counts against the merge only where no other place confirms it. So an
arrangement is scored by all its pairs at once: a cycle of alignments that agree adds every
one of its edges' evidence, a wrong alignment that puts a room where another pano's room
already stands is refused, and a wrong one that agrees with nothing adds only its own
weight.

The search is a beam search over merges of groups (``beam_width`` arrangements kept, each
expanded by its ``merges_per_state`` best merges), from single panos. A merge's candidates are
the pair clusters of hypotheses (those of one pano pair that agree, ``posegraph``'s
tolerances); their order inside one step is the merge's gain in J plus a look-ahead,
``cycle_lookahead`` times the evidence of the best third pano whose two alignments compose to
the candidate (cycle consistency before that pano is placed). The best arrangement the beam
ever held is the search's result (a state that can merge no further is not dropped for
one that still can). ``Assembler.complete`` then joins groups where the floor leaves them
one place. The search is deterministic (ties break by candidate index) and bounded by
work, not by the clock, so a floor gets the same arrangement on every machine: after
``beam_evaluations`` merge evaluations the remaining merges are taken greedily, and the
completion pass stops after ``completion_evaluations``.
``time_budget_s`` is only a safety bound for a machine too slow or a floor too big: where
the beam reaches it first, the rest is greedy and the report says so. The chosen
hypotheses (those agreeing with the final arrangement) are the pose graph's edges.

An annotator's decisions override: a rejected hypothesis counts for nothing and is never
chosen; an accepted one is merged first, whatever its score and the clash test.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np
import shapely

from pipeline import conventions as cv
from pipeline.data import RoomLayout
from pipeline.hypotheses import Hypotheses
from pipeline.posegraph import (
    ACCEPT,
    CLASH_DEPTH_M,
    CLASH_SHARE,
    CLUSTER_ROTATION_RAD,
    CLUSTER_TRANSLATION_M,
    REJECT,
    RoomShapes,
)

#: beyond a wall: how far a door's or window's other side is probed, and how near a door of
#: the other room must be to count as its other face
DOOR_PROBE_M = 0.45
DOOR_MATCH_M = 0.6
#: a probe counts as inside a room this far from its walls
INTERIOR_INSET_M = 0.1
#: the search's work (merge evaluations) before greedy merges, and for the completion pass
BEAM_EVALUATIONS = 1000
COMPLETION_EVALUATIONS = 2000
#: the work spent on the places offered to annotators, in clusters evaluated
JOIN_EVALUATIONS = 2000
#: the safety bound on the beam's seconds (the completion pass stops at 1.5 times it)
TIME_BUDGET_S = 10.0


def wdo_probes(
    layout: RoomLayout, probe_m: float = DOOR_PROBE_M
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per W/D/O of a layout, in its pano's frame: its centre, the point ``probe_m`` beyond
    its wall, and whether it is a passage (door or opening, not a window)."""
    starts = np.array([w.start for w in layout.wdos]).reshape(-1, 2)
    ends = np.array([w.end for w in layout.wdos]).reshape(-1, 2)
    direction = ends - starts
    length = np.maximum(np.linalg.norm(direction, axis=1, keepdims=True), 1e-9)
    # the interior is on the left of start -> end: beyond the wall is on the right
    outward = np.column_stack([direction[:, 1], -direction[:, 0]]) / length
    centre = 0.5 * (starts + ends)
    passage = np.array([w.kind != "window" for w in layout.wdos], dtype=bool)
    return centre, centre + probe_m * outward, passage


#: ``AssembleSettings.annotated``: chosen on the validation floors with GT layouts
ANNOTATED = {
    "evidence_per_place": True,
    "evidence_offset": 0.8,
    "doubts_beside_a_confirmed_place": False,
    "overlap_share": 0.1,
    "completion_door_faults_count": False,
}


@dataclass(frozen=True)
class AssembleSettings:
    """The search and objective settings, chosen on synthetic validation floors
    (``bench/floor_assembly.py --split val``)."""

    evidence_offset: float = 0.7
    #: "linear": w(s) = s - offset; "logit": the log-odds of s over those of the offset,
    #: divided by 4 and clipped to [-1, 1]
    evidence_kind: str = "logit"
    agree_rotation_rad: float = float(np.deg2rad(8.0))
    agree_translation_m: float = 0.5
    door_penalty: float = 0.5
    #: a merge's agreeing hypotheses whose W/D/O lie within ``place_m`` of each other in
    #: the merged floor are one place (one door seen from several panos) and count once,
    #: by the largest weight; False: every hypothesis counts
    evidence_per_place: bool = False
    place_m: float = 0.4
    #: counted per place: whether the places every view doubts count against a merge that
    #: another place confirms (a positive weight); False: they count nothing there, as a
    #: door the verifier sees badly from every pano (an open leaf, a room lit apart) says
    #: little against a join its other door confirms
    doubts_beside_a_confirmed_place: bool = True
    #: whether the W/D/O of two views of one room (IoU >= ONE_ROOM_IOU) that open into
    #: the other's wall count as door conflicts
    one_room_door_conflicts: bool = True
    #: door conflicts counted once per place (within ``place_m`` in the merged floor), as a
    #: door seen from several panos is one door; False: once per pano pair
    doors_per_place: bool = False
    #: the free-space constraint (``RoomShapes.clash``): a share of a pano's contour this
    #: deep inside another's room refuses a merge (the verify stage has already scored 0
    #: the hypotheses that the shipped depth and share refute on their own)
    clash_depth_m: float = CLASH_DEPTH_M
    clash_share: float = CLASH_SHARE
    #: two panos' rooms that are not one room (IoU < ONE_ROOM_IOU) may overlap by at most
    #: this share of the smaller one's area; 1: no limit beyond the clash test
    overlap_share: float = 1.0
    cycle_lookahead: float = 0.5
    beam_width: int = 4
    merges_per_state: int = 3
    #: per state, merges evaluated (best own evidence and look-ahead first)
    candidates_per_state: int = 60
    #: the beam's work, in merges evaluated (each pair of groups once): then greedy merges
    beam_evaluations: int = BEAM_EVALUATIONS
    #: join leftover groups where the floor leaves them exactly one place
    complete: bool = True
    completion_evaluations: int = COMPLETION_EVALUATIONS
    #: the one place must be where at least this many hypotheses put the group
    completion_support: int = 2
    #: only groups this small (a room's panos) are joined so; a wing shifted by one room
    #: of a repeating layout often finds one clash-free place too
    completion_max_panos: int = 3
    #: a place out only because a door or window opens into a wall still counts against
    #: the one place left being the only one: predicted W/D/O are often misplaced, and a
    #: room placed wrong before gives the right place such a fault
    completion_door_faults_count: bool = True
    #: the places offered to annotators (``join_rank``): clusters evaluated, most evident first
    join_evaluations: int = JOIN_EVALUATIONS
    #: door probe: how far beyond a wall the other room must be, and how near its own door
    door_probe_m: float = DOOR_PROBE_M
    door_match_m: float = DOOR_MATCH_M
    #: fields that differ where every layout is annotated (ground truth) rather than
    #: predicted (see ``for_layouts``)
    annotated: dict[str, object] = field(default_factory=lambda: dict(ANNOTATED))

    def for_layouts(self, layouts: list[RoomLayout]) -> AssembleSettings:
        """The settings for a tour's layouts: with ``annotated`` applied where all are
        annotated. An annotated door is where the door is, so the hypotheses of several
        pano pairs through it are one piece of evidence, counted once. Predicted W/D/O are
        missed and misplaced often, and the doors they open into walls (counted per pano
        pair) would then outweigh a right join (on the benchmark tour with oracle labels,
        HorizonNet's layouts lose half the floor so): there every hypothesis counts."""
        if layouts and all(layout.source == "gt" for layout in layouts):
            return replace(self, **self.annotated, annotated={})
        return self


@dataclass
class Cluster:
    """Hypotheses of one pano pair that agree with each other."""

    a: int
    b: int
    aTb: np.ndarray
    members: np.ndarray
    evidence: float
    forced: bool


@dataclass
class Arrangement:
    """Groups of panos, each pano's pose in its group's frame, and the objective's terms."""

    group_of: np.ndarray  # (n,) group id (the id of one member)
    poses: np.ndarray  # (n, 3)
    evidence: float = 0.0
    door_conflicts: int = 0
    merges: list[int] = field(default_factory=list)  # cluster indices, in merge order

    def objective(self, settings: AssembleSettings) -> float:
        return self.evidence - settings.door_penalty * self.door_conflicts

    def members(self, group: int) -> np.ndarray:
        return np.flatnonzero(self.group_of == group)

    def copy(self) -> Arrangement:
        return Arrangement(
            self.group_of.copy(),
            self.poses.copy(),
            self.evidence,
            self.door_conflicts,
            list(self.merges),
        )


@dataclass
class AssemblyResult:
    """What the stage chose: the hypotheses the pose graph uses, and why."""

    selected: np.ndarray  # (n_hypotheses,) bool
    groups: list[list[int]]  # pano indices per group
    poses: np.ndarray  # (n, 3) in each group's frame
    objective: float
    evidence: float
    door_conflicts: int
    clusters: int
    refused_clashes: int
    completed: int  # groups joined at the one place the floor left them
    seconds: float
    greedy_after_s: float | None  # when the time bound cut the beam, None otherwise
    evaluations: int  # merges evaluated: beam, completion and the places offered to annotators
    notes: list[str] = field(default_factory=list)
    #: per hypothesis joining a group left apart to the largest one at a place the floor
    #: allows (no clash, no door into a wall): that place's rank among the group's places,
    #: by evidence (0: the best); -1 for every other hypothesis
    join_rank: np.ndarray | None = None


#: two panos' rooms this much alike (IoU) are one room: their views must agree on it
ONE_ROOM_IOU = 0.5


class _Doors:
    """Per pano: its room, and each W/D/O's centre, the probe point beyond its wall and
    its kind."""

    def __init__(self, layouts: list[RoomLayout], probe_m: float):
        self.centre, self.probe, self.passage, self.interior = [], [], [], []
        self.room = []  # the room's shape
        for layout in layouts:
            centre, probe, passage = wdo_probes(layout, probe_m)
            self.centre.append(centre)
            self.probe.append(probe)
            self.passage.append(passage)
            shape = shapely.make_valid(shapely.Polygon(layout.polygon))
            # simplified to 1 cm first: a per-column outline makes the inset 14x slower
            self.interior.append(shape.simplify(0.01).buffer(-INTERIOR_INSET_M))
            # simplified: the one-room test needs areas, not every column's vertex
            self.room.append(shape.simplify(0.05))

    def conflicts(self, p: int, q: int, pTq: np.ndarray, match_m: float) -> int:
        """W/D/O of either that open into the other's room without a passage there."""
        return len(self.conflicts_at(p, q, pTq, match_m))

    def conflicts_at(self, p: int, q: int, pTq: np.ndarray, match_m: float) -> np.ndarray:
        """(k, 2): the centres, in p's frame, of the W/D/O of either that open into the
        other's room without a passage there."""
        found = [np.zeros((0, 2))]
        # each pano's W/D/O into the other's frame: qTp for p's, pTq for q's
        for this, other, to_other in ((p, q, cv.inverse(pTq)), (q, p, pTq)):
            if not len(self.probe[this]):
                continue
            probe = cv.transform_points(to_other, self.probe[this])
            inside = shapely.contains_xy(self.interior[other], probe[:, 0], probe[:, 1])
            if not inside.any():
                continue
            centre = cv.transform_points(to_other, self.centre[this][inside])
            passages = self.centre[other][self.passage[other]]
            kinds = self.passage[this][inside]
            if len(passages):
                near = np.linalg.norm(centre[:, None] - passages[None], axis=2).min(1) < match_m
            else:
                near = np.zeros(len(centre), dtype=bool)
            # a window into another room, or a door into its wall
            bad = ~kinds | ~near
            found.append(centre[bad] if other == p else self.centre[this][inside][bad])
        return np.concatenate(found)


def evidence_weights(scores: np.ndarray, settings: AssembleSettings) -> np.ndarray:
    """w(s) per hypothesis (see ``AssembleSettings.evidence_kind``)."""
    if settings.evidence_kind == "linear":
        return scores - settings.evidence_offset

    def logit(x):
        x = np.clip(x, 1e-3, 1 - 1e-3)
        return np.log(x / (1 - x))

    return np.clip((logit(scores) - logit(settings.evidence_offset)) / 4.0, -1.0, 1.0)


def pair_clusters(
    hypotheses: Hypotheses,
    weights: np.ndarray,
    forced: np.ndarray,
    usable: np.ndarray,
) -> list[Cluster]:
    """Per pano pair, its hypotheses grouped by agreement (heaviest first, greedily)."""
    order = np.lexsort((-weights, hypotheses.pano_b, hypotheses.pano_a))
    order = order[usable[order]]
    clusters: list[Cluster] = []
    pairs = np.stack([hypotheses.pano_a[order], hypotheses.pano_b[order]], 1)
    starts = np.flatnonzero(np.r_[True, np.any(pairs[1:] != pairs[:-1], axis=1)])
    for start, end in zip(starts, np.r_[starts[1:], len(order)], strict=True):
        members = order[start:end]
        left = np.ones(len(members), dtype=bool)
        poses = hypotheses.aTb[members]
        while left.any():
            seed = int(np.flatnonzero(left)[0])  # the heaviest left (members are sorted)
            agree = (
                left
                & (np.abs(cv.wrap_angle(poses[:, 2] - poses[seed, 2])) < CLUSTER_ROTATION_RAD)
                & (np.linalg.norm(poses[:, :2] - poses[seed, :2], axis=1) < CLUSTER_TRANSLATION_M)
            )
            chosen = members[agree]
            left &= ~agree
            clusters.append(
                Cluster(
                    int(hypotheses.pano_a[chosen[0]]),
                    int(hypotheses.pano_b[chosen[0]]),
                    hypotheses.aTb[members[seed]].copy(),
                    chosen,
                    float(weights[chosen].sum()),
                    bool(forced[chosen].any()),
                )
            )
    return clusters


class _Evidence:
    """E_pq for relative poses, vectorised over the hypotheses of many pairs at once."""

    def __init__(
        self,
        hypotheses: Hypotheses,
        weights: np.ndarray,
        usable: np.ndarray,
        n: int,
        wdo_centres: list[np.ndarray],
    ) -> None:
        self.n = n
        index = np.flatnonzero(usable)
        keys = hypotheses.pano_a[index] * n + hypotheses.pano_b[index]
        order = np.argsort(keys, kind="stable")
        self.index, self.keys = index[order], keys[order]
        self.poses = hypotheses.aTb[self.index]
        self.weights = weights[self.index]
        self.pano_a = hypotheses.pano_a[self.index]
        self.pano_b = hypotheses.pano_b[self.index]
        # each hypothesis's matched W/D/O centres, in its own pano's frame
        self.centre_a = _centres_of(wdo_centres, self.pano_a, hypotheses.wdo_a[self.index])
        self.centre_b = _centres_of(wdo_centres, self.pano_b, hypotheses.wdo_b[self.index])

    def pairs(self) -> set[tuple[int, int]]:
        return {(int(k // self.n), int(k % self.n)) for k in np.unique(self.keys)}

    def _agreeing(
        self, p: np.ndarray, q: np.ndarray, pTq: np.ndarray, settings: AssembleSettings
    ) -> tuple[np.ndarray, np.ndarray]:
        """Rows (into this object's arrays) of the hypotheses of pairs (p[i], q[i]) that
        agree with q[i] at pTq[i] in p[i]'s frame, and the i of each."""
        p, q, pTq = np.atleast_1d(p), np.atleast_1d(q), np.asarray(pTq).reshape(-1, 3)
        flip = p > q
        first, second = np.where(flip, q, p), np.where(flip, p, q)
        relative = np.where(flip[:, None], cv.inverse(pTq), pTq)
        keys = first * self.n + second
        lo = np.searchsorted(self.keys, keys, "left")
        counts = np.searchsorted(self.keys, keys, "right") - lo
        if not counts.sum():
            return np.zeros(0, dtype=int), np.zeros(0, dtype=int)
        pair = np.repeat(np.arange(len(keys)), counts)
        rows = lo[pair] + np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
        gap = self.poses[rows] - relative[pair]
        agree = (np.abs(cv.wrap_angle(gap[:, 2])) < settings.agree_rotation_rad) & (
            np.hypot(gap[:, 0], gap[:, 1]) < settings.agree_translation_m
        )
        return rows[agree], pair[agree]

    def agreeing(self, p, q, pTq, settings: AssembleSettings) -> np.ndarray:
        """Rows of the agreeing hypotheses (see ``_agreeing``)."""
        return self._agreeing(p, q, pTq, settings)[0]

    def of(self, p, q, pTq, settings: AssembleSettings) -> float:
        """Total weight of the agreeing hypotheses."""
        return float(self.weights[self.agreeing(p, q, pTq, settings)].sum())

    def by_place(
        self, rows: np.ndarray, poses: np.ndarray, place_m: float, doubts: bool = True
    ) -> float:
        """The weight of hypotheses ``rows`` counted once per place: their matched W/D/O's
        midpoint in the frame of ``poses`` (every pano's, (n, 3)), the heaviest of those
        within ``place_m`` of each other. Without ``doubts``, places of negative weight
        count only where no place is positive."""
        if not len(rows):
            return 0.0
        points = 0.5 * (
            _placed(poses[self.pano_a[rows]], self.centre_a[rows])
            + _placed(poses[self.pano_b[rows]], self.centre_b[rows])
        )
        order = np.argsort(-self.weights[rows], kind="stable")  # heaviest first
        weights = self.weights[rows][order]
        places = weights[_starts_place(points[order], place_m)]
        if not doubts and places[0] > 0:  # heaviest first: a place confirms the merge
            places = places[places > 0]
        return float(places.sum())

    def total(self, p, q, pTq, poses: np.ndarray, settings: AssembleSettings) -> float:
        """The evidence of pairs (p[i], q[i]) at relative poses ``pTq``, every pano at
        ``poses``: per place where ``settings.evidence_per_place``, else every agreeing
        hypothesis's weight."""
        if not settings.evidence_per_place:
            return self.of(p, q, pTq, settings)
        rows = self.agreeing(p, q, pTq, settings)
        return self.by_place(
            rows, poses, settings.place_m, settings.doubts_beside_a_confirmed_place
        )

    def per_pair(self, p, q, pTq, settings: AssembleSettings) -> np.ndarray:
        """Total weight of the agreeing hypotheses of each pair (p[i], q[i])."""
        rows, pair = self._agreeing(p, q, pTq, settings)
        return np.bincount(pair, weights=self.weights[rows], minlength=len(np.atleast_1d(p)))


def _centres_of(centres: list[np.ndarray], panos: np.ndarray, wdos: np.ndarray) -> np.ndarray:
    """(m, 2): the centre of W/D/O ``wdos[i]`` of pano ``panos[i]`` (NaN where the layout
    has no such W/D/O: a place of its own)."""
    counts = np.array([len(c) for c in centres], dtype=int)
    offsets = np.cumsum(np.r_[0, counts])[:-1]
    flat = np.concatenate([np.full((1, 2), np.nan), *[c.reshape(-1, 2) for c in centres]])
    valid = (wdos >= 0) & (wdos < counts[panos])
    return flat[np.where(valid, 1 + offsets[panos] + wdos, 0)]


def _placed(poses: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(m, 2): point i, in its pano's frame, placed by pose i of that pano."""
    return cv.compose(poses, np.column_stack([points, np.zeros(len(points))]))[:, :2]


def _starts_place(points: np.ndarray, place_m: float) -> np.ndarray:
    """(k,) bool: which of ``points`` (k, 2), taken in order, start a place; a point
    within ``place_m`` of an earlier one that started a place is of that place."""
    near = np.linalg.norm(points[:, None] - points[None], axis=2) < place_m
    starts, taken = np.zeros(len(points), dtype=bool), np.zeros(len(points), dtype=bool)
    for k in range(len(points)):
        if not taken[k]:
            starts[k] = True
            taken |= near[k]
    return starts


def _cycle_lookahead(clusters: list[Cluster], n: int, settings: AssembleSettings) -> np.ndarray:
    """Per cluster a-b: the best min(evidence) over third panos c whose clusters a-c and
    c-b compose to it (vectorised over every two-step path)."""
    if not clusters:
        return np.zeros(0)
    evidence = np.array([c.evidence for c in clusters])
    a = np.array([c.a for c in clusters])
    b = np.array([c.b for c in clusters])
    poses = np.array([c.aTb for c in clusters])
    # directed edges: every cluster both ways
    src = np.r_[a, b]
    dst = np.r_[b, a]
    pose = np.r_[poses, cv.inverse(poses)]
    weight = np.r_[evidence, evidence]
    order = np.argsort(dst, kind="stable")  # first legs, grouped by their end
    first_by_end = np.split(order, np.searchsorted(dst[order], np.arange(1, n)))
    order = np.argsort(src, kind="stable")  # second legs, grouped by their start
    second_by_start = np.split(order, np.searchsorted(src[order], np.arange(1, n)))
    keys, composed, path_weight = [], [], []
    for middle in range(n):
        first, second = first_by_end[middle], second_by_start[middle]
        if not len(first) or not len(second):
            continue
        i, j = np.meshgrid(first, second, indexing="ij")
        i, j = i.ravel(), j.ravel()
        keep = src[i] < dst[j]  # a path a -> c -> b with a < b (clusters are stored a < b)
        i, j = i[keep], j[keep]
        keys.append(src[i] * n + dst[j])
        composed.append(cv.compose(pose[i], pose[j]))
        path_weight.append(np.minimum(weight[i], weight[j]))
    support = np.zeros(len(clusters))
    if not keys:
        return support
    keys_all = np.concatenate(keys)
    composed_all = np.concatenate(composed)
    weight_all = np.concatenate(path_weight)
    order = np.argsort(keys_all, kind="stable")
    keys_all, composed_all, weight_all = keys_all[order], composed_all[order], weight_all[order]
    cluster_keys = a * n + b
    lo = np.searchsorted(keys_all, cluster_keys, "left")
    hi = np.searchsorted(keys_all, cluster_keys, "right")
    for k in np.flatnonzero(hi > lo):
        paths = slice(lo[k], hi[k])
        gap = composed_all[paths] - poses[k]
        agree = (np.abs(cv.wrap_angle(gap[:, 2])) < settings.agree_rotation_rad) & (
            np.hypot(gap[:, 0], gap[:, 1]) < settings.agree_translation_m
        )
        if agree.any():
            support[k] = float(weight_all[paths][agree].max())
    return support


class Assembler:
    """The objective's pieces for one tour, and the search over arrangements."""

    def __init__(
        self,
        n: int,
        hypotheses: Hypotheses,
        scores: np.ndarray,
        layouts: list[RoomLayout],
        settings: AssembleSettings,
        decisions: np.ndarray | None = None,
    ) -> None:
        self.n = n
        settings = settings.for_layouts(layouts)
        self.settings = settings
        decisions = np.zeros(len(scores), np.int8) if decisions is None else decisions
        self.forced = decisions == ACCEPT
        usable = decisions != REJECT
        self.weights = evidence_weights(np.where(self.forced, 1.0, scores), settings)
        self.doors = _Doors(layouts, settings.door_probe_m)
        self.evidence = _Evidence(hypotheses, self.weights, usable, n, self.doors.centre)
        self.clusters = pair_clusters(hypotheses, self.weights, self.forced, usable)
        self.cluster_a = np.array([c.a for c in self.clusters], dtype=int)
        self.cluster_b = np.array([c.b for c in self.clusters], dtype=int)
        evidence = np.array([c.evidence for c in self.clusters])
        forced = np.array([c.forced for c in self.clusters], dtype=bool)
        #: the search's candidates: clusters whose own evidence is for the merge
        self.candidates = np.flatnonzero((evidence > 0) | forced)
        self.candidate_forced = forced[self.candidates]
        self.lookahead = np.zeros(len(self.clusters))
        positive = [self.clusters[k] for k in self.candidates]
        self.lookahead[self.candidates] = _cycle_lookahead(positive, n, settings)
        static = (
            evidence[self.candidates] + settings.cycle_lookahead * self.lookahead[self.candidates]
        )
        order = np.lexsort((self.candidates, -static))
        self.candidates = self.candidates[order]
        self.candidate_forced = self.candidate_forced[order]
        self.shapes = RoomShapes.of(layouts, settings.clash_depth_m, settings.clash_share)
        self.has_pair = np.zeros((n, n), dtype=bool)
        for p, q in self.evidence.pairs():
            self.has_pair[p, q] = self.has_pair[q, p] = True
        self.refused = 0
        self.evaluations = 0  # merges evaluated (memoised repeats not counted)
        self.completed = 0  # groups joined because the floor left them one place
        self._clash_cache: dict[tuple, bool] = {}
        self._contact_cache: dict[tuple, tuple[np.ndarray, bool]] = {}
        self._merge_cache: dict[tuple, tuple | None] = {}

    def _clash(self, p: int, q: int, pTq: np.ndarray, rounded: bytes) -> bool:
        """``RoomShapes.clash`` of q at ``pTq`` in p's frame (memoised by ``rounded``, the
        pose to a millimetre, as bytes)."""
        key = (p, q, rounded)
        cached = self._clash_cache.get(key)
        if cached is None:
            cached = self._clash_cache[key] = self.shapes.clash(p, q, pTq)
        return cached

    def _contact(
        self, p: int, q: int, pTq: np.ndarray, rounded: bytes
    ) -> tuple[np.ndarray, bool, float]:
        """(door conflicts, one room, overlap) of q at ``pTq`` in p's frame, which do not
        clash (memoised like ``_clash``): the conflicting W/D/O's centres in p's frame,
        whether their rooms overlap with IoU >= ONE_ROOM_IOU, and their overlap's share of
        the smaller room."""
        key = (p, q, rounded)
        cached = self._contact_cache.get(key)
        if cached is None:
            doors = self.doors.conflicts_at(p, q, pTq, self.settings.door_match_m)
            room_p, room_q = self.doors.room[p], self.doors.room[q]
            placed_q = shapely.transform(room_q, lambda xy: cv.transform_points(pTq, xy))
            inter = room_p.intersection(placed_q).area
            union = room_p.area + room_q.area - inter
            one_room = union > 0 and inter / union >= ONE_ROOM_IOU
            overlap = inter / max(min(room_p.area, room_q.area), 1e-9)
            cached = self._contact_cache[key] = (doors, one_room, overlap)
        return cached

    def merge_gain(self, state: Arrangement, k: int) -> tuple | None:
        """(gain in J, evidence, door conflicts, B's members, their moved poses) of merging
        along cluster k, or None where the merge clashes (memoised per pair of groups)."""
        cluster = self.clusters[k]
        ga, gb = state.group_of[cluster.a], state.group_of[cluster.b]
        A, B = state.members(ga), state.members(gb)
        key = (k, A.tobytes(), B.tobytes(), state.poses[A].round(4).tobytes(),
               state.poses[B].round(4).tobytes())  # fmt: skip
        if key in self._merge_cache:
            return self._merge_cache[key]
        self.evaluations += 1
        T = cv.compose(
            cv.compose(state.poses[cluster.a], cluster.aTb), cv.inverse(state.poses[cluster.b])
        )
        moved = cv.compose(T[None], state.poses[B])
        # every pair across the two groups: relative poses at once
        relative = cv.between(state.poses[A][:, None], moved[None, :])
        distance = np.hypot(relative[..., 0], relative[..., 1])
        near = distance < self.shapes.radius[A][:, None] + self.shapes.radius[B][None, :]
        self._merge_cache[key] = None
        close_i, close_j = np.nonzero(near)
        rounded = np.round(relative[close_i, close_j], 3)  # the memo keys, all at once
        close = [
            (int(i), int(j), int(A[i]), int(B[j]), rounded[n].tobytes())
            for n, (i, j) in enumerate(zip(close_i, close_j, strict=True))
        ]
        if not cluster.forced:  # any clash refuses the merge: nothing else needs computing
            for i, j, p, q, r in sorted(close, key=lambda c: distance[c[0], c[1]]):
                if self._clash(p, q, relative[i, j], r):  # nearest clash first
                    return None
        conflicts = [np.zeros((0, 2))]  # the conflicting W/D/O, in A's frame
        stacked = []  # pairs whose rooms would be one room: their views must agree on it
        for i, j, p, q, r in close:
            if cluster.forced and self._clash(p, q, relative[i, j], r):
                continue  # an accepted merge keeps its clashes; they have no contact terms
            at, one_room, overlap = self._contact(p, q, relative[i, j], r)
            if one_room:
                stacked.append((i, j))
            elif overlap > self.settings.overlap_share and not cluster.forced:
                return None  # two rooms laid across each other
            if len(at) and (self.settings.one_room_door_conflicts or not one_room):
                conflicts.append(cv.transform_points(state.poses[p], at))
        conflicts = np.concatenate(conflicts)
        doors = (
            int(_starts_place(conflicts, self.settings.place_m).sum())
            if self.settings.doors_per_place
            else len(conflicts)
        )
        if stacked and not cluster.forced:
            i, j = np.array(stacked).T
            support = self.evidence.per_pair(A[i], B[j], relative[i, j], self.settings)
            if (support <= 0).any():
                return None  # a pano standing in another's room with no view agreeing
        i, j = np.nonzero(self.has_pair[np.ix_(A, B)])
        poses = state.poses.copy()
        poses[B] = moved
        evidence = self.evidence.total(A[i], B[j], relative[i, j], poses, self.settings)
        gain = evidence - self.settings.door_penalty * doors
        result = (gain, evidence, doors, B, moved)
        self._merge_cache[key] = result
        return result

    def _expand(self, state: Arrangement, limit: int, spent: Callable[[], bool]) -> list:
        """The best ``limit`` merges of a state: (priority, cluster, merge result). Once the
        beam's budget is ``spent()``, only the first merge found with a positive gain."""
        candidates = self.candidates
        apart = (
            state.group_of[self.cluster_a[candidates]] != state.group_of[self.cluster_b[candidates]]
        )
        forced = apart & self.candidate_forced
        candidates = candidates[forced if forced.any() else apart]
        options = []
        best_per_join: dict[tuple, float] = {}
        evaluated = 0
        for k in candidates:
            if evaluated >= self.settings.candidates_per_state:
                break
            if options and spent():
                break
            result = self.merge_gain(state, int(k))
            if result is None:
                self.refused += 1
                continue
            evaluated += 1
            gain = result[0]
            if gain <= 0 and not self.clusters[k].forced:
                continue
            priority = gain + self.settings.cycle_lookahead * self.lookahead[k]
            if forced.any():
                priority += 1e6
            c = self.clusters[k]
            join = (
                int(state.group_of[c.a]),
                int(state.group_of[c.b]),
                np.round(result[4][0], 1).tobytes(),
            )
            if best_per_join.get(join, -np.inf) >= priority:
                continue  # the same merge through another cluster
            best_per_join[join] = priority
            options.append((priority, int(k), result))
        options.sort(key=lambda o: (-o[0], o[1]))
        return options[:limit]

    def search(
        self, time_budget_s: float, progress: Callable[[float], None] | None = None
    ) -> tuple[Arrangement, float | None]:
        """The beam search; returns the best arrangement and, where the clock (not the work
        budget) ended the beam, the seconds after which it did."""
        start = time.perf_counter()

        def spent() -> bool:
            return (
                self.evaluations >= self.settings.beam_evaluations
                or time.perf_counter() - start > time_budget_s
            )

        beam = [Arrangement(np.arange(self.n), np.zeros((self.n, 3)))]
        best, best_rank = beam[0], self._rank(beam[0])
        greedy_after = None
        step = 0
        while True:
            width = self.settings.beam_width
            per_state = self.settings.merges_per_state
            if spent():
                elapsed = time.perf_counter() - start
                if greedy_after is None and self.evaluations < self.settings.beam_evaluations:
                    greedy_after = elapsed
                width, per_state = 1, 1
            children = []
            for state in beam[:width]:
                for priority, k, result in self._expand(state, per_state, spent):
                    child = self.merged(state, k, result)
                    children.append((child.objective(self.settings), priority, k, child))
            if not children:
                break
            children.sort(key=lambda c: (-c[0], -c[1], c[2]))
            unique, seen = [], set()
            for _, _, _, child in children:  # an arrangement reached twice counts once
                key = (child.group_of.tobytes(), np.round(child.poses, 1).tobytes())
                if key not in seen:
                    seen.add(key)
                    unique.append(child)
            beam = unique[:width]
            # every arrangement in the beam is a floor in its own right: the best one seen
            # wins, not the best of those that could still merge (accepted alignments merged)
            for state in beam:
                rank = self._rank(state)
                if rank > best_rank:
                    best, best_rank = state, rank
            step += 1
            if progress is not None:
                progress(min(step / max(self.n - 1, 1), 0.99))
        return best, greedy_after

    def _rank(self, state: Arrangement) -> tuple:
        """Arrangements by objective (fewer merges first on a tie), any that leaves an
        annotator's accepted alignment unmerged after all those that do not."""
        apart = state.group_of[self.cluster_a] != state.group_of[self.cluster_b]
        pending = bool(np.any(apart[self.candidates] & self.candidate_forced))
        return (not pending, state.objective(self.settings), -len(state.merges))

    def complete(self, state: Arrangement, deadline: float) -> Arrangement:
        """Join to the largest group the groups that the evidence left apart but the floor
        leaves one place.

        Every cluster between the largest group and another (whatever its score) proposes
        a placement of the other; those that clash, or open a door or window into a wall,
        are out (the latter still counting as places with ``completion_door_faults_count``).
        Where exactly one placement is left and at least ``completion_support``
        hypotheses put the group there (two doors, or a door seen from two panos: one
        wrong match alone is often the only one left), the group is joined there (the most
        evident first; then the search looks again). Stops after
        ``completion_evaluations`` more merge evaluations, or at ``deadline``."""
        budget = self.evaluations + self.settings.completion_evaluations

        def spent() -> bool:
            return self.evaluations >= budget or time.perf_counter() > deadline

        while not spent():
            main, between, in_main_a, others = self._to_main(state)
            size_of = np.bincount(state.group_of, minlength=self.n)  # a group's id is a member's
            small = size_of[others] <= self.settings.completion_max_panos
            proposals: dict[int, dict[bytes, tuple]] = {}
            faulty: dict[int, set[bytes]] = {}  # places out only by a door into a wall
            for k in np.flatnonzero(between & small):
                if spent():
                    return state
                result = self.merge_gain(state, int(k))
                door_fault = result is not None and result[2] > 0
                if result is None or (
                    door_fault and not self.settings.completion_door_faults_count
                ):
                    continue
                c = self.clusters[k]
                other = int(others[k])
                place = self._place(state, main, other, bool(in_main_a[k]), result)
                if door_fault:
                    faulty.setdefault(other, set()).add(place)
                    continue
                # per place: the most evident proposal, and how many hypotheses put it there
                known = proposals.setdefault(other, {})
                best = known.get(place)
                support = len(c.members) + (best[3] if best else 0)
                if best is None or best[0] < result[1]:
                    best = (result[1], int(k), result)
                known[place] = (*best[:3], support)
            unique = [
                only
                for other, p in proposals.items()
                if len(p) == 1
                and not (faulty.get(other, set()) - set(p))
                and (only := next(iter(p.values())))[3] >= self.settings.completion_support
            ]
            if not unique:
                break
            _, k, result, _ = max(unique, key=lambda u: (u[0], -u[1]))
            state = self.merged(state, k, result)
            self.completed += 1
        return state

    def _to_main(self, state: Arrangement) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
        """The largest group, and per cluster: whether it joins that group to another,
        whether it starts in it, and the group at its other end."""
        groups, sizes = np.unique(state.group_of, return_counts=True)
        main = int(groups[np.argmax(sizes)])
        in_main_a = state.group_of[self.cluster_a] == main
        in_main_b = state.group_of[self.cluster_b] == main
        others = np.where(in_main_a, state.group_of[self.cluster_b], state.group_of[self.cluster_a])
        return main, in_main_a != in_main_b, in_main_a, others

    @staticmethod
    def _place(state: Arrangement, main: int, other: int, main_first: bool, result: tuple) -> bytes:
        """Where a merge puts group ``other`` in group ``main``'s frame, to a wall thickness
        and 10 degrees (``main_first``: the merge's cluster starts in the main group)."""
        if main_first:
            moved = result[4][0]
        else:  # the main group was moved: invert that move for the other's place
            first = state.poses[state.members(main)[0]]
            moved = cv.compose(
                cv.compose(first, cv.inverse(result[4][0])),
                state.poses[state.members(other)[0]],
            )
        return np.round(moved / [0.3, 0.3, np.deg2rad(10)]).tobytes()

    def join_ranks(self, state: Arrangement) -> np.ndarray:
        """Per hypothesis (``AssemblyResult.join_rank``): for every group apart from the
        largest, the places the floor allows it (every cluster between them proposes one;
        those that clash or open a door or window into a wall are out), ranked by their
        evidence, best first; a hypothesis of a cluster proposing the place of rank r gets r.
        An annotator who accepts the right one joins the group there: the verifier's
        evidence for it may be low, the floor's consistency is what ranks it."""
        ranks = np.full(len(self.weights), -1, dtype=int)
        main, between, in_main_a, others = self._to_main(state)
        places: dict[int, dict[bytes, list]] = {}
        between = np.flatnonzero(between)
        evidence = np.array([self.clusters[k].evidence for k in between])
        # the most evident first, a fixed amount of work: the same places on every machine
        between = between[np.lexsort((between, -evidence))][: self.settings.join_evaluations]
        for k in between:
            result = self.merge_gain(state, int(k))
            if result is None or result[2] > 0:
                continue
            other = int(others[k])
            place = self._place(state, main, other, bool(in_main_a[k]), result)
            entry = places.setdefault(other, {}).setdefault(place, [result[1], []])
            entry[0] = max(entry[0], result[1])
            entry[1].append(int(k))
        for known in places.values():
            ranked = sorted(known.values(), key=lambda e: (-e[0], min(e[1])))
            for rank, (_, clusters) in enumerate(ranked):
                for k in clusters:
                    ranks[self.clusters[k].members] = rank
        return ranks

    def merged(self, state: Arrangement, k: int, result: tuple) -> Arrangement:
        _, evidence, doors, B, moved = result
        cluster = self.clusters[k]
        new = state.copy()
        new.poses[B] = moved
        new.group_of[B] = state.group_of[cluster.a]
        new.evidence += evidence
        new.door_conflicts += doors
        new.merges.append(k)
        return new

    def selected(self, state: Arrangement) -> np.ndarray:
        """The hypotheses that agree with the arrangement (every pair placed together)."""
        chosen = np.zeros(len(self.weights), dtype=bool)
        p, q = np.nonzero(np.triu(self.has_pair, 1))
        together = state.group_of[p] == state.group_of[q]
        p, q = p[together], q[together]
        rows = self.evidence.agreeing(
            p, q, cv.between(state.poses[p], state.poses[q]), self.settings
        )
        rows = rows[self.evidence.weights[rows] > 0]
        chosen[self.evidence.index[rows]] = True
        for k in state.merges:  # the merges themselves are always edges
            chosen[self.clusters[k].members] = True
        return chosen


def assemble(
    pano_ids: list[str],
    hypotheses: Hypotheses,
    scores: np.ndarray,
    layouts: list[RoomLayout],
    settings: AssembleSettings | None = None,
    decisions: np.ndarray | None = None,
    time_budget_s: float = TIME_BUDGET_S,
    progress: Callable[[float], None] | None = None,
) -> AssemblyResult:
    """Choose the alignments for the whole tour (see the module's docstring)."""
    start = time.perf_counter()
    settings = settings or AssembleSettings()
    n = len(pano_ids)
    assembler = Assembler(n, hypotheses, scores, layouts, settings, decisions)
    state, greedy_after = assembler.search(time_budget_s, progress)
    if assembler.settings.complete:  # as the tour's layouts have it
        state = assembler.complete(state, start + max(time_budget_s, 0.0) * 1.5)
    join_rank = assembler.join_ranks(state)
    groups = [state.members(g).tolist() for g in np.unique(state.group_of)]
    notes = []
    if len(groups) > 1:
        apart = len(state.group_of) - max(len(g) for g in groups)
        notes.append(
            f"assembly: {apart} of {n} panos are left apart from the largest group, in "
            f"{len(groups) - 1} group(s); {int((join_rank >= 0).sum())} alignment(s) would "
            "join them where the floor allows (join_rank in alignments.json; order=review "
            "offers them early)"
        )
    if greedy_after is not None:
        notes.append(
            f"assembly: the beam search reached its time bound ({time_budget_s:.1f} s) after "
            f"{greedy_after:.1f} s; the rest of the floor was joined greedily"
        )
    return AssemblyResult(
        selected=assembler.selected(state),
        groups=groups,
        poses=state.poses,
        objective=state.objective(assembler.settings),
        evidence=state.evidence,
        door_conflicts=state.door_conflicts,
        clusters=len(assembler.clusters),
        refused_clashes=assembler.refused,
        completed=assembler.completed,
        seconds=time.perf_counter() - start,
        greedy_after_s=greedy_after,
        evaluations=assembler.evaluations,
        notes=notes,
        join_rank=join_rank,
    )
