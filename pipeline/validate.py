"""Checks of a tour's input files, one set for the CLI's loader and the service's uploads.

Panoramas are checked from their bytes: JPEG or PNG by content, the size from the header
before anything is decoded, equirectangular (2:1) and large enough, complete (a JPEG ends
with its end-of-image marker, which libjpeg does not insist on) and decodable. Layout
documents are checked by the very readers the ``layout`` stage uses, so a file the upload
accepts is one the reconstruction reads. Every problem raises :class:`InputError`, a
:class:`TourError` with a stable ``code``, naming the file by the name it was given.
"""

from __future__ import annotations

import json
import math
import zlib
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
    """The whole file of a panorama whose header was read: complete and decodable, in
    memory that does not grow with the image (a PNG of 16384 x 8192 pixels is checked
    without its 400 MB of pixels)."""
    damaged = InputError(
        f"{name}: the {info.kind.upper()} data is damaged or truncated; export it again",
        "undecodable_image",
    )
    if info.kind == "png":
        if not png_is_complete(data):
            raise damaged
        return
    # libjpeg decodes a truncated JPEG with a grey bottom and only a warning: look for its
    # end-of-image marker first.
    if not data.rstrip(b"\x00\r\n ")[-2:] == b"\xff\xd9":
        raise damaged
    # decoded at 1/8 scale: the whole compressed stream is still read, 10x faster, 1/64 of
    # the pixels' memory
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_REDUCED_COLOR_8)
    if image is None or image.size == 0:
        raise damaged


PNG_CHANNELS = {0: 1, 2: 3, 3: 1, 4: 2, 6: 4}  # by colour type
PNG_STEP = 1 << 20  # decompressed bytes held at a time


def _png_pass_bytes(width: int, height: int, bits_per_pixel: int, interlaced: bool) -> list[int]:
    """Bytes of each (Adam7) pass's rows, each row with its filter byte."""
    if not interlaced:
        passes = [(width, height)]
    else:
        passes = [
            (max(0, (width - x0 + dx - 1) // dx), max(0, (height - y0 + dy - 1) // dy))
            for x0, y0, dx, dy in ((0, 0, 8, 8), (4, 0, 8, 8), (0, 4, 4, 8), (2, 0, 4, 4),
                                   (0, 2, 2, 4), (1, 0, 2, 2), (0, 1, 1, 2))
        ]  # fmt: skip
    return [h * (1 + (w * bits_per_pixel + 7) // 8) for w, h in passes if w and h]


def png_is_complete(data: bytes) -> bool:
    """Every chunk whole with its CRC, IHDR first and IEND last, and the image data
    inflating to exactly the rows the header announces (each row's filter byte valid),
    streamed ``PNG_STEP`` bytes at a time."""
    if not data.startswith(PNG_MAGIC):
        return False
    position, header, inflate, expected, seen, ended = len(PNG_MAGIC), None, None, [], 0, False
    row_bytes, filter_at = 0, 0
    while position + 12 <= len(data):
        length = int.from_bytes(data[position : position + 4], "big")
        kind = data[position + 4 : position + 8]
        body = data[position + 8 : position + 8 + length]
        crc = data[position + 8 + length : position + 12 + length]
        if len(body) != length or len(crc) != 4:
            return False
        if zlib.crc32(kind + body) != int.from_bytes(crc, "big"):
            return False
        position += 12 + length
        if header is None:
            if kind != b"IHDR" or length != 13:
                return False
            width, height = int.from_bytes(body[:4], "big"), int.from_bytes(body[4:8], "big")
            depth, colour, interlaced = body[8], body[9], body[12]
            if colour not in PNG_CHANNELS or interlaced not in (0, 1):
                return False
            header = (width, height)
            expected = _png_pass_bytes(width, height, depth * PNG_CHANNELS[colour], interlaced == 1)
            row_bytes = 0 if interlaced else 1 + (width * depth * PNG_CHANNELS[colour] + 7) // 8
            inflate = zlib.decompressobj()
        elif kind == b"IDAT":
            pending = body
            while pending:
                try:
                    out = inflate.decompress(pending, PNG_STEP)
                except zlib.error:
                    return False
                if row_bytes:  # every row starts with a filter type, 0 to 4
                    while filter_at < seen + len(out):
                        if out[filter_at - seen] > 4:
                            return False
                        filter_at += row_bytes
                seen += len(out)
                if seen > sum(expected):
                    return False
                pending = inflate.unconsumed_tail
        elif kind == b"IEND":
            ended = True
            break
    return ended and inflate is not None and inflate.eof and seen == sum(expected)


def finite(values: np.ndarray, where: str, what: str) -> np.ndarray:
    """``values`` as they are, or an InputError where one is NaN or infinite."""
    if not np.all(np.isfinite(values)):
        raise InputError(f"{where}: {what} must be finite numbers (found NaN or infinity)",
                         "invalid_layout")  # fmt: skip
    return values


def number(value: object, where: str, what: str) -> float:
    """A finite JSON number (not a string, a list or a bool)."""
    try:
        converted = float(value) if isinstance(value, int | float) else math.nan
    except OverflowError:  # an integer too large for a float
        converted = math.inf
    if isinstance(value, bool) or not math.isfinite(converted):
        shown = repr(value) if len(repr(value)) <= 40 else f"{repr(value)[:40]}..."
        raise InputError(f"{where}: {what} must be a finite number, got {shown}",
                         "invalid_layout")  # fmt: skip
    return converted


def load_layout_json(data: bytes | str, where: str, expected: str) -> object:
    """A layout file's JSON, refusing NaN and infinity anywhere in it (``NaN``,
    ``Infinity``, or a number too large for a float), whether or not a reader uses that
    field: a layout with one is broken. InputError (``invalid_layout``) naming ``where`` and
    the value's place in the document."""
    found = []

    def parse_float(text: str) -> float:
        value = float(text)  # 1e999 parses to infinity
        if not math.isfinite(value):
            found.append(text)
        return value

    def parse_constant(text: str) -> float:
        found.append(text)
        return float(text)

    try:
        text = data.decode("utf-8") if isinstance(data, bytes) else data
        document = json.loads(text, parse_float=parse_float, parse_constant=parse_constant)
    except RecursionError:
        raise InputError(f"{where}: the JSON is nested too deeply for {expected}",
                         "invalid_layout") from None  # fmt: skip
    except UnicodeDecodeError:
        raise InputError(f"{where}: not UTF-8 text; expected {expected}", "not_json") from None
    except json.JSONDecodeError as error:
        raise InputError(f"{where}: not valid JSON ({error}); expected {expected}",
                         "not_json") from None  # fmt: skip
    if found:
        place, value = _first_non_finite(document)
        kind = "NaN" if math.isnan(value) else "infinite"
        raise InputError(f"{where}: {place} is {kind}; every number must be finite",
                         "invalid_layout")  # fmt: skip
    return document


def _first_non_finite(document: object) -> tuple[str, float]:
    """Where the first NaN or infinity of a parsed document is, as a path (``a.b[2]``)."""
    stack: list[tuple[object, str]] = [(document, "")]
    while stack:
        item, place = stack.pop()
        if isinstance(item, float) and not math.isfinite(item):
            return place or "the document", item
        if isinstance(item, dict):
            stack.extend(
                (v, f"{place}.{k}" if place else str(k)) for k, v in reversed(item.items())
            )
        elif isinstance(item, list):
            stack.extend((item[i], f"{place}[{i}]") for i in range(len(item) - 1, -1, -1))
    raise AssertionError("a non-finite number was parsed but not found")
