"""The drawings people read (floorplan.png / .svg / .pdf / .dxf) and their shared frame."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path
from xml.etree import ElementTree

import cv2
import ezdxf
import numpy as np
import pytest
from shapely.geometry import Polygon, shape

from pipeline import conventions as cv
from pipeline import drawing
from pipeline.export import draw_debug
from pipeline.options import ReconstructOptions
from pipeline.posegraph import PoseGraphResult
from pipeline.run import reconstruct
from pipeline.stitch import Floorplan, Room
from tests.scenes import SLIVER_OUTLINE, SLIVER_TURN_RAD, two_room_scene, write_tour

LABELS = {"room_01": "living room", "room_02": "bedroom"}


@pytest.fixture(scope="module")
def result(tmp_path_factory) -> Path:
    """The two-room scene with ZInD room labels, reconstructed with oracle labels."""
    root = tmp_path_factory.mktemp("drawing")
    rooms, panos = two_room_scene()
    tour = write_tour(root / "tour", rooms, panos)
    data = json.loads((tour / "zind_data.json").read_text())
    for complete in data["merger"]["floor_01"].values():
        for partial_name, partial in complete.items():
            for record in partial.values():
                record["label"] = LABELS[partial_name.removeprefix("partial_")]
    (tour / "zind_data.json").write_text(json.dumps(data))
    options = ReconstructOptions(
        layouts="gt", verifier="oracle", georef={"latitude": 47.6, "longitude": -122.3}
    )
    reconstruct(tour, root / "out", options)
    return root / "out"


def _rooms(out: Path) -> list[dict]:
    features = json.loads((out / "floorplan.geojson").read_text())["features"]
    return [f for f in features if f["properties"]["kind"] == "room"]


def test_the_floor_is_turned_onto_the_axes(result: Path) -> None:
    # the first pano looks 30 degrees off the walls, so its frame is turned 30 degrees
    shapes = [shape(f["geometry"]) for f in _rooms(result)]
    assert drawing.axis_deviation_deg(shapes) < 0.5
    # and the poses turned with it: pano 1 stands 1.5 m / 1.2 m from the first room's corner
    features = json.loads((result / "floorplan.geojson").read_text())["features"]
    yaws = {f["properties"]["pano_id"]: f["properties"]["yaw_deg"] for f in features
            if f["properties"]["kind"] == "pano"}  # fmt: skip
    turned = (yaws["floor_01_partial_room_01_pano_1"] - 30) % 90
    assert min(turned, 90 - turned) < 0.5


def test_axis_align_keeps_areas_and_relative_poses() -> None:
    square = Polygon([(0, 0), (4, 0), (4, 3), (0, 3)])
    turned = drawing._rotate(square, np.deg2rad(23))
    poses = PoseGraphResult(
        pano_ids=["a", "b"],
        components=[["a", "b"]],
        wTi={"a": cv.pose(1, 1, 0.3), "b": cv.pose(2, 0.5, -1.0)},
        component_of={"a": 0, "b": 0},
        accepted=np.zeros(0, bool),
        edges=[],
    )
    floorplan = Floorplan([Room(0, 0, ["a", "b"], turned)], {0: turned}, {"a": 0, "b": 0})
    assert drawing.axis_deviation_deg([turned]) > 20
    aligned_poses, aligned = drawing.axis_align(poses, floorplan)
    assert drawing.axis_deviation_deg([aligned.rooms[0].shape]) < 1e-6
    assert aligned.rooms[0].shape.area == pytest.approx(12.0)
    before = cv.between(poses.wTi["a"], poses.wTi["b"])
    after = cv.between(aligned_poses.wTi["a"], aligned_poses.wTi["b"])
    np.testing.assert_allclose(after, before, atol=1e-9)


def test_a_turned_room_with_a_sliver_stays_valid() -> None:
    sliver = Polygon(SLIVER_OUTLINE)
    assert sliver.is_valid
    turned = drawing._rotate(sliver, SLIVER_TURN_RAD)
    assert turned.is_valid
    assert turned.area == pytest.approx(sliver.area, rel=1e-9)
    drawing.wall_band([turned, drawing._rotate(Polygon([(0, 0), (4, 0), (4, 3)]), 0.1)], [])


def test_rooms_carry_the_tours_names_dimensions_and_areas(result: Path) -> None:
    names = {f["properties"]["name"] for f in _rooms(result)}
    assert names == {"Living room", "Bedroom"}
    svg = (result / "floorplan.svg").read_text()
    for text in ("Living room", "Bedroom", "4.0 × 3.0 m", "12.0 m²", "3.0 × 3.0 m", "9.0 m²"):
        assert text in svg, text


def test_svg_is_valid_and_no_text_leaves_the_sheet(result: Path) -> None:
    root = ElementTree.parse(result / "floorplan.svg").getroot()
    assert root.tag == "{http://www.w3.org/2000/svg}svg"
    width, height = float(root.get("width")), float(root.get("height"))
    texts = root.iter("{http://www.w3.org/2000/svg}text")
    for text in texts:
        size, x = float(text.get("font-size")), float(text.get("x"))
        wide = drawing._measure(text.text, size, text.get("font-weight") == "bold")
        left = x - {"start": 0, "middle": wide / 2, "end": wide}[text.get("text-anchor")]
        assert left >= 0 and left + wide <= width and 0 < float(text.get("y")) <= height, text.text


def test_pdf_renders(result: Path, tmp_path: Path) -> None:
    if shutil.which("pdftoppm") is None:
        if os.environ.get("PANOPLAN_REQUIRE_TOOLS"):
            pytest.fail("pdftoppm (poppler-utils) is missing")
        pytest.skip("pdftoppm (poppler-utils) is missing")
    subprocess.run(
        ["pdftoppm", "-png", "-r", "36", str(result / "floorplan.pdf"), str(tmp_path / "page")],
        check=True,
    )
    page = cv2.imread(str(next(tmp_path.glob("page*.png"))))
    assert page is not None and (page < 100).any()  # something dark was drawn: the walls


def test_dxf_reads_back_with_the_rooms_and_areas_of_the_geojson(result: Path) -> None:
    doc = ezdxf.readfile(result / "floorplan.dxf")
    assert {"WALLS", "ROOMS", "DOORS", "WINDOWS", "OPENINGS", "LABELS"} <= {
        layer.dxf.name for layer in doc.layers
    }
    msp = doc.modelspace()
    areas: dict[int, float] = {}
    for line in msp.query("LWPOLYLINE[layer=='ROOMS']"):
        room, _component, hole = (value for _code, value in line.get_xdata(drawing.DXF_APP))
        area = Polygon([p[:2] for p in line.get_points()]).area
        areas[room] = areas.get(room, 0.0) + (-area if hole else area)
    expected = {f["properties"]["room"]: f["properties"]["area_m2"] for f in _rooms(result)}
    assert set(areas) == set(expected)
    for room, area in expected.items():
        assert areas[room] == pytest.approx(area, rel=0.01)
    assert len(msp.query("LINE[layer=='DOORS']")) >= 1 and len(msp.query("ARC")) >= 1
    labels = " ".join(t.text for t in msp.query("MTEXT"))
    assert "Living room" in labels and "Bedroom" in labels
    assert doc.units == ezdxf.units.M


def test_wgs84_geojson_places_the_floor_on_earth(result: Path) -> None:
    local = json.loads((result / "floorplan.geojson").read_text())
    assert "local" in local["properties"]["crs"]
    world = json.loads((result / "floorplan.wgs84.geojson").read_text())
    assert world["type"] == "FeatureCollection"
    rooms = [f for f in world["features"] if f["properties"]["kind"] == "room"]
    assert len(rooms) == 2
    for room in rooms:
        ring = np.array(room["geometry"]["coordinates"][0])
        assert np.all(np.abs(ring[:, 0] + 122.3) < 0.001) and np.all(
            np.abs(ring[:, 1] - 47.6) < 0.001
        )
        assert Polygon(ring).exterior.is_ccw  # RFC 7946: exteriors counter-clockwise


def test_degrees_per_meter_and_heading() -> None:
    from pipeline.export import wgs84_geojson
    from pipeline.options import GeoReference

    point = {"type": "Feature", "geometry": {"type": "Point", "coordinates": [0.0, 100.0]},
             "properties": {"kind": "pano", "component": 0}}  # fmt: skip
    east = wgs84_geojson(
        {"features": [point]}, GeoReference(latitude=0, longitude=0, heading_deg=90)
    )
    lon, lat = east["features"][0]["geometry"]["coordinates"]
    assert lat == pytest.approx(0, abs=1e-9) and lon == pytest.approx(100 / 111319.5, rel=1e-3)


def test_feet_on_request() -> None:
    assert drawing.format_area(10.0, "ft2") == "108 ft²"
    assert drawing.format_dimensions(3.0, 1.0, "ft2") == "9'10\" × 3'3\""
    assert drawing.format_dimensions(3.0, 1.0, "m2") == "3.0 × 1.0 m"


def test_debug_drawing_titles_are_never_clipped(result: Path) -> None:
    # one-pano components: slots narrower than their titles unless widened
    square = Polygon([(0, 0), (0.6, 0), (0.6, 0.6), (0, 0.6)])
    ids = [f"p{i}" for i in range(4)]
    poses = PoseGraphResult(
        pano_ids=ids,
        components=[[p] for p in ids],
        wTi={p: cv.pose(0.3, 0.3, 0) for p in ids},
        component_of={p: i for i, p in enumerate(ids)},
        accepted=np.zeros(0, bool),
        edges=[],
    )
    rooms = [Room(i, i, [p], square) for i, p in enumerate(ids)]
    floorplan = Floorplan(rooms, {i: square for i in range(4)}, {p: i for i, p in enumerate(ids)})
    image = draw_debug(None, poses, floorplan, [])
    title = cv2.getTextSize("component 3 (1 panos)", cv2.FONT_HERSHEY_SIMPLEX, 0.55, 1)[0][0]
    assert image.shape[1] >= 4 * title
    # the rightmost 10 px hold no text: nothing runs off the edge
    assert (image[:40, -10:] == 255).all()
