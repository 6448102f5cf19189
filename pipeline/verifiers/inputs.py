"""What a learned verifier sees of a hypothesis, prepared the same way at run time and in
training: the aligned bird's-eye views of both panos and the geometric features."""

from __future__ import annotations

from collections.abc import Mapping

import cv2
import numpy as np

from pipeline import bev as bev_lib
from pipeline import conventions as cv
from pipeline.bev import PanoBEV
from pipeline.data import Tour, TourError
from pipeline.hypotheses import Hypotheses
from pipeline.verifiers.geometric import DOOR_VIEW_COLOUR_FEATURES, FEATURES, geometric_features

#: The optional second model input: per hypothesis, the geometric verifier's features
#: (layout overlap, free-space penetration, W/D/O agreement, BEV correlation) plus its
#: rotation case and W/D/O type, one-hot. What a 9.6 m, 0.15 m/px view shows only as a few
#: pixels (a wall cutting through the other room) is one number here. A model card names
#: the ones its model takes, in order; these are the names the pipeline can compute.
GEOMETRY_INPUTS = (*FEATURES, *DOOR_VIEW_COLOUR_FEATURES, "case_180", *cv.WDO_TYPES)


def geometry_inputs(
    hypotheses: Hypotheses, tour: Tour, bevs: Mapping[str, PanoBEV], names: tuple[str, ...]
) -> np.ndarray:
    """(n, len(names)) float32: the named GEOMETRY_INPUTS, in the order given."""
    unknown = [name for name in names if name not in GEOMETRY_INPUTS]
    if unknown:
        raise TourError(f"geometry inputs: unknown {unknown}; known: {list(GEOMETRY_INPUTS)}")
    colour = any(name in DOOR_VIEW_COLOUR_FEATURES for name in names)
    features = geometric_features(hypotheses, tour, bevs, door_view_colour=colour)
    columns = list(FEATURES) + (list(DOOR_VIEW_COLOUR_FEATURES) if colour else [])
    kinds = {"case_180": hypotheses.rotation_case == 180}
    kinds.update({t: hypotheses.wdo_type == t for t in cv.WDO_TYPES})
    table = np.zeros((len(hypotheses), len(names)), np.float32)
    for j, name in enumerate(names):
        table[:, j] = kinds[name] if name in kinds else features[:, columns.index(name)]
    return table


VIEWS = ("floor_a", "floor_b", "ceiling_a", "ceiling_b", "floor_mask_a", "floor_mask_b")
#: The same views, finer, on a crop centred on pano a's matched W/D/O (``door_resolution_m``).
DOOR_VIEWS = tuple(f"door_{view}" for view in VIEWS)
DEFAULT_DOOR_RESOLUTION_M = 0.05


def wdo_centres(hypotheses: Hypotheses, layouts: dict) -> np.ndarray:
    """(n, 2) centre of pano a's matched W/D/O, in pano a's frame (metres)."""
    ids = hypotheses.pano_ids
    out = np.zeros((len(hypotheses), 2))
    for k in range(len(hypotheses)):
        out[k] = layouts[ids[hypotheses.pano_a[k]]].wdos[int(hypotheses.wdo_a[k])].centre
    return out


def verifier_inputs(
    hypotheses: Hypotheses,
    bevs: Mapping[str, PanoBEV],
    size: int,
    resolution_m: float,
    channels: list[str],
    layouts: dict | None = None,
    door_resolution_m: float | None = None,
    cache: dict | None = None,
    raw: bool = False,
) -> np.ndarray:
    """(n, 3 * len(channels) or 1 per mask, size, size) float32 in [0, 1]: each hypothesis's aligned views
    (``raw``: the uint8 pixel values, 0..255, for a caller that maps them itself).

    ``cache``: a dict kept across calls on one tour's batches, so that each pano's planes
    are downsampled, and its own views drawn, once per tour and not once per batch.

    Views a are pano a's BEVs resampled to (size, resolution); views b are pano
    b's BEVs warped by aTb into a's frame. Colour views are RGB. ``door_*`` views
    are the same at ``door_resolution_m``, centred on pano a's matched W/D/O
    (its centre from ``layouts``, the tour's layouts, which they need).
    """
    unknown = [c for c in channels if c not in VIEWS + DOOR_VIEWS]
    if unknown:
        raise TourError(
            f"model card: unknown input channel(s) {unknown}; known: {list(VIEWS + DOOR_VIEWS)}"
        )
    door = any(c.startswith("door_") for c in channels)
    if door and layouts is None:
        raise TourError("verifier inputs: door_* channels need the tour's layouts")
    door_resolution = float(door_resolution_m or DEFAULT_DOOR_RESOLUTION_M)
    centres = wdo_centres(hypotheses, layouts) if door else None
    ids = hypotheses.pano_ids
    # Each pano's planes are first area-downsampled once to twice the output
    # resolution: warping the 0.02 m BEV straight to a coarse grid would alias its
    # texture (one source pixel in 7), and warping a small source is faster.
    cache = {} if cache is None else cache
    small_cache: dict[tuple[str, str, float], np.ndarray] = cache.setdefault("small", {})
    own_cache: dict[tuple, np.ndarray] = cache.setdefault("own", {})

    def small(pano: str, attribute: str, work_resolution: float) -> np.ndarray:
        key = (pano, attribute, work_resolution)
        if key not in small_cache:
            bev = bevs[pano]
            source = getattr(bev, attribute)
            if work_resolution <= bev.resolution_m * 1.25:
                small_cache[key] = source  # already about as fine: no resampling
            else:
                side = max(1, int(round(source.shape[0] * bev.resolution_m / work_resolution)))
                small_cache[key] = cv2.resize(source, (side, side), interpolation=cv2.INTER_AREA)
        return small_cache[key]

    def warp(pano: str, attribute: str, pose: np.ndarray, resolution: float) -> np.ndarray:
        source = small(pano, attribute, resolution / 2.0)
        bev = bevs[pano]
        source_resolution = bev.resolution_m * getattr(bev, attribute).shape[0] / source.shape[0]
        return bev_lib.warp_to(source, pose, source_resolution, size, resolution)

    widths = [1 if "mask" in c else 3 for c in channels]
    offsets = np.cumsum([0, *widths])
    # Written in place into one uint8 block, scaled to float once: no per-row copies.
    out = np.empty((len(hypotheses), offsets[-1], size, size), np.uint8)
    for k in range(len(hypotheses)):
        a, b = ids[hypotheses.pano_a[k]], ids[hypotheses.pano_b[k]]
        for channel, start, width in zip(channels, offsets, widths, strict=False):
            fine = channel.startswith("door_")
            attribute, side = channel.removeprefix("door_").rsplit("_", 1)
            resolution = door_resolution if fine else resolution_m
            # A crop centred on c in a's frame is the frame a moved by c (no rotation).
            centre = centres[k] if fine else np.zeros(2)
            if side == "a":
                key = (a, attribute, int(hypotheses.wdo_a[k])) if fine else (a, attribute)
                if key not in own_cache:
                    own_cache[key] = warp(a, attribute, np.array([*-centre, 0.0]), resolution)
                view = own_cache[key]
            else:
                pose = np.array([*(hypotheses.aTb[k, :2] - centre), hypotheses.aTb[k, 2]])
                view = warp(b, attribute, pose, resolution)
            if width == 3:
                out[k, start : start + 3] = view[..., ::-1].transpose(2, 0, 1)
            else:
                out[k, start] = view
    if not len(hypotheses):
        return np.zeros((0, 0, size, size), np.uint8 if raw else np.float32)
    return out if raw else out.astype(np.float32) / np.float32(255.0)
