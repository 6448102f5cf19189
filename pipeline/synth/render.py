"""Equirectangular panoramas of a synthetic home by vectorised ray casting.

Per image column one horizontal ray meets the scene's vertical segments (one
numpy pass over columns x segments); the crossings are sorted and every pixel row
then walks the same crossings in depth order (a loop over depth layers only, each
a whole-image array operation): at each layer a pixel hits the floor or ceiling
of the region it is in, or the segment's blocked height interval, or passes on
into the region beyond. Shading works on the hit points: floor materials, paint,
trim, windows, lights, then per-pano exposure, white balance, vignetting, noise
and JPEG. With room lighting each room has its own light level and colour (a warm bulb,
daylight) and the camera exposes and balances for its own room, as a real one does: a
room seen through a door then looks brighter or darker, warmer or cooler, than from
inside.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from shapely.geometry import Polygon

from pipeline import conventions as cv
from pipeline.synth import scene as sc
from pipeline.synth.home import FLOOR_MATERIALS, Home

FLOOR, CEILING, SEGMENT = 0, 1, 2


@dataclass
class Style:
    """Per-room materials and lights, drawn once per home."""

    paint: np.ndarray  # (R, 3) linear RGB
    trim: np.ndarray  # (R, 3)
    baseboard_m: np.ndarray  # (R,)
    ceiling: np.ndarray  # (R, 3)
    floor_kind: np.ndarray  # (R,) index into FLOOR_MATERIALS
    floor_colour: np.ndarray  # (R, 3)
    floor_colour2: np.ndarray  # (R, 3) grout, seams, carpet speckle
    plank_angle: np.ndarray  # (R,)
    plank_width: np.ndarray  # (R,)
    plank_length: np.ndarray  # (R,)
    tile_size: np.ndarray  # (R,)
    light_xy: np.ndarray  # (R, 2) ceiling fixture
    light_radius: np.ndarray  # (R,)
    light_power: np.ndarray  # (R,)
    vent_xy: np.ndarray  # (R, 2)
    vent_dir: np.ndarray  # (R,) angle
    leaf_colour: tuple[float, float, float]
    seed: int
    sky_dir: np.ndarray  # (2,) where most daylight comes from: walls facing it are brighter
    sky_strength: float
    ceiling_texture: float  # amplitude of a popcorn / orange-peel ceiling finish (0: smooth)
    sun_dir: np.ndarray | None  # (3,) direction sunlight travels, None on an overcast day
    sun_patches: list[tuple[int, np.ndarray]]  # (room, (4, 2) floor quad lit through a window)
    #: (R, 3) each room's light, level and colour; None: one white light for all rooms
    room_light: np.ndarray | None = None


#: room lighting: a warm bulb's and daylight's colour (linear RGB, green 1), and the spread
#: of rooms' light levels (log-normal sigma)
WARM_LIGHT = np.array([1.30, 1.0, 0.62])
DAYLIGHT = np.array([0.92, 1.0, 1.12])
ROOM_LEVEL_SIGMA = 0.5


def room_lights(home: Home) -> np.ndarray:
    """(R, 3) per room: a light level and a colour between a warm bulb and daylight."""
    rng = np.random.default_rng([home.seed, 8])  # its own stream: the rest of a style stays
    n = len(home.rooms)
    level = np.exp(rng.normal(0.0, ROOM_LEVEL_SIGMA, n))
    mix = rng.uniform(0.0, 1.0, n)[:, None]
    colour = np.exp((1 - mix) * np.log(WARM_LIGHT) + mix * np.log(DAYLIGHT))
    return level[:, None] * colour


def make_style(home: Home, room_lighting: bool = False) -> Style:
    """A home's materials and lights; ``room_lighting`` gives every room its own light
    (``room_lights``), otherwise all rooms share one white light."""
    rng = np.random.default_rng([home.seed, 7])
    n = len(home.rooms)
    # mostly off-white paint, some rooms tinted, like real listings
    # listing-photo walls: white, off-white, beige, greige, light grey, pale yellow, blue-grey
    wall_palette = np.array(
        [
            [0.82, 0.82, 0.80],
            [0.80, 0.78, 0.72],
            [0.76, 0.70, 0.60],
            [0.72, 0.70, 0.66],
            [0.70, 0.71, 0.72],
            [0.80, 0.76, 0.60],
            [0.66, 0.70, 0.74],
        ]
    )
    home_paint = wall_palette[int(rng.integers(4))]  # most rooms share the home's colour
    paint = np.empty((n, 3))
    for k in range(n):
        base = (
            home_paint if rng.random() < 0.7 else wall_palette[int(rng.integers(len(wall_palette)))]
        )
        paint[k] = np.clip(base * rng.uniform(0.92, 1.05) + rng.normal(0.0, 0.008, 3), 0.2, 0.95)
    wood_trim = rng.random() < 0.35
    trim = np.empty((n, 3))
    for k in range(n):
        trim[k] = (
            np.array([0.55, 0.30, 0.12]) * rng.uniform(0.8, 1.1)
            if wood_trim
            else np.full(3, rng.uniform(0.82, 0.92))
        )
    floor_kind = np.array([FLOOR_MATERIALS.index(r.floor_material) for r in home.rooms])
    floor_colour = np.empty((n, 3))
    floor_colour2 = np.empty((n, 3))
    for k, kind in enumerate(floor_kind):
        name = FLOOR_MATERIALS[kind]
        if name == "wood":
            # oak, honey, walnut, grey laminate, dark espresso
            palette = np.array(
                [
                    [0.52, 0.38, 0.24],
                    [0.60, 0.42, 0.22],
                    [0.36, 0.24, 0.15],
                    [0.45, 0.43, 0.40],
                    [0.24, 0.17, 0.12],
                ]
            )
            floor_colour[k] = palette[int(rng.integers(len(palette)))] * rng.uniform(0.8, 1.1)
            floor_colour[k] += rng.normal(0, 0.015, 3)
            floor_colour2[k] = floor_colour[k] * 0.72
        elif name == "tile":
            tone = rng.uniform(0.45, 0.85)
            floor_colour[k] = np.array([0.85, 0.80, 0.72]) * tone + rng.normal(0, 0.03, 3)
            floor_colour2[k] = np.full(3, rng.uniform(0.3, 0.6))
        elif name == "carpet":
            # beige, grey, brown, blue-grey
            palette = np.array(
                [[0.50, 0.45, 0.38], [0.42, 0.41, 0.40], [0.38, 0.31, 0.25], [0.36, 0.38, 0.41]]
            )
            floor_colour[k] = palette[int(rng.integers(len(palette)))] * rng.uniform(0.8, 1.15)
            floor_colour[k] += rng.normal(0, 0.01, 3)
            floor_colour2[k] = floor_colour[k] * 1.25
        else:
            floor_colour[k] = np.full(3, rng.uniform(0.40, 0.55)) + rng.normal(0, 0.01, 3)
            floor_colour2[k] = floor_colour[k] * 0.8
    light_xy = np.empty((n, 2))
    vent_xy = np.empty((n, 2))
    vent_dir = np.empty(n)
    for k, room in enumerate(home.rooms):
        shape = room.shape
        c = shape.centroid
        point = c if shape.contains(c) else shape.representative_point()
        light_xy[k] = np.asarray(point.coords[0])
        ring = room.polygon
        e = int(rng.integers(len(ring)))
        a, b = ring[e], ring[(e + 1) % len(ring)]
        d = (b - a) / np.linalg.norm(b - a)
        vent_xy[k] = a + (b - a) * rng.uniform(0.3, 0.7) + np.array([-d[1], d[0]]) * 0.35
        vent_dir[k] = math.atan2(d[1], d[0])
    angles = []
    for room in home.rooms:
        ring = room.polygon
        edges = np.roll(ring, -1, axis=0) - ring
        longest = edges[int(np.argmax(np.linalg.norm(edges, axis=1)))]
        angles.append(
            math.atan2(longest[1], longest[0]) + (math.pi / 2 if rng.random() < 0.3 else 0)
        )
    sky = rng.uniform(-math.pi, math.pi)
    sun_dir, patches = None, []
    if rng.random() < 0.5:
        azimuth, elevation = rng.uniform(-math.pi, math.pi), rng.uniform(0.35, 0.9)
        sun_dir = np.array(
            [
                math.cos(azimuth) * math.cos(elevation),
                math.sin(azimuth) * math.cos(elevation),
                -math.sin(elevation),
            ]
        )
        patches = _sun_patches(home, sun_dir)
    leaf = (
        tuple(np.array([0.50, 0.28, 0.12]) * rng.uniform(0.8, 1.2))
        if rng.random() < 0.5
        else tuple(np.full(3, rng.uniform(0.8, 0.9)))
    )
    return Style(
        paint=paint,
        trim=trim,
        baseboard_m=rng.uniform(0.07, 0.13, n),
        ceiling=np.clip(paint * 0.3 + 0.62 + rng.normal(0, 0.01, (n, 3)), 0, 1),
        floor_kind=floor_kind,
        floor_colour=np.clip(floor_colour, 0.02, 1.0),
        floor_colour2=np.clip(floor_colour2, 0.02, 1.0),
        plank_angle=np.array(angles),
        plank_width=rng.uniform(0.10, 0.20, n),
        plank_length=rng.uniform(0.9, 1.8, n),
        tile_size=rng.choice([0.3, 0.4, 0.45, 0.6], n),
        light_xy=light_xy,
        light_radius=rng.uniform(0.08, 0.18, n),
        light_power=rng.uniform(0.5, 1.2, n),
        vent_xy=vent_xy,
        vent_dir=vent_dir,
        leaf_colour=tuple(float(c) for c in leaf),
        seed=int(home.seed),
        sky_dir=np.array([math.cos(sky), math.sin(sky)]),
        sky_strength=float(rng.uniform(0.08, 0.28)),
        ceiling_texture=float(rng.choice([0.0, 0.05, 0.09])),
        sun_dir=sun_dir,
        sun_patches=patches,
        room_light=room_lights(home) if room_lighting else None,
    )


def _sun_patches(home: Home, sun_dir: np.ndarray) -> list[tuple[int, np.ndarray]]:
    """Floor quads lit by the sun through each window that faces it (occluders ignored)."""
    horizontal = sun_dir[:2]
    reach = 1.0 / max(-sun_dir[2], 1e-3)  # horizontal travel per meter of drop
    out = []
    for w in home.wdos:
        if not w.exterior or w.kind != "window":
            continue
        room = w.rooms[0]
        a, b = w.faces[room]
        d = b - a
        inward = np.array([-d[1], d[0]]) / np.linalg.norm(d)
        if (
            not home.rooms[room]
            .shape.buffer(1e-3)
            .contains(Polygon([a + inward * 0.01, b + inward * 0.01, (a + b) / 2 + inward * 0.02]))
        ):
            inward = -inward
        if float(horizontal @ inward) < 0.15:
            continue
        quad = np.array(
            [
                a + horizontal * reach * w.bottom_m,
                b + horizontal * reach * w.bottom_m,
                b + horizontal * reach * w.top_m,
                a + horizontal * reach * w.top_m,
            ]
        )
        out.append((room, quad))
    return out


@dataclass
class RenderOptions:
    width: int = 1024
    height: int = 512
    jpeg_quality: int | None = None  # None: drawn per pano (82..95)
    photometric: bool = True  # exposure, white balance, vignetting, noise, blur, tripod
    #: exposure and white balance set from the pano's own radiance, as a camera's automatic
    #: ones are (with room lighting, each pano exposes for its own room)
    auto_exposure: bool = False


@dataclass
class Hits:
    kind: np.ndarray  # (H, W) FLOOR / CEILING / SEGMENT
    index: np.ndarray  # (H, W) region (floor, ceiling) or segment
    distance: np.ndarray  # (H, W) horizontal distance from the camera, meters
    next_distance: np.ndarray  # (H, W) distance of the crossing that ends the hit's region
    segment_s: np.ndarray  # (H, W) parameter along the hit segment (0..1), 0 elsewhere
    directions: np.ndarray  # (W, 2) world direction of each column's ray
    camera_z: float = 0.0


@dataclass
class Render:
    image: np.ndarray  # (H, W, 3) uint8 BGR
    hits: Hits
    region: np.ndarray  # (H, W) region each pixel's surface belongs to (-1 solid)


def trace(
    scene: sc.Scene, wTi: np.ndarray, camera_z: float, start_region: int, width: int, height: int
) -> Hits:
    u = (np.arange(width) + 0.5) / width
    theta = cv.column_to_azimuth(u) + wTi[2]
    r = np.stack([np.cos(theta), np.sin(theta)], axis=1)  # (W, 2)
    v = (np.arange(height) + 0.5) / height
    tan_phi = np.tan(cv.row_to_elevation(v))  # (H,)

    # every column's ray against every segment: cam + t r = a + s (b - a)
    seg_d = scene.b - scene.a
    w = scene.a - wTi[:2]
    denom = r[:, :1] * seg_d[None, :, 1] - r[:, 1:] * seg_d[None, :, 0]  # r x d
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (w[None, :, 0] * seg_d[None, :, 1] - w[None, :, 1] * seg_d[None, :, 0]) / denom
        s = (w[None, :, 0] * r[:, 1:] - w[None, :, 1] * r[:, :1]) / denom
    valid = (np.abs(denom) > 1e-12) & (t > 1e-9) & (s >= 0.0) & (s <= 1.0)
    t = np.where(valid, t, np.inf)
    wall_t = np.min(np.where(scene.full[None, :], t, np.inf), axis=1)  # (W,)
    t = np.where(t <= wall_t[:, None], t, np.inf)
    depth = int(np.max(np.sum(np.isfinite(t), axis=1)))
    order = np.argsort(t, axis=1, kind="stable")[:, :depth]
    layer_t = np.take_along_axis(t, order, axis=1)  # (W, K)
    layer_s = np.take_along_axis(np.where(np.isfinite(s), s, 0.0), order, axis=1)
    # the region beyond each crossing: the segment's right side when the ray crosses from left
    crosses_to_right = np.take_along_axis(denom, order, axis=1) > 0  # r x d > 0: d x r < 0
    beyond = np.where(crosses_to_right, scene.right[order], scene.left[order])
    # for corner shading: the next crossing that reaches the ceiling (walls, lintels), at or
    # after each layer (boxes and door leaves do not)
    reaches_top = np.isposinf(scene.z_hi[order]) & np.isfinite(layer_t)
    next_top = np.where(reaches_top, layer_t, np.inf)
    next_top = np.minimum.accumulate(next_top[:, ::-1], axis=1)[:, ::-1]

    kind = np.full((height, width), -1, dtype=np.int8)
    index = np.zeros((height, width), dtype=np.int64)
    distance = np.zeros((height, width))
    next_distance = np.zeros((height, width))
    segment_s = np.zeros((height, width))
    region = np.full(width, start_region, dtype=np.int64)
    upper = tan_phi > 0
    flat = np.zeros((len(scene.reg_floor), 2))
    for halfrows, plane_of, grad_of, plane_kind in (
        (np.nonzero(upper)[0], scene.reg_ceil, scene.reg_ceil_grad, CEILING),
        (np.nonzero(~upper)[0], scene.reg_floor, flat, FLOOR),
    ):
        tp = tan_phi[halfrows][:, None]
        open_ = np.ones((len(halfrows), width), dtype=bool)
        region = np.full(width, start_region, dtype=np.int64)
        out_kind = np.full((len(halfrows), width), -1, dtype=np.int8)
        out_index = np.zeros((len(halfrows), width), dtype=np.int64)
        out_dist = np.zeros((len(halfrows), width))
        out_next = np.zeros((len(halfrows), width))
        out_s = np.zeros((len(halfrows), width))
        for k in range(depth):
            tk = layer_t[:, k]
            seg = order[:, k]
            reg = np.maximum(region, 0)
            # plane z = z0 + g . p met by z = camera_z + d tan(phi) along p = cam + d r
            grad = grad_of[reg]
            plane = (plane_of[reg] + grad @ wTi[:2] - camera_z)[None, :]
            rise = (grad[:, 0] * r[:, 0] + grad[:, 1] * r[:, 1])[None, :]
            with np.errstate(divide="ignore", invalid="ignore"):
                d_plane = plane / (tp - rise)
            hit_plane = open_ & (d_plane >= 0) & (d_plane < tk[None, :])
            out_kind[hit_plane] = plane_kind
            out_index[hit_plane] = np.broadcast_to(reg[None, :], hit_plane.shape)[hit_plane]
            out_dist[hit_plane] = d_plane[hit_plane]
            ends = next_top[:, k] if plane_kind == CEILING else tk
            out_next[hit_plane] = np.broadcast_to(ends[None, :], hit_plane.shape)[hit_plane]
            open_ &= ~hit_plane
            finite = np.isfinite(tk)
            z = camera_z + tk[None, :] * tp
            blocked = (
                open_
                & finite[None, :]
                & (z >= scene.z_lo[seg][None, :])
                & (z <= scene.z_hi[seg][None, :])
            )
            out_kind[blocked] = SEGMENT
            out_index[blocked] = np.broadcast_to(seg[None, :], blocked.shape)[blocked]
            out_dist[blocked] = np.broadcast_to(tk[None, :], blocked.shape)[blocked]
            out_next[blocked] = out_dist[blocked]
            out_s[blocked] = np.broadcast_to(layer_s[:, k][None, :], blocked.shape)[blocked]
            open_ &= ~blocked
            region = np.where(finite, beyond[:, k], region)
            if not open_.any():
                break
        if open_.any():  # numerically lost rays (should not happen): call them far wall
            out_kind[open_] = SEGMENT
            out_index[open_] = np.broadcast_to(order[:, max(depth - 1, 0)][None, :], open_.shape)[
                open_
            ]
            out_dist[open_] = np.broadcast_to(
                np.where(np.isfinite(wall_t), wall_t, 50.0)[None, :], open_.shape
            )[open_]
            out_next[open_] = out_dist[open_]
        kind[halfrows] = out_kind
        index[halfrows] = out_index
        distance[halfrows] = out_dist
        next_distance[halfrows] = out_next
        segment_s[halfrows] = out_s
    return Hits(kind, index, distance, next_distance, segment_s, r, camera_z)


# ---------------------------------------------------------------- procedural textures


def _hash(seed: int, *ints: np.ndarray) -> np.ndarray:
    """Integer lattice -> uniform [0, 1), vectorised (a murmur-like mix in uint32)."""
    h = np.full(np.shape(ints[0]), (seed * 0x9E3779B1) & 0xFFFFFFFF, dtype=np.uint32)
    for values in ints:
        k = (np.asarray(values).astype(np.int64) & 0xFFFFFFFF).astype(np.uint32)
        k = k * np.uint32(0xCC9E2D51)
        k = (k << np.uint32(15)) | (k >> np.uint32(17))
        h ^= k * np.uint32(0x1B873593)
        h = (h << np.uint32(13)) | (h >> np.uint32(19))
        h = h * np.uint32(5) + np.uint32(0xE6546B64)
    h ^= h >> np.uint32(16)
    h *= np.uint32(0x85EBCA6B)
    h ^= h >> np.uint32(13)
    h *= np.uint32(0xC2B2AE35)
    h ^= h >> np.uint32(16)
    return h.astype(np.float64) / 4294967296.0


def _value_noise(seed: int, x: np.ndarray, y: np.ndarray, cell: float) -> np.ndarray:
    gx, gy = x / cell, y / cell
    ix, iy = np.floor(gx), np.floor(gy)
    fx, fy = gx - ix, gy - iy
    fx, fy = fx * fx * (3 - 2 * fx), fy * fy * (3 - 2 * fy)
    ix, iy = ix.astype(np.int64), iy.astype(np.int64)
    n00, n10 = _hash(seed, ix, iy), _hash(seed, ix + 1, iy)
    n01, n11 = _hash(seed, ix, iy + 1), _hash(seed, ix + 1, iy + 1)
    return (n00 * (1 - fx) + n10 * fx) * (1 - fy) + (n01 * (1 - fx) + n11 * fx) * fy


def _floor_colour(
    style: Style, room: np.ndarray, x: np.ndarray, y: np.ndarray, seed: int
) -> np.ndarray:
    out = np.empty((len(x), 3))
    kind = style.floor_kind[room]
    c1, c2 = style.floor_colour[room], style.floor_colour2[room]
    for k, name in enumerate(FLOOR_MATERIALS):
        m = kind == k
        if not m.any():
            continue
        xm, ym, rm = x[m], y[m], room[m]
        if name == "wood":
            ang = style.plank_angle[rm]
            a = xm * np.cos(ang) + ym * np.sin(ang)
            b = -xm * np.sin(ang) + ym * np.cos(ang)
            pw, pl = style.plank_width[rm], style.plank_length[rm]
            row = np.floor(b / pw)
            shift = _hash(seed + 1, row.astype(np.int64)) * pl
            col = np.floor((a + shift) / pl)
            tone = 0.8 + 0.4 * _hash(seed + 2, row.astype(np.int64), col.astype(np.int64))
            grain = 1.0 + 0.06 * np.sin(a * 40.0 + 6.0 * _value_noise(seed + 3, a * 2, b * 20, 1.0))
            fb = b / pw - row
            fa = (a + shift) / pl - col
            seam = (np.minimum(fb, 1 - fb) * pw < 0.004) | (np.minimum(fa, 1 - fa) * pl < 0.004)
            colour = c1[m] * (tone * grain)[:, None]
            colour[seam] = c2[m][seam]
        elif name == "tile":
            size = style.tile_size[rm]
            fx, fy = xm / size, ym / size
            ix, iy = np.floor(fx), np.floor(fy)
            gx = np.minimum(fx - ix, 1 - (fx - ix)) * size
            gy = np.minimum(fy - iy, 1 - (fy - iy)) * size
            tone = 0.92 + 0.12 * _hash(seed + 4, ix.astype(np.int64), iy.astype(np.int64))
            mottle = 0.94 + 0.1 * _value_noise(seed + 5, xm, ym, 0.08)
            colour = c1[m] * (tone * mottle)[:, None]
            grout = np.minimum(gx, gy) < 0.004
            colour[grout] = c2[m][grout]
        elif name == "carpet":
            fine = _hash(
                seed + 6,
                np.floor(xm / 0.012).astype(np.int64),
                np.floor(ym / 0.012).astype(np.int64),
            )
            low = _value_noise(seed + 7, xm, ym, 0.6)
            t = (0.75 + 0.25 * fine + 0.15 * low)[:, None]
            colour = c1[m] * t
        else:
            low = _value_noise(seed + 8, xm, ym, 1.5)
            mid = _value_noise(seed + 9, xm, ym, 0.2)
            fine = _hash(
                seed + 10,
                np.floor(xm / 0.01).astype(np.int64),
                np.floor(ym / 0.01).astype(np.int64),
            )
            colour = c1[m] * (0.75 + 0.3 * low + 0.1 * mid + 0.06 * fine)[:, None]
        out[m] = colour
    return out


def shade(
    home: Home,
    scene: sc.Scene,
    style: Style,
    hits: Hits,
    wTi: np.ndarray,
    camera_z: float,
    height: int,
) -> tuple[np.ndarray, np.ndarray]:
    """Linear RGB radiance (H, W, 3) and the region of every pixel's surface."""
    H, W = hits.kind.shape
    v = (np.arange(H) + 0.5) / H
    tan_phi = np.tan(cv.row_to_elevation(v))
    d = hits.distance
    px = wTi[0] + d * hits.directions[None, :, 0]
    py = wTi[1] + d * hits.directions[None, :, 1]
    pz = camera_z + d * tan_phi[:, None]
    colour = np.zeros((H, W, 3))
    emissive = np.zeros((H, W))
    normal = np.zeros((H, W, 3))
    room_of = np.zeros((H, W), dtype=np.int64)
    region = np.full((H, W), -1, dtype=np.int64)
    seed = style.seed

    # floors (and box tops)
    m = hits.kind == FLOOR
    reg = hits.index[m]
    room = scene.reg_room[reg]
    pz[m] = scene.reg_floor[reg]
    c = _floor_colour(style, room, px[m], py[m], seed)
    box = scene.reg_kind[reg] == sc.BOXTOP
    c[box] = scene.reg_colour[reg[box]] * 1.15
    # corner shading: darker close to the wall the ray meets next
    gap = np.maximum(hits.next_distance[m] - hits.distance[m], 0.0)
    c *= (1.0 - 0.28 * np.exp(-gap / 0.12))[:, None]
    colour[m] = c
    normal[m] = (0.0, 0.0, 1.0)
    room_of[m] = room
    region[m] = reg

    # ceilings (and the underside of door lintels)
    m = hits.kind == CEILING
    reg = hits.index[m]
    room = scene.reg_room[reg]
    pz[m] = (
        scene.reg_ceil[reg]
        + scene.reg_ceil_grad[reg, 0] * px[m]
        + scene.reg_ceil_grad[reg, 1] * py[m]
    )
    xm, ym = px[m], py[m]
    popcorn = _hash(
        seed + 15, np.floor(xm / 0.008).astype(np.int64), np.floor(ym / 0.008).astype(np.int64)
    )
    c = (
        style.ceiling[room]
        * (
            0.97
            + 0.04 * _value_noise(seed + 11, xm, ym, 0.5)
            + style.ceiling_texture * (popcorn - 0.5)
        )[:, None]
    )
    passage = scene.reg_kind[reg] == sc.PASSAGE
    c[passage] = style.trim[room[passage]]
    gap = np.maximum(hits.next_distance[m] - hits.distance[m], 0.0)
    c *= (1.0 - 0.18 * np.exp(-gap / 0.15))[:, None]
    lx, ly = style.light_xy[room, 0], style.light_xy[room, 1]
    rr = np.hypot(xm - lx, ym - ly)
    fixture = (rr < style.light_radius[room]) & ~passage
    rim = (rr >= style.light_radius[room]) & (rr < style.light_radius[room] + 0.02) & ~passage
    c[rim] = np.array([0.75, 0.75, 0.72])
    em = np.zeros(len(xm))
    em[fixture] = 3.0
    # vents: a small slatted rectangle near one wall
    vx, vy = style.vent_xy[room, 0], style.vent_xy[room, 1]
    ca, sa = np.cos(style.vent_dir[room]), np.sin(style.vent_dir[room])
    la = (xm - vx) * ca + (ym - vy) * sa
    lb = -(xm - vx) * sa + (ym - vy) * ca
    vent = (np.abs(la) < 0.15) & (np.abs(lb) < 0.07) & ~passage
    slat = vent & (np.mod(la / 0.02, 1.0) < 0.4)
    c[vent] = 0.55
    c[slat] = 0.35
    colour[m] = c
    emissive[m] = em
    normal[m] = (0.0, 0.0, -1.0)
    room_of[m] = room
    region[m] = reg

    # vertical surfaces
    m = hits.kind == SEGMENT
    seg = hits.index[m]
    room = scene.room[seg]
    z = pz[m]
    mat = scene.material[seg]
    c = style.paint[room] * (0.97 + 0.05 * _value_noise(seed + 12, px[m] + py[m], z, 0.7))[:, None]
    trim = z < scene.trim_z[seg]
    c[trim] = style.trim[room[trim]]
    c[mat == sc.JAMB] = style.trim[room[mat == sc.JAMB]]
    for special in (sc.LEAF, sc.BOX):
        sel = mat == special
        c[sel] = scene.colour[seg[sel]]
    # door leaf panels
    sel = mat == sc.LEAF
    if sel.any():
        length = np.linalg.norm(scene.b[seg[sel]] - scene.a[seg[sel]], axis=1)
        along = hits.segment_s[m][sel] * length
        panel = (np.abs(along - length / 2) < length / 2 - 0.1) & (
            (np.abs(z[sel] - 1.45) < 0.45) | (np.abs(z[sel] - 0.55) < 0.35)
        )
        edge = panel & (
            (np.abs(np.abs(along - length / 2) - (length / 2 - 0.1)) < 0.015)
            | (np.abs(np.abs(z[sel] - 1.45) - 0.45) < 0.015)
            | (np.abs(np.abs(z[sel] - 0.55) - 0.35) < 0.015)
        )
        cc = c[sel]
        cc[edge] *= 0.8
        c[sel] = cc
    # windows and exterior doors: blown-out exterior behind a frame
    sel = (mat == sc.WINDOW) & (z >= scene.win_lo[seg]) & (z <= scene.win_hi[seg])
    em = np.zeros(len(seg))
    if sel.any():
        ss = seg[sel]
        length = np.linalg.norm(scene.b[ss] - scene.a[ss], axis=1)
        along = hits.segment_s[m][sel] * length
        zz = z[sel]
        frame = (
            (along < 0.05)
            | (along > length - 0.05)
            | (zz - scene.win_lo[ss] < 0.05)
            | (scene.win_hi[ss] - zz < 0.05)
            | ((length > 1.0) & (np.abs(along - length / 2) < 0.025))
        )
        sky = zz > camera_z - 0.2 + 0.6 * _value_noise(seed + 13, along * 3, zz, 0.5)
        outside = np.where(sky[:, None], np.array([0.9, 0.95, 1.0]), np.array([0.45, 0.55, 0.35]))
        outside = outside * (0.6 + 0.8 * _value_noise(seed + 14, along, zz, 0.12))[:, None]
        # window frames in the room's trim; some windows have their blinds down
        cc = np.where(frame[:, None], style.trim[room[sel]], outside)
        e = np.where(frame, 0.0, np.where(sky, 1.9, 0.7))
        is_window = scene.trim_z[ss] >= 0  # exterior doors carry trim_z = -1
        blinds = is_window & (_hash(seed + 16, ss) < 0.35) & ~frame
        slat = np.mod((zz - scene.win_lo[ss]) / 0.05, 1.0)
        cc[blinds] = np.array([0.86, 0.85, 0.82]) * (0.8 + 0.25 * (slat[blinds] < 0.8))[:, None]
        e[blinds] = 0.35
        c[sel] = cc
        em[sel] = e
    # wall outlets: a small white plate every few meters, 0.3 m above the floor
    plain = (mat == sc.WALL) & (z > 0.28) & (z < 0.41)
    if plain.any():
        ss = seg[plain]
        length = np.linalg.norm(scene.b[ss] - scene.a[ss], axis=1)
        along = hits.segment_s[m][plain] * length
        spot = (0.3 + _hash(seed + 17, ss) * 2.5) % np.maximum(length, 1e-3)
        plate = (np.abs(along - spot) < 0.035) & (length > 1.2) & (np.abs(z[plain] - 0.345) < 0.055)
        cc = c[plain]
        cc[plate] = np.array([0.9, 0.9, 0.88])
        c[plain] = cc
    colour[m] = c
    emissive[m] = em
    seg_d = scene.b[seg] - scene.a[seg]
    nrm = np.stack([-seg_d[:, 1], seg_d[:, 0], np.zeros(len(seg))], axis=1)
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)
    col = np.nonzero(m)[1]
    facing = nrm[:, 0] * hits.directions[col, 0] + nrm[:, 1] * hits.directions[col, 1]
    nrm[facing > 0] *= -1
    normal[m] = nrm
    ceil = (
        scene.reg_ceil[room]
        + scene.reg_ceil_grad[room, 0] * px[m]
        + scene.reg_ceil_grad[room, 1] * py[m]
    )
    wall_ao = 1.0 - 0.22 * np.exp(-z / 0.10) - 0.15 * np.exp(-np.maximum(ceil - z, 0) / 0.12)
    colour[m] *= np.clip(wall_ao, 0.5, 1.0)[:, None]
    room_of[m] = room
    left, right = scene.left[seg], scene.right[seg]
    region[m] = np.where(facing <= 0, left, right)

    # light: the room's ceiling fixture (cosine, distance fall-off) over an ambient term
    lx = style.light_xy[room_of, 0]
    ly = style.light_xy[room_of, 1]
    lz = np.array([r.ceiling_m for r in home.rooms])[room_of] - 0.05
    to_light = np.stack([lx - px, ly - py, lz - pz], axis=-1)
    dist2 = np.sum(to_light**2, axis=-1)
    cosine = np.clip(np.sum(to_light * normal, axis=-1) / np.sqrt(np.maximum(dist2, 1e-9)), 0, 1)
    power = style.light_power[room_of]
    direct = power * cosine * 4.0 / (4.0 + dist2)
    ambient = 0.48 + 0.1 * np.exp(-dist2 / 8.0)
    # daylight from one side of the home: walls facing it are brighter than the others
    ambient = ambient * (
        1.0
        + style.sky_strength
        * (normal[..., 0] * style.sky_dir[0] + normal[..., 1] * style.sky_dir[1])
    )
    light = ambient + 0.75 * direct
    # a soft glow on the ceiling around each fixture
    m = hits.kind == CEILING
    rr2 = (px[m] - lx[m]) ** 2 + (py[m] - ly[m]) ** 2
    light[m] += 0.35 * power[m] * np.exp(-rr2 / 0.5)
    # sun patches on the floor, through the windows that face the sun
    if style.sun_patches:
        m = np.nonzero(hits.kind == FLOOR)
        fx, fy, froom = px[m], py[m], room_of[m]
        lit = np.zeros(len(fx), dtype=bool)
        for room, quad in style.sun_patches:
            sel = froom == room
            inside = sel.copy()
            for k in range(4):
                p, q = quad[k], quad[(k + 1) % 4]
                side = (q[0] - p[0]) * (fy - p[1]) - (q[1] - p[1]) * (fx - p[0])
                inside &= side >= 0
            inside2 = sel.copy()
            for k in range(4):
                p, q = quad[k], quad[(k + 1) % 4]
                side = (q[0] - p[0]) * (fy - p[1]) - (q[1] - p[1]) * (fx - p[0])
                inside2 &= side <= 0
            lit |= inside | inside2
        boost = light[m]
        boost[lit] += 1.4
        light[m] = boost
    light = (
        light[..., None]
        if style.room_light is None
        else light[..., None] * style.room_light[room_of]
    )
    radiance = colour * light + emissive[..., None]
    return radiance, region


