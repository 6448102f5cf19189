"""`panoplan reconstruct` end to end on a hand-made tour, and its answers to bad input."""

from __future__ import annotations

import json
import pickle
import shutil
import zipfile

import cv2
import numpy as np
import pytest

from pipeline import conventions as cv
from pipeline.cli import main
from pipeline.contract import validate_outputs
from pipeline.run import STAGES, Workspace
from pipeline.state import STATE_FORMAT
from tests.scenes import SceneRoom, SceneWDO, two_room_scene, write_tour


@pytest.fixture
def tour_dir(tmp_path):
    rooms, panos = two_room_scene()
    return write_tour(tmp_path / "tour", rooms, panos)


def _pano_ids(tour_dir):
    return sorted(p.stem for p in (tour_dir / "panos").iterdir())


def test_reconstruct_with_oracle_writes_valid_outputs_and_right_poses(tour_dir, tmp_path):
    out = tmp_path / "out"
    assert (
        main(["reconstruct", str(tour_dir), "--out", str(out), "--verifier", "oracle", "--quiet"])
        == 0
    )
    validate_outputs(out, _pano_ids(tour_dir))

    geojson = json.loads((out / "floorplan.geojson").read_text())
    panos = {
        f["properties"]["pano_id"]: f
        for f in geojson["features"]
        if f["properties"]["kind"] == "pano"
    }
    assert {f["properties"]["component"] for f in panos.values()} == {0}
    # Relative poses match the scene's within 2 cm and 0.1 deg.
    _, scene = two_room_scene()
    truth = {p.pano_id: p.wTi for p in scene}
    estimated = {
        k: cv.pose(*f["geometry"]["coordinates"], np.deg2rad(f["properties"]["yaw_deg"]))
        for k, f in panos.items()
    }
    a = "floor_01_partial_room_01_pano_1"
    for b in panos:
        error = cv.between(estimated[a], estimated[b]) - cv.between(truth[a], truth[b])
        assert np.linalg.norm(error[:2]) < 0.02 and abs(cv.wrap_angle(error[2])) < np.deg2rad(0.1)
    rooms = [f for f in geojson["features"] if f["properties"]["kind"] == "room"]
    assert sorted(round(r["properties"]["area_m2"], 1) for r in rooms) == [9.0, 12.0]
    floor = [f for f in geojson["features"] if f["properties"]["kind"] == "floor"]
    assert floor[0]["properties"]["area_m2"] == pytest.approx(21.0, rel=0.01)
    doors = [f for f in geojson["features"] if f["properties"]["kind"] == "door"]
    assert len(doors) == 1  # one physical door: its three sightings (both faces) merged

    report = json.loads((out / "report.json").read_text())
    assert set(report["stages"]) == set(STAGES)
    assert report["camera_height_source"] == "zind_data.json"
    assert report["camera_height_m"] == pytest.approx(1.5)
    alignments = json.loads((out / "alignments.json").read_text())
    assert len(alignments) == report["hypotheses"] > 0
    assert all(item["accepted"] == (item["score"] >= 0.93) for item in alignments)


def test_resume_reruns_only_unfinished_stages(tour_dir, tmp_path):
    out = tmp_path / "out"
    assert (
        main(["reconstruct", str(tour_dir), "--out", str(out), "--verifier", "oracle", "--quiet"])
        == 0
    )
    workspace = Workspace(out)
    stitched_at = workspace.path("stitch").stat().st_mtime_ns
    workspace.path("export").unlink()
    (out / "floorplan.geojson").unlink()
    assert workspace.first_unfinished() == "export"
    assert (
        main(
            [
                "reconstruct",
                str(tour_dir),
                "--out",
                str(out),
                "--verifier",
                "oracle",
                "--quiet",
                "--resume",
            ]
        )
        == 0
    )
    assert workspace.path("stitch").stat().st_mtime_ns == stitched_at
    validate_outputs(out, _pano_ids(tour_dir))


def test_a_branch_holds_the_earlier_stages_and_runs_the_later_ones_again(tour_dir, tmp_path):
    out = tmp_path / "out"
    args = ["reconstruct", str(tour_dir), "--out", str(out), "--verifier", "oracle", "--quiet"]
    assert main(args) == 0
    branch_dir = tmp_path / "branch"
    (branch_dir / "stale").mkdir(parents=True)  # whatever was there goes
    branch = Workspace.branch(Workspace(out), branch_dir, "assemble")
    assert not (branch_dir / "stale").exists()
    assert sorted(p.stem for p in branch.work_dir.glob("*.npz")) == sorted(
        [*STAGES[: STAGES.index("assemble")], "timings"]
    )
    assert branch.first_unfinished() == "assemble"


