"""Checks of a tour's input files, one set for the CLI's loader and the service's uploads.

Panoramas are checked from their bytes: JPEG or PNG by content, the size from the header
before anything is decoded, equirectangular (2:1) and large enough, complete (a JPEG ends
with its end-of-image marker, which libjpeg does not insist on) and decodable. Layout
documents are checked by the very readers the ``layout`` stage uses, so a file the upload
accepts is one the reconstruction reads. Every problem raises :class:`InputError`, a
:class:`TourError` with a stable ``code``, naming the file by the name it was given.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from pipeline.data import TourError

JPEG_MAGIC = b"\xff\xd8\xff"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
MIN_IMAGE_SIZE = (512, 256)
# JPEG start-of-frame markers (baseline, progressive, lossless, arithmetic): they carry the size.
_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}


class InputError(TourError):
    """A refused input file; ``code`` says which check refused it."""

    def __init__(self, message: str, code: str) -> None:
        super().__init__(message)
        self.code = code


@dataclass(frozen=True)
class ImageInfo:
    kind: str  # "jpeg" | "png"
    width: int
    height: int


def sniff(data: bytes) -> str | None:
    if data.startswith(JPEG_MAGIC):
        return "jpeg"
    if data.startswith(PNG_MAGIC):
        return "png"
    return None


def image_size(data: bytes, kind: str) -> tuple[int, int] | None:
    """(width, height) from the header alone, before anything is decoded."""
    if kind == "png":
        if len(data) < 24 or data[12:16] != b"IHDR":
            return None
        return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
    i = 2
    while i + 9 < len(data):
        if data[i] != 0xFF:
            return None
        marker = data[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker in _SOF:
            height = int.from_bytes(data[i + 5 : i + 7], "big")
            width = int.from_bytes(data[i + 7 : i + 9], "big")
            return width, height
        if marker == 0xD8 or 0xD0 <= marker <= 0xD7 or marker == 0x01:
            i += 2
            continue
        i += 2 + int.from_bytes(data[i + 2 : i + 4], "big")
    return None


def panorama_header(data: bytes, name: str) -> ImageInfo:
    """Kind and size from the first bytes; refuses what is no JPEG or PNG panorama."""
    kind = sniff(data)
    if kind is None:
        raise InputError(
            f"{name}: the content is neither JPEG nor PNG; only JPEG and PNG panoramas are "
            "accepted",
            "unsupported_media_type",
        )
    size = image_size(data, kind)
    if size is None or min(size) <= 0:
        raise InputError(
            f"{name}: no valid {kind.upper()} header (image size not found); export it again",
            "undecodable_image",
        )
    width, height = size
    if width != 2 * height:
        raise InputError(
            f"{name}: {width}x{height} is not an equirectangular panorama; width must be "
            "twice the height",
            "not_a_panorama",
        )
    if width < MIN_IMAGE_SIZE[0]:
        raise InputError(
            f"{name}: {width}x{height} is too small; at least "
            f"{MIN_IMAGE_SIZE[0]}x{MIN_IMAGE_SIZE[1]} is needed",
            "not_a_panorama",
        )
    return ImageInfo(kind, width, height)


def check_panorama(data: bytes, name: str) -> ImageInfo:
    """:func:`panorama_header`, then the whole file: complete and decodable."""
    info = panorama_header(data, name)
    check_complete(data, name, info)
    return info


def check_complete(data: bytes, name: str, info: ImageInfo) -> None:
    """The whole file of a panorama whose header was read: complete and decodable."""
    # libjpeg decodes a truncated JPEG with a grey bottom and only a warning: look for its
    # end-of-image marker first.
    truncated = info.kind == "jpeg" and not data.rstrip(b"\x00\r\n ")[-2:] == b"\xff\xd9"
    # A JPEG is decoded at 1/8 scale: the whole compressed stream is still read, 10x faster.
    flags = cv2.IMREAD_REDUCED_COLOR_8 if info.kind == "jpeg" else cv2.IMREAD_UNCHANGED
    image = None if truncated else cv2.imdecode(np.frombuffer(data, np.uint8), flags)
    if image is None or image.size == 0:
        raise InputError(
            f"{name}: the {info.kind.upper()} data is damaged or truncated; export it again",
            "undecodable_image",
        )


def finite(values: np.ndarray, where: str, what: str) -> np.ndarray:
    """``values`` as they are, or an InputError where one is NaN or infinite."""
    if not np.all(np.isfinite(values)):
        raise InputError(f"{where}: {what} must be finite numbers (found NaN or infinity)",
                         "invalid_layout")  # fmt: skip
    return values


def number(value: object, where: str, what: str) -> float:
    """A finite JSON number (not a string, a list or a bool)."""
    if isinstance(value, bool) or not isinstance(value, int | float) or not np.isfinite(value):
        raise InputError(f"{where}: {what} must be a finite number, got {value!r}",
                         "invalid_layout")  # fmt: skip
    return float(value)
