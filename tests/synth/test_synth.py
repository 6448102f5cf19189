"""Synthetic tours: the generated homes, renders and files are what they claim to be."""

from __future__ import annotations

import dataclasses
import hashlib
from pathlib import Path

import cv2
import numpy as np
import pytest
from shapely.geometry import LineString, Point, Polygon
from shapely.ops import unary_union

from pipeline import conventions as cv
from pipeline.cli import main as synth_main
from pipeline.synth import project, render, writer
from pipeline.synth.generate import SynthOptions, generate_tour
from pipeline.synth.home import GenOptions, _min_width, generate_home
from pipeline.synth.scene import build_scene, camera_region
from pipeline.tour import load_tour

SEEDS = range(12)


@pytest.fixture(scope="module")
def homes():
    # a spread of sizes, and homes with real homes' built-ins and hallways; generation alone
    # is fast (no rendering)
    return [
        generate_home(seed, GenOptions(rooms=3 + (seed * 5) % 18, furnished=seed % 3 == 0))
        for seed in SEEDS
    ] + [
        generate_home(seed, GenOptions(rooms=6 + seed % 8, built_ins=True, corridors=True))
        for seed in SEEDS[:6]
    ]


@pytest.fixture(scope="module")
def small_tour(tmp_path_factory) -> tuple[Path, object]:
    out = tmp_path_factory.mktemp("tour")
    result = generate_tour(out, SynthOptions(seed=5, rooms=5, width=512, height=256))
    return out, result


def _cyclic_equal(a: np.ndarray, b: np.ndarray, tol: float) -> bool:
    if a.shape != b.shape:
        return False
    return any(np.max(np.abs(np.roll(a, k, axis=0) - b)) < tol for k in range(len(a)))


def test_room_count_and_labels(homes):
    for seed, home in zip(SEEDS, homes, strict=False):  # corridors may add a room: not those
        assert len(home.rooms) == 3 + (seed * 5) % 18
    for home in homes:
        assert sum(r.label == "living room" for r in home.rooms) == 1
        for room in home.rooms:
            shape = room.shape
            assert shape.is_valid and shape.area > 1.5
            assert 2.4 <= room.ceiling_m <= 3.0
        assert 1.2 <= home.camera_height_m <= 1.7
        assert 0.1 <= home.wall_thickness_m <= 0.2


def test_some_homes_are_not_manhattan():
    angled = 0
    for seed in range(30):
        home = generate_home(seed, GenOptions(rooms=8))
        for room in home.rooms:
            edges = np.roll(room.polygon, -1, axis=0) - room.polygon
            angles = np.mod(np.arctan2(edges[:, 1], edges[:, 0]), np.pi / 2)
            if np.any((angles > 0.01) & (angles < np.pi / 2 - 0.01)):
                angled += 1
                break
    assert 3 <= angled <= 20  # "about a fifth" of homes, loosely


def test_panos_inside_rooms(homes):
    for home in homes:
        for spec in home.panos:
            shape = home.rooms[spec.room].shape
            p = Point(*spec.wTi[:2])
            assert shape.contains(p)
            assert shape.exterior.distance(p) >= 0.4 - 1e-9
            for box in home.boxes:
                assert not Polygon(box.corners).contains(p)
        rooms_with_panos = {spec.room for spec in home.panos}
        assert rooms_with_panos == set(range(len(home.rooms)))


def test_every_room_reachable(homes):
    for home in homes:
        reached, frontier = {0}, [0]
        while frontier:
            room = frontier.pop()
            for w in home.wdos:
                if room in w.rooms and len(w.rooms) == 2 and w.kind in ("door", "opening"):
                    other = w.rooms[1] if w.rooms[0] == room else w.rooms[0]
                    if other not in reached:
                        reached.add(other)
                        frontier.append(other)
        assert reached == set(range(len(home.rooms)))


