"""Stage "export": the output files of ``docs/outputs.md``, each written atomically.

Every component is first turned so its dominant walls run along the axes
(:func:`pipeline.drawing.axis_align`); ``floorplan.geojson`` and every drawing share that
frame. The drawings themselves are :mod:`pipeline.drawing`'s.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import shapely
from shapely.geometry import mapping
from shapely.geometry.base import BaseGeometry

from pipeline import __version__, drawing
from pipeline import conventions as cv
from pipeline.assemble import AssembleSettings, AssemblyResult
from pipeline.data import Tour, TourError
from pipeline.files import atomic_write_bytes, atomic_write_json
from pipeline.hypotheses import Hypotheses
from pipeline.layout_model import LAYOUTS_DIR, document_bytes
from pipeline.options import GeoReference, ReconstructOptions
from pipeline.posegraph import ACCEPT, REJECT, PoseGraphResult, connected_components
from pipeline.quality import assess
from pipeline.stitch import Floorplan
from pipeline.verify import ScoredHypotheses

#: What a finished reconstruction returns (docs/outputs.md); ``floorplan.wgs84.geojson``
#: too when the job is geo-referenced.
OUTPUT_FILES = (
    "floorplan.geojson",
    "floorplan.png",
    "floorplan.svg",
    "floorplan.pdf",
    "floorplan.dxf",
    "floorplan_debug.png",
    "alignments.json",
    "report.json",
)
WGS84_FILE = "floorplan.wgs84.geojson"
WDO_MERGE_DISTANCE_M = 0.3
# BGR colours of the drawing.
WDO_COLOURS = {"door": (40, 110, 230), "window": (230, 160, 30), "opening": (60, 180, 60)}
ROOM_PALETTE = [
    (214, 232, 246), (220, 240, 220), (246, 226, 214), (236, 220, 242), (214, 244, 244),
    (240, 240, 208), (228, 228, 228), (246, 214, 228), (206, 226, 236), (230, 246, 214),
]  # fmt: skip


def _count(decisions: np.ndarray | None, value: int) -> int:
    return 0 if decisions is None else int((decisions == value).sum())


def _round(values, digits: int = 4) -> list:
    return [round(float(v), digits) for v in values]


def _geometry(geometry: BaseGeometry, precision: float = 1e-4) -> dict | None:
    """GeoJSON geometry; polygons follow RFC 7946's right-hand rule (exteriors counter-clockwise)."""
    if geometry is None or geometry.is_empty:
        return None
    geometry = shapely.orient_polygons(
        shapely.set_precision(geometry, precision), exterior_cw=False
    )
    return json.loads(json.dumps(mapping(geometry), default=float))


def placed_wdos(tour: Tour, poses: PoseGraphResult) -> list[dict]:
    """Every localized pano's W/D/O in its component's frame, one per physical object.

    A door seen by three panos appears once: the sighting from the pano nearest
    to it (its ends are the most certain) is kept.
    """
    kept: list[dict] = []
    candidates = []
    for pano_id, component in poses.component_of.items():
        if component is None:
            continue
        wTi = poses.wTi[pano_id]
        for index, wdo in enumerate(tour.layouts[pano_id].wdos):
            ends = cv.transform_points(wTi, np.stack([wdo.start, wdo.end]))
            distance = float(np.linalg.norm(wdo.centre))
            candidates.append((distance, pano_id, index, wdo.kind, component, ends))
    for _distance, pano_id, index, kind, component, ends in sorted(candidates, key=lambda c: c[0]):
        centre = ends.mean(axis=0)
        duplicate = any(
            k["kind"] == kind
            and k["component"] == component
            and np.linalg.norm(k["centre"] - centre) < WDO_MERGE_DISTANCE_M
            for k in kept
        )
        if not duplicate:
            kept.append(
                {
                    "kind": kind,
                    "component": component,
                    "pano_id": pano_id,
                    "wdo": index,
                    "ends": ends,
                    "centre": centre,
                }
            )
    return kept


