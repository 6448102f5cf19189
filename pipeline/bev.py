"""Stage "bev": orthographic bird's-eye views of each pano's floor and ceiling.

Per pano, once: the floor plane (at -camera height) and the ceiling plane (at
ceiling height - camera height) are textured from the panorama, over a
``EXTENT_M`` x ``EXTENT_M`` square centred on the camera at ``RESOLUTION_M`` per
pixel (the paper's 10 m and 0.02 m). SALVe splats image pixels forward and
densifies them (sparse-to-dense interpolation plus a box-filter support mask);
we sample the other way round: every BEV pixel looks up its own ray in the
panorama (``cv2.remap``), which gives the same texture densely with no holes to
fill. The support mask keeps the pixels that the layout says are floor (inside
the room polygon) and drops the nadir where the tripod stands.

A hypothesis's aligned pair is then a warp of pano b's BEV into pano a's frame
(:func:`warp_to`), never a re-render.
"""

from __future__ import annotations

import contextlib
import functools
import json
import zipfile
from collections.abc import Callable, Iterator, Mapping
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from pipeline import conventions as cv
from pipeline.data import WDO, RoomLayout, StateError, Tour
from pipeline.files import atomic_writer
from pipeline.tour import read_image

EXTENT_M = 10.0
RESOLUTION_M = 0.02
NADIR_RADIUS_M = 0.3


@dataclass
class PanoBEV:
    """Floor and ceiling BEV textures (BGR uint8) and support masks, in the pano's frame.

    Pixel (col, row) has its centre at x = (col + 0.5) * res - extent / 2,
    y = extent / 2 - (row + 0.5) * res: +x to the right, +y up.
    """

    floor: np.ndarray  # (S, S, 3) uint8
    floor_mask: np.ndarray  # (S, S) uint8, 255 where supported
    ceiling: np.ndarray
    ceiling_mask: np.ndarray
    resolution_m: float = RESOLUTION_M
    extent_m: float = EXTENT_M

    @property
    def size(self) -> int:
        return self.floor.shape[0]


def grid_points(size: int, resolution_m: float) -> np.ndarray:
    """(size, size, 2) pano-frame coordinates of BEV pixel centres."""
    half = size * resolution_m / 2.0
    coords = (np.arange(size) + 0.5) * resolution_m
    x = coords - half
    y = half - coords
    return np.stack(np.meshgrid(x, y), axis=-1)


def pixel_from_frame(size: int, resolution_m: float) -> np.ndarray:
    """3x3 affine mapping pano-frame (x, y, 1) to BEV pixel coordinates (col, row, 1)."""
    half = size * resolution_m / 2.0
    return np.array(
        [
            [1.0 / resolution_m, 0.0, half / resolution_m - 0.5],
            [0.0, -1.0 / resolution_m, half / resolution_m - 0.5],
            [0, 0, 1],
        ]
    )