def test_wdos_lie_on_walls(homes):
    for home in homes:
        for w in home.wdos:
            for room, face in w.faces.items():
                ring = home.rooms[room].polygon
                boundary = LineString(np.vstack([ring, ring[:1]]))
                assert all(boundary.distance(Point(*p)) < 1e-7 for p in face)
                # both ends on one wall: the segment's midpoint is on the boundary too
                assert boundary.distance(Point(*face.mean(axis=0))) < 1e-7
            width = float(np.linalg.norm(face[1] - face[0]))
            if w.kind == "door":
                assert 0.7 - 1e-9 <= width <= 1.0 + 1e-9
                assert w.bottom_m == 0.0 and 2.0 <= w.top_m <= 2.1
            elif w.kind == "opening":
                assert 1.2 - 1e-9 <= width <= 4.0 + 1e-9
            else:
                assert w.exterior and 0.5 - 1e-9 <= width <= 2.5 + 1e-9
                assert 0.3 - 1e-9 <= w.bottom_m < w.top_m
            if len(w.rooms) == 2:  # a passage: the two faces are one wall thickness apart
                a, b = (w.faces[r] for r in w.rooms)
                gap = np.linalg.norm(a - b, axis=1)
                assert np.allclose(gap, home.wall_thickness_m, atol=1e-6)


def test_loader_returns_exact_ground_truth(small_tour):
    out, result = small_tour
    tour = load_tour(out, layouts="gt")
    assert sorted(tour.pano_ids) == sorted(t.stem for t in result.truths)
    assert tour.camera_height_m == pytest.approx(result.home.camera_height_m, abs=1e-9)
    assert not tour.warnings
    for truth in result.truths:
        layout = tour.layouts[truth.stem]
        # ZInD lists vertices in the opposite order (its frame is mirrored)
        assert _cyclic_equal(layout.polygon, truth.polygon[::-1], 1e-6)
        centroid = Polygon(truth.polygon).centroid.coords[0]
        assert layout.ceiling_height_m == pytest.approx(truth.ceiling_at(centroid), abs=1e-6)
        got = sorted((w.kind, *np.round(np.sort(np.r_[w.start, w.end]), 6)) for w in layout.wdos)
        want = sorted((w.kind, *np.round(np.sort(np.r_[w.start, w.end]), 6)) for w in truth.wdos)
        assert got == want
        for w in layout.wdos:
            match = min(truth.wdos, key=lambda t: np.linalg.norm(t.start + t.end - w.start - w.end))
            assert w.bottom_m == pytest.approx(match.bottom_m, abs=1e-6)
            assert w.top_m == pytest.approx(match.top_m, abs=1e-6)
        wTi = tour.ground_truth.wTi[truth.stem]
        assert np.allclose(wTi[:2], truth.wTi[:2], atol=1e-6)
        assert abs(float(cv.wrap_angle(wTi[2] - truth.wTi[2]))) < 1e-9
        world = tour.ground_truth.complete_rooms[truth.stem]
        room = result.home.rooms[truth.room].polygon
        assert _cyclic_equal(world, room[::-1], 1e-6)


def test_horizon_net_files_are_the_projected_truth(small_tour):
    out, result = small_tour
    tour = load_tour(out, layouts="horizon_net")
    for truth in result.truths:
        layout = tour.layouts[truth.stem]
        assert layout.polygon.shape == (1024, 2)
        # one boundary point per column, at the true wall distance (what the camera sees)
        theta = np.arctan2(layout.polygon[:, 1], layout.polygon[:, 0])
        expected = project.ray_distances(truth.polygon, theta)
        got = np.hypot(layout.polygon[:, 0], layout.polygon[:, 1])
        assert np.max(np.abs(got / expected - 1)) < 1e-3
        visible = [
            w for w in truth.wdos if project.visible_part(truth.polygon, w.start, w.end) is not None
        ]
        assert sorted(w.kind for w in layout.wdos) == sorted(w.kind for w in visible)
        for w in layout.wdos:  # the seen part of a true object: its ends lie on the true segment
            best = min(
                LineString([t.start, t.end]).distance(Point(*w.start))
                + LineString([t.start, t.end]).distance(Point(*w.end))
                for t in visible
                if t.kind == w.kind
            )
            assert best < 0.02