def floorplan_geojson(
    tour: Tour,
    poses: PoseGraphResult,
    floorplan: Floorplan,
    wdos: list[dict] | None = None,
    names: dict[int, str] | None = None,
) -> dict:
    """The floorplan as GeoJSON in local meters (docs/outputs.md)."""
    wdos = placed_wdos(tour, poses) if wdos is None else wdos
    names = drawing.room_names(floorplan, tour.room_labels) if names is None else names
    features = []
    for pano_id in tour.pano_ids:
        component = poses.component_of.get(pano_id)
        wTi = poses.wTi.get(pano_id)
        features.append(
            {
                "type": "Feature",
                "geometry": None
                if wTi is None
                else {"type": "Point", "coordinates": _round(wTi[:2])},
                "properties": {
                    "kind": "pano",
                    "pano_id": pano_id,
                    "yaw_deg": None if wTi is None else round(cv.yaw_deg(wTi), 4),
                    "component": component,
                    "room": floorplan.room_of.get(pano_id),
                },
            }
        )
    for room in floorplan.rooms:
        features.append(
            {
                "type": "Feature",
                "geometry": _geometry(room.shape),
                "properties": {
                    "kind": "room",
                    "room": room.room,
                    "name": names[room.room],
                    "component": room.component,
                    "panos": room.panos,
                    "area_m2": round(room.area_m2, 3),
                },
            }
        )
    for component, floor in sorted(floorplan.floors.items()):
        features.append(
            {
                "type": "Feature",
                "geometry": _geometry(floor),
                "properties": {
                    "kind": "floor",
                    "component": component,
                    "area_m2": round(float(floor.area), 3),
                },
            }
        )
    for wdo in wdos:
        features.append(
            {
                "type": "Feature",
                "geometry": {"type": "LineString", "coordinates": [_round(p) for p in wdo["ends"]]},
                "properties": {
                    "kind": wdo["kind"],
                    "pano_id": wdo["pano_id"],
                    "wdo": wdo["wdo"],
                    "component": wdo["component"],
                },
            }
        )
    return {
        "type": "FeatureCollection",
        "properties": {
            "units": "meters",
            "crs": "local: meters in each component's own frame, turned so its dominant walls "
            "run along x and y; not longitude / latitude (see floorplan.wgs84.geojson)",
            "software": "panoplan",
            "version": __version__,
            "components": [
                {"component": i, "panos": panos} for i, panos in enumerate(poses.components)
            ],
            "camera_height_m": round(tour.camera_height_m, 4),
        },
        "features": features,
    }


DECISION_NAMES = {ACCEPT: "accept", REJECT: "reject", 0: None}
DECISION_VALUES = {name: value for value, name in DECISION_NAMES.items()}


def alignment_id(k: int) -> str:
    """The stable id of hypothesis ``k`` within its job."""
    return f"h{k:06d}"


