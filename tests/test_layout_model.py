"""The layout model: post-processing on hand-made column outputs, the shipped model on a fresh
synthetic pano, the ONNX runner's refusals, photos-only tours through the CLI."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from pipeline import conventions as cv
from pipeline.cli import main
from pipeline.contract import validate_outputs
from pipeline.layout_model import (
    DEFAULT_MODEL,
    LayoutModel,
    LayoutModelError,
    decode_columns,
    horizon_net_document,
)
from pipeline.synth import project, render, writer
from pipeline.synth.home import GenOptions, generate_home
from pipeline.synth.metrics import extent_iou, polygon_iou
from pipeline.synth.scene import build_scene
from pipeline.training.layout_data import column_targets

CAMERA_M = 1.5
WIDTH = 256


def _truth(polygon, wdos=()) -> writer.PanoTruth:
    polygon = np.asarray(polygon, dtype=np.float64)
    return writer.PanoTruth(
        "p",
        0,
        cv.pose(0, 0, 0),
        polygon,
        [
            writer.PanoWdo(kind, np.asarray(a, float), np.asarray(b, float), 0, 2)
            for kind, a, b in wdos
        ],
        CAMERA_M,
        2.6,
        "room",
        ceiling_z0=2.6,
    )


def _columns(truth: writer.PanoTruth, noise_px: float = 0.0, seed: int = 0) -> np.ndarray:
    """What a perfect network would output for this room (plus optional boundary noise)."""
    targets = column_targets(truth, WIDTH)
    out = np.zeros((8, WIDTH))
    rng = np.random.default_rng(seed)
    out[0] = targets.floor_v + rng.normal(0, noise_px / 128, WIDTH)
    out[1] = np.log(max(noise_px, 0.3) / 128)
    out[2] = targets.ceiling_v
    corner = np.clip(targets.corner, 1e-6, 1 - 1e-6)
    out[3] = np.log(corner / (1 - corner))
    out[4:8] = -8.0
    out[4 + targets.wdo, np.arange(WIDTH)] = 8.0
    return out


def test_a_counter_moves_the_floor_target_and_leaves_the_ceiling_on_the_wall():
    walls = np.array([(-1.5, -1.0), (2.5, -1.0), (2.5, 2.0), (-1.5, 2.0)])
    # a 0.6 m deep counter along the wall x = 2.5: the layout follows its front
    layout = np.array([(-1.5, -1.0), (1.9, -1.0), (1.9, 2.0), (-1.5, 2.0)])
    plain, behind = column_targets(_truth(walls), WIDTH), _truth(layout)
    behind.wall_polygon = walls
    counter = column_targets(behind, WIDTH)
    theta = project.column_azimuths(WIDTH)
    facing = np.abs(theta) < np.deg2rad(20)  # columns that look at the counter (+x)
    away = np.abs(theta) > np.deg2rad(70)  # columns that meet the other walls
    assert np.all(counter.floor_v[facing] > plain.floor_v[facing] + 0.01)  # nearer: lower
    np.testing.assert_allclose(counter.floor_v[away], plain.floor_v[away])
    np.testing.assert_allclose(counter.ceiling_v, plain.ceiling_v)


RECTANGLE = [(-1.5, -1.0), (2.5, -1.0), (2.5, 2.0), (-1.5, 2.0)]
L_SHAPE = [(-1.5, -1.0), (3.5, -1.0), (3.5, 1.0), (1.0, 1.0), (1.0, 3.0), (-1.5, 3.0)]
# a rectangle whose upper right corner is cut by a 45-degree wall
ANGLED = [(-2.0, -1.5), (2.5, -1.5), (2.5, 0.5), (1.0, 2.0), (-2.0, 2.0)]


@pytest.mark.parametrize("name,polygon", [("rectangle", RECTANGLE), ("angled", ANGLED)])
def test_post_processing_recovers_convex_rooms_wall_by_wall(name, polygon):
    truth = _truth(polygon)
    for noise_px in (0.0, 0.7):
        decoded = decode_columns(_columns(truth, noise_px), CAMERA_M)
        assert decoded.room_found, decoded.problem
        assert decoded.fitted, name
        assert len(decoded.polygon) == len(polygon)
        assert polygon_iou(decoded.polygon, truth.polygon) >= 0.97, (name, noise_px)


def test_angled_walls_keep_their_direction_and_right_angles_are_imposed():
    decoded = decode_columns(_columns(_truth(ANGLED), noise_px=0.7), CAMERA_M)
    edges = np.roll(decoded.polygon, -1, axis=0) - decoded.polygon
    angles = np.rad2deg(np.arctan2(edges[:, 1], edges[:, 0]))
    axis = angles[0]  # the first wall is one of the room's axis-parallel ones
    offsets = (angles - axis) % 90.0
    offsets = np.minimum(offsets, 90.0 - offsets)
    # the axis-parallel walls are snapped to exact right angles; the 45-degree one is kept
    assert np.sum(offsets < 1e-6) == len(ANGLED) - 1
    assert abs(np.max(offsets) - 45.0) < 3.0


def test_post_processing_of_an_l_shaped_room_with_a_hidden_corner():
    truth = _truth(L_SHAPE)
    decoded = decode_columns(_columns(truth, 0.5), CAMERA_M)
    # the camera sees the whole L from (0, 0): every corner, one of them reflex
    assert polygon_iou(decoded.polygon, truth.polygon) >= 0.95
    assert not Polygon_convex(decoded.polygon)


def Polygon_convex(polygon: np.ndarray) -> bool:  # noqa: N802 - reads as a predicate
    from shapely.geometry import Polygon

    shape = Polygon(polygon)
    return abs(shape.convex_hull.area - shape.area) < 1e-6


def test_windows_doors_and_openings_become_column_extents():
    door = ("door", (2.5, -0.2), (2.5, 0.7))
    window = ("window", (0.0, 2.0), (-1.0, 2.0))
    truth = _truth(RECTANGLE, [door, window])
    decoded = decode_columns(_columns(truth), CAMERA_M)
    assert len(decoded.features["door"]) == 1 and len(decoded.features["window"]) == 1
    assert decoded.features["opening"] == []
    for kind, a, b in (door, window):
        expected = project.wdo_extent(np.asarray(a, float), np.asarray(b, float))
        assert extent_iou(tuple(decoded.features[kind][0]), expected) >= 0.8
    assert decoded.ceiling_height_m == pytest.approx(2.6, abs=0.05)


def test_no_room_is_found_in_a_flat_image_or_a_boundary_at_the_horizon():
    columns = _columns(_truth(RECTANGLE))
    assert not decode_columns(columns, CAMERA_M, image_std=0.0).room_found
    flat = columns.copy()
    flat[0] = 0.5
    decoded = decode_columns(flat, CAMERA_M)
    assert not decoded.room_found and "horizon" in decoded.problem
    document = horizon_net_document(decoded, CAMERA_M)
    assert document["predictions"]["room_found"] is False


# --- the shipped model -------------------------------------------------------------------

needs_model = pytest.mark.skipif(not DEFAULT_MODEL.is_file(), reason="models/layout.onnx absent")


@needs_model
def test_shipped_model_reads_a_fresh_synthetic_home():
    # a home seed outside the training and held-out ranges of configs/layout.json
    home = generate_home(4242, GenOptions(4, (1, 1), furnished=False))
    style = render.make_style(home)
    scene = build_scene(home, style.baseboard_m, style.leaf_colour)
    model = LayoutModel.load(threads=2)
    ious = []
    for k, truth in enumerate(writer.pano_truths(home)):
        image = render.render_pano(home, scene, style, k, render.RenderOptions(1024, 512)).image
        prepared, spread = model.prepare(image)
        decoded = decode_columns(model.run(prepared[None])[0], truth.camera_height_m, spread)
        assert decoded.room_found, decoded.problem
        ious.append(polygon_iou(decoded.polygon, truth.polygon))
    assert np.median(ious) >= 0.9, ious


def _copy_model(tmp_path: Path) -> Path:
    target = tmp_path / "layout.onnx"
    shutil.copy(DEFAULT_MODEL, target)
    shutil.copy(DEFAULT_MODEL.with_suffix(".json"), target.with_suffix(".json"))
    return target


@needs_model
def test_runner_refuses_a_missing_corrupt_or_mismatched_model(tmp_path):
    with pytest.raises(LayoutModelError, match="missing"):
        LayoutModel.load(tmp_path / "nothing.onnx")
    path = _copy_model(tmp_path)
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(LayoutModelError, match="sha256"):
        LayoutModel.load(path)
    path = _copy_model(tmp_path)
    card = json.loads(path.with_suffix(".json").read_text())
    card["input"]["width"] = 512
    path.with_suffix(".json").write_text(json.dumps(card))
    with pytest.raises(LayoutModelError, match="does not match its card"):
        LayoutModel.load(path)


# --- photos-only tours through the CLI -----------------------------------------------------


@pytest.fixture(scope="module")
def photos_only_tour(tmp_path_factory) -> Path:
    from pipeline.synth.generate import SynthOptions, generate_tour

    tour = tmp_path_factory.mktemp("photos") / "tour"
    generate_tour(tour, SynthOptions(seed=11, rooms=4, panos_per_room=(1, 2)))
    (tour / "zind_data.json").unlink()
    shutil.rmtree(tour / "horizon_net")
    return tour


@needs_model
def test_photos_only_tour_reconstructs_and_reads_back_the_same(photos_only_tour, tmp_path):
    out = tmp_path / "out"
    assert main(["reconstruct", str(photos_only_tour), "--out", str(out), "--quiet"]) == 0
    report = json.loads((out / "report.json").read_text())
    assert report["layouts"] == "model"
    stems = sorted(p.stem for p in (photos_only_tour / "panos").iterdir())
    validate_outputs(out, stems)
    assert sorted(p.stem for p in (out / "layouts").glob("*.json")) == stems
    assert report["hypotheses"] > 0

    # panoplan layout writes the same files; read back as HorizonNet, the same floorplan
    tour_hn = tmp_path / "tour_hn"
    shutil.copytree(photos_only_tour, tour_hn)
    assert main(["layout", str(tour_hn), "--out", str(tour_hn / "horizon_net"), "--quiet"]) == 0
    for stem in stems:
        written = (tour_hn / "horizon_net" / f"{stem}.json").read_bytes()
        assert written == (out / "layouts" / f"{stem}.json").read_bytes()
    out_hn = tmp_path / "out_hn"
    args = ["reconstruct", str(tour_hn), "--out", str(out_hn), "--layouts", "horizon_net"]
    assert main([*args, "--quiet"]) == 0
    for name in ("floorplan.geojson", "alignments.json"):
        assert (out / name).read_text() == (out_hn / name).read_text(), name


@needs_model
def test_a_pano_without_a_room_is_warned_about_and_left_alone(photos_only_tour, tmp_path):
    tour = tmp_path / "tour"
    shutil.copytree(photos_only_tour, tour)
    black = sorted((tour / "panos").iterdir())[0]
    cv2.imwrite(str(black), np.zeros((512, 1024, 3), np.uint8))
    out = tmp_path / "out"
    assert main(["reconstruct", str(tour), "--out", str(out), "--quiet"]) == 0
    report = json.loads((out / "report.json").read_text())
    assert report["panos_without_room"] == [black.stem]
    assert any(black.stem in w and "no room" in w for w in report["warnings"])
    geojson = json.loads((out / "floorplan.geojson").read_text())
    components = {
        f["properties"]["pano_id"]: f["properties"]["component"]
        for f in geojson["features"]
        if f["properties"]["kind"] == "pano"
    }
    alone = components[black.stem]
    assert [p for p, c in components.items() if c == alone] == [black.stem]


@needs_model
def test_a_broken_model_is_an_installation_error_not_a_bad_tour(photos_only_tour, tmp_path, capsys):
    path = _copy_model(tmp_path)
    path.write_bytes(b"not a model")
    code = main(
        ["layout", str(photos_only_tour), "--out", str(tmp_path / "o"), "--model", str(path)]
    )
    assert code == 3
    error = capsys.readouterr().err
    assert "installation error" in error and str(path) in error
    assert not (tmp_path / "o").exists()


def test_horizon_net_reader_refuses_non_finite_boundaries():
    from pipeline.data import TourError
    from pipeline.layout import room_layout_from_horizon_net_document

    document = horizon_net_document(decode_columns(_columns(_truth(RECTANGLE)), CAMERA_M), CAMERA_M)
    raw = document["predictions"]["room_shape"]["raw_predictions"]
    raw["floor_boundary"][10] = float("nan")
    with pytest.raises(TourError, match="p.json: floor_boundary .* finite"):
        room_layout_from_horizon_net_document(document, Path("p.json"), "p", CAMERA_M, 2.5)


@needs_model
def test_panoplan_layout_works_on_a_single_panorama(photos_only_tour, tmp_path):
    one = tmp_path / "one"
    (one / "panos").mkdir(parents=True)
    first = sorted((photos_only_tour / "panos").iterdir())[0]
    shutil.copy(first, one / "panos" / first.name)
    assert main(["layout", str(one), "--out", str(tmp_path / "layouts"), "--quiet"]) == 0
    written = list((tmp_path / "layouts").glob("*.json"))
    assert [p.stem for p in written] == [first.stem]
    predictions = json.loads(written[0].read_text())["predictions"]
    assert predictions["room_found"] is True
    assert len(predictions["room_shape"]["raw_predictions"]["floor_boundary"]) == 1024
