"""The batched geometric features equal a plain one-hypothesis-at-a-time computation, bit
for bit, on a small synthetic tour (both layout sources, with and without the colour
features)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import shapely
import shapely.affinity
from shapely.geometry import Polygon

from pipeline import bev as bev_lib
from pipeline import conventions as cv
from pipeline.bev import render_tour_bevs
from pipeline.hypotheses import generate
from pipeline.layout import sample_contour
from pipeline.synth.generate import SynthOptions, generate_tour
from pipeline.tour import load_tour
from pipeline.verifiers import geometric

SIZE, RES = geometric.SIZE, geometric.RESOLUTION_M


@pytest.fixture(scope="module")
def tour_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("tour")
    # layout_noise: HorizonNet-like predicted layouts (many vertices), GT ones are exact.
    options = SynthOptions(
        seed=3, rooms=3, panos_per_room=(1, 2), width=512, height=256, layout_noise=1.0
    )
    generate_tour(root, options)
    return root


def _ncc(a, b, mask) -> float:
    if int(mask.sum()) < 200:
        return 0.0
    x = a[mask].astype(np.float64)
    y = b[mask].astype(np.float64)
    x -= x.mean()
    y -= y.mean()
    denominator = np.sqrt((x * x).sum() * (y * y).sum())
    return float((x * y).sum() / denominator) if denominator > 1e-9 else 0.0


def _window(view, pose, window, interpolation=cv2.INTER_LINEAR):
    x, y, w, h = window
    matrix = bev_lib.warp_matrix(pose, view.shape[0], RES, SIZE, RES)
    matrix[:, 2] -= (x, y)
    return cv2.warpAffine(view, matrix, (w, h), flags=interpolation, borderValue=0)


def _one_hypothesis(hyps, k, tour, bevs, colour: bool) -> np.ndarray:
    """The features of hypothesis k alone: shapely.affinity, conventions.transform_points and
    bev.warp_to on it, as the per-hypothesis implementation did."""
    a, b = hyps.pano_ids[hyps.pano_a[k]], hyps.pano_ids[hyps.pano_b[k]]
    aTb = hyps.aTb[k]
    layout_a, layout_b = tour.layouts[a], tour.layouts[b]
    shape = {p: shapely.make_valid(Polygon(tour.layouts[p].polygon).simplify(0.02)) for p in (a, b)}
    inner = {p: shape[p].buffer(-geometric.PENETRATION_DEPTH_M) for p in (a, b)}
    c, s = np.cos(aTb[2]), np.sin(aTb[2])
    matrix = [c, -s, s, c, aTb[0], aTb[1]]
    shape_b = shapely.affinity.affine_transform(shape[b], matrix)
    inner_b = shapely.affinity.affine_transform(inner[b], matrix)
    union = shape[a].union(shape_b).area
    iou = shape[a].intersection(shape_b).area / union if union > 0 else 0.0
    contour_a = sample_contour(layout_a.polygon, geometric.CONTOUR_SAMPLES)[0]
    contour_b = cv.transform_points(
        aTb, sample_contour(layout_b.polygon, geometric.CONTOUR_SAMPLES)[0]
    )
    pen_a = shapely.contains_xy(inner_b, contour_a[:, 0], contour_a[:, 1]).mean()
    pen_b = shapely.contains_xy(inner[a], contour_b[:, 0], contour_b[:, 1]).mean()
    camera = float(shapely.contains_xy(shape[a], aTb[0], aTb[1])) + float(
        shapely.contains_xy(shape_b, 0.0, 0.0)
    )
    wall = (
        shapely.distance(shape[a].boundary, shapely.points(contour_b)) < geometric.WALL_AGREEMENT_M
    ).mean()
    # Other W/D/O of b on one of a's, the matched pair left out.
    keep_a = np.arange(len(layout_a.wdos)) != hyps.wdo_a[k]
    keep_b = np.arange(len(layout_b.wdos)) != hyps.wdo_b[k]
    matches = clashes = 0
    if keep_a.any() and keep_b.any():
        centres_a = np.array([w.centre for w in layout_a.wdos])[keep_a]
        centres_b = cv.transform_points(aTb, np.array([w.centre for w in layout_b.wdos])[keep_b])
        kinds_a = np.array([w.kind for w in layout_a.wdos])[keep_a]
        kinds_b = np.array([w.kind for w in layout_b.wdos])[keep_b]
        close = (
            np.linalg.norm(centres_a[:, None] - centres_b[None], axis=2)
            < geometric.WDO_MATCH_DISTANCE_M
        )
        same = kinds_a[:, None] == kinds_b[None]
        matches, clashes = (close & same).any(axis=1).sum(), (close & ~same).any(axis=1).sum()

    small = {
        p: (
            cv2.cvtColor(bev_lib.downsample(bevs[p].floor, SIZE), cv2.COLOR_BGR2GRAY),
            cv2.cvtColor(bev_lib.downsample(bevs[p].ceiling, SIZE), cv2.COLOR_BGR2GRAY),
            bev_lib.downsample(bevs[p].floor_mask, SIZE) > 127,
            cv2.cvtColor(bev_lib.downsample(bevs[p].floor, SIZE), cv2.COLOR_BGR2LAB).astype(
                np.float32
            ),
        )
        for p in (a, b)
    }
    warped_mask = (
        bev_lib.warp_to(small[b][2].view(np.uint8), aTb, RES, SIZE, RES, cv2.INTER_NEAREST) > 0
    )
    both = small[a][2] & warped_mask
    overlap = float(both.sum()) / max(float(small[a][2].sum()), 1.0)
    floor_ncc = ceiling_ncc = 0.0
    if both.sum() >= 200:
        floor_ncc = _ncc(small[a][0], bev_lib.warp_to(small[b][0], aTb, RES, SIZE, RES), both)
        ceiling_ncc = _ncc(small[a][1], bev_lib.warp_to(small[b][1], aTb, RES, SIZE, RES), both)
    wa, wb = layout_a.wdos[hyps.wdo_a[k]], layout_b.wdos[hyps.wdo_b[k]]

    door_view, colours, views, signed = 0.0, [], [], []
    if hyps.rotation_case[k] == 180:
        sides = ((a, b, aTb, hyps.wdo_a[k]), (b, a, cv.inverse(aTb), hyps.wdo_b[k]))
        for this, other, pose, wdo_index in sides:
            wdo = tour.layouts[this].wdos[wdo_index]
            mask = geometric.door_view_mask(wdo.start, wdo.end)
            x, y, w, h = cv2.boundingRect(mask.astype(np.uint8))
            if w == 0 or h == 0:
                continue
            wedge, box = mask[y : y + h, x : x + w], (slice(y, y + h), slice(x, x + w))
            floor = _window(small[other][0], pose, (x, y, w, h))
            seen = _window(small[other][2].view(np.uint8), pose, (x, y, w, h), cv2.INTER_NEAREST)
            region = wedge & (seen > 0)
            if region.sum() >= 200:
                views.append(_ncc(small[this][0][box], floor, region))
            region = region & ~small[this][2][box]
            if colour and region.sum() >= geometric.DOOR_VIEW_MIN_PIXELS // 2:
                lab_this = small[this][3][box][region]
                lab_other = _window(small[other][3], pose, (x, y, w, h))[region]
                ratio = (lab_this[:, 0].mean() + 1.0) / (lab_other[:, 0].mean() + 1.0)
                signed.append(
                    [float(np.log(ratio))]
                    + [float(np.median(lab_this[:, c] - lab_other[:, c])) / 100.0 for c in range(3)]
                )
                colours.append(
                    (
                        float(np.median(np.linalg.norm(lab_this[:, 1:] - lab_other[:, 1:], axis=1)))
                        / 100.0,
                        float(np.median(np.abs(lab_this[:, 0] - lab_other[:, 0]))) / 100.0,
                        abs(
                            float(
                                np.log(
                                    (lab_this[:, 0].mean() + 1.0) / (lab_other[:, 0].mean() + 1.0)
                                )
                            )
                        ),
                        float(region.sum()) / max(float(wedge.sum()), 1.0),
                        1.0,
                    )
                )
        door_view = float(np.mean(views)) if views else 0.0
    extra = list(np.mean(colours, axis=0)) if colours else [0.0] * 5
    two_way = [0.0] * 4
    if len(signed) == 2:  # seen both ways: the sums of the signed differences
        total = np.add(*signed)
        two_way = [abs(total[0]), abs(total[1]), float(np.hypot(total[2], total[3])), 1.0]
    row = [iou, pen_a, pen_b, camera, wall, matches, clashes, floor_ncc, ceiling_ncc, overlap]
    row += [min(wa.width, wb.width) / max(wa.width, wb.width), door_view]
    return np.concatenate([row, extra + two_way if colour else []])


@pytest.mark.parametrize("source", ["gt", "horizon_net"])
def test_batched_features_equal_one_hypothesis_at_a_time(tour_dir, source, monkeypatch):
    tour = load_tour(tour_dir, source)
    hyps = generate(tour.pano_ids, tour.layouts)
    bevs = render_tour_bevs(tour)
    assert len(hyps) > 40 and (hyps.rotation_case == 180).any()
    features = geometric.geometric_features(hyps, tour, bevs, door_view_colour=True)
    colour = len(geometric.FEATURES) + np.arange(len(geometric.DOOR_VIEW_COLOUR_FEATURES))
    assert features.shape == (len(hyps), colour[-1] + 1)
    # Both door-view directions and the colour features are exercised somewhere.
    assert (features[:, geometric.FEATURES.index("door_view_ncc")] != 0).any()
    named = dict(zip(geometric.DOOR_VIEW_COLOUR_FEATURES, colour, strict=True))
    assert (features[:, named["door_view_seen"]] == 1.0).any()
    assert (features[:, named["door_view_both_seen"]] == 1.0).any()
    for k in range(len(hyps)):
        np.testing.assert_array_equal(features[k], _one_hypothesis(hyps, k, tour, bevs, True))
    plain = geometric.geometric_features(hyps, tour, bevs)
    np.testing.assert_array_equal(plain, features[:, : len(geometric.FEATURES)])

    # Batch boundaries, the order of hypotheses and subsets change nothing; progress is
    # reported once per batch, in [0, 1).
    monkeypatch.setattr(geometric, "BATCH", 16)
    order = np.random.default_rng(0).permutation(len(hyps))
    calls = []
    shuffled = geometric.geometric_features(hyps.subset(order), tour, bevs, calls.append)
    np.testing.assert_array_equal(shuffled, plain[order])
    assert len(calls) == -(-len(hyps) // 16) and calls == sorted(calls)
    assert 0.0 == calls[0] and calls[-1] < 1.0
    empty = geometric.geometric_features(hyps.subset(np.arange(0)), tour, bevs)
    assert empty.shape == (0, len(geometric.FEATURES))
