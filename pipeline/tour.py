"""Loading a tour directory: panoramas, their layouts and, when present, ZInD ground truth.

A tour directory holds ``panos/*.jpg|png`` and, optionally, its layouts: ZInD's
``zind_data.json`` (``layouts="gt"``) or HorizonNet-format predictions
``horizon_net/<stem>.json`` (``layouts="horizon_net"``). ``layouts="model"`` reads every
room from its panorama with the shipped layout model; ``layouts="auto"`` (the default)
takes the tour's own layout files when it has them and the model otherwise. Every
problem with the tour raises :class:`TourError` naming the file and what to fix.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

from pipeline import conventions as cv
from pipeline.data import GroundTruth, Pano, RoomLayout, Tour, TourError
from pipeline.layout import (
    read_json,
    room_layout_from_horizon_net,
    room_layout_from_horizon_net_document,
    room_layout_from_zind,
)
from pipeline.validate import InputError, check_panorama, finite, number

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png")
ZIND_LAYOUT_KEYS = ("layout_raw", "layout_visible", "layout_complete")
LAYOUT_SOURCES = ("auto", "gt", "horizon_net", "model")
HORIZON_NET_DIR = "horizon_net"


def resolve_layout_source(tour_dir: Path, layouts: str, zind: dict | None) -> str:
    """``auto`` -> the tour's own layouts (ZInD annotations, then HorizonNet files), else
    the layout model; any other source is returned as it is."""
    if layouts != "auto":
        return layouts
    if zind is not None and any(
        isinstance(record, dict) and "layout_raw" in record
        for _, _, record in zind_panos(zind, tour_dir / "zind_data.json")
    ):
        return "gt"
    hn_dir = tour_dir / HORIZON_NET_DIR
    if hn_dir.is_dir() and any(hn_dir.glob("*.json")):
        return "horizon_net"
    return "model"


def list_panos(tour_dir: Path) -> list[Pano]:
    panos_dir = tour_dir / "panos"
    if not panos_dir.is_dir():
        raise TourError(f"{panos_dir}: missing; a tour directory needs panos/*.jpg or *.png")
    paths = sorted(p for p in panos_dir.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    if not paths:
        raise TourError(f"{panos_dir}: no .jpg or .png panoramas found")
    panos = []
    seen: dict[str, Path] = {}
    for path in paths:
        if path.stem in seen:
            raise TourError(f"{path}: same stem as {seen[path.stem].name}; pano ids must be unique")
        seen[path.stem] = path
        try:
            info = check_panorama(path.read_bytes(), str(path))
        except OSError as error:
            raise TourError(f"{path}: cannot be read ({error.strerror})") from None
        width, height = info.width, info.height
        panos.append(Pano(pano_id=path.stem, image_path=path, width=width, height=height))
    return panos


def read_image(pano: Pano) -> np.ndarray:
    """BGR uint8 image of a pano (grey and alpha images are converted)."""
    image = cv2.imread(str(pano.image_path), cv2.IMREAD_COLOR)
    if image is None:
        raise TourError(f"{pano.image_path}: cannot be decoded as an image")
    return image


def zind_panos(data: object, path: Path) -> list[tuple[str, str, dict]]:
    """(floor, 'complete/partial', pano record) for every pano in a zind_data.json."""
    merger = data.get("merger") if isinstance(data, dict) else None
    if not isinstance(merger, dict):
        raise TourError(f"{path}: no 'merger' object; is this a ZInD zind_data.json?")
    out = []
    for floor, rooms in merger.items():
        for complete, partials in _items(rooms, path, f"merger/{floor}"):
            for partial, panos in _items(partials, path, f"merger/{floor}/{complete}"):
                where = f"merger/{floor}/{complete}/{partial}"
                for pano_name, record in _items(panos, path, where):
                    image_path = record.get("image_path") if isinstance(record, dict) else None
                    if not isinstance(image_path, str) or not image_path.strip():
                        raise TourError(
                            f"{path}: merger/{floor}/{complete}/{partial}/{pano_name} has no "
                            "image_path (the pano's image, as a string)"
                        )
                    out.append((floor, f"{complete}/{partial}", record))
    return out


def zind_room_labels(data: object, path: Path, pano_ids: set[str]) -> dict[str, str]:
    """pano_id -> the room label ZInD gives its pano ("kitchen", "bedroom", ...)."""
    labels = {}
    for _, _, record in zind_panos(data, path):
        pano_id = Path(str(record["image_path"])).stem
        label = record.get("label")
        if pano_id in pano_ids and isinstance(label, str) and label.strip():
            labels[pano_id] = label.strip()[:60]
    return labels


def _items(value: object, path: Path, where: str) -> list[tuple[str, object]]:
    if not isinstance(value, dict):
        raise TourError(f"{path}: {where} must be an object, got {type(value).__name__}")
    return list(value.items())


def zind_pose(record: dict, scale_m: float, path: Path, pano_id: str) -> tuple[np.ndarray, float]:
    """A ZInD pano record's pose in the world (meters) and its local unit in meters."""
    where = f"{path}: pano {pano_id}: floor_plan_transformation"
    try:
        transform = record["floor_plan_transformation"]
        rotation = number(transform["rotation"], where, "rotation")
        translation = finite(
            np.asarray(transform["translation"], dtype=np.float64).reshape(2), where, "translation"
        )
        unit_m = number(transform["scale"], where, "scale") * scale_m
    except InputError:
        raise
    except (KeyError, TypeError, ValueError, OverflowError):
        raise TourError(
            f"{where}: missing or malformed (rotation, translation [x, y] and scale)"
        ) from None
    if unit_m <= 0:
        raise InputError(f"{where}: scale must be positive", "invalid_layout")
    return cv.zind_pose_to_world(rotation, translation, scale_m), unit_m