def test_nothing_aligns_still_writes_every_output(tmp_path):
    # A 0.9 m door and a 0.4 m one never pair (width ratio 0.44): no hypotheses at all.
    rooms = [
        SceneRoom(
            "room_01", [(0, 0), (3, 0), (3, 3), (0, 3)], [SceneWDO("door", ((3, 1), (3, 1.9)))]
        ),
        SceneRoom(
            "room_02", [(5, 0), (8, 0), (8, 3), (5, 3)], [SceneWDO("door", ((5, 1), (5, 1.4)))]
        ),
    ]
    _, scene = two_room_scene()
    scene[0].room, scene[1].room = "room_01", "room_02"
    scene[1].wTi = cv.pose(6.5, 1.5, 0.0)
    tour = write_tour(tmp_path / "tour", rooms, scene[:2])
    out = tmp_path / "out"
    assert (
        main(["reconstruct", str(tour), "--out", str(out), "--verifier", "oracle", "--quiet"]) == 0
    )
    validate_outputs(out, _pano_ids(tour))
    geojson = json.loads((out / "floorplan.geojson").read_text())
    assert [len(c["panos"]) for c in geojson["properties"]["components"]] == [1, 1]
    report = json.loads((out / "report.json").read_text())
    assert report["hypotheses"] == 0
    assert any("no alignment hypotheses" in w for w in report["warnings"])


def _expect_error(capsys, tour, out, *needles, layouts="gt"):
    code = main(
        [
            "reconstruct",
            str(tour),
            "--out",
            str(out),
            "--layouts",
            layouts,
            "--verifier",
            "oracle",
            "--quiet",
        ]
    )
    message = capsys.readouterr().err
    assert code == 2, message
    for needle in needles:
        assert needle in message
    assert not out.exists(), "bad input must leave nothing in OUT_DIR"


def test_image_not_2_to_1(tour_dir, tmp_path, capsys):
    path = tour_dir / "panos" / "floor_01_partial_room_01_pano_1.jpg"
    cv2.imwrite(str(path), np.zeros((300, 500, 3), np.uint8))
    _expect_error(capsys, tour_dir, tmp_path / "out", path.name, "500x300", "twice the height")


def test_image_cannot_be_decoded(tour_dir, tmp_path, capsys):
    path = tour_dir / "panos" / "floor_01_partial_room_02_pano_2.jpg"
    path.write_bytes(b"not a jpeg at all")
    _expect_error(capsys, tour_dir, tmp_path / "out", path.name, "neither JPEG nor PNG")


def _first_zind_pano(zind: dict) -> dict:
    floor = next(iter(zind["merger"].values()))
    return next(iter(next(iter(next(iter(floor.values())).values())).values()))


def _mutate_zind(tour_dir, change) -> None:
    path = tour_dir / "zind_data.json"
    zind = json.loads(path.read_text())
    change(_first_zind_pano(zind))
    path.write_text(json.dumps(zind))  # json writes NaN and Infinity as Python reads them


def _swap_first_vertices(record: dict) -> None:
    vertices = record["layout_raw"]["vertices"]
    vertices[0], vertices[1] = vertices[1], vertices[0]


#: where the first pano's record sits in zind_data.json
RECORD = "merger.floor_01.complete_room_01.partial_room_01.floor_01_partial_room_01_pano_1"


@pytest.mark.parametrize(
    ("change", "needles"),
    [
        (lambda r: r["layout_raw"]["vertices"][1].__setitem__(0, float("nan")),
         [f"{RECORD}.layout_raw.vertices[1][0] is NaN; every number must be finite"]),
        (lambda r: r["floor_plan_transformation"]["translation"].__setitem__(0, float("inf")),
         [f"{RECORD}.floor_plan_transformation.translation[0] is infinite"]),
        (lambda r: r.__setitem__("label", -float("inf")), [f"{RECORD}.label is infinite"]),
        (lambda r: r["floor_plan_transformation"].__setitem__("rotation", "north"),
         ["floor_01_partial_room_01_pano_1", "floor_plan_transformation",
          "rotation must be a finite number"]),
        (lambda r: r.__setitem__("camera_height", [1.5]),
         ["floor_01_partial_room_01_pano_1", "camera_height must be a finite"]),
        (_swap_first_vertices, ["floor_01_partial_room_01_pano_1", "edges cross each other"]),
    ],
)  # fmt: skip
def test_bad_numbers_and_polygons_in_zind_data(tour_dir, tmp_path, capsys, change, needles):
    """NaN and infinity anywhere (a field no reader uses too), wrong JSON types, crossing
    edges: exit 2 naming the file and the pano or the value's place."""
    _mutate_zind(tour_dir, change)
    _expect_error(capsys, tour_dir, tmp_path / "out", "zind_data.json", *needles)


