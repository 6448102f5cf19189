"""The photographs' clutter painted on layout training renders (numpy, no torch)."""

from __future__ import annotations

import numpy as np

from pipeline.training import clutter

H, W = 64, 128


def _render() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A plain room: ceiling rows 0-19, walls 20-43, floor 44 and below; four corners."""
    labels = np.full((H, W), clutter.WALL_CODE, dtype=np.uint8)
    labels[:20] = clutter.CEILING_CODE
    labels[44:] = clutter.FLOOR_CODES[0]
    image = np.where(labels[..., None] == clutter.WALL_CODE, 0.8, 0.5).astype(np.float32)
    image = np.repeat(image, 3, axis=2)
    floor_v = np.full(W, 44 / H, dtype=np.float32)
    corner = np.zeros(W, dtype=np.float32)
    corner[[10, 42, 74, 106]] = 1.0
    return image, labels, floor_v, corner


def test_the_same_generator_paints_the_same_clutter_and_another_one_other_clutter():
    image, labels, floor_v, corner = _render()
    first = clutter.add_clutter(image, labels, floor_v, corner, np.random.default_rng(5))
    again = clutter.add_clutter(image, labels, floor_v, corner, np.random.default_rng(5))
    other = clutter.add_clutter(image, labels, floor_v, corner, np.random.default_rng(6))
    assert np.array_equal(first, again)
    assert not np.array_equal(first, other)
    assert first.shape == image.shape and 0.0 <= first.min() and first.max() <= 1.0
    assert np.array_equal(image, _render()[0]), "the render itself is left as it was"


def test_the_nadir_patch_covers_the_bottom_rows_only():
    image, *_ = _render()
    for seed in range(20):
        out = image.copy()
        clutter._nadir(out, np.random.default_rng(seed))
        top = int(H * (0.86 - 0.015)) - 1
        assert np.array_equal(out[:top], image[:top])  # nothing above the lowest start
        assert not np.allclose(out[-1], image[-1])  # the last row is always covered


def test_furniture_hides_the_floor_wall_boundary_where_it_stands():
    image, _, floor_v, _ = _render()
    out = image.copy()
    clutter._furniture(out, floor_v, np.random.default_rng(3))
    changed = np.any(out != image, axis=(0, 2))
    assert changed.any()
    boundary_row = int(floor_v[0] * H)
    hidden = np.any(
        out[boundary_row - 1 : boundary_row + 1] != image[boundary_row - 1 : boundary_row + 1],
        axis=(0, 2),
    )
    assert np.array_equal(hidden, changed), "each piece straddles the boundary"


def test_walls_are_lit_plane_by_plane_between_the_corners():
    image, labels, _, corner = _render()
    out = image.copy()
    clutter._wall_planes(out, labels, corner, np.random.default_rng(1))
    wall_row = out[30, :, 0]
    assert np.allclose(out[:20], image[:20]) and np.allclose(out[44:], image[44:])
    for a, b in ((10, 42), (42, 74), (74, 106)):
        assert np.allclose(wall_row[a + 1 : b], wall_row[a + 1])  # one gain per plane
    assert len({round(float(wall_row[c]), 5) for c in (20, 50, 90)}) == 3


def test_a_cluttered_split_is_fixed_by_its_seed():
    image, labels, floor_v, corner = _render()
    split = {
        "images": np.round(np.stack([image] * 3) * 255).astype(np.uint8),
        "labels": np.stack([labels] * 3),
        "floor_v": np.stack([floor_v] * 3),
        "corner": np.stack([corner] * 3),
    }
    first, again = clutter.cluttered_split(split, 7), clutter.cluttered_split(split, 7)
    assert first.dtype == np.uint8 and np.array_equal(first, again)
    assert not np.array_equal(first[0], first[1]), "each image draws its own clutter"
