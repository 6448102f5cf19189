"""Writers of a synthetic tour's ground truth: ZInD's ``zind_data.json`` and HorizonNet's JSON.

Frame conversions are those of ``pipeline.conventions`` (``pano_to_zind_local``,
``world_to_zind_pose``); ZInD's local unit is the camera height.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field

import numpy as np
from shapely.geometry import LinearRing, Point, Polygon

from pipeline import conventions as cv
from pipeline.synth import project
from pipeline.synth.home import Home, clean_ring

HN_WIDTH, HN_HEIGHT = 1024, 512
ZIND_WDO_KEYS = {"door": "doors", "window": "windows", "opening": "openings"}


@dataclass
class PanoWdo:
    kind: str
    start: np.ndarray  # pano frame, meters
    end: np.ndarray
    bottom_m: float
    top_m: float


@dataclass
class PanoTruth:
    """One pano's exact ground truth in its own frame (meters)."""

    stem: str
    room: int
    wTi: np.ndarray
    polygon: np.ndarray  # (N, 2) room polygon, counter-clockwise
    wdos: list[PanoWdo]
    camera_height_m: float
    ceiling_m: float  # lowest point of the ceiling
    label: str
    #: ceiling plane in the pano frame: height z0 + gradient . q at pano point q
    ceiling_z0: float = 0.0
    ceiling_gradient: np.ndarray = field(default_factory=lambda: np.zeros(2))
    #: the room's walls where built-ins make ``polygon`` (the layout) differ: the ceiling
    #: meets these
    wall_polygon: np.ndarray | None = None
    #: a capture from a doorway, the camera outside ``polygon``: the floor it stands on and
    #: sees (its room, the door's passage and the room outside; ``Home.pano_space``) and the
    #: W/D/O on that floor's walls. None for a camera inside its room.
    space_polygon: np.ndarray | None = None
    space_wdos: list[PanoWdo] | None = None

    @property
    def seen(self) -> tuple[np.ndarray, list[PanoWdo]]:
        """The outline and the W/D/O around the camera, which a per-column (HorizonNet-style)
        layout describes: the room's own, unless the camera stands outside it."""
        if self.space_polygon is None or self.space_wdos is None:
            return self.polygon, self.wdos
        return self.space_polygon, self.space_wdos

    @property
    def ceiling_flat(self) -> bool:
        return not np.any(self.ceiling_gradient)

    def ceiling_at(self, points: np.ndarray) -> np.ndarray:
        return self.ceiling_z0 + np.asarray(points) @ self.ceiling_gradient


def _onto_outline(outline: np.ndarray, face: np.ndarray) -> np.ndarray:
    """A W/D/O face moved onto the layout outline where a built-in stands in front of its
    wall (a window over a counter), as an annotation of that outline places it."""
    ring = LinearRing(outline)
    if all(ring.distance(Point(*end)) < 1e-3 for end in face):
        return face
    return np.array([ring.interpolate(ring.project(Point(*end))).coords[0] for end in face])


def _space(home: Home, pano: int) -> tuple[np.ndarray, list[PanoWdo]]:
    """``PanoTruth.space_polygon`` and ``space_wdos`` of a capture from a doorway."""
    spec = home.panos[pano]
    iTw = cv.inverse(spec.wTi)
    door = home.wdos[spec.doorway]
    wdos = []
    for room in door.rooms:
        for w, face in home.room_wdos(room):
            if w is not door:
                a, b = cv.transform_points(iTw, face)
                wdos.append(PanoWdo(w.kind, a, b, w.bottom_m, w.top_m))
    return cv.transform_points(iTw, clean_ring(home.pano_space(pano))), wdos


def pano_truths(home: Home) -> list[PanoTruth]:
    out = []
    for k, spec in enumerate(home.panos):
        iTw = cv.inverse(spec.wTi)
        room = home.rooms[spec.room]
        outline = home.layout_polygon(spec.room)
        # world p = R q + t: z0 + g.p = (z0 + g.t) + (R^T g).q
        z0, gradient = room.ceiling_plane
        rotation = cv.rotation_matrix(float(spec.wTi[2]))
        wdos = []
        for w, face in home.room_wdos(spec.room):
            if outline is not room.polygon:
                face = _onto_outline(outline, face)
            a, b = cv.transform_points(iTw, face)
            wdos.append(PanoWdo(w.kind, a, b, w.bottom_m, w.top_m))
        out.append(
            PanoTruth(
                spec.stem,
                spec.room,
                spec.wTi,
                cv.transform_points(iTw, outline),
                wdos,
                home.camera_height_m,
                room.ceiling_m,
                room.label,
                float(z0 + gradient @ spec.wTi[:2]),
                rotation.T @ gradient,
                None if outline is room.polygon else cv.transform_points(iTw, room.polygon),
                *((None, None) if spec.doorway is None else _space(home, k)),
            )
        )
    return out