def decision_impact(hypotheses: Hypotheses, poses: PoseGraphResult) -> np.ndarray:
    """Per hypothesis, how many panos would move if an annotator's decision went against
    what the floor did with it (``impact`` in alignments.json).

    * Used, and the only used alignment of its pano pair, where that pair is a bridge of
      the floor (no other path joins its two sides): rejecting it cuts off the smaller side.
    * Unused, between two components: accepting it joins the smaller one.
    * Unused, inside one component, disagreeing with the floor as drawn, where only bridges
      join its two panos (no cycle of alignments confirms their places): accepting it
      moves at least one pano.
    Every other decision leaves the floor as it is (0)."""
    n = len(hypotheses.pano_ids)
    ids = hypotheses.pano_ids
    component = np.array([-1 if poses.component_of.get(p) is None else poses.component_of[p]
                          for p in ids])  # fmt: skip
    a, b = hypotheses.pano_a, hypotheses.pano_b
    impact = np.zeros(len(hypotheses), dtype=int)
    pairs: dict[tuple[int, int], list[int]] = {}
    for k in np.flatnonzero(poses.accepted):
        pairs.setdefault((min(a[k], b[k]), max(a[k], b[k])), []).append(int(k))
    bridges = []
    for (p, q), members in pairs.items():
        if len(members) > 1:
            continue
        groups = connected_components(list(range(n)), [pair for pair in pairs if pair != (p, q)])
        side = next(g for g in groups if p in g)
        if q not in side:  # a bridge: without this pair, q is no longer reachable from p
            bridges.append((p, q))
            whole = len(poses.components[component[p]])
            impact[members[0]] = min(len(side), whole - len(side))
    # the floor's parts that cycles hold together: components once the bridges are gone
    held = connected_components(list(range(n)), [pair for pair in pairs if pair not in bridges])
    part = np.zeros(n, dtype=int)
    for index, group in enumerate(held):
        part[group] = index
    sizes = np.array([len(c) for c in poses.components] + [1])
    unused = np.flatnonzero(~poses.accepted)
    apart = component[a[unused]] != component[b[unused]]
    joined = unused[apart]
    impact[joined] = np.minimum(sizes[component[a[joined]]], sizes[component[b[joined]]])
    inside = unused[~apart & (component[a[unused]] >= 0) & (part[a[unused]] != part[b[unused]])]
    if len(inside):
        wTa = np.array([poses.wTi[ids[i]] for i in a[inside]])
        wTb = np.array([poses.wTi[ids[i]] for i in b[inside]])
        error = cv.between(hypotheses.aTb[inside], cv.between(wTa, wTb))
        agree = AssembleSettings()  # the tolerances by which the assembly says "agrees"
        disagree = (np.abs(error[:, 2]) > agree.agree_rotation_rad) | (
            np.hypot(error[:, 0], error[:, 1]) > agree.agree_translation_m
        )
        impact[inside[disagree]] = 1
    return impact


def alignments_json(
    hypotheses: Hypotheses,
    scored: ScoredHypotheses,
    poses: PoseGraphResult,
    assembly: AssemblyResult | None = None,
) -> list[dict]:
    ids = hypotheses.pano_ids
    order = np.argsort(-scored.scores, kind="stable")
    decisions = poses.decisions if poses.decisions is not None else np.zeros(len(hypotheses))
    impact = decision_impact(hypotheses, poses)
    join_rank = np.full(len(hypotheses), -1, dtype=int)
    if assembly is not None and assembly.join_rank is not None:
        join_rank = np.where(poses.accepted, -1, assembly.join_rank)
    return [
        {
            "id": alignment_id(k),
            "pano_a": ids[hypotheses.pano_a[k]],
            "pano_b": ids[hypotheses.pano_b[k]],
            "wdo_type": str(hypotheses.wdo_type[k]),
            "wdo_a": int(hypotheses.wdo_a[k]),
            "wdo_b": int(hypotheses.wdo_b[k]),
            "rotation_case": int(hypotheses.rotation_case[k]),
            "relative_pose": {
                "x": round(float(hypotheses.aTb[k, 0]), 4),
                "y": round(float(hypotheses.aTb[k, 1]), 4),
                "yaw_deg": round(float(np.rad2deg(hypotheses.aTb[k, 2])), 4),
            },
            "score": round(float(scored.scores[k]), 6),
            "accepted": bool(poses.accepted[k]),
            "impact": int(impact[k]),
            "join_rank": int(join_rank[k]) if join_rank[k] >= 0 else None,
            "decision": DECISION_NAMES[int(decisions[k])],
        }
        for k in order
    ]


def review_order(alignments: list[dict]) -> list[dict]:
    """Alignments in the order an annotator should review them, two queues taking turns:
    those the floor used, most doubtful (lowest score) first, since a wrong one there
    misplaces rooms, and those that would join a group left apart at a place the floor
    allows, the best place of every group first (``join_rank``), since the verifier's score
    of a right one there is often low; then the rest, best first. (Ranking by the floor's
    expected change, doubt times ``impact``, did worse on the validation floors, and so did
    the joins after every used one: ``docs/experiments.md``.)"""
    used = sorted((a for a in alignments if a.get("accepted")), key=lambda a: a.get("score", 0.0))
    joins = sorted(
        (a for a in alignments if not a.get("accepted") and a.get("join_rank") is not None),
        key=lambda a: (a["join_rank"], -a.get("score", 0.0)),
    )
    rest = [a for a in alignments if not a.get("accepted") and a.get("join_rank") is None]
    turns = [a for pair in zip(used, joins, strict=False) for a in pair]
    left = used[len(joins) :] + joins[len(used) :]  # what the shorter queue leaves
    return turns + left + sorted(rest, key=lambda a: -a.get("score", 0.0))