def test_nan_anywhere_in_a_horizon_net_file(tour_dir, tmp_path, capsys):
    from tests.service.conftest import horizon_net_bytes

    (tour_dir / "horizon_net").mkdir()
    for pano in (tour_dir / "panos").iterdir():
        (tour_dir / "horizon_net" / f"{pano.stem}.json").write_bytes(horizon_net_bytes())
    path = tour_dir / "horizon_net" / "floor_01_partial_room_01_pano_1.json"
    document = json.loads(path.read_text())
    document["predictions"]["room_shape"]["corners_in_uv"] = [[0.1, 0.6], [0.2, float("nan")]]
    path.write_text(json.dumps(document))
    _expect_error(capsys, tour_dir, tmp_path / "out", path.name,
                  "predictions.room_shape.corners_in_uv[1][1] is NaN", layouts="horizon_net")  # fmt: skip
    assert not (tmp_path / "out").exists(), "nothing written"


def test_truncated_jpeg_is_refused(tour_dir, tmp_path, capsys):
    path = tour_dir / "panos" / "floor_01_partial_room_01_pano_1.jpg"
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * 0.6)])  # libjpeg would decode it with a warning
    _expect_error(capsys, tour_dir, tmp_path / "out", path.name, "damaged or truncated")


def test_pano_without_layout(tour_dir, tmp_path, capsys):
    shutil.copy(
        tour_dir / "panos" / "floor_01_partial_room_01_pano_1.jpg",
        tour_dir / "panos" / "extra_pano.jpg",
    )
    _expect_error(capsys, tour_dir, tmp_path / "out", "no layout for pano(s) extra_pano")


def test_deeply_nested_or_binary_layout_files(tour_dir, tmp_path, capsys):
    zind = tour_dir / "zind_data.json"
    zind.write_text("[" * 100_000 + "]" * 100_000)
    _expect_error(capsys, tour_dir, tmp_path / "out", "zind_data.json", "nested too deeply")
    zind.write_bytes(bytes(range(256)))
    _expect_error(capsys, tour_dir, tmp_path / "out", "zind_data.json", "not UTF-8")
    zind.unlink()
    (tour_dir / "horizon_net").mkdir()
    for pano in (tour_dir / "panos").iterdir():
        (tour_dir / "horizon_net" / f"{pano.stem}.json").write_text("[" * 100_000)
    _expect_error(capsys, tour_dir, tmp_path / "out", "nested too deeply", layouts="horizon_net")


def test_malformed_layout_files(tour_dir, tmp_path, capsys):
    (tour_dir / "zind_data.json").write_text("{not json")
    _expect_error(capsys, tour_dir, tmp_path / "out", "zind_data.json", "not valid JSON")
    (tour_dir / "zind_data.json").unlink()
    (tour_dir / "horizon_net").mkdir()
    (tour_dir / "horizon_net" / "floor_01_partial_room_01_pano_1.json").write_text(
        '{"predictions": {}}'
    )
    _expect_error(
        capsys,
        tour_dir,
        tmp_path / "out",
        "floor_01_partial_room_01_pano_1.json",
        "HorizonNet",
        layouts="horizon_net",
    )
    (tour_dir / "horizon_net" / "floor_01_partial_room_01_pano_1.json").unlink()
    (tour_dir / "horizon_net" / "someone_else.json").write_text("{}")
    _expect_error(
        capsys,
        tour_dir,
        tmp_path / "out",
        "someone_else.json",
        "names no pano",
        layouts="horizon_net",
    )


def test_single_pano_and_zero_wdo(tmp_path, capsys):
    rooms, panos = two_room_scene()
    single = write_tour(tmp_path / "single", rooms, panos[:1])
    _expect_error(capsys, single, tmp_path / "out", "only one panorama")
    bare = [SceneRoom(r.name, r.polygon, []) for r in rooms]
    empty = write_tour(tmp_path / "bare", bare, panos)
    _expect_error(capsys, empty, tmp_path / "out", "no door, window or opening")


def test_repeated_vertices_do_not_lose_hypotheses(tour_dir, tmp_path):
    data = json.loads((tour_dir / "zind_data.json").read_text())
    for complete in data["merger"]["floor_01"].values():
        for partial in complete.values():
            for record in partial.values():
                layout = record["layout_raw"]
                layout["vertices"].insert(1, list(layout["vertices"][1]))  # a repeated corner
                layout["doors"].extend(
                    [layout["doors"][0], layout["doors"][0], layout["doors"][2]]
                )  # zero width
    (tour_dir / "zind_data.json").write_text(json.dumps(data))
    out = tmp_path / "out"
    assert (
        main(["reconstruct", str(tour_dir), "--out", str(out), "--verifier", "oracle", "--quiet"])
        == 0
    )
    report = json.loads((out / "report.json").read_text())
    assert report["hypotheses"] > 0 and report["components"] == [3]