def _tripod(height: int, width: int, rng: np.random.Generator) -> np.ndarray:
    """Multiplier (H, W) darkening the nadir where the tripod and its shadow are."""
    v = (np.arange(height) + 0.5) / height
    u = (np.arange(width) + 0.5) / width
    band = np.clip((v - rng.uniform(0.93, 0.95)) / 0.015, 0, 1)[:, None] * np.ones((1, width))
    legs = np.zeros((height, width))
    for k in range(3):
        centre = (rng.uniform(0, 1) + k / 3.0) % 1.0
        du = np.abs(((u - centre + 0.5) % 1.0) - 0.5)
        half_width = 0.002 + 0.05 * np.clip(v[:, None] - 0.88, 0, None)  # wider towards the nadir
        legs = np.maximum(
            legs, (du[None, :] < half_width) * np.clip((v[:, None] - 0.88) / 0.03, 0, 1)
        )
    mask = np.maximum(band, legs)
    return 1.0 - 0.93 * mask


#: automatic exposure and white balance: the median luminance the camera exposes to (that
#: of a room under the shared white light), and how much of a cast each one corrects
AUTO_EXPOSURE_REFERENCE = 0.48
AUTO_EXPOSURE_STRENGTH = 0.8
AUTO_BALANCE_STRENGTH = 0.6