def _zind_layout(truth: PanoTruth) -> dict:
    h = truth.camera_height_m
    # ZInD lists vertices counter-clockwise in its own (mirrored) frame: reverse ours.
    vertices = cv.pano_to_zind_local(truth.polygon[::-1], h)
    layout: dict = {"vertices": vertices.tolist(), "doors": [], "windows": [], "openings": []}
    for w in truth.wdos:
        ends = cv.pano_to_zind_local(np.array([w.start, w.end]), h)
        heights = [w.bottom_m / h - 1.0, w.top_m / h - 1.0]  # relative to the camera, floor = -1
        layout[ZIND_WDO_KEYS[w.kind]] += [ends[0].tolist(), ends[1].tolist(), heights]
    return layout


def zind_data(home: Home, truths: list[PanoTruth], scale_meters_per_coordinate: float) -> dict:
    """The ``zind_data.json`` document of a home."""
    s = scale_meters_per_coordinate
    merger: dict = {}
    primary_done: set[int] = set()
    for truth in truths:
        group = home.groups[truth.room] if home.groups else truth.room
        complete = f"complete_room_{group + 1:02d}"
        partial = f"partial_room_{truth.room + 1:02d}"
        transform = cv.world_to_zind_pose(truth.wTi, s)
        transform["scale"] = truth.camera_height_m / s
        layout = _zind_layout(truth)
        record = {
            "is_inside": True,
            "floor_plan_transformation": transform,
            "is_primary": truth.room not in primary_done,
            "is_ceiling_flat": truth.ceiling_flat,
            "label": truth.label,
            "camera_height": 1.0,
            # a sloped ceiling: its height over the room's centroid
            "ceiling_height": float(
                truth.ceiling_at(Polygon(truth.polygon).centroid.coords[0]) / truth.camera_height_m
            ),
            "floor_number": 1,
            "image_path": f"panos/{truth.stem}.jpg",
            "layout_raw": layout,
            "layout_visible": layout,
            "layout_complete": {**layout, "internal": []},
        }
        primary_done.add(truth.room)
        pano_key = truth.stem.rsplit("_", 2)[-2] + "_" + truth.stem.rsplit("_", 1)[-1]
        floor = merger.setdefault("floor_01", {})
        floor.setdefault(complete, {}).setdefault(partial, {})[pano_key] = record
    return {"scale_meters_per_coordinate": {"floor_01": s}, "merger": merger}


@dataclass
class Prediction:
    """A HorizonNet-format prediction (what the writer serialises)."""

    rows: np.ndarray  # (1024,) floor boundary, pixel rows of a 512-high image
    uncertainty: np.ndarray  # (1024,) pixels
    corners: list[list[float]]
    features: dict[str, list[list[float]]]


def exact_prediction(truth: PanoTruth) -> Prediction:
    """The ground truth projected, in the HorizonNet format (no layout noise)."""
    h = truth.camera_height_m
    polygon, wdos = truth.seen
    rows = project.boundary_rows(polygon, h, HN_WIDTH, HN_HEIGHT)
    features: dict[str, list[list[float]]] = {"window": [], "door": [], "opening": []}
    for w in wdos:
        seen = project.visible_part(polygon, w.start, w.end)
        if seen is not None:
            features[w.kind].append(list(project.wdo_extent(*seen)))
    return Prediction(rows, np.full(HN_WIDTH, 1.0), project.corners_uv(polygon, h), features)


def horizon_net_json(prediction: Prediction) -> dict:
    return {
        "predictions": {
            "image_width": HN_WIDTH,
            "image_height": HN_HEIGHT,
            "room_shape": {
                "corners_in_uv": prediction.corners,
                "raw_predictions": {
                    "floor_boundary": [round(float(r), 4) for r in prediction.rows],
                    "floor_boundary_uncertainty": [
                        round(float(x), 4) for x in prediction.uncertainty
                    ],
                },
            },
            "wall_features": prediction.features,
        }
    }


def dumps(document: dict) -> str:
    """Deterministic JSON text (same document, same bytes)."""
    return json.dumps(document, indent=1, sort_keys=False) + "\n"