@functools.lru_cache(maxsize=4)
def _grid_polar(size: int, resolution_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(normalised column, horizontal distance) of every BEV pixel centre: the same for
    every pano of a tour, so computed once (read-only)."""
    points = grid_points(size, resolution_m)
    column = cv.azimuth_to_column(np.arctan2(points[..., 1], points[..., 0]))
    distance = np.hypot(points[..., 0], points[..., 1])
    return _read_only(column), _read_only(distance)


@functools.lru_cache(maxsize=8)
def _column_map(size: int, resolution_m: float, width: int) -> np.ndarray:
    column, _ = _grid_polar(size, resolution_m)
    return _read_only((column * width - 0.5).astype(np.float32))


@functools.lru_cache(maxsize=8)
def _plane_maps(
    size: int, resolution_m: float, plane_height_m: float, width: int, height: int
) -> tuple[np.ndarray, np.ndarray]:
    """remap() lookup tables for the BEV grid's points on a horizontal plane at
    ``plane_height_m`` (camera = 0). Cached: a tour's panos share the floor plane's."""
    _, distance = _grid_polar(size, resolution_m)
    row = cv.elevation_to_row(np.arctan2(plane_height_m, distance))
    return _column_map(size, resolution_m, width), _read_only(
        (row * height - 0.5).astype(np.float32)
    )


def _read_only(array: np.ndarray) -> np.ndarray:
    array.flags.writeable = False
    return array


def layout_mask(layout: RoomLayout, size: int, resolution_m: float) -> np.ndarray:
    """255 inside the room polygon (rasterised in BEV pixels), 0 elsewhere."""
    transform = pixel_from_frame(size, resolution_m)
    pixels = layout.polygon @ transform[:2, :2].T + transform[:2, 2]
    mask = np.zeros((size, size), np.uint8)
    cv2.fillPoly(mask, [np.round(pixels * 8).astype(np.int32)], 255, lineType=cv2.LINE_8, shift=3)
    return mask


def pano_bev(
    image: np.ndarray,
    layout: RoomLayout,
    extent_m: float = EXTENT_M,
    resolution_m: float = RESOLUTION_M,
) -> PanoBEV:
    """Floor and ceiling BEV of one pano (BGR image, any 2:1 size)."""
    size = int(round(extent_m / resolution_m))
    height, width = image.shape[:2]
    mask = layout_mask(layout, size, resolution_m)
    mask[_grid_polar(size, resolution_m)[1] < NADIR_RADIUS_M] = 0
    views = []
    for plane in (-layout.camera_height_m, layout.ceiling_height_m - layout.camera_height_m):
        map_x, map_y = _plane_maps(size, resolution_m, float(plane), width, height)
        views.append(cv2.remap(image, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP))
    return PanoBEV(views[0], mask, views[1], mask.copy(), resolution_m, extent_m)


def render_tour_bevs(
    tour: Tour, progress: Callable[[float], None] | None = None, threads: int = 1
) -> dict[str, PanoBEV]:
    """Every pano's BEV, ``threads`` panos at a time: decoding and remapping release the
    GIL, so threads share the work without copying the views between processes."""

    def one(pano) -> PanoBEV:
        return pano_bev(read_image(pano), tour.layouts[pano.pano_id])

    bevs = {}
    with ThreadPoolExecutor(threads) if threads > 1 else contextlib.nullcontext() as pool:
        views = pool.map(one, tour.panos) if pool is not None else map(one, tour.panos)
        for k, (pano, view) in enumerate(zip(tour.panos, views, strict=True)):
            bevs[pano.pano_id] = view
            if progress is not None:
                progress((k + 1) / len(tour.panos))
    return bevs


@functools.cache
def frame_from_pixel(size: int, resolution_m: float) -> np.ndarray:
    """The inverse of :func:`pixel_from_frame` (read-only)."""
    # Cached: warps run thousands of times per tour on a few grid sizes, and the inverse
    # was most of a warp matrix's cost.
    matrix = np.linalg.inv(pixel_from_frame(size, resolution_m))
    matrix.flags.writeable = False
    return matrix


def warp_matrix(
    aTb: np.ndarray, size_in: int, resolution_in: float, size_out: int, resolution_out: float
) -> np.ndarray:
    """2x3 affine from pano b's BEV pixels to pano a's BEV pixels (possibly resampled)."""
    c, s = np.cos(aTb[2]), np.sin(aTb[2])
    a_T_b = np.array([[c, -s, aTb[0]], [s, c, aTb[1]], [0, 0, 1]])
    return (
        pixel_from_frame(size_out, resolution_out)
        @ a_T_b
        @ frame_from_pixel(size_in, resolution_in)
    )[:2]


def warp_to(
    view: np.ndarray,
    aTb: np.ndarray,
    resolution_in: float,
    size_out: int,
    resolution_out: float,
    interpolation: int = cv2.INTER_LINEAR,
) -> np.ndarray:
    """Pano b's BEV ``view`` seen in pano a's frame at the output size and resolution."""
    matrix = warp_matrix(aTb, view.shape[0], resolution_in, size_out, resolution_out)
    return cv2.warpAffine(view, matrix, (size_out, size_out), flags=interpolation, borderValue=0)


def downsample(view: np.ndarray, size_out: int) -> np.ndarray:
    return cv2.resize(view, (size_out, size_out), interpolation=cv2.INTER_AREA)


def hypothesis_preview(
    bev_a: PanoBEV,
    bev_b: PanoBEV,
    aTb: np.ndarray,
    wdo_a: WDO | None = None,
    wdo_b: WDO | None = None,
    names: tuple[str, str] = ("pano a", "pano b"),
    caption: str = "",
) -> np.ndarray:
    """BGR picture of one hypothesis for annotators: floor | ceiling, both panos blended,
    above a legend that names the panos and carries ``caption`` (the type and score).

    Pano b's views are warped into pano a's frame by aTb; where only one pano sees the
    floor its own texture shows, where both do they are averaged, so a right alignment
    looks sharp and a wrong one doubled. The matched W/D/O of a is drawn in green, b's in
    magenta, each camera as a dot.
    """
    size = bev_a.size
    transform = pixel_from_frame(size, bev_a.resolution_m)
    panels = []
    for view, mask in (("floor", "floor_mask"), ("ceiling", "ceiling_mask")):
        image_a = getattr(bev_a, view).astype(np.float32)
        mask_a = getattr(bev_a, mask) > 0
        image_b = warp_to(
            getattr(bev_b, view), aTb, bev_b.resolution_m, size, bev_a.resolution_m
        ).astype(np.float32)
        mask_b = (
            warp_to(
                getattr(bev_b, mask),
                aTb,
                bev_b.resolution_m,
                size,
                bev_a.resolution_m,
                cv2.INTER_NEAREST,
            )
            > 0
        )
        both = (mask_a & mask_b)[..., None]
        blended = np.where(
            both,
            0.5 * (image_a + image_b),
            np.where(mask_a[..., None], image_a, image_b * mask_b[..., None]),
        )
        panel = np.clip(blended, 0, 255).astype(np.uint8)
        for wdo, pose_, colour in (
            (wdo_a, cv.pose(0, 0, 0), (0, 200, 0)),
            (wdo_b, aTb, (200, 0, 200)),
        ):
            centre = cv.transform_points(pose_, np.zeros((1, 2)))[0]
            dot = np.round(centre @ transform[:2, :2].T + transform[:2, 2]).astype(int)
            cv2.circle(panel, tuple(int(v) for v in dot), 5, colour, -1, cv2.LINE_AA)
            if wdo is not None:
                ends = cv.transform_points(pose_, np.stack([wdo.start, wdo.end]))
                pixels = np.round(ends @ transform[:2, :2].T + transform[:2, 2]).astype(int)
                cv2.line(
                    panel,
                    tuple(int(v) for v in pixels[0]),
                    tuple(int(v) for v in pixels[1]),
                    colour,
                    3,
                    cv2.LINE_AA,
                )
        cv2.putText(
            panel, view, (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 1, cv2.LINE_AA
        )
        panels.append(panel)
    picture = np.concatenate(panels, axis=1)
    return np.concatenate([picture, _preview_legend(picture.shape[1], names, caption)], axis=0)


PREVIEW_COLOURS = ((0, 200, 0), (200, 0, 200))  # BGR: pano a green, pano b magenta


def _preview_legend(width: int, names: tuple[str, str], caption: str) -> np.ndarray:
    """The strip under a preview: which colour is which pano, what to look for."""
    strip = np.full((62, width, 3), 255, np.uint8)
    font = cv2.FONT_HERSHEY_SIMPLEX
    x = 10
    for name, colour in zip(names, PREVIEW_COLOURS, strict=True):
        cv2.circle(strip, (x + 6, 18), 6, colour, -1, cv2.LINE_AA)
        cv2.putText(strip, name, (x + 18, 24), font, 0.55, (0, 0, 0), 1, cv2.LINE_AA)
        x += 30 + cv2.getTextSize(name, font, 0.55, 1)[0][0]
    cv2.putText(strip, caption, (x + 10, 24), font, 0.55, (0, 0, 0), 1, cv2.LINE_AA)
    hint = "dot: camera, line: matched object; sharp = right, doubled = wrong"
    cv2.putText(strip, hint, (10, 50), font, 0.45, (80, 80, 80), 1, cv2.LINE_AA)
    return strip


# ------------------------------------------------------------------ on disk

#: The BEV stage's file: a zip of ``<pano_id>/<plane>.npy`` arrays (NumPy's npz layout,
#: deflated at level 1) with ``meta.json`` naming the format, its version and each pano's
#: grid, so a reader loads only the panos it needs (a preview reads two of them).
BEV_FORMAT = "panoplan-bev"
BEV_FORMAT_VERSION = 1
BEV_PLANES = ("floor", "floor_mask", "ceiling", "ceiling_mask")


def save_bevs(path: Path, bevs: dict[str, PanoBEV]) -> None:
    """Write every pano's BEV to one archive, atomically."""
    meta = {
        "format": BEV_FORMAT,
        "version": BEV_FORMAT_VERSION,
        "panos": {
            p: {"resolution_m": b.resolution_m, "extent_m": b.extent_m} for p, b in bevs.items()
        },
    }
    with atomic_writer(path) as handle:
        with zipfile.ZipFile(handle, "w", zipfile.ZIP_DEFLATED, compresslevel=1) as archive:
            archive.writestr("meta.json", json.dumps(meta))
            for pano_id, view in bevs.items():
                for plane in BEV_PLANES:
                    with archive.open(f"{pano_id}/{plane}.npy", "w", force_zip64=True) as out:
                        np.lib.format.write_array(out, np.ascontiguousarray(getattr(view, plane)))


class BevArchive(Mapping[str, PanoBEV]):
    """The BEV stage's file as a read-only mapping pano_id -> :class:`PanoBEV`, each pano
    read on first use and kept."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        try:
            with zipfile.ZipFile(self.path) as archive:
                meta = json.loads(archive.read("meta.json"))
        except (OSError, KeyError, ValueError, zipfile.BadZipFile) as error:
            raise StateError(f"{self.path}: not a BEV archive ({error})") from None
        if meta.get("format") != BEV_FORMAT or meta.get("version") != BEV_FORMAT_VERSION:
            raise StateError(
                f"{self.path}: a stage result of another panoplan version; run again without "
                "--resume (or restart the job from scratch)"
            )
        self._grids: dict[str, dict] = meta["panos"]
        self._loaded: dict[str, PanoBEV] = {}

    def __getitem__(self, pano_id: str) -> PanoBEV:
        if pano_id not in self._loaded:
            grid = self._grids[pano_id]  # KeyError for an unknown pano, as a mapping should
            with zipfile.ZipFile(self.path) as archive:
                planes = {}
                for plane in BEV_PLANES:
                    with archive.open(f"{pano_id}/{plane}.npy") as member:
                        planes[plane] = np.lib.format.read_array(member)
            self._loaded[pano_id] = PanoBEV(**planes, **grid)
        return self._loaded[pano_id]

    def __iter__(self) -> Iterator[str]:
        return iter(self._grids)

    def __len__(self) -> int:
        return len(self._grids)