def photograph(
    radiance: np.ndarray, rng: np.random.Generator, photometric: bool, auto: bool = False
) -> np.ndarray:
    """Linear radiance -> 8-bit sRGB BGR, with the camera's per-pano quirks; ``auto``: its
    exposure and white balance follow the pano's own radiance (partly, as a camera's do)."""
    H, W, _ = radiance.shape
    img = radiance
    if photometric:
        exposure = float(np.exp(rng.normal(-0.50, 0.20)))
        balance = np.array([rng.normal(1.0, 0.03), 1.0, rng.normal(1.0, 0.035)])
        if auto:
            pixels = radiance.reshape(-1, 3)
            mean = pixels.mean(0)
            luminance = float(np.median(pixels @ [0.2126, 0.7152, 0.0722]))
            exposure *= (AUTO_EXPOSURE_REFERENCE / max(luminance, 1e-3)) ** AUTO_EXPOSURE_STRENGTH
            balance = balance * (mean.mean() / np.maximum(mean, 1e-3)) ** AUTO_BALANCE_STRENGTH
        u = (np.arange(W) + 0.5) / W
        v = (np.arange(H) + 0.5) / H
        # two-lens 360 camera: fall-off away from both lens axes (u = 0.25 and 0.75)
        lens = np.abs(((u - 0.25) % 0.5) - 0.25) / 0.25  # 0 on an axis, 1 at a stitch seam
        elev = np.abs(v - 0.5) * 2
        vignette = 1.0 - rng.uniform(0.04, 0.12) * np.clip(
            lens[None, :] ** 2 + elev[:, None] ** 2, 0, 1
        )
        img = img * (exposure * vignette)[..., None] * balance
        img = img * _tripod(H, W, rng)[..., None]
    img = np.clip(img, 0.0, None)
    # soft shoulder instead of a hard clip, then sRGB gamma
    img = 1.0 - np.exp(-1.6 * img)
    img = img / (1.0 - math.exp(-1.6))
    img = np.clip(img, 0, 1) ** (1 / 2.2)
    img = img + 0.12 * img * (1 - img) * (2 * img - 1)  # mild S-curve, like a camera's tone curve
    if photometric:
        img = cv2.GaussianBlur(img.astype(np.float32), (0, 0), 0.6)
        img = img + rng.normal(0.0, rng.uniform(0.006, 0.016), img.shape).astype(np.float32)
    out = np.clip(img * 255.0 + 0.5, 0, 255).astype(np.uint8)
    return out[..., ::-1].copy()  # RGB -> BGR for OpenCV