def read_zind(path: Path) -> dict:
    return read_json(path, "ZInD's zind_data.json")


def zind_ground_truth(data: dict, path: Path, pano_ids: set[str]) -> GroundTruth:
    records = zind_panos(data, path)  # first: it says what a zind_data.json must be
    scales = _scales(data, str(path))
    wTi, complete, room_of, heights = {}, {}, {}, {}
    scale_m = None
    for floor, room, record in records:
        pano_id = Path(record["image_path"]).stem
        if pano_id not in pano_ids:
            continue
        scale_m = scales.get(floor)
        if scale_m is None:
            raise TourError(f"{path}: scale_meters_per_coordinate has no entry for {floor}")
        wTi[pano_id], unit_m = zind_pose(record, number(scale_m, str(path), "scale"), path, pano_id)
        try:
            vertices = np.asarray(record["layout_complete"]["vertices"], dtype=np.float64)
            vertices = vertices.reshape(-1, 2)
        except (KeyError, TypeError, ValueError, OverflowError):
            raise TourError(f"{path}: pano {pano_id}: layout_complete is malformed") from None
        finite(vertices, f"{path}: pano {pano_id}: layout_complete", "vertices")
        complete[pano_id] = cv.transform_points(
            wTi[pano_id], cv.zind_local_to_pano(vertices, unit_m)
        )
        room_of[pano_id] = room
        heights[pano_id] = unit_m * number(
            record.get("camera_height", 1.0), f"{path}: pano {pano_id}", "camera_height"
        )
    return GroundTruth(wTi, complete, room_of, heights, float(scale_m or 1.0), path)


def check_zind_document(document: object, name: str) -> None:
    """Every pano record of a zind_data.json reads as the ``layout`` stage reads it (its
    ``layout_raw`` and its pose, where it has them); ``name`` names the file in messages."""
    path = Path(name)
    records = zind_panos(document, path)
    scales = _scales(document, name)
    for floor, _, record in records:
        pano_id = Path(str(record["image_path"])).stem
        if "layout_raw" in record:
            room_layout_from_zind(record, pano_id, "layout_raw", 1.0, path)
        if "floor_plan_transformation" in record and scales.get(floor) is not None:
            zind_pose(record, number(scales[floor], f"{name}: {floor}", "scale"), path, pano_id)


def _scales(document: dict, name: str) -> dict:
    """A zind_data.json's ``scale_meters_per_coordinate`` (floor -> meters per unit)."""
    scales = document.get("scale_meters_per_coordinate") or {}
    if not isinstance(scales, dict):
        raise InputError(f"{name}: scale_meters_per_coordinate must be an object", "invalid_layout")
    return scales


def check_horizon_net_document(document: object, name: str) -> None:
    """A HorizonNet-format prediction reads as the ``layout`` stage reads it; ``name``
    (``<pano stem>.json``) names the file in messages."""
    if not isinstance(document, dict):
        raise InputError(f"{name}: the JSON must be an object", "invalid_layout")
    room_layout_from_horizon_net_document(
        document, Path(name), Path(name).stem, cv.DEFAULT_CAMERA_HEIGHT_M,
        cv.DEFAULT_CEILING_HEIGHT_M,
    )  # fmt: skip


def choose_camera_height(
    camera_height_m: float | None, ground_truth: GroundTruth | None
) -> tuple[float, str]:
    """The camera height and where it came from: the option, else the tour's calibration
    (``zind_data.json``), else ``conventions.DEFAULT_CAMERA_HEIGHT_M``."""
    if camera_height_m is not None:
        if not 0.3 <= camera_height_m <= 3.0:
            raise TourError(f"camera_height_m: {camera_height_m} m is outside 0.3..3.0 m")
        return camera_height_m, "option"
    if ground_truth is not None and ground_truth.camera_height_m:
        return float(np.median(list(ground_truth.camera_height_m.values()))), "zind_data.json"
    return cv.DEFAULT_CAMERA_HEIGHT_M, "default"