def read_decisions(path: Path, hypotheses: Hypotheses) -> np.ndarray:
    """The annotators' decisions recorded in an ``alignments.json`` of this run's hypotheses,
    as ``ACCEPT`` / ``REJECT`` / 0 per hypothesis. Each item is checked against the hypothesis
    its id names, so a file of another tour or of other layouts is refused, not misapplied."""
    try:
        items = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as error:
        raise TourError(f"{path}: cannot read the alignments ({error})") from error
    if not isinstance(items, list):
        raise TourError(f"{path}: expected a list of alignments (alignments.json)")
    decisions = np.zeros(len(hypotheses), dtype=np.int8)
    ids = hypotheses.pano_ids
    index_of = {alignment_id(k): k for k in range(len(hypotheses))}
    for index, item in enumerate(items):
        where = f"{path}: item {index}"
        if not isinstance(item, dict) or item.get("decision") is None:
            continue
        if item["decision"] not in DECISION_VALUES:
            raise TourError(f"{where}: decision {item['decision']!r}; give accept, reject or null")
        k = index_of.get(item.get("id"))
        if k is None or any(
            item.get(field) != value
            for field, value in (
                ("pano_a", ids[hypotheses.pano_a[k]]),
                ("pano_b", ids[hypotheses.pano_b[k]]),
                ("wdo_a", int(hypotheses.wdo_a[k])),
                ("wdo_b", int(hypotheses.wdo_b[k])),
                ("rotation_case", int(hypotheses.rotation_case[k])),
            )
        ):
            raise TourError(
                f"{where}: id {item.get('id')!r} names no hypothesis of this run with those "
                "panos and W/D/O; decisions apply only to the alignments of the same tour, "
                "layouts and options"
            )
        decisions[k] = DECISION_VALUES[item["decision"]]
    return decisions


# ------------------------------------------------------------------ drawing


def _component_bounds(
    geometries: list[BaseGeometry], points: np.ndarray
) -> tuple[float, float, float, float]:
    boxes = [g.bounds for g in geometries if g is not None and not g.is_empty]
    if len(points):
        boxes.append((*points.min(axis=0), *points.max(axis=0)))
    boxes = np.array(boxes)
    return (
        boxes[:, 0].min() - 0.5,
        boxes[:, 1].min() - 0.5,
        boxes[:, 2].max() + 0.5,
        boxes[:, 3].max() + 0.5,
    )


def _rings(geometry: BaseGeometry) -> list[np.ndarray]:
    polygons = getattr(geometry, "geoms", [geometry])
    rings = []
    for polygon in polygons:
        if hasattr(polygon, "exterior") and not polygon.is_empty:
            rings.append(np.asarray(polygon.exterior.coords))
            rings.extend(np.asarray(interior.coords) for interior in polygon.interiors)
    return rings