def render_pano(
    home: Home,
    scene: sc.Scene,
    style: Style,
    pano_index: int,
    options: RenderOptions,
) -> Render:
    spec = home.panos[pano_index]
    rng = np.random.default_rng([home.seed, 1000 + pano_index])
    start = sc.camera_region(home, pano_index)
    hits = trace(scene, spec.wTi, home.camera_height_m, start, options.width, options.height)
    radiance, region = shade(
        home, scene, style, hits, spec.wTi, home.camera_height_m, options.height
    )
    image = photograph(radiance, rng, options.photometric, options.auto_exposure)
    return Render(image, hits, region)


# label image codes (see ``label_image``)
LABEL_CODES = {
    "own_floor": 1,
    "other_floor": 2,
    "ceiling": 3,
    "wall": 4,
    "window": 5,
    "door_leaf": 6,
    "furniture": 7,
}


def label_image(scene: sc.Scene, hits: Hits, room: int) -> np.ndarray:
    """(H, W) uint8 semantic labels of a render: the pano's own floor, floor seen through a
    door or opening, ceiling, wall (incl. trim and lintels), window or exterior door, door
    leaf, furniture (sides and tops). Codes in ``LABEL_CODES``."""
    out = np.zeros(hits.kind.shape, dtype=np.uint8)
    floor = hits.kind == FLOOR
    box_top = floor.copy()
    box_top[floor] = scene.reg_kind[hits.index[floor]] == sc.BOXTOP
    out[floor] = LABEL_CODES["other_floor"]
    out[floor & (hits.index == room)] = LABEL_CODES["own_floor"]
    out[box_top] = LABEL_CODES["furniture"]
    out[hits.kind == CEILING] = LABEL_CODES["ceiling"]
    wall = hits.kind == SEGMENT
    material = scene.material[hits.index[wall]]
    codes = np.full(material.shape, LABEL_CODES["wall"], dtype=np.uint8)
    codes[material == sc.LEAF] = LABEL_CODES["door_leaf"]
    codes[material == sc.BOX] = LABEL_CODES["furniture"]
    # the window's glass (not its frame): the height interval of a window segment
    seg = hits.index[wall]
    v = (np.nonzero(wall)[0] + 0.5) / hits.kind.shape[0]
    z = hits.camera_z + hits.distance[wall] * np.tan(cv.row_to_elevation(v))
    glass = (material == sc.WINDOW) & (z >= scene.win_lo[seg]) & (z <= scene.win_hi[seg])
    codes[glass] = LABEL_CODES["window"]
    out[wall] = codes
    return out


def encode_jpeg(image: np.ndarray, quality: int) -> bytes:
    ok, buffer = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise RuntimeError("JPEG encoding failed")
    return buffer.tobytes()
