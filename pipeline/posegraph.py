"""Stage "posegraph": global poses from the verified alignments.

1. Edges: hypotheses scoring at least the threshold. The hypotheses of one pano
   pair that agree with each other (within SALVe's tolerances) form a cluster;
   the pair's measurement is the heaviest cluster's score-weighted mean.
2. A maximum spanning forest (heaviest pair edges first) gives the initial
   poses. Given the rooms' layouts it refuses any join that would stand one
   pano's wall deep inside the floor another pano sees as free (a wrong
   cross-wall door puts a whole room through its neighbour); the groups stay
   apart unless a later edge joins them cleanly (``clash_free_groups``).
3. Cycle consistency: an edge that disagrees with the tree-initialised poses
   by more than the tolerances is dropped as an outlier.
4. Pose-graph optimisation with GTSAM (Pose2, BetweenFactorPose2 with a Huber
   robust noise model, Levenberg-Marquardt), one graph per component.

Component 0 is the largest (most panos); ties go to the one with more edges.
Each component has its own frame, anchored at its first pano.

An annotator's decisions (``decisions``: ``ACCEPT`` / ``REJECT`` per hypothesis) override
the verifier: a rejected hypothesis is never an edge; an accepted one always is, is joined
before every other edge and is exempt from the clash test and the outlier check.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass, field

import gtsam
import numpy as np
import shapely

from pipeline import conventions as cv
from pipeline.data import RoomLayout
from pipeline.hypotheses import Hypotheses
from pipeline.layout import sample_contour

CLUSTER_ROTATION_RAD = np.deg2rad(5.0)
CLUSTER_TRANSLATION_M = 0.3
OUTLIER_ROTATION_RAD = np.deg2rad(10.0)
OUTLIER_TRANSLATION_M = 0.6
#: Edge noise. Same-room alignments pin both axes; across a wall the offset
#: along the wall normal is the wall's unknown thickness, so it is looser there.
SIGMA_ALONG_WALL_M = 0.05
SIGMA_ACROSS_WALL_M = {0: 0.05, 180: 0.2}
SIGMA_ROTATION_RAD = np.deg2rad(1.0)
HUBER_K = 1.345
RANGE_SCALE_M = 1.5  # about a camera height: depth error ~ 1 + (d / h)^2
#: An annotator's word on a hypothesis (``decisions`` arrays; 0: none).
ACCEPT, REJECT = 1, -1


@dataclass
class PairEdge:
    a: int  # pano index
    b: int
    aTb: np.ndarray
    weight: float
    hypotheses: np.ndarray  # indices of the hypotheses averaged into it
    rotation_case: int = 0  # of the heaviest hypothesis
    wdo_angle_b: float = 0.0  # its W/D/O direction in b's frame
    wdo_range: float = 0.0  # its W/D/O distance from the cameras, m
    forced: bool = False  # an annotator accepted one of its hypotheses

    @property
    def priority(self) -> tuple[bool, float]:
        """Order of joining: accepted edges first, then the heaviest."""
        return self.forced, self.weight

    def noise_model(self) -> gtsam.noiseModel.Base:
        """Huber-robust Gaussian, anisotropic along / across the matched wall (in b's frame)."""
        c, s = np.cos(self.wdo_angle_b), np.sin(self.wdo_angle_b)
        axes = np.array([[c, -s], [s, c]])  # columns: along the wall, across it
        # A boundary point's depth error grows with the square of its distance.
        growth = 1.0 + (self.wdo_range / RANGE_SCALE_M) ** 2
        sigmas = growth * np.array([SIGMA_ALONG_WALL_M, SIGMA_ACROSS_WALL_M[self.rotation_case]])
        covariance = np.zeros((3, 3))
        covariance[:2, :2] = axes @ np.diag(sigmas**2) @ axes.T
        covariance[2, 2] = (growth * SIGMA_ROTATION_RAD) ** 2
        # More agreeing hypotheses behind an edge make it more certain.
        covariance /= max(len(self.hypotheses), 1)
        base = gtsam.noiseModel.Gaussian.Covariance(covariance)
        return gtsam.noiseModel.Robust.Create(
            gtsam.noiseModel.mEstimator.Huber.Create(HUBER_K), base
        )


@dataclass
class PoseGraphResult:
    pano_ids: list[str]
    components: list[list[str]]  # largest first
    wTi: dict[str, np.ndarray]  # pose in its component's frame
    component_of: dict[str, int | None]
    accepted: np.ndarray  # (n_hypotheses,) bool: used by the pose graph
    edges: list[PairEdge]  # the pair edges kept
    error_before: float = 0.0
    error_after: float = 0.0
    dropped_outliers: int = 0
    refused_clashes: int = 0  # edges refused because their join put a wall through free floor
    decisions: np.ndarray | None = None  # the annotator's word per hypothesis, as given
    notes: list[str] = field(default_factory=list)
    #: the interior wall thickness the cross-wall doors assumed (``walls.WallThickness``)
    wall_thickness: dict | None = None


def _mean_pose(poses: np.ndarray, weights: np.ndarray) -> np.ndarray:
    weights = weights / weights.sum()
    yaw = np.angle(np.sum(weights * np.exp(1j * poses[:, 2])))
    return np.array([*(weights @ poses[:, :2]), yaw])


def pair_edges(
    hypotheses: Hypotheses,
    scores: np.ndarray,
    threshold: float,
    decisions: np.ndarray | None = None,
    selected: np.ndarray | None = None,
) -> list[PairEdge]:
    """One measurement per pano pair from its passing hypotheses (heaviest consistent cluster).

    Passing: scoring at least ``threshold``, or, given ``selected`` (the ``assemble`` stage's
    choice), exactly those. ``decisions`` (per hypothesis: ``ACCEPT``, ``REJECT`` or 0):
    accepted ones pass whatever their score and their cluster wins its pair; rejected ones
    never pass."""
    if decisions is None:
        decisions = np.zeros(len(scores), dtype=np.int8)
    accepted = decisions == ACCEPT
    chosen = (scores >= threshold) if selected is None else selected
    passing = np.flatnonzero((chosen | accepted) & (decisions != REJECT))
    by_pair: dict[tuple[int, int], list[int]] = defaultdict(list)
    for k in passing:
        by_pair[(int(hypotheses.pano_a[k]), int(hypotheses.pano_b[k]))].append(int(k))
    edges = []
    for (a, b), members in sorted(by_pair.items()):
        members = np.array(members)
        poses = hypotheses.aTb[members]
        rotation_gap = np.abs(cv.wrap_angle(poses[:, None, 2] - poses[None, :, 2]))
        translation_gap = np.linalg.norm(poses[:, None, :2] - poses[None, :, :2], axis=2)
        agree = (rotation_gap < CLUSTER_ROTATION_RAD) & (translation_gap < CLUSTER_TRANSLATION_M)
        # an accepted hypothesis outweighs any number of scored ones
        support = agree.astype(float) @ (scores[members] + len(members) * accepted[members])
        best = int(np.argmax(support))
        cluster = members[agree[best]]
        top = cluster[np.argmax(scores[cluster])]
        edges.append(
            PairEdge(
                a,
                b,
                # Inverse-variance weights: near W/D/O are measured better than far ones.
                _mean_pose(
                    hypotheses.aTb[cluster],
                    scores[cluster]
                    / (1.0 + (hypotheses.wdo_range[cluster] / RANGE_SCALE_M) ** 2) ** 2,
                ),
                float(scores[cluster].sum()),
                cluster,
                int(hypotheses.rotation_case[top]),
                float(hypotheses.wdo_angle_b[top]),
                float(hypotheses.wdo_range[top]),
                forced=bool(accepted[cluster].any()),
            )
        )
    return edges


def connected_components(nodes: list, pairs: list[tuple]) -> list[list]:
    """Groups of nodes joined by pairs (union-find), each in the nodes' order, by first node."""
    parent = {node: node for node in nodes}

    def find(x):
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    for a, b in pairs:
        parent[find(a)] = find(b)
    groups: dict = defaultdict(list)
    for node in nodes:
        groups[find(node)].append(node)
    return list(groups.values())


def _components(n: int, edges: list[PairEdge]) -> list[list[int]]:
    return connected_components(list(range(n)), [(e.a, e.b) for e in edges])


def spanning_tree_poses(nodes: list[int], edges: list[PairEdge]) -> dict[int, np.ndarray]:
    """Initial poses along a maximum spanning tree (Prim's, heaviest edge first)."""
    adjacency: dict[int, list[PairEdge]] = defaultdict(list)
    for edge in edges:
        adjacency[edge.a].append(edge)
        adjacency[edge.b].append(edge)
    root = nodes[0]
    poses = {root: cv.pose(0.0, 0.0, 0.0)}
    frontier = list(adjacency[root])
    while frontier and len(poses) < len(nodes):
        frontier.sort(key=lambda e: e.priority)
        edge = frontier.pop()
        if edge.a in poses and edge.b not in poses:
            poses[edge.b] = cv.compose(poses[edge.a], edge.aTb)
            new = edge.b
        elif edge.b in poses and edge.a not in poses:
            poses[edge.a] = cv.compose(poses[edge.b], cv.inverse(edge.aTb))
            new = edge.a
        else:
            continue
        frontier.extend(e for e in adjacency[new] if not (e.a in poses and e.b in poses))
    return poses


#: Free-space clash (``clash_free_groups``): a share of one pano's contour lies deeper than
#: CLASH_DEPTH_M inside another's room (``RoomShapes.clash``). Chosen on 20 synthetic validation
#: tours (GT and noisy layouts; docs/experiments.md, "Thresholds and the pose graph").
CLASH_DEPTH_M = 0.5
CLASH_SHARE = 0.3
CLASH_CONTOUR_SAMPLES = 64


def _near_segment(
    points: np.ndarray, start: np.ndarray, end: np.ndarray, distance: float
) -> np.ndarray:
    """Which of ``points`` lie within ``distance`` of the segment ``start``-``end``."""
    direction = end - start
    t = np.clip((points - start) @ direction / max(float(direction @ direction), 1e-12), 0.0, 1.0)
    return np.linalg.norm(points - (start + t[:, None] * direction), axis=1) < distance


@dataclass
class RoomShapes:
    """What the clash test needs of each pano's layout, computed once."""

    inner: list  # shapely geometry per pano: the room shrunk by ``depth_m``
    contour: list[np.ndarray]  # (CLASH_CONTOUR_SAMPLES, 2) boundary samples per pano
    weight: list[np.ndarray]  # their layout confidence, summing to 1 per pano
    radius: np.ndarray  # farthest contour point per pano: rooms farther apart cannot clash
    depth_m: float = CLASH_DEPTH_M
    share: float = CLASH_SHARE

    @classmethod
    def of(
        cls, layouts: list[RoomLayout], depth_m: float = CLASH_DEPTH_M, share: float = CLASH_SHARE
    ) -> RoomShapes:
        """From each pano's layout, in pano order."""
        inner, contour, weight = [], [], []
        for layout in layouts:
            shape = shapely.make_valid(shapely.Polygon(layout.polygon).simplify(0.02))
            inner.append(shape.buffer(-depth_m))
            # uncertain walls (far, or predicted with doubt) count for less
            points, confidence = sample_contour(
                layout.polygon, CLASH_CONTOUR_SAMPLES, layout.confidence
            )
            contour.append(points)
            # an opening is no wall: across it the next room's floor goes on
            for wdo in layout.wdos:
                if wdo.kind == "opening":
                    confidence[_near_segment(points, wdo.start, wdo.end, 0.15)] = 0.0
            weight.append(confidence / max(confidence.sum(), 1e-9))
        radius = np.array([np.linalg.norm(c, axis=1).max() for c in contour])
        return cls(inner, contour, weight, radius, depth_m, share)

    def clash(self, p: int, q: int, pTq: np.ndarray) -> bool:
        """Does either put more than ``share`` of its (confidence-weighted) contour deeper
        than ``depth_m`` inside the other's room, with q at ``pTq``?"""
        for this, other, pose_ in ((p, q, pTq), (q, p, cv.inverse(pTq))):
            points = cv.transform_points(pose_, self.contour[other])
            inside = shapely.contains_xy(self.inner[this], points[:, 0], points[:, 1])
            if float(self.weight[other] @ inside) > self.share:
                return True
        return False


def clash_free_groups(
    n: int, edges: list[PairEdge], shapes: RoomShapes
) -> tuple[list[list[int]], dict[int, np.ndarray], int]:
    """Maximum spanning forest (heaviest edge first) that never joins two groups into a clash.

    An edge joining two groups places every pano of one beside every pano of the other;
    if any two of them clash (``RoomShapes.clash``) the edge is refused and the groups stay
    apart unless a later edge joins them cleanly. Returns the groups, each pano's pose in
    its group's frame, and how many edges were refused.
    """
    group = {i: [i] for i in range(n)}
    of = list(range(n))
    poses = {i: cv.pose(0.0, 0.0, 0.0) for i in range(n)}
    refused = 0
    for edge in sorted(edges, key=lambda e: e.priority, reverse=True):
        ga, gb = of[edge.a], of[edge.b]
        if ga == gb:
            continue
        # b's group into a's frame: T maps b-group coordinates to a-group coordinates
        T = cv.compose(cv.compose(poses[edge.a], edge.aTb), cv.inverse(poses[edge.b]))
        moved = {q: cv.compose(T, poses[q]) for q in group[gb]}
        if not edge.forced and any(
            shapes.clash(p, q, cv.between(poses[p], moved[q]))
            for p in group[ga]
            for q in group[gb]
            if np.hypot(*(poses[p][:2] - moved[q][:2])) < shapes.radius[p] + shapes.radius[q]
        ):
            refused += 1
            continue
        poses.update(moved)
        for q in group[gb]:
            of[q] = ga
        group[ga].extend(group.pop(gb))
    return [sorted(g) for g in group.values()], poses, refused


def _residual(edge: PairEdge, poses: dict[int, np.ndarray]) -> tuple[float, float]:
    predicted = cv.between(poses[edge.a], poses[edge.b])
    return (
        float(np.linalg.norm(predicted[:2] - edge.aTb[:2])),
        float(abs(cv.wrap_angle(predicted[2] - edge.aTb[2]))),
    )


def optimize_component(
    nodes: list[int], edges: list[PairEdge], initial: dict[int, np.ndarray]
) -> tuple[dict[int, np.ndarray], float, float]:
    """GTSAM Pose2 graph with Huber-robust between factors; returns poses and errors before/after."""
    graph = gtsam.NonlinearFactorGraph()
    prior = gtsam.noiseModel.Diagonal.Sigmas(np.array([1e-4, 1e-4, 1e-5]))
    graph.add(gtsam.PriorFactorPose2(nodes[0], gtsam.Pose2(*initial[nodes[0]]), prior))
    for edge in edges:
        graph.add(
            gtsam.BetweenFactorPose2(edge.a, edge.b, gtsam.Pose2(*edge.aTb), edge.noise_model())
        )
    values = gtsam.Values()
    for node in nodes:
        values.insert(node, gtsam.Pose2(*initial[node]))
    error_before = graph.error(values)
    parameters = gtsam.LevenbergMarquardtParams()
    parameters.setMaxIterations(100)
    result = gtsam.LevenbergMarquardtOptimizer(graph, values, parameters).optimize()
    poses = {}
    for node in nodes:
        p = result.atPose2(node)
        poses[node] = cv.pose(p.x(), p.y(), p.theta())
    return poses, float(error_before), float(graph.error(result))


def estimate_poses(
    pano_ids: list[str],
    hypotheses: Hypotheses,
    scores: np.ndarray,
    threshold: float,
    progress: Callable[[float], None] | None = None,
    rooms: RoomShapes | None = None,
    decisions: np.ndarray | None = None,
    selected: np.ndarray | None = None,
) -> PoseGraphResult:
    """Poses per component. With ``rooms`` (``RoomShapes.of`` the layouts, in pano_ids
    order) the initial forest refuses joins that put a wall through another pano's free floor.
    ``decisions``: an annotator's word per hypothesis; ``selected``: the hypotheses the
    ``assemble`` stage chose, instead of the threshold (see ``pair_edges``)."""
    n = len(pano_ids)
    edges = pair_edges(hypotheses, scores, threshold, decisions, selected)
    refused = 0
    if rooms is not None:
        components, forest, refused = clash_free_groups(n, edges, rooms)
    else:
        components = _components(n, edges)
    component_of_node = {node: k for k, nodes in enumerate(components) for node in nodes}
    # edges the clash test left between groups
    dropped = sum(component_of_node[e.a] != component_of_node[e.b] for e in edges)
    kept_edges: list[PairEdge] = []
    wTi: dict[int, np.ndarray] = {}
    error_before = error_after = 0.0
    results = []
    for done, nodes in enumerate(sorted(components, key=lambda c: min(c))):
        nodes = sorted(nodes)
        node_set = set(nodes)
        own = [e for e in edges if e.a in node_set and e.b in node_set]
        if len(nodes) == 1:
            results.append(([nodes[0]], [], {nodes[0]: cv.pose(0, 0, 0)}))
            continue
        if rooms is not None:
            initial = {i: forest[i] for i in nodes}
        else:
            initial = spanning_tree_poses(nodes, own)
        consistent = []
        for edge in own:
            translation, rotation = _residual(edge, initial)
            if edge.forced or (
                translation <= OUTLIER_TRANSLATION_M and rotation <= OUTLIER_ROTATION_RAD
            ):
                consistent.append(edge)
            else:
                dropped += 1
        # Dropping edges may split the component: recompute its parts.
        for part in _components(n, consistent):
            part = sorted(set(part) & node_set)
            if not part:
                continue
            part_edges = [e for e in consistent if e.a in part]
            if len(part) == 1:
                results.append((part, [], {part[0]: cv.pose(0, 0, 0)}))
                continue
            part_initial = spanning_tree_poses(part, part_edges)
            poses, before, after = optimize_component(part, part_edges, part_initial)
            error_before += before
            error_after += after
            results.append((part, part_edges, poses))
        if progress is not None:
            progress((done + 1) / len(components))

    # Largest first; ties go to more edges, then to the earliest pano.
    results.sort(key=lambda r: (-len(r[0]), -len(r[1]), min(r[0])))
    component_of: dict[str, int | None] = {}
    component_lists = []
    accepted = np.zeros(len(hypotheses), dtype=bool)
    for index, (nodes, part_edges, poses) in enumerate(results):
        component_lists.append([pano_ids[i] for i in nodes])
        for node in nodes:
            component_of[pano_ids[node]] = index
            wTi[node] = poses[node]
        for edge in part_edges:
            accepted[edge.hypotheses] = True
            kept_edges.append(edge)
    return PoseGraphResult(
        pano_ids=list(pano_ids),
        components=component_lists,
        wTi={pano_ids[i]: p for i, p in wTi.items()},
        component_of=component_of,
        accepted=accepted,
        edges=kept_edges,
        error_before=error_before,
        error_after=error_after,
        dropped_outliers=dropped,
        refused_clashes=refused,
        decisions=decisions,
    )
