"""Frames, yaw and image mapping: the conventions every stage relies on."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline import conventions as cv


def test_centre_column_looks_forward_and_columns_turn_clockwise():
    assert cv.column_to_azimuth(0.5) == pytest.approx(0.0)
    # A quarter of the image to the right is 90 degrees clockwise: azimuth -90.
    assert np.rad2deg(cv.column_to_azimuth(0.75)) == pytest.approx(-90.0)
    assert cv.azimuth_to_column(np.deg2rad(90.0)) == pytest.approx(0.25)
    assert cv.row_to_elevation(0.0) == pytest.approx(np.pi / 2)


def test_floor_point_seen_in_pano_a_lands_at_predicted_column_of_pano_b():
    camera_height = 1.4
    wTa = cv.pose(1.0, 2.0, np.deg2rad(35.0))
    wTb = cv.pose(4.0, -1.0, np.deg2rad(-120.0))
    world_points = np.array([[2.5, 0.5], [0.0, 4.0], [3.0, 3.0], [6.0, -2.0]])
    # What pano a sees: the boundary (u, v) of each floor point.
    u_a, v_a = cv.floor_points_to_boundary(
        cv.transform_points(cv.inverse(wTa), world_points), camera_height
    )
    # Back-project in a, move into b with their relative pose, project in b.
    points_a = cv.floor_points_from_boundary(u_a, v_a, camera_height)
    bTa = cv.between(wTb, wTa)
    u_pred, v_pred = cv.floor_points_to_boundary(cv.transform_points(bTa, points_a), camera_height)
    u_b, v_b = cv.floor_points_to_boundary(
        cv.transform_points(cv.inverse(wTb), world_points), camera_height
    )
    np.testing.assert_allclose(u_pred, u_b, atol=1e-9)
    np.testing.assert_allclose(v_pred, v_b, atol=1e-9)


def test_yaw_is_counter_clockwise_from_world_x():
    wTi = cv.pose(0.0, 0.0, np.deg2rad(90.0))
    # A point straight ahead of a pano with yaw 90 deg lies on world +y.
    ahead = cv.transform_points(wTi, np.array([[2.0, 0.0]]))
    np.testing.assert_allclose(ahead, [[0.0, 2.0]], atol=1e-12)
    # ... and its left (+y in the pano frame) is world -x.
    left = cv.transform_points(wTi, np.array([[0.0, 1.0]]))
    np.testing.assert_allclose(left, [[-1.0, 0.0]], atol=1e-12)
    assert cv.yaw_deg(wTi) == pytest.approx(90.0)


def test_compose_inverse_between_agree():
    aTb = cv.pose(1.0, -2.0, 0.7)
    bTc = cv.pose(-0.5, 3.0, -2.2)
    aTc = cv.compose(aTb, bTc)
    np.testing.assert_allclose(cv.compose(cv.inverse(aTb), aTc), bTc, atol=1e-12)
    np.testing.assert_allclose(cv.between(aTb, aTc), bTc, atol=1e-12)
    point_c = np.array([[0.3, 0.4]])
    np.testing.assert_allclose(
        cv.transform_points(aTc, point_c),
        cv.transform_points(aTb, cv.transform_points(bTc, point_c)),
        atol=1e-12,
    )


def test_zind_frames_convert_without_mirroring():
    # ZInD's own image mapping: u = 0.5 + atan2(-x, y) / (2 pi) in its left-handed local frame.
    zind_local = np.array([[0.3, 1.0], [-2.0, 0.5], [1.0, -1.0]])
    u_zind = np.mod(0.5 + np.arctan2(-zind_local[:, 0], zind_local[:, 1]) / (2 * np.pi), 1.0)
    ours = cv.zind_local_to_pano(zind_local, 1.5)
    u_ours = cv.azimuth_to_column(np.arctan2(ours[:, 1], ours[:, 0]))
    np.testing.assert_allclose(u_ours, u_zind, atol=1e-12)
    np.testing.assert_allclose(cv.pano_to_zind_local(ours, 1.5), zind_local, atol=1e-12)


def test_zind_pose_round_trip_and_placement():
    scale = 2.5
    wTi = cv.pose(3.0, -1.0, np.deg2rad(40.0))
    zind = cv.world_to_zind_pose(wTi, scale)
    np.testing.assert_allclose(
        cv.zind_pose_to_world(zind["rotation"], zind["translation"], scale), wTi, atol=1e-12
    )
    # ZInD places a local point with floor = R(rotation) * s * local + translation; in our
    # world that same point must equal transform_points(wTi, ours).
    local_scale = 0.6  # transformation.scale
    zind_point = np.array([0.4, 1.1])
    angle = np.deg2rad(zind["rotation"])
    rotation = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    zind_floor = rotation @ (local_scale * zind_point) + np.array(zind["translation"])
    expected = cv.zind_world_to_world(zind_floor, scale)
    ours = cv.transform_points(wTi, cv.zind_local_to_pano(zind_point, local_scale * scale))
    np.testing.assert_allclose(ours, expected, atol=1e-12)
