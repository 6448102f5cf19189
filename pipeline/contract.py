"""Checks that output files follow ``docs/outputs.md``: used by tests and clients alike."""

from __future__ import annotations

import json
from pathlib import Path
from xml.etree import ElementTree

import cv2
import numpy as np
from shapely.geometry import shape

from pipeline.conventions import WDO_TYPES
from pipeline.export import OUTPUT_FILES

ALIGNMENT_FIELDS = (
    "id", "pano_a", "pano_b", "wdo_type", "wdo_a", "wdo_b", "rotation_case", "relative_pose",
    "score", "accepted", "decision",
)  # fmt: skip


class ContractError(ValueError):
    pass


def _require(condition: bool, message: str) -> None:
    if not condition:
        raise ContractError(message)


def validate_geojson(data: dict, pano_ids: list[str] | None = None) -> None:
    _require(
        data.get("type") == "FeatureCollection", "floorplan.geojson: type must be FeatureCollection"
    )
    properties = data.get("properties") or {}
    _require(
        properties.get("units") == "meters", "floorplan.geojson: properties.units must be 'meters'"
    )
    _require("version" in properties, "floorplan.geojson: properties.version missing")
    components = properties.get("components")
    _require(
        isinstance(components, list), "floorplan.geojson: properties.components must be a list"
    )
    sizes = [len(c["panos"]) for c in components]
    _require(
        sizes == sorted(sizes, reverse=True), "floorplan.geojson: components must be largest first"
    )
    _require(
        [c["component"] for c in components] == list(range(len(components))),
        "components must be 0..n-1",
    )
    seen: list[str] = []
    for index, feature in enumerate(data.get("features", [])):
        where = f"floorplan.geojson: feature {index}"
        _require(feature.get("type") == "Feature", f"{where}: type must be Feature")
        props = feature.get("properties") or {}
        kind = props.get("kind")
        geometry = feature.get("geometry")
        if kind == "pano":
            for key in ("pano_id", "yaw_deg", "component", "room"):
                _require(key in props, f"{where}: pano property {key} missing")
            seen.append(props["pano_id"])
            if geometry is not None:
                _require(
                    geometry["type"] == "Point" and len(geometry["coordinates"]) == 2,
                    f"{where}: Point [x, y]",
                )
        elif kind == "room":
            for key in ("room", "component", "panos", "area_m2"):
                _require(key in props, f"{where}: room property {key} missing")
            _require(
                geometry["type"] in ("Polygon", "MultiPolygon"),
                f"{where}: room must be a (Multi)Polygon",
            )
            _require(shape(geometry).is_valid, f"{where}: invalid room geometry")
            for polygon in getattr(shape(geometry), "geoms", [shape(geometry)]):
                _require(
                    polygon.exterior.is_ccw, f"{where}: exterior ring must be counter-clockwise"
                )
            _require(
                abs(shape(geometry).area - props["area_m2"]) < 0.01, f"{where}: area_m2 disagrees"
            )
        elif kind == "floor":
            for key in ("component", "area_m2"):
                _require(key in props, f"{where}: floor property {key} missing")
            _require(
                geometry["type"] in ("Polygon", "MultiPolygon"),
                f"{where}: floor must be a (Multi)Polygon",
            )
        elif kind in WDO_TYPES:
            for key in ("pano_id", "component"):
                _require(key in props, f"{where}: {kind} property {key} missing")
            _require(
                geometry["type"] == "LineString" and len(geometry["coordinates"]) == 2,
                f"{where}: {kind} must be a LineString with two ends",
            )
        else:
            raise ContractError(f"{where}: unknown kind {kind!r}")
    _require(len(seen) == len(set(seen)), "floorplan.geojson: a pano appears more than once")
    if pano_ids is not None:
        _require(
            sorted(seen) == sorted(pano_ids),
            "floorplan.geojson: every input pano must appear exactly once",
        )