def tour_camera_height(tour_dir: Path, camera_height_m: float | None) -> float:
    """:func:`choose_camera_height` for a tour directory (reads its zind_data.json, if any)."""
    zind_path = tour_dir / "zind_data.json"
    if camera_height_m is not None or not zind_path.is_file():
        return choose_camera_height(camera_height_m, None)[0]
    panos = {p.pano_id for p in list_panos(tour_dir)}
    return choose_camera_height(None, zind_ground_truth(read_zind(zind_path), zind_path, panos))[0]


def load_tour(
    tour_dir: Path | str,
    layouts: str = "auto",
    camera_height_m: float | None = None,
    zind_layout_key: str = "layout_raw",
    layout_model: Path | str | None = None,
    progress: Callable[[float], None] | None = None,
) -> Tour:
    """Read and validate a tour directory; with ``layouts`` "model" (or "auto" on a tour
    without layout files) the layout model reads each room from its panorama."""
    tour_dir = Path(tour_dir)
    if not tour_dir.is_dir():
        raise TourError(f"{tour_dir}: not a directory")
    if layouts not in LAYOUT_SOURCES:
        raise TourError(f"layouts: '{layouts}' is not one of {', '.join(LAYOUT_SOURCES)}")
    if zind_layout_key not in ZIND_LAYOUT_KEYS:
        raise TourError(
            f"zind layout: '{zind_layout_key}' is not one of {', '.join(ZIND_LAYOUT_KEYS)}"
        )
    panos = list_panos(tour_dir)
    pano_ids = {p.pano_id for p in panos}
    warnings: list[str] = []

    zind_path = tour_dir / "zind_data.json"
    zind = read_zind(zind_path) if zind_path.is_file() else None
    ground_truth = zind_ground_truth(zind, zind_path, pano_ids) if zind is not None else None
    if ground_truth is not None and not ground_truth.wTi:
        raise TourError(f"{zind_path}: names none of the panos in {tour_dir / 'panos'}")
    layouts = resolve_layout_source(tour_dir, layouts, zind)

    camera_height_m, height_source = choose_camera_height(camera_height_m, ground_truth)

    room_layouts: dict[str, RoomLayout] = {}
    predicted: dict[str, dict] = {}
    if layouts == "model":
        from pipeline.layout_model import predict_layouts

        if len(panos) < 2:
            raise TourError(
                f"{tour_dir / 'panos'}: only one panorama; a floorplan needs at least two"
            )
        predicted = predict_layouts(panos, camera_height_m, layout_model, progress)
        for pano in panos:
            room_layouts[pano.pano_id] = room_layout_from_horizon_net_document(
                predicted[pano.pano_id],
                Path("layouts") / f"{pano.pano_id}.json",
                pano.pano_id,
                camera_height_m,
                cv.DEFAULT_CEILING_HEIGHT_M,
                warnings,
            )
    elif layouts == "gt":
        if zind is None:
            raise TourError(f"{zind_path}: missing; --layouts gt needs ZInD's zind_data.json")
        for _, _, record in zind_panos(zind, zind_path):
            pano_id = Path(record["image_path"]).stem
            if pano_id not in pano_ids:
                warnings.append(f"{zind_path}: pano {pano_id} has no image in panos/; ignored")
                continue
            # ZInD local units are camera heights: the camera height sets the metric scale.
            room_layouts[pano_id] = room_layout_from_zind(
                record, pano_id, zind_layout_key, camera_height_m, zind_path
            )
    else:
        hn_dir = tour_dir / "horizon_net"
        if not hn_dir.is_dir():
            raise TourError(
                f"{hn_dir}: missing; --layouts horizon_net needs horizon_net/<pano stem>.json"
            )
        for path in sorted(hn_dir.glob("*.json")):
            if path.stem not in pano_ids:
                raise TourError(
                    f"{path}: names no pano in panos/ (expected panos/{path.stem}.jpg or .png)"
                )
            room_layouts[path.stem] = room_layout_from_horizon_net(
                path, path.stem, camera_height_m, cv.DEFAULT_CEILING_HEIGHT_M, warnings
            )
    missing = sorted(pano_ids - set(room_layouts))
    if missing:
        where = "zind_data.json" if layouts == "gt" else "horizon_net/"
        raise TourError(
            f"{tour_dir / where}: no layout for pano(s) {', '.join(missing)}; add one per pano in panos/"
        )
    if len(panos) < 2:
        raise TourError(f"{tour_dir / 'panos'}: only one panorama; a floorplan needs at least two")
    if not any(layout.wdos for layout in room_layouts.values()):
        raise TourError(
            f"{tour_dir}: no door, window or opening in any layout; alignments need at least one"
        )
    return Tour(
        root=tour_dir,
        panos=panos,
        layouts=room_layouts,
        camera_height_m=camera_height_m,
        camera_height_source=height_source,
        layout_source=layouts,
        ground_truth=ground_truth,
        warnings=warnings,
        predicted_layouts=predicted,
        room_labels={} if zind is None else zind_room_labels(zind, zind_path, pano_ids),
    )
