"""What real photographs of rooms have and the renders lack, painted onto a training render.

Each is taken from what the real panoramas show beside the renders, and what each costs
the model on held-out synthetic homes is measured by ``bench/layout_probes.py``
(``docs/experiments.md``, "What breaks the model"):

* the nadir patch: real 360 cameras blank, blur or black out the tripod below a row
  that varies from camera to camera (the renders' tripod band starts near 0.94);
* carpet grain on the floor and popcorn texture on the ceiling, pixel-sized;
* lamps and ceiling fans: bright or dark blobs over the upper image;
* furniture, cabinets and appliances standing against the walls, hiding the
  floor-wall boundary (the targets keep the boundary behind them, as ZInD's
  annotations do);
* walls of one room lit differently plane by plane.

The room's geometry, and so every target, is unchanged. Numpy only, one image at a time,
all randomness from the generator passed in (so a training step is reproducible).
"""

from __future__ import annotations

import cv2
import numpy as np

from pipeline.synth.render import LABEL_CODES

FLOOR_CODES = (LABEL_CODES["own_floor"], LABEL_CODES["other_floor"])
CEILING_CODE = LABEL_CODES["ceiling"]
WALL_CODE = LABEL_CODES["wall"]
#: Seed of the cluttered copy of the held-out homes (training's epoch choice, the benchmark).
HELDOUT_SEED = 7


def _nadir(image: np.ndarray, rng: np.random.Generator) -> None:
    h, w, _ = image.shape
    rows = (np.arange(h) + 0.5) / h
    start = rng.uniform(0.86, 0.96)
    # an off-centre patch crosses the rows as a wave around the panorama
    wave = rng.uniform(0.0, 0.015) * np.sin(
        2 * np.pi * (np.arange(w) + 0.5) / w + rng.uniform(0, 6.3)
    )
    softness = rng.uniform(0.003, 0.02)
    mask = np.clip((rows[:, None] - (start + wave)[None, :]) / softness, 0.0, 1.0)[..., None]
    if rng.random() < 0.6:  # blacked out, with a little noise
        fill = rng.uniform(0.0, 0.3) * np.ones(3) * np.exp(0.05 * rng.standard_normal(3))
        fill = fill + 0.02 * rng.standard_normal((h, w, 1))
    else:  # blurred or stretched floor
        fill = cv2.GaussianBlur(image, (0, 0), sigmaX=rng.uniform(4, 12), sigmaY=rng.uniform(2, 6))
        fill = fill * rng.uniform(0.3, 1.0)
    image[:] = image * (1 - mask) + fill * mask


def _grain(
    image: np.ndarray, region: np.ndarray, amplitude: float, rng: np.random.Generator
) -> None:
    h, w, _ = image.shape
    noise = rng.standard_normal((h, w, 1)).astype(np.float32)
    if rng.random() < 0.5:  # grain of two pixels
        noise = cv2.resize(noise[::2, ::2, 0], (w, h), interpolation=cv2.INTER_NEAREST)[..., None]
    image[region] *= 1.0 + amplitude * noise[region]


def _fixtures(image: np.ndarray, rng: np.random.Generator) -> None:
    h, w, _ = image.shape
    rows, cols = np.mgrid[0:h, 0:w]
    for _ in range(int(rng.integers(1, 4))):
        centre_row = h * rng.uniform(0.03, 0.32)
        centre_col = w * rng.uniform()
        radius = h * rng.uniform(0.015, 0.06)
        stretch = rng.uniform(1.0, 4.0)  # fans and lamps near the zenith spread across columns
        dc = (cols - centre_col + w / 2) % w - w / 2
        blob = ((rows - centre_row) / radius) ** 2 + (dc / (radius * stretch)) ** 2 < 1.0
        value = rng.uniform(0.85, 1.0) if rng.random() < 0.5 else rng.uniform(0.05, 0.45)
        image[blob] = value * np.exp(0.1 * rng.standard_normal(3))


def _furniture(image: np.ndarray, floor_v: np.ndarray, rng: np.random.Generator) -> None:
    h, w, _ = image.shape
    for _ in range(int(rng.integers(1, 5))):
        start = int(rng.integers(0, w))
        columns = np.arange(start, start + int(rng.integers(4, 31))) % w
        boundary = floor_v[columns] * h
        top = int(max(boundary.min() - rng.uniform(2, 24), 0))
        bottom = int(min(boundary.max() + rng.uniform(1, 8), h))
        if bottom <= top:
            continue
        colour = rng.uniform(0.05, 0.9) * np.exp(0.15 * rng.standard_normal(3))
        shade = np.linspace(1.0, rng.uniform(0.6, 1.1), bottom - top)[:, None, None]
        image[top:bottom, columns] = colour * shade


def _wall_planes(
    image: np.ndarray, labels: np.ndarray, corner: np.ndarray, rng: np.random.Generator
) -> None:
    peaks = np.nonzero(
        (corner > 0.6) & (corner >= np.roll(corner, 1)) & (corner >= np.roll(corner, -1))
    )[0]
    if len(peaks) < 2:
        return
    gains = np.exp(0.2 * rng.standard_normal(len(peaks)))
    per_column = gains[np.searchsorted(peaks, np.arange(len(corner))) % len(peaks)]
    wall = labels == WALL_CODE
    image[wall] *= np.broadcast_to(per_column[None, :], labels.shape)[wall][:, None]


def add_clutter(
    image: np.ndarray,
    labels: np.ndarray,
    floor_v: np.ndarray,
    corner: np.ndarray,
    rng: np.random.Generator,
) -> np.ndarray:
    """A copy of one render (H, W, 3 float in [0, 1]) with a random share of the clutter
    above; ``labels`` its label image, ``floor_v`` and ``corner`` its column targets."""
    out = image.astype(np.float32, copy=True)
    if rng.random() < 0.7:
        _wall_planes(out, labels, corner, rng)
    floor = np.isin(labels, FLOOR_CODES)
    if rng.random() < 0.5:
        _grain(out, floor, rng.uniform(0.03, 0.2), rng)
    if rng.random() < 0.5:
        _grain(out, labels == CEILING_CODE, rng.uniform(0.02, 0.08), rng)
    if rng.random() < 0.6:
        _fixtures(out, rng)
    if rng.random() < 0.6:
        _furniture(out, floor_v, rng)
    if rng.random() < 0.7:
        _nadir(out, rng)
    return np.clip(out, 0.0, 1.0)


def cluttered_split(split: dict[str, np.ndarray], seed: int) -> np.ndarray:
    """The split's images (uint8 RGB) with clutter, the same for a given seed: the held-out
    robustness set that training and ``bench/layout_benchmark.py`` score."""
    out = np.empty_like(split["images"])
    for k in range(len(out)):
        rng = np.random.default_rng([seed, k])
        image = split["images"][k].astype(np.float32) / 255.0
        cluttered = add_clutter(
            image, split["labels"][k], split["floor_v"][k], split["corner"][k], rng
        )
        out[k] = np.round(cluttered * 255.0).astype(np.uint8)
    return out