def test_rendered_boundary_agrees_with_ground_truth():
    """The floor-wall boundary seen in the render (label image) vs the GT polygon projected."""
    errors = []
    for seed in (0, 1, 2):
        home = generate_home(seed, GenOptions(rooms=6))
        style = render.make_style(home)
        scene = build_scene(home, style.baseboard_m, style.leaf_colour)
        truths = writer.pano_truths(home)
        for k in (0, len(home.panos) - 1):
            hits = render.trace(
                scene, home.panos[k].wTi, home.camera_height_m, home.panos[k].room, 1024, 512
            )
            own_floor = (hits.kind == render.FLOOR) & (hits.index == home.panos[k].room)
            # per column: the first row, from the bottom up, that is not the room's own floor
            not_floor = ~own_floor[::-1]
            first = np.argmax(not_floor, axis=0)
            detected = 512 - first - 0.5  # the boundary between pixel rows (centre coordinates)
            expected = project.boundary_rows(truths[k].polygon, home.camera_height_m, 1024, 512)
            errors.append(np.abs(detected - expected))
    errors = np.concatenate(errors)
    assert np.median(errors) <= 2.0
    assert np.percentile(errors, 90) <= 3.0  # occluders (door leaves) are the only misses
    assert np.median(errors) <= 0.75  # in fact sub-pixel


def test_render_is_a_plausible_photo():
    home = generate_home(3, GenOptions(rooms=4))
    style = render.make_style(home)
    scene = build_scene(home, style.baseboard_m, style.leaf_colour)
    out = render.render_pano(home, scene, style, 0, render.RenderOptions(512, 256))
    image = out.image
    assert image.shape == (256, 512, 3) and image.dtype == np.uint8
    assert (out.hits.kind >= 0).all()  # every ray ends somewhere
    assert 60 < image.mean() < 220 and image.std() > 15
    # the floor half is textured, not flat
    assert image[200:230].std() > 3


def test_same_seed_same_bytes(tmp_path):
    def digest(root: Path) -> dict[str, str]:
        return {
            str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*"))
            if p.is_file()
        }

    options = dict(seed=11, rooms=3, width=512, height=256, layout_noise=1.0)
    generate_tour(tmp_path / "a", SynthOptions(**options))
    generate_tour(tmp_path / "b", SynthOptions(**options))
    generate_tour(tmp_path / "c", SynthOptions(**{**options, "seed": 12}))
    a, b, c = digest(tmp_path / "a"), digest(tmp_path / "b"), digest(tmp_path / "c")
    assert a == b
    assert a["zind_data.json"] != c["zind_data.json"]


def test_layout_noise_perturbs_but_loads(tmp_path):
    generate_tour(tmp_path, SynthOptions(seed=4, rooms=6, width=512, height=256, layout_noise=1.0))
    gt = load_tour(tmp_path, layouts="gt")
    noisy = load_tour(tmp_path, layouts="horizon_net")
    ious = []
    for pano_id, layout in noisy.layouts.items():
        a, b = Polygon(layout.polygon).buffer(0), Polygon(gt.layouts[pano_id].polygon)
        ious.append(a.intersection(b).area / a.union(b).area)
    assert 0.5 < np.mean(ious) < 0.97  # visibly wrong on average, not garbage
    assert np.max(ious) > 0.85


def test_cli_writes_tour_preview_and_labels(tmp_path, capsys):
    out = tmp_path / "t"
    argv = ["synth", "--seed", "2", "--rooms", "3", "--size", "512x256", "--out", str(out)]
    assert synth_main([*argv, "--preview", "--labels"]) == 0
    assert (out / "preview.png").stat().st_size > 10_000
    stems = sorted(p.stem for p in (out / "panos").glob("*.jpg"))
    assert sorted(p.stem for p in (out / "horizon_net").glob("*.json")) == stems
    assert sorted(p.stem for p in (out / "labels").glob("*.png")) == stems
    labels = cv2.imread(str(out / "labels" / f"{stems[0]}.png"), cv2.IMREAD_UNCHANGED)
    assert labels.shape == (256, 512)
    assert labels[-1].tolist() == [render.LABEL_CODES["own_floor"]] * 512  # nadir: own floor
    assert labels[0].tolist() == [render.LABEL_CODES["ceiling"]] * 512  # zenith: ceiling
    assert (labels == render.LABEL_CODES["wall"]).mean() > 0.2
    assert "3 rooms" in capsys.readouterr().out
    assert synth_main(["synth", "--seed", "2", "--rooms", "0", "--out", str(out)]) == 2