def draw_debug(
    tour: Tour,
    poses: PoseGraphResult,
    floorplan: Floorplan,
    wdos: list[dict],
    max_width_px: int = 3200,
) -> np.ndarray:
    """``floorplan_debug.png``: every component side by side with its panos, their headings
    and the pose graph's edges over the rooms, a scale bar and a legend (BGR)."""
    components = range(len(poses.components))
    font = cv2.FONT_HERSHEY_SIMPLEX
    titles = [f"component {c} ({len(poses.components[c])} panos)" for c in components]
    bounds = []
    for c in components:
        geometries = [r.shape for r in floorplan.rooms if r.component == c]
        points = np.array([poses.wTi[p][:2] for p in poses.components[c]])
        bounds.append(_component_bounds(geometries, points))
    widths = [b[2] - b[0] for b in bounds]
    heights = [b[3] - b[1] for b in bounds]
    gap_m = 1.0
    total_width_m = sum(widths) + gap_m * (len(widths) - 1)
    scale = float(np.clip(max_width_px / max(total_width_m, 1e-3), 20.0, 80.0))  # px per meter
    # a component's slot is at least as wide as its title
    widths = [max(w, (cv2.getTextSize(t, font, 0.55, 1)[0][0] + 8) / scale)
              for w, t in zip(widths, titles, strict=True)]  # fmt: skip
    total_width_m = sum(widths) + gap_m * (len(widths) - 1)
    margin_top, margin_bottom = 40, 90
    width_px = int(total_width_m * scale) + 40
    height_px = int(max(heights) * scale) + margin_top + margin_bottom
    width_px = max(width_px, 720)
    image = np.full((height_px, width_px, 3), 255, np.uint8)
    offset_x_m = 0.0
    font = cv2.FONT_HERSHEY_SIMPLEX
    for c in components:
        x0, y0, x1, y1 = bounds[c]

        def to_px(points: np.ndarray, x0=x0, y1=y1, base=offset_x_m) -> np.ndarray:
            points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
            col = 20 + (base + points[:, 0] - x0) * scale
            row = margin_top + (y1 - points[:, 1]) * scale
            return np.round(np.stack([col, row], axis=1) * 16).astype(np.int32)  # 4 fractional bits

        rooms = [r for r in floorplan.rooms if r.component == c]
        for room in rooms:
            for ring in _rings(room.shape)[:1]:
                cv2.fillPoly(
                    image,
                    [to_px(ring)],
                    ROOM_PALETTE[room.room % len(ROOM_PALETTE)],
                    cv2.LINE_AA,
                    4,
                )
        for room in rooms:
            for ring in _rings(room.shape):
                cv2.polylines(image, [to_px(ring)], True, (60, 60, 60), 2, cv2.LINE_AA, 4)
        for edge in poses.edges:
            a, b = poses.pano_ids[edge.a], poses.pano_ids[edge.b]
            if poses.component_of.get(a) == c:
                pa, pb = to_px(poses.wTi[a][:2])[0], to_px(poses.wTi[b][:2])[0]
                cv2.line(image, tuple(pa), tuple(pb), (170, 170, 170), 1, cv2.LINE_AA, 4)
        for wdo in wdos:
            if wdo["component"] == c:
                ends = to_px(wdo["ends"])
                cv2.line(
                    image,
                    tuple(ends[0]),
                    tuple(ends[1]),
                    WDO_COLOURS[wdo["kind"]],
                    5,
                    cv2.LINE_AA,
                    4,
                )
        for pano_id in poses.components[c]:
            wTi = poses.wTi[pano_id]
            centre = to_px(wTi[:2])[0]
            tip = to_px(wTi[:2] + 0.45 * np.array([np.cos(wTi[2]), np.sin(wTi[2])]))[0]
            cv2.line(image, tuple(centre), tuple(tip), (0, 0, 0), 2, cv2.LINE_AA, 4)
            cv2.circle(image, tuple(centre), 5 * 16, (30, 30, 200), -1, cv2.LINE_AA, 4)
        label_at = (int(20 + offset_x_m * scale), 26)
        cv2.putText(
            image,
            titles[c],
            label_at,
            font,
            0.55,
            (0, 0, 0),
            1,
            cv2.LINE_AA,
        )
        offset_x_m += widths[c] + gap_m

    # Scale bar: the largest round length under a quarter of the width.
    bar_m = max(
        m for m in (0.5, 1, 2, 5, 10, 20, 50) if m * scale <= max(width_px / 4, 0.5 * scale)
    )
    y = height_px - 55
    cv2.rectangle(image, (20, y), (20 + int(bar_m * scale), y + 8), (0, 0, 0), -1)
    cv2.putText(
        image,
        f"{bar_m:g} m",
        (26 + int(bar_m * scale), y + 9),
        font,
        0.5,
        (0, 0, 0),
        1,
        cv2.LINE_AA,
    )
    legend = [
        ("door", WDO_COLOURS["door"]),
        ("window", WDO_COLOURS["window"]),
        ("opening", WDO_COLOURS["opening"]),
    ]
    x = 20
    y = height_px - 20
    for name, colour in legend:
        cv2.line(image, (x, y - 5), (x + 24, y - 5), colour, 5)
        cv2.putText(image, name, (x + 30, y), font, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
        x += 110
    cv2.circle(image, (x + 8, y - 5), 5, (30, 30, 200), -1)
    cv2.putText(image, "pano + heading", (x + 20, y), font, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    x += 160
    cv2.line(image, (x, y - 5), (x + 24, y - 5), (170, 170, 170), 1)
    cv2.putText(image, "verified edge", (x + 30, y), font, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    return image


# ------------------------------------------------------------------ report and files


def build_report(
    tour: Tour,
    hypotheses: Hypotheses,
    scored: ScoredHypotheses,
    poses: PoseGraphResult,
    floorplan: Floorplan,
    timings: dict,
    options: ReconstructOptions,
    assembly: AssemblyResult | None = None,
) -> dict:
    verify_seconds = timings.get("verify", {}).get("seconds", scored.seconds)
    report = {
        "version": __version__,
        "options": options.model_dump(),
        "layouts": tour.layout_source,
        "verifier": scored.verifier,
        "threshold": scored.threshold,
        "camera_height_m": round(tour.camera_height_m, 4),
        "camera_height_source": tour.camera_height_source,
        "panos": len(tour.panos),
        "hypotheses": len(hypotheses),
        "hypotheses_by_type": {t: int((hypotheses.wdo_type == t).sum()) for t in cv.WDO_TYPES},
        "verified_edges": int((scored.scores >= scored.threshold).sum()),
        "refuted_hypotheses": int(scored.refuted.sum()),
        "accepted_hypotheses": int(poses.accepted.sum()),
        "verification_hypotheses_per_second": round(len(hypotheses) / verify_seconds, 1)
        if verify_seconds
        else None,
        "posegraph": {
            "pair_edges": len(poses.edges),
            "dropped_outliers": poses.dropped_outliers,
            "refused_clashes": poses.refused_clashes,
            "annotator_accepted": _count(poses.decisions, ACCEPT),
            "annotator_rejected": _count(poses.decisions, REJECT),
            "error_before": round(poses.error_before, 6),
            "error_after": round(poses.error_after, 6),
            "wall_thickness": poses.wall_thickness,
        },
        "assembly": None
        if assembly is None
        else {
            "chosen_hypotheses": int(assembly.selected.sum()),
            "objective": round(assembly.objective, 4),
            "evidence": round(assembly.evidence, 4),
            "door_conflicts": assembly.door_conflicts,
            "candidate_clusters": assembly.clusters,
            "refused_clashes": assembly.refused_clashes,
            "completed_groups": assembly.completed,
            "evaluations": assembly.evaluations,
            "clock_bound": assembly.greedy_after_s is not None,
            "seconds": round(assembly.seconds, 4),
        },
        "components": [len(c) for c in poses.components],
        "rooms": len(floorplan.rooms),
        "floor_area_m2": {str(c): round(float(f.area), 3) for c, f in floorplan.floors.items()},
        "stages": dict(timings),
        "warnings": list(tour.warnings) + ([] if assembly is None else list(assembly.notes)),
    }
    quality = assess(tour.layouts, poses, floorplan, scored.scores)
    report["quality"] = quality.to_dict()
    report["warnings"] += [f"quality {quality.verdict}: {w}" for w in quality.warnings]
    if tour.predicted_layouts:
        report["layout_files"] = f"{LAYOUTS_DIR}/<pano stem>.json"
        report["panos_without_room"] = sorted(
            pano_id
            for pano_id, document in tour.predicted_layouts.items()
            if not document["predictions"]["room_found"]
        )
    if scored.labels is not None:
        report["oracle_right_hypotheses"] = int(scored.labels.sum())
    if len(hypotheses) == 0:
        report["warnings"].append(
            "no alignment hypotheses: no pair of panos shares a door, window or opening of similar width"
        )
    elif report["verified_edges"] == 0:
        report["warnings"].append(
            f"no hypothesis scored at least the threshold {scored.threshold}: every pano is its own component"
        )
    return report


def _degrees_per_meter(latitude_deg: float) -> tuple[float, float]:
    """Degrees of latitude and of longitude per meter at a latitude (WGS 84 ellipsoid series,
    exact to centimetres over the size of a home)."""
    phi = np.deg2rad(latitude_deg)
    m_per_deg_lat = 111132.92 - 559.82 * np.cos(2 * phi) + 1.175 * np.cos(4 * phi)
    m_per_deg_lon = 111412.84 * np.cos(phi) - 93.5 * np.cos(3 * phi)
    return 1 / m_per_deg_lat, 1 / m_per_deg_lon


def wgs84_geojson(geojson: dict, georef: GeoReference) -> dict:
    """Component 0 of ``floorplan.geojson`` in longitude / latitude (RFC 7946): the other
    components have frames of their own that the geo-reference does not place."""
    heading = np.deg2rad(georef.heading_deg)
    per_lat, per_lon = _degrees_per_meter(georef.latitude)

    def to_wgs84(xy: np.ndarray) -> np.ndarray:
        east = xy[:, 0] * np.cos(heading) + xy[:, 1] * np.sin(heading)
        north = -xy[:, 0] * np.sin(heading) + xy[:, 1] * np.cos(heading)
        return np.stack(
            [georef.longitude + east * per_lon, georef.latitude + north * per_lat], axis=1
        )

    features = []
    for feature in geojson["features"]:
        geometry = feature["geometry"]
        if geometry is None or feature["properties"].get("component") != 0:
            continue
        shape = shapely.transform(shapely.geometry.shape(geometry), to_wgs84)
        features.append(
            {
                "type": "Feature",
                "geometry": _geometry(shape, precision=1e-9),
                "properties": feature["properties"],
            }
        )
    return {"type": "FeatureCollection", "features": features}


def write_outputs(
    out_dir: Path,
    tour: Tour,
    hypotheses: Hypotheses,
    scored: ScoredHypotheses,
    poses: PoseGraphResult,
    floorplan: Floorplan,
    timings: dict,
    options: ReconstructOptions,
    assembly: AssemblyResult | None = None,
) -> dict:
    """Write the output files (``OUTPUT_FILES``); returns the report."""
    out_dir = Path(out_dir)
    poses, floorplan = drawing.axis_align(poses, floorplan)
    report = build_report(tour, hypotheses, scored, poses, floorplan, timings, options, assembly)
    wdos = placed_wdos(tour, poses)
    names = drawing.room_names(floorplan, tour.room_labels)
    geojson = floorplan_geojson(tour, poses, floorplan, wdos, names)
    atomic_write_json(out_dir / "floorplan.geojson", geojson)
    if options.georef is not None:
        atomic_write_json(out_dir / WGS84_FILE, wgs84_geojson(geojson, options.georef))
    atomic_write_json(
        out_dir / "alignments.json", alignments_json(hypotheses, scored, poses, assembly)
    )
    openings = drawing.openings_from(wdos, poses)
    sheet = drawing.plan_sheet(poses, floorplan, openings, names, options.area_units)
    atomic_write_bytes(out_dir / "floorplan.png", drawing.render_png(sheet))
    atomic_write_bytes(out_dir / "floorplan.svg", drawing.render_svg(sheet))
    atomic_write_bytes(out_dir / "floorplan.pdf", drawing.render_pdf(sheet))
    atomic_write_bytes(
        out_dir / "floorplan.dxf",
        drawing.floorplan_dxf(poses, floorplan, openings, names, options.area_units),
    )
    ok, png = cv2.imencode(".png", draw_debug(tour, poses, floorplan, wdos))
    if not ok:
        raise RuntimeError("PNG encoding of the debug drawing failed")
    atomic_write_bytes(out_dir / "floorplan_debug.png", png.tobytes())
    for pano_id, document in tour.predicted_layouts.items():
        atomic_write_bytes(out_dir / LAYOUTS_DIR / f"{pano_id}.json", document_bytes(document))
    atomic_write_json(out_dir / "report.json", report)
    return report
