"""pipeline.validate: images checked whole, in memory that does not grow with the image."""

from __future__ import annotations

import tracemalloc
import zlib

import cv2
import numpy as np
import pytest

from pipeline.validate import InputError, check_panorama, png_is_complete


def _chunk(kind: bytes, body: bytes) -> bytes:
    return len(body).to_bytes(4, "big") + kind + body + zlib.crc32(kind + body).to_bytes(4, "big")


def flat_png(width: int, height: int, depth: int = 8) -> bytes:
    """An RGB PNG of one colour, its rows deflated one at a time (no big array needed)."""
    row = b"\x00" + bytes(width * 3 * depth // 8)
    deflate = zlib.compressobj(1)
    data = b"".join(deflate.compress(row) for _ in range(height)) + deflate.flush()
    header = width.to_bytes(4, "big") + height.to_bytes(4, "big") + bytes([depth, 2, 0, 0, 0])
    return (
        b"\x89PNG\r\n\x1a\n"
        + _chunk(b"IHDR", header)
        + _chunk(b"IDAT", data)
        + _chunk(b"IEND", b"")
    )


def test_a_decompression_bomb_inside_the_pixel_limit_is_checked_in_little_memory() -> None:
    bomb = flat_png(16384, 8192)  # under 2 MB of file for 400 MB of pixels
    assert len(bomb) < 2_000_000
    tracemalloc.start()
    try:
        info = check_panorama(bomb, "big.png")
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert (info.width, info.height) == (16384, 8192)
    assert peak < 32_000_000, peak


@pytest.mark.parametrize("depth", [8, 16])
def test_damaged_or_truncated_pngs_are_refused(depth: int) -> None:
    image = (
        np.random.default_rng(0)
        .integers(0, 255, (256, 512, 3))
        .astype(np.uint8 if depth == 8 else np.uint16)
    )
    png = cv2.imencode(".png", image)[1].tobytes()
    assert png_is_complete(png)
    for damaged in (png[: len(png) * 6 // 10], png[:-40] + bytes(40), png[:100] + b"x" + png[101:]):
        assert not png_is_complete(damaged)
        with pytest.raises(InputError, match="damaged or truncated"):
            check_panorama(damaged, "pano.png")
    # rows that inflate to the wrong size: a header that promises more rows than the data has
    short = flat_png(512, 256)
    taller = short.replace(
        (256).to_bytes(4, "big") + bytes([8, 2]), (300).to_bytes(4, "big") + bytes([8, 2]), 1
    )
    assert not png_is_complete(taller)  # its IHDR CRC no longer matches either