def test_sloped_ceiling_is_rendered_where_the_plane_says():
    home = next(
        h
        for h in (generate_home(seed, GenOptions(rooms=7)) for seed in range(40))
        if any(np.any(r.ceiling_slope) for r in h.rooms)
    )
    k = next(i for i, p in enumerate(home.panos) if np.any(home.rooms[p.room].ceiling_slope))
    spec, room = home.panos[k], home.rooms[home.panos[k].room]
    style = render.make_style(home)
    scene = build_scene(home, style.baseboard_m, style.leaf_colour)
    hits = render.trace(scene, spec.wTi, home.camera_height_m, spec.room, 512, 256)
    own = (hits.kind == render.CEILING) & (hits.index == spec.room)
    rows, cols = np.nonzero(own)
    d = hits.distance[rows, cols]
    points = spec.wTi[:2] + d[:, None] * hits.directions[cols]
    tan_phi = np.tan(cv.row_to_elevation((rows + 0.5) / 256))
    z = home.camera_height_m + d * tan_phi  # where the ray is ...
    assert np.allclose(z, room.ceiling_at(points), atol=1e-6)  # ... is on the sloped plane
    assert np.ptp(z) > 0.2


def test_extent_iou_handles_the_seam():
    from pipeline.synth.metrics import WdoScore, extent_iou

    assert extent_iou((0.1, 0.2), (0.1, 0.2)) == pytest.approx(1.0)
    assert extent_iou((0.1, 0.2), (0.15, 0.25)) == pytest.approx(1 / 3)
    assert extent_iou((0.98, 0.02), (0.99, 0.03)) == pytest.approx(0.03 / 0.05)  # wraps
    assert extent_iou((0.1, 0.2), (0.5, 0.6)) == 0.0
    score = WdoScore()
    score.add({"door": [(0.1, 0.2), (0.5, 0.6)]}, {"door": [(0.11, 0.21)], "window": [(0.3, 0.4)]})
    assert (score.by_kind["door"].tp, score.by_kind["door"].fp, score.by_kind["door"].fn) == (
        1,
        1,
        0,
    )
    assert score.by_kind["window"].fn == 1 and score.by_kind["window"].f1 == 0.0


def test_rerun_into_the_same_folder_leaves_no_stale_panos(tmp_path):
    generate_tour(tmp_path, SynthOptions(seed=1, rooms=6, width=512, height=256))
    second = generate_tour(tmp_path, SynthOptions(seed=2, rooms=3, width=512, height=256))
    tour = load_tour(tmp_path, layouts="horizon_net")
    assert sorted(tour.pano_ids) == sorted(t.stem for t in second.truths)


def test_built_ins_shape_the_layout_not_the_walls():
    """Kitchen counters, vanities and tubs stand against the walls; a pano's layout follows
    their fronts (as real layouts are annotated) while the ceiling still meets the walls."""
    plain = generate_home(3, GenOptions(rooms=8))
    assert all(np.array_equal(plain.layout_polygon(r.index), r.polygon) for r in plain.rooms)
    with_fixtures = 0
    for seed in range(6):
        home = generate_home(seed, GenOptions(rooms=8, built_ins=True))
        fixed = [b for b in home.boxes if b.built_in]
        assert all(home.rooms[b.room].label in ("kitchen", "bathroom") for b in fixed)
        for truth, spec in zip(writer.pano_truths(home), home.panos, strict=True):
            room = home.rooms[spec.room]
            boxes = [Polygon(b.corners) for b in fixed if b.room == spec.room]
            if not boxes:
                assert truth.wall_polygon is None
                continue
            with_fixtures += 1
            layout = Polygon(truth.polygon)
            walls = Polygon(truth.wall_polygon)
            assert layout.is_valid and layout.area < walls.area - 0.2
            assert abs(walls.area - room.shape.area) < 1e-6
            world = Polygon(cv.transform_points(spec.wTi, truth.polygon))
            for box in boxes:  # the fixture's floor is outside the layout, its front on it
                assert world.intersection(box).area < 0.01 * box.area
                assert world.exterior.distance(box) < 1e-6
            assert layout.contains(Point(0.0, 0.0))
            for w in truth.wdos:  # every W/D/O on the layout outline
                for end in (w.start, w.end):
                    assert layout.exterior.distance(Point(*end)) < 1e-6
    assert with_fixtures >= 4