def validate_alignments(data: list) -> None:
    _require(isinstance(data, list), "alignments.json: must be a list")
    scores = [item["score"] for item in data]
    _require(
        scores == sorted(scores, reverse=True), "alignments.json: must be sorted best score first"
    )
    ids = set()
    for index, item in enumerate(data):
        missing = [key for key in ALIGNMENT_FIELDS if key not in item]
        _require(not missing, f"alignments.json: item {index} lacks {missing}")
        _require(item["wdo_type"] in WDO_TYPES, f"alignments.json: item {index} wdo_type")
        _require(item["rotation_case"] in (0, 180), f"alignments.json: item {index} rotation_case")
        _require(
            set(item["relative_pose"]) >= {"x", "y", "yaw_deg"},
            f"alignments.json: item {index} relative_pose",
        )
        _require(0.0 <= item["score"] <= 1.0, f"alignments.json: item {index} score outside 0..1")
        _require(
            item["decision"] in (None, "accept", "reject"),
            f"alignments.json: item {index} decision",
        )
        ids.add(item["id"])
    _require(len(ids) == len(data), "alignments.json: ids must be unique")


def validate_report(data: dict) -> None:
    for key in ("version", "hypotheses", "stages", "components"):
        _require(key in data, f"report.json: {key} missing")
    for stage, timing in data["stages"].items():
        _require(
            {"seconds", "count"} <= set(timing),
            f"report.json: stages.{stage} needs seconds and count",
        )


def validate_model_layouts(out_dir: Path, pano_ids: list[str] | None = None) -> None:
    """``layouts/<pano stem>.json``: one per pano, each readable as a HorizonNet prediction."""
    from pipeline.data import TourError
    from pipeline.layout import room_layout_from_horizon_net

    files = sorted((out_dir / "layouts").glob("*.json"))
    _require(bool(files), f"{out_dir / 'layouts'}: no layout files although layouts is 'model'")
    if pano_ids is not None:
        _require(
            sorted(p.stem for p in files) == sorted(pano_ids),
            f"{out_dir / 'layouts'}: one <pano stem>.json per pano expected",
        )
    for path in files:
        try:
            room_layout_from_horizon_net(path, path.stem, 1.45, 2.5)
        except TourError as error:
            raise ContractError(str(error)) from None
        predictions = json.loads(path.read_text())["predictions"]
        _require(
            isinstance(predictions.get("room_found"), bool), f"{path}: room_found must be a bool"
        )


def validate_outputs(out_dir: Path, pano_ids: list[str] | None = None) -> None:
    """Raise :class:`ContractError` unless OUT_DIR holds every output file, each valid."""
    out_dir = Path(out_dir)
    for name in OUTPUT_FILES:
        _require((out_dir / name).is_file(), f"{out_dir / name}: missing")
    validate_geojson(json.loads((out_dir / "floorplan.geojson").read_text()), pano_ids)
    validate_alignments(json.loads((out_dir / "alignments.json").read_text()))
    report = json.loads((out_dir / "report.json").read_text())
    validate_report(report)
    if report.get("layouts") == "model":
        validate_model_layouts(out_dir, pano_ids)
    for name in ("floorplan.png", "floorplan_debug.png"):
        image = cv2.imdecode(np.fromfile(out_dir / name, np.uint8), cv2.IMREAD_COLOR)
        _require(image is not None and image.size > 0, f"{name}: not a readable PNG")
    validate_drawings(out_dir)


def validate_drawings(out_dir: Path) -> None:
    """floorplan.svg parses as an SVG document, floorplan.pdf is a complete PDF and
    floorplan.dxf reads back with ezdxf with its rooms on the ROOMS layer."""
    import ezdxf

    try:
        root = ElementTree.parse(out_dir / "floorplan.svg").getroot()
    except ElementTree.ParseError as error:
        raise ContractError(f"floorplan.svg: not XML ({error})") from None
    _require(root.tag == "{http://www.w3.org/2000/svg}svg", "floorplan.svg: root is not <svg>")
    pdf = (out_dir / "floorplan.pdf").read_bytes()
    _require(pdf.startswith(b"%PDF-") and b"%%EOF" in pdf[-64:], "floorplan.pdf: not a whole PDF")
    try:
        doc = ezdxf.readfile(out_dir / "floorplan.dxf")
    except (OSError, ezdxf.DXFError) as error:
        raise ContractError(f"floorplan.dxf: not readable ({error})") from None
    _require("ROOMS" in doc.layers, "floorplan.dxf: no ROOMS layer")
