"""Small hand-made scenes with known poses, written as ZInD-format tours (no ZInD data used)."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from pipeline import conventions as cv
from pipeline.hypotheses import Hypotheses

CAMERA_HEIGHT_M = 1.5
CEILING_HEIGHT_M = 2.6
SCALE_METERS_PER_COORDINATE = 2.0


@dataclass
class SceneWDO:
    kind: str
    ends: tuple[tuple[float, float], tuple[float, float]]  # world frame, meters
    bottom_m: float = 0.0
    top_m: float = 2.0


@dataclass
class SceneRoom:
    name: str
    polygon: list[tuple[float, float]]  # world frame, counter-clockwise
    wdos: list[SceneWDO] = field(default_factory=list)


@dataclass
class ScenePano:
    pano_id: str
    room: str
    wTi: np.ndarray


def two_room_scene() -> tuple[list[SceneRoom], list[ScenePano]]:
    """Two rooms side by side, a 0.12 m wall with a door between them, a window in each.

    Room 1: x in [0, 4], y in [0, 3]; room 2: x in [4.12, 7.12]. Panos A and C stand in
    room 1, B in room 2.
    """
    door_1 = SceneWDO("door", ((4.0, 1.0), (4.0, 1.9)))
    door_2 = SceneWDO("door", ((4.12, 1.0), (4.12, 1.9)))
    room_1 = SceneRoom(
        "room_01",
        [(0, 0), (4, 0), (4, 3), (0, 3)],
        [door_1, SceneWDO("window", ((1.0, 3.0), (2.2, 3.0)), 0.8, 2.0)],
    )
    room_2 = SceneRoom(
        "room_02",
        [(4.12, 0), (7.12, 0), (7.12, 3), (4.12, 3)],
        [door_2, SceneWDO("window", ((5.0, 0.0), (6.0, 0.0)), 0.8, 2.0)],
    )
    panos = [
        ScenePano("floor_01_partial_room_01_pano_1", "room_01", cv.pose(1.5, 1.2, np.deg2rad(30))),
        ScenePano("floor_01_partial_room_02_pano_2", "room_02", cv.pose(5.5, 1.6, np.deg2rad(120))),
        ScenePano("floor_01_partial_room_01_pano_3", "room_01", cv.pose(3.0, 2.0, np.deg2rad(-60))),
    ]
    return [room_1, room_2], panos


def _zind_layout(room: SceneRoom, wTi: np.ndarray) -> dict:
    iTw = cv.inverse(wTi)

    def local(points) -> list[list[float]]:
        in_pano = cv.transform_points(iTw, np.asarray(points, dtype=np.float64))
        return cv.pano_to_zind_local(in_pano, CAMERA_HEIGHT_M).tolist()

    layout = {"vertices": local(room.polygon), "doors": [], "windows": [], "openings": []}
    for wdo in room.wdos:
        heights = [
            (wdo.bottom_m - CAMERA_HEIGHT_M) / CAMERA_HEIGHT_M,
            (wdo.top_m - CAMERA_HEIGHT_M) / CAMERA_HEIGHT_M,
        ]
        layout[wdo.kind + "s"].extend([*local(wdo.ends), heights])
    return layout


def write_tour(
    root: Path,
    rooms: list[SceneRoom],
    panos: list[ScenePano],
    image_size: tuple[int, int] = (512, 256),
    seed: int = 0,
) -> Path:
    """Write panos/*.jpg (textured noise) and zind_data.json for a scene."""
    (root / "panos").mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    by_name = {room.name: room for room in rooms}
    records: dict = {}
    for pano in panos:
        image = rng.integers(0, 255, (image_size[1] // 8, image_size[0] // 8, 3), dtype=np.uint8)
        image = cv2.resize(image, image_size, interpolation=cv2.INTER_CUBIC)
        cv2.imwrite(str(root / "panos" / f"{pano.pano_id}.jpg"), image)
        room = by_name[pano.room]
        layout = _zind_layout(room, pano.wTi)
        transform = cv.world_to_zind_pose(pano.wTi, SCALE_METERS_PER_COORDINATE)
        transform["scale"] = CAMERA_HEIGHT_M / SCALE_METERS_PER_COORDINATE
        record = {
            "image_path": f"panos/{pano.pano_id}.jpg",
            "floor_plan_transformation": transform,
            "camera_height": 1.0,
            "ceiling_height": CEILING_HEIGHT_M / CAMERA_HEIGHT_M,
            "is_inside": True,
            "is_primary": True,
            "layout_raw": layout,
            "layout_complete": layout,
            "layout_visible": layout,
        }
        partial = f"partial_{room.name}"
        records.setdefault(f"complete_{room.name}", {}).setdefault(partial, {})[pano.pano_id] = (
            record
        )
    data = {
        "scale_meters_per_coordinate": {"floor_01": SCALE_METERS_PER_COORDINATE},
        "merger": {"floor_01": records},
    }
    (root / "zind_data.json").write_text(json.dumps(data))
    return root


def hypotheses_from_edges(
    pano_ids: list[str],
    edges: list[tuple[int, int, np.ndarray]],
    rotation_case: int = 0,
    wdo_range_m: float = 1.0,
) -> Hypotheses:
    """One door hypothesis per (pano a, pano b, aTb) edge, for tests of the stages after
    ``verify``."""
    n = len(edges)
    return Hypotheses(
        pano_ids,
        np.array([e[0] for e in edges]),
        np.array([e[1] for e in edges]),
        np.array(["door"] * n),
        np.zeros(n, int),
        np.zeros(n, int),
        np.full(n, rotation_case),
        np.array([e[2] for e in edges]),
        np.zeros(n),
        np.full(n, wdo_range_m),
    )


#: A stitched room's outline from a synthetic floor: valid, but three of its vertices lie a
#: few 1e-15 m apart, and turned by SLIVER_TURN_RAD (as the drawing turns the floor onto the
#: axes) its outline crosses itself; GEOS's union of the turned outline with an overlapping
#: room raised "TopologyException: unable to assign free hole to a shell".
SLIVER_OUTLINE = [
    (19.445423613885005, -0.23054463182983764),
    (19.445423613885012, -0.2305446318298436),
    (19.44542361388501, -0.23054463182983653),
    (24.1340547540017, -5.278614427866993),
    (21.110670065695444, -6.131772564170802),
]
SLIVER_TURN_RAD = -0.3837576987895001
