"""Known-answer tests of ``pipeline.evaluate`` on outputs and ZInD ground truth built here."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from shapely.geometry import Point, box

from pipeline import conventions as cv
from pipeline.evaluate import (
    EvaluationError,
    Sim2,
    evaluate_outputs,
    exact_iou,
    fit_sim2,
    format_report,
    raster_iou,
)

# ZInD floor units and per-pano local units: camera height = 2.0 * 0.75 = 1.5 m.
SCALE_M = 2.0
LOCAL_SCALE = 0.75
CAMERA_HEIGHT_M = SCALE_M * LOCAL_SCALE

# Two rooms side by side, [0, 4] x [0, 3] and [4, 7] x [0, 3]: the floor is 7 x 3 m = 21 m^2.
ROOMS = {"A": box(0, 0, 4, 3), "B": box(4, 0, 7, 3)}
GT_POSES = {
    "p0": cv.pose(1.0, 1.0, 0.3),
    "p1": cv.pose(3.0, 2.0, 1.2),
    "p2": cv.pose(2.0, 0.5, -2.0),
    "p3": cv.pose(5.0, 1.0, 2.5),
    "p4": cv.pose(6.5, 2.5, -0.7),
    "p5": cv.pose(4.5, 2.8, 3.0),
}
ROOM_OF = {"p0": "A", "p1": "A", "p2": "A", "p3": "B", "p4": "B", "p5": "B"}
# The estimate lives in its own frame: GT = S(estimate).
S = Sim2(scale=1.3, rotation=math.radians(40.0), translation=(2.0, -5.0))


def to_estimate(gt_pose: np.ndarray) -> np.ndarray:
    """S^-1 applied to a GT pose."""
    c, s = math.cos(S.rotation), math.sin(S.rotation)
    xy = np.array([[c, s], [-s, c]]) @ (gt_pose[:2] - np.array(S.translation)) / S.scale
    return cv.pose(xy[0], xy[1], float(cv.wrap_angle(gt_pose[2] - S.rotation)))


def to_estimate_polygon(polygon) -> list[list[float]]:
    c, s = math.cos(S.rotation), math.sin(S.rotation)
    points = np.asarray(polygon.exterior.coords)
    local = (points - np.array(S.translation)) @ np.array([[c, s], [-s, c]]).T / S.scale
    return local.tolist()


def write_zind(path: Path, extra_panos: dict[str, np.ndarray] | None = None) -> Path:
    """A tiny ZInD-format file: poses via world_to_zind_pose, rooms in ZInD local units."""
    rooms: dict = {}
    for index, (pano_id, wTi) in enumerate(GT_POSES.items()):
        local = cv.transform_points(
            cv.inverse(wTi), np.asarray(ROOMS[ROOM_OF[pano_id]].exterior.coords)[:-1]
        )
        transform = cv.world_to_zind_pose(wTi, SCALE_M) | {"scale": LOCAL_SCALE}
        record = {
            "image_path": f"panos/{pano_id}.jpg",
            "floor_plan_transformation": transform,
            "layout_complete": {
                "vertices": cv.pano_to_zind_local(local, SCALE_M * LOCAL_SCALE).tolist()
            },
            "camera_height": 1.0,
        }
        room = f"complete_room_{ROOM_OF[pano_id]}"
        rooms.setdefault(room, {}).setdefault("partial_room_01", {})[f"pano_{index}"] = record
    data = {"scale_meters_per_coordinate": {"floor_01": SCALE_M}, "merger": {"floor_01": rooms}}
    path.write_text(json.dumps(data))
    return path


def write_outputs(
    out_dir: Path,
    poses: dict[str, np.ndarray | None],
    components: dict[str, int | None],
    floors: dict[int, list[list[float]]],
    alignments: list[dict] | None = None,
    threshold: float | None = None,
) -> Path:
    out_dir.mkdir(parents=True, exist_ok=True)
    features = []
    for pano_id, wTi in poses.items():
        features.append(
            {
                "type": "Feature",
                "geometry": None
                if wTi is None
                else {"type": "Point", "coordinates": [float(wTi[0]), float(wTi[1])]},
                "properties": {
                    "kind": "pano",
                    "pano_id": pano_id,
                    "yaw_deg": None if wTi is None else math.degrees(wTi[2]),
                    "component": components.get(pano_id),
                    "room": None,
                },
            }
        )
    for component, ring in floors.items():
        features.append(
            {
                "type": "Feature",
                "geometry": {"type": "Polygon", "coordinates": [ring]},
                "properties": {"kind": "floor", "component": component, "area_m2": 0.0},
            }
        )
    geojson = {"type": "FeatureCollection", "properties": {"units": "meters"}, "features": features}
    (out_dir / "floorplan.geojson").write_text(json.dumps(geojson))
    (out_dir / "alignments.json").write_text(json.dumps(alignments or []))
    if threshold is not None:
        (out_dir / "report.json").write_text(json.dumps({"threshold": threshold}))
    return out_dir


def estimated_poses() -> dict[str, np.ndarray]:
    return {pano_id: to_estimate(wTi) for pano_id, wTi in GT_POSES.items()}


def floor_estimate(shift_x: float = 0.0) -> dict[int, list[list[float]]]:
    return {0: to_estimate_polygon(box(shift_x, 0, 7 + shift_x, 3))}


def all_in_component_0() -> dict[str, int]:
    return dict.fromkeys(GT_POSES, 0)


def test_exact_estimate_up_to_sim2(tmp_path: Path) -> None:
    gt = write_zind(tmp_path / "zind_data.json")
    out = write_outputs(tmp_path / "out", estimated_poses(), all_in_component_0(), floor_estimate())
    report = evaluate_outputs(out, gt)
    poses = report.poses
    assert poses.localized == 6 and poses.panos == 6
    assert poses.localized_percent == pytest.approx(100.0)
    assert poses.translation_error_m_mean == pytest.approx(0.0, abs=1e-9)
    assert poses.rotation_error_deg_mean == pytest.approx(0.0, abs=1e-9)
    assert poses.alignment.scale == pytest.approx(S.scale, abs=1e-9)
    assert math.degrees(poses.alignment.rotation) == pytest.approx(40.0, abs=1e-9)
    assert poses.alignment.translation == pytest.approx(S.translation, abs=1e-9)
    assert poses.ransac_hypotheses == 1000
    assert report.floorplan.iou == pytest.approx(1.0, abs=1e-9)
    assert report.floorplan.iou_exact == pytest.approx(1.0, abs=1e-9)
    assert report.floorplan.ground_truth_area_m2 == pytest.approx(21.0)
    assert report.floorplan.estimated_area_m2 == pytest.approx(21.0)


def test_outliers_measured_and_ignored_by_ransac(tmp_path: Path) -> None:
    gt = write_zind(tmp_path / "zind_data.json")
    poses = estimated_poses()
    # p2 is placed 1.0 m off (GT meters, direction (0.6, -0.8)); p4 is turned by 5 degrees.
    moved = GT_POSES["p2"] + np.array([0.6, -0.8, 0.0])
    poses["p2"] = to_estimate(moved)
    poses["p4"] = poses["p4"] + np.array([0.0, 0.0, math.radians(5.0)])
    out = write_outputs(tmp_path / "out", poses, all_in_component_0(), floor_estimate())
    report = evaluate_outputs(out, gt)
    errors = {e.pano_id: e for e in report.poses.per_pano}
    assert errors["p2"].translation_error_m == pytest.approx(1.0, abs=1e-9)
    assert errors["p4"].rotation_error_deg == pytest.approx(5.0, abs=1e-9)
    for pano_id in ("p0", "p1", "p3", "p5"):
        assert errors[pano_id].translation_error_m == pytest.approx(0.0, abs=1e-9)
        assert errors[pano_id].rotation_error_deg == pytest.approx(0.0, abs=1e-9)
    assert report.poses.translation_error_m_median == pytest.approx(0.0, abs=1e-9)
    assert report.poses.rotation_error_deg_median == pytest.approx(0.0, abs=1e-9)
    assert report.poses.translation_error_m_mean == pytest.approx(1.0 / 6.0, abs=1e-9)
    assert report.poses.rotation_error_deg_mean == pytest.approx(5.0 / 6.0, abs=1e-9)
    assert report.poses.alignment.scale == pytest.approx(S.scale, abs=1e-9)

    # Why RANSAC: one least-squares fit on all panos spreads p2's offset over everyone.
    est = np.stack([poses[p] for p in GT_POSES])
    truth = np.stack(list(GT_POSES.values()))
    scale, rotation, translation = fit_sim2(est[:, :2], truth[:, :2], est[:, 2], truth[:, 2])
    plain = Sim2(float(scale[0]), float(rotation[0]), tuple(translation[0]))
    plain_errors = np.linalg.norm(plain.apply_points(est[:, :2]) - truth[:, :2], axis=1)
    assert np.median(plain_errors) > 0.05


def test_seed_makes_runs_repeatable(tmp_path: Path) -> None:
    gt = write_zind(tmp_path / "zind_data.json")
    poses = estimated_poses()
    poses["p1"] = poses["p1"] + np.array([0.3, 0.1, 0.05])
    poses["p3"] = poses["p3"] + np.array([-0.1, 0.2, -0.02])
    out = write_outputs(tmp_path / "out", poses, all_in_component_0(), floor_estimate())
    first, again = evaluate_outputs(out, gt, seed=3), evaluate_outputs(out, gt, seed=3)
    assert first.to_dict()["poses"] == again.to_dict()["poses"]


def test_half_overlapping_floor_iou_one_third(tmp_path: Path) -> None:
    gt = write_zind(tmp_path / "zind_data.json")
    # Shifted by half its 7 m width: intersection 10.5, union 31.5 m^2.
    out = write_outputs(
        tmp_path / "out", estimated_poses(), all_in_component_0(), floor_estimate(3.5)
    )
    report = evaluate_outputs(out, gt)
    assert report.floorplan.iou_exact == pytest.approx(1.0 / 3.0, abs=1e-9)
    assert report.floorplan.iou == pytest.approx(1.0 / 3.0, abs=1e-9)


def test_raster_iou_close_to_exact_off_grid() -> None:
    # Two unit-radius discs 0.5 m apart: no edge on the grid, so the raster only approximates.
    a, b = Point(0.03, 0.07).buffer(1.0, 64), Point(0.53, 0.07).buffer(1.0, 64)
    exact = exact_iou(a, b)
    assert 0.5 < exact < 0.6
    assert raster_iou(a, b, 0.1) == pytest.approx(exact, abs=0.02)
    assert raster_iou(a, b, 0.01) == pytest.approx(exact, abs=0.002)


def test_localization_share_with_other_components(tmp_path: Path) -> None:
    gt = write_zind(tmp_path / "zind_data.json")
    poses: dict[str, np.ndarray | None] = dict(estimated_poses())
    components: dict[str, int | None] = all_in_component_0()
    components["p5"] = 1  # its own component: not localized, its pose ignored
    poses["p5"] = cv.pose(100.0, 100.0, 0.0)
    poses["p4"], components["p4"] = None, None  # not placed at all
    out = write_outputs(tmp_path / "out", poses, components, floor_estimate())
    report = evaluate_outputs(out, gt)
    assert report.poses.localized == 4
    assert report.poses.localized_percent == pytest.approx(100.0 * 4 / 6)
    assert report.poses.component_sizes == [4, 1]
    assert [e.pano_id for e in report.poses.per_pano] == ["p0", "p1", "p2", "p3"]
    assert report.poses.translation_error_m_mean == pytest.approx(0.0, abs=1e-9)
    assert report.floorplan.iou == pytest.approx(1.0, abs=1e-9)


def test_small_components_fitted_with_all_panos(tmp_path: Path) -> None:
    gt = write_zind(tmp_path / "zind_data.json")
    # Two panos: positions fix the Sim(2) exactly; p1's extra 3 degrees stay as its error.
    poses = {"p0": to_estimate(GT_POSES["p0"]), "p1": to_estimate(GT_POSES["p1"])}
    poses["p1"] = poses["p1"] + np.array([0.0, 0.0, math.radians(3.0)])
    out = write_outputs(tmp_path / "two", poses, {"p0": 0, "p1": 0}, {})
    report = evaluate_outputs(out, gt)
    errors = {e.pano_id: e for e in report.poses.per_pano}
    assert report.poses.ransac_hypotheses == 0
    assert errors["p0"].rotation_error_deg == pytest.approx(0.0, abs=1e-9)
    assert errors["p1"].rotation_error_deg == pytest.approx(3.0, abs=1e-9)
    assert report.poses.translation_error_m_mean == pytest.approx(0.0, abs=1e-9)
    assert report.poses.localized_percent == pytest.approx(100.0)
    assert report.floorplan.iou == 0.0  # no floor feature: nothing estimated
    assert report.floorplan.ground_truth_area_m2 == pytest.approx(12.0)  # p0, p1 see room A

    # One pano: scale 1, rotation from its yaw; a 4 x 3 m floor around it lands on room A.
    est = cv.pose(10.0, -3.0, 0.5)
    room_a = np.asarray(ROOMS["A"].exterior.coords)
    local = cv.transform_points(cv.inverse(GT_POSES["p0"]), room_a)
    ring = cv.transform_points(est, local).tolist()
    out = write_outputs(tmp_path / "one", {"p0": est}, {"p0": 0}, {0: ring})
    report = evaluate_outputs(out, gt)
    assert report.poses.alignment.scale == 1.0
    assert report.poses.translation_error_m_mean == pytest.approx(0.0, abs=1e-9)
    assert report.poses.rotation_error_deg_mean == pytest.approx(0.0, abs=1e-9)
    assert report.floorplan.iou_exact == pytest.approx(1.0, abs=1e-9)
    assert report.floorplan.iou == pytest.approx(1.0, abs=0.01)


def hypothesis(a: str, b: str, kind: str, score: float, offset=(0.0, 0.0, 0.0), accepted=False):
    aTb = cv.between(GT_POSES[a], GT_POSES[b]) + np.array(
        [offset[0], offset[1], math.radians(offset[2])]
    )
    return {
        "id": f"{a}-{b}-{kind}",
        "pano_a": a,
        "pano_b": b,
        "wdo_type": kind,
        "wdo_a": 0,
        "wdo_b": 0,
        "rotation_case": 0,
        "relative_pose": {"x": aTb[0], "y": aTb[1], "yaw_deg": math.degrees(aTb[2])},
        "score": score,
        "accepted": accepted,
        "decision": None,
    }


# Camera height 1.5 m: 0.45 m is 0.3 camera heights (right), 0.6 m is 0.4 (wrong).
HYPOTHESES = [
    hypothesis("p0", "p1", "door", 0.99, accepted=True),  # right, TP
    hypothesis("p1", "p3", "door", 0.95, (0.45, 0.0, 0.0)),  # right, TP
    hypothesis("p0", "p3", "door", 0.94, (0.0, 0.0, 6.0)),  # right (< 7 deg), TP
    hypothesis("p2", "p4", "door", 0.50),  # right, FN
    hypothesis("p0", "p2", "door", 0.97, (0.0, 0.6, 0.0), accepted=True),  # wrong, FP
    hypothesis("p3", "p4", "door", 0.20, (0.0, 0.0, 8.0)),  # wrong (> 7 deg), TN
    hypothesis("p1", "p2", "door", 0.10, (0.0, 0.0, 180.0)),  # wrong, TN
    hypothesis("p3", "p5", "window", 0.96),  # right, TP
    hypothesis("p4", "p5", "window", 0.10, (1.0, 0.0, 0.0)),  # wrong, TN
    hypothesis("p0", "p5", "window", 0.94, (0.0, 0.0, 30.0)),  # wrong, FP
    hypothesis("p1", "p4", "opening", 0.99, (0.0, 0.0, 8.0)),  # right (< 9 deg), TP
]


def test_verifier_metrics_default_threshold(tmp_path: Path) -> None:
    gt = write_zind(tmp_path / "zind_data.json")
    out = write_outputs(
        tmp_path / "out", estimated_poses(), all_in_component_0(), floor_estimate(), HYPOTHESES
    )
    verifier = evaluate_outputs(out, gt).verifier
    assert verifier.threshold == 0.93 and verifier.threshold_source == "default"
    m = verifier.overall
    assert (m.hypotheses, m.positives, m.negatives, m.predicted_positives) == (11, 6, 5, 7)
    assert (m.true_positives, m.false_positives, m.false_negatives, m.true_negatives) == (
        5,
        2,
        1,
        3,
    )
    assert m.precision == pytest.approx(5 / 7)
    assert m.recall == pytest.approx(5 / 6)
    assert m.f1 == pytest.approx(10 / 13)
    assert m.mean_accuracy == pytest.approx((5 / 6 + 3 / 5) / 2)
    assert (m.accepted, m.accepted_right) == (2, 1)

    door, window, opening = (verifier.by_type[k] for k in ("door", "window", "opening"))
    assert (door.true_positives, door.false_positives, door.false_negatives) == (3, 1, 1)
    assert door.precision == pytest.approx(3 / 4) and door.recall == pytest.approx(3 / 4)
    assert door.mean_accuracy == pytest.approx((3 / 4 + 2 / 3) / 2)
    assert window.precision == pytest.approx(1 / 2) and window.recall == pytest.approx(1.0)
    assert window.f1 == pytest.approx(2 / 3)
    assert (opening.hypotheses, opening.true_positives, opening.mean_accuracy) == (1, 1, 1.0)


def test_verifier_threshold_from_report(tmp_path: Path) -> None:
    gt = write_zind(tmp_path / "zind_data.json")
    out = write_outputs(
        tmp_path / "out",
        estimated_poses(),
        all_in_component_0(),
        floor_estimate(),
        HYPOTHESES,
        threshold=0.96,
    )
    verifier = evaluate_outputs(out, gt).verifier
    assert verifier.threshold == 0.96 and verifier.threshold_source == "report.json"
    m = verifier.overall
    assert (m.true_positives, m.false_positives, m.false_negatives, m.true_negatives) == (
        3,
        1,
        3,
        4,
    )
    assert m.precision == pytest.approx(3 / 4) and m.recall == pytest.approx(1 / 2)


def test_nothing_localized_and_no_alignments(tmp_path: Path) -> None:
    gt = write_zind(tmp_path / "zind_data.json")
    out = write_outputs(tmp_path / "out", dict.fromkeys(GT_POSES), {}, {})
    report = evaluate_outputs(out, gt)
    assert report.poses.localized == 0 and report.poses.localized_percent == 0.0
    assert report.poses.translation_error_m_median is None
    assert report.poses.alignment is None
    assert report.floorplan.iou == 0.0
    assert report.floorplan.ground_truth_area_m2 == pytest.approx(21.0)
    overall = report.verifier.overall
    assert overall.hypotheses == 0 and overall.precision is None and overall.f1 is None
    as_json = json.loads(json.dumps(report.to_dict()))
    assert as_json["poses"]["rotation_error_deg_mean"] is None
    assert as_json["verifier"]["by_type"]["door"]["recall"] is None
    assert "0/6" in format_report(report)


def test_report_dict_and_table(tmp_path: Path) -> None:
    gt = write_zind(tmp_path / "zind_data.json")
    out = write_outputs(
        tmp_path / "out", estimated_poses(), all_in_component_0(), floor_estimate(3.5), HYPOTHESES
    )
    report = evaluate_outputs(out, gt)
    as_json = json.loads(json.dumps(report.to_dict()))
    assert as_json["floorplan"]["iou"] == pytest.approx(1 / 3)
    assert as_json["verifier"]["overall"]["precision"] == pytest.approx(5 / 7)
    assert as_json["poses"]["alignment"]["scale"] == pytest.approx(1.3)
    table = format_report(report)
    assert "6/6" in table and "100.0%" in table
    assert "0.333" in table  # the IoU
    assert "0.71" in table and "0.83" in table  # overall precision and recall


def test_pano_missing_from_ground_truth(tmp_path: Path) -> None:
    gt = write_zind(tmp_path / "zind_data.json")
    poses = estimated_poses() | {"stranger": cv.pose(0.0, 0.0, 0.0)}
    out = write_outputs(tmp_path / "out", poses, all_in_component_0(), floor_estimate())
    with pytest.raises(EvaluationError, match="stranger"):
        evaluate_outputs(out, gt)

    bad = [hypothesis("p0", "p1", "door", 0.9) | {"pano_b": "ghost"}]
    out = write_outputs(tmp_path / "out2", estimated_poses(), {}, {}, bad)
    with pytest.raises(EvaluationError, match="ghost"):
        evaluate_outputs(out, gt)


def test_missing_outputs_named(tmp_path: Path) -> None:
    gt = write_zind(tmp_path / "zind_data.json")
    (tmp_path / "empty").mkdir()
    with pytest.raises(EvaluationError, match="floorplan.geojson"):
        evaluate_outputs(tmp_path / "empty", gt)


def test_f1_zero_when_nothing_predicted_positive(tmp_path: Path) -> None:
    gt = write_zind(tmp_path / "zind_data.json")
    low = [hypothesis("p0", "p1", "door", 0.5), hypothesis("p0", "p2", "door", 0.4, (2.0, 0, 0))]
    out = write_outputs(tmp_path / "out", estimated_poses(), all_in_component_0(), {}, low)
    m = evaluate_outputs(out, gt).verifier.overall
    assert (m.positives, m.predicted_positives) == (1, 0)
    assert m.precision is None and m.recall == 0.0 and m.f1 == 0.0
    assert m.mean_accuracy == pytest.approx(0.5)  # 0 on the right one, 1 on the wrong one