def test_cli_built_ins_reach_the_written_layouts(tmp_path):
    out = tmp_path / "t"
    argv = ["synth", "--seed", "3", "--rooms", "5", "--size", "512x256", "--out", str(out)]
    assert synth_main([*argv, "--built-ins"]) == 0
    home = generate_home(3, GenOptions(rooms=5, built_ins=True))
    assert any(b.built_in for b in home.boxes)
    gt = load_tour(out, layouts="gt")
    fitted = 0
    for truth in writer.pano_truths(home):
        written = Polygon(gt.layouts[truth.stem].polygon)
        assert abs(written.area - Polygon(truth.polygon).area) < 0.01
        if truth.wall_polygon is not None:  # the written layout is the built-ins' front
            assert written.area < Polygon(truth.wall_polygon).area - 0.2
            fitted += 1
    assert fitted >= 1


def test_corridors_are_as_narrow_as_real_hallways():
    widths = [
        _min_width(room.shape)
        for seed in range(20)
        for room in generate_home(seed, GenOptions(rooms=8, corridors=True)).rooms
        if room.label == "hallway"
    ]
    plain = [
        _min_width(room.shape)
        for seed in range(20)
        for room in generate_home(seed, GenOptions(rooms=8)).rooms
        if room.label == "hallway"
    ]
    assert len(widths) >= 15
    assert 1.1 <= np.median(widths) <= 1.45 < np.median(plain)


def test_room_lighting_gives_rooms_their_own_light_and_leaves_the_rest_of_the_style():
    home = generate_home(5, GenOptions(rooms=6))
    shared, own = render.make_style(home), render.make_style(home, room_lighting=True)
    assert shared.room_light is None
    assert np.array_equal(shared.paint, own.paint) and np.array_equal(
        shared.light_power, own.light_power
    )
    level = own.room_light.mean(axis=1)
    assert own.room_light.shape == (len(home.rooms), 3) and level.max() / level.min() > 1.3
    warmth = own.room_light[:, 0] / own.room_light[:, 2]  # red over blue
    daylight, warm = render.DAYLIGHT, render.WARM_LIGHT
    assert (warmth >= daylight[0] / daylight[2] - 1e-9).all()
    assert (warmth <= warm[0] / warm[2] + 1e-9).all()
    # white light of level 1 in every room is the shared light, to the bit
    scene = build_scene(home, shared.baseboard_m, shared.leaf_colour)
    spec = home.panos[0]
    hits = render.trace(scene, spec.wTi, home.camera_height_m, spec.room, 256, 128)
    white = dataclasses.replace(own, room_light=np.ones((len(home.rooms), 3)))
    plain = render.shade(home, scene, shared, hits, spec.wTi, home.camera_height_m, 128)[0]
    lit = render.shade(home, scene, white, hits, spec.wTi, home.camera_height_m, 128)[0]
    assert np.array_equal(plain, lit)


def test_automatic_exposure_and_balance_follow_the_pano_own_light():
    def photo(radiance: np.ndarray, auto: bool) -> np.ndarray:
        image = render.photograph(radiance, np.random.default_rng(0), True, auto)
        return image[:200].reshape(-1, 3).mean(axis=0)[::-1]  # RGB, above the tripod

    grey = np.full((256, 512, 3), 0.48)
    dim, bright = 0.4 * grey, 2.5 * grey
    # a fixed exposure shows a dim room dark and a bright one light; an automatic one shows
    # both about as a room under the shared light
    assert photo(bright, False).mean() - photo(dim, False).mean() > 100
    assert abs(photo(bright, True).mean() - photo(dim, True).mean()) < 25
    # a warm cast is partly balanced away, not wholly
    warm = grey * render.WARM_LIGHT
    fixed, balanced = photo(warm, False), photo(warm, True)
    assert 1.0 < balanced[0] / balanced[2] < fixed[0] / fixed[2]


def test_cli_room_lighting_changes_the_photos_and_nothing_else(tmp_path):
    argv = ["synth", "--seed", "4", "--rooms", "3", "--size", "512x256"]
    assert synth_main([*argv, "--out", str(tmp_path / "shared")]) == 0
    assert synth_main([*argv, "--room-lighting", "--out", str(tmp_path / "own")]) == 0
    shared, own = tmp_path / "shared", tmp_path / "own"
    assert (shared / "zind_data.json").read_bytes() == (own / "zind_data.json").read_bytes()
    photos = sorted(p.name for p in (shared / "panos").glob("*.jpg"))
    assert photos and photos == sorted(p.name for p in (own / "panos").glob("*.jpg"))
    assert all(
        (shared / "panos" / n).read_bytes() != (own / "panos" / n).read_bytes() for n in photos
    )