def test_resume_refuses_other_options(tour_dir, tmp_path, capsys):
    out = tmp_path / "out"
    assert (
        main(["reconstruct", str(tour_dir), "--out", str(out), "--verifier", "oracle", "--quiet"])
        == 0
    )
    code = main(
        [
            "reconstruct",
            str(tour_dir),
            "--out",
            str(out),
            "--verifier",
            "geometric",
            "--quiet",
            "--resume",
        ]
    )
    assert code == 2 and "other options" in capsys.readouterr().err


def test_stage_results_of_another_version_are_refused(tour_dir, tmp_path, capsys):
    out = tmp_path / "out"
    assert _reconstruct(tour_dir, out) == 0
    workspace = Workspace(out)
    # a result written by another format version is refused, not misread
    with zipfile.ZipFile(workspace.path("verify"), "a") as archive:
        archive.writestr("state.json", json.dumps({"format": STATE_FORMAT, "version": 1}))
    workspace.path("assemble").unlink()
    code = _reconstruct(tour_dir, out, "--resume")
    err = capsys.readouterr().err
    assert code == 2 and "verify.npz: a stage result of format version 1" in err, err
    # and so is a pickle where a result should be
    workspace.path("verify").write_bytes(pickle.dumps({"scores": []}))
    code = _reconstruct(tour_dir, out, "--resume")
    err = capsys.readouterr().err
    assert code == 2 and "verify.npz: not a readable panoplan stage result" in err, err
    # the BEV archive names its format's version too
    bevs = workspace.load("bev")
    assert set(bevs) == set(_pano_ids(tour_dir)) and bevs[next(iter(bevs))].floor.ndim == 3
    with zipfile.ZipFile(workspace.path("bev"), "a") as archive:
        archive.writestr("meta.json", json.dumps({"format": "panoplan-bev", "version": 0}))
    workspace.path("verify").unlink()
    code = _reconstruct(tour_dir, out, "--resume")
    err = capsys.readouterr().err
    assert code == 2 and "bev.npz: a stage result of another panoplan version" in err, err


def _reconstruct(tour_dir, out, *extra) -> int:
    args = ["reconstruct", str(tour_dir), "--out", str(out), "--verifier", "oracle", "--quiet"]
    return main([*args, *extra])


def test_annotator_decisions_rerun_only_the_pose_graph_and_are_kept(tour_dir, tmp_path):
    out = tmp_path / "out"
    assert _reconstruct(tour_dir, out) == 0
    workspace = Workspace(out)
    verified_at = workspace.path("verify").stat().st_mtime_ns
    alignments = json.loads((out / "alignments.json").read_text())
    used = [item for item in alignments if item["accepted"]]
    assert used
    # The annotator rejects every alignment the pose graph used: nothing joins the panos.
    for item in used:
        item["decision"] = "reject"
    decided = tmp_path / "annotated.json"
    decided.write_text(json.dumps(alignments))
    assert _reconstruct(tour_dir, out, "--resume", "--decisions", str(decided)) == 0

    assert workspace.path("verify").stat().st_mtime_ns == verified_at
    validate_outputs(out, _pano_ids(tour_dir))
    report = json.loads((out / "report.json").read_text())
    assert report["components"] == [1, 1, 1]
    assert report["posegraph"]["annotator_rejected"] == len(used)
    rewritten = {item["id"]: item for item in json.loads((out / "alignments.json").read_text())}
    for item in used:
        assert rewritten[item["id"]]["decision"] == "reject"
        assert not rewritten[item["id"]]["accepted"]


def test_decisions_of_another_run_are_refused(tour_dir, tmp_path, capsys):
    out = tmp_path / "out"
    assert _reconstruct(tour_dir, out) == 0
    alignments = json.loads((out / "alignments.json").read_text())
    alignments[0]["pano_b"] = "someone_else"
    alignments[0]["decision"] = "accept"
    decided = tmp_path / "annotated.json"
    decided.write_text(json.dumps(alignments))
    geojson_before = (out / "floorplan.geojson").read_bytes()
    assert _reconstruct(tour_dir, out, "--resume", "--decisions", str(decided)) == 2
    message = capsys.readouterr().err
    assert f"{decided}: item 0: id '{alignments[0]['id']}' names no hypothesis" in message
    assert (out / "floorplan.geojson").read_bytes() == geojson_before

    alignments[0]["pano_b"], alignments[0]["decision"] = alignments[1]["pano_b"], "maybe"
    decided.write_text(json.dumps(alignments))
    assert _reconstruct(tour_dir, out, "--resume", "--decisions", str(decided)) == 2
    assert "item 0: decision 'maybe'; give accept, reject or null" in capsys.readouterr().err