def test_closets_photographed_from_their_doorway_show_the_floor_around_the_camera():
    """A closet taken from its doorway, as real closets are: the camera stands at one of its
    doors, from just inside to 0.8 m beyond; ZInD's layout stays the closet, while the
    render and the HorizonNet-format truth show the floor the camera stands on."""
    outside = 0
    for seed in range(6):
        home = generate_home(seed, GenOptions(rooms=10, doorway_share=1.0))
        truths = writer.pano_truths(home)
        style = render.make_style(home)
        scene = build_scene(home, style.baseboard_m, style.leaf_colour)
        for k, spec in enumerate(home.panos):
            if spec.doorway is None:
                continue
            room, door = home.rooms[spec.room], home.wdos[spec.doorway]
            assert room.label == "closet" and door.kind == "door" and spec.room in door.rooms
            camera = Point(*spec.wTi[:2])
            assert LineString(door.faces[spec.room]).distance(camera) <= 0.8 + 1e-9
            assert not room.shape.buffer(-0.1 - 1e-9).contains(camera)
            outside += not room.shape.contains(camera)
            assert home.pano_space(k).buffer(-0.1).contains(camera)
            truth = truths[k]
            world = cv.transform_points(spec.wTi, truth.polygon)
            assert _cyclic_equal(world, room.polygon, 1e-9)  # the layout is the closet's
            seen, wdos = truth.seen
            assert Polygon(seen).contains(Point(0, 0))
            # the door the camera stands in is no longer on a wall; the closet's layout keeps it
            assert len(wdos) == sum(len(home.room_wdos(j)) for j in door.rooms) - 2
            assert "door" in {w.kind for w in truth.wdos}
            hits = render.trace(
                scene, spec.wTi, home.camera_height_m, camera_region(home, k), 1024, 512
            )
            regions = {*door.rooms, camera_region(home, k)}
            floor = (hits.kind == render.FLOOR) & np.isin(hits.index, list(regions))
            first = np.argmax(~floor[::-1], axis=0)
            detected = 512 - first - 0.5
            expected = project.boundary_rows(seen, home.camera_height_m, 1024, 512)
            assert np.median(np.abs(detected - expected)) <= 1.0
            assert np.isfinite(writer.exact_prediction(truth).rows).all()
    assert outside >= 3


def test_cli_doorway_captures_load_with_either_layout_source(tmp_path):
    out = tmp_path / "t"
    argv = ["synth", "--seed", "1", "--rooms", "10", "--size", "512x256", "--out", str(out)]
    assert synth_main([*argv, "--doorway-share", "1", "--layout-noise"]) == 0
    home = generate_home(1, GenOptions(rooms=10, doorway_share=1.0))
    stems = [spec.stem for spec in home.panos if spec.doorway is not None]
    assert stems
    gt, noisy = load_tour(out, layouts="gt"), load_tour(out, layouts="horizon_net")
    for stem in stems:  # the closet; the floor around the camera, larger than the closet
        closet = Polygon(gt.layouts[stem].polygon)
        assert not closet.buffer(-0.1).contains(Point(0, 0))
        assert Polygon(noisy.layouts[stem].polygon).buffer(0).area > closet.area


def test_small_closets_are_carved_from_rooms_and_photographed_from_their_doorway():
    """Reach-in closets and pantries of real size: too narrow to stand a camera in, each is
    taken from its one door; the rooms they were carved from still tile the floor."""
    small = 0
    for seed in range(4):
        home = generate_home(seed, GenOptions(rooms=8, small_closet_share=1.0))
        cells = [room.cell for room in home.rooms]
        assert sum(c.area for c in cells) == pytest.approx(unary_union(cells).area)
        for room in home.rooms:
            if room.label != "closet" or room.shape.area >= 2.2:
                continue
            small += 1
            assert room.shape.area >= 0.3
            (door,) = [w for w in home.wdos if room.index in w.faces]
            assert door.kind == "door" and not door.exterior
            panos = [p for p in home.panos if p.room == room.index]
            assert panos and all(p.doorway is not None for p in panos)
            assert not room.shape.contains(Point(*panos[0].wTi[:2])) or (
                LineString(door.faces[room.index]).distance(Point(*panos[0].wTi[:2])) <= 0.1
            )
    assert small >= 4
