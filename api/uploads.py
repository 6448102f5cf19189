"""Checking and storing uploads: images by content, layout JSON, tour zips.

Everything is written into a staging folder first and moved into the job's folder
in one rename at the end, so a refused upload leaves nothing behind. Single files
(incremental PUTs) are written to a temporary name and renamed over the target.
"""

from __future__ import annotations

import hashlib
import os
import re
import shutil
import stat
import uuid
import zipfile
import zlib
from pathlib import Path, PurePosixPath

from api.errors import ApiError, insufficient_storage
from core.config import Settings
from pipeline import files, validate
from pipeline.data import TourError
from pipeline.tour import check_horizon_net_document, check_zind_document
from pipeline.validate import ImageInfo

PANO_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,150}\.(jpg|jpeg|png)$", re.IGNORECASE)
LAYOUT_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,150}\.json$", re.IGNORECASE)
JOB_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_-]{0,63}$")
ZIND_NAME = "zind_data.json"


def check_pano_name(name: str) -> str:
    if not PANO_NAME.match(name) or ".." in name:
        raise ApiError(
            422,
            "invalid_filename",
            f"pano name {name!r} is not allowed: use letters, digits, '.', '_' or '-' "
            "and end it with .jpg, .jpeg or .png",
            {"filename": name},
        )
    return name


def check_image(data: bytes, name: str, settings: Settings) -> ImageInfo:
    """Within the size limits, JPEG or PNG by content and by name, and a whole
    equirectangular panorama (``pipeline.validate``, as the CLI checks it)."""
    if len(data) > settings.max_image_bytes:
        raise ApiError(
            413,
            "image_too_large",
            f"{name}: {len(data)} bytes is over the limit of {settings.max_image_bytes} bytes "
            "per image (PANOPLAN_MAX_IMAGE_BYTES); re-encode it smaller",
            {"filename": name, "bytes": len(data), "limit": settings.max_image_bytes},
        )
    kind = validate.sniff(data)
    if kind is None:
        raise ApiError(
            415,
            "unsupported_media_type",
            f"{name}: the content is neither JPEG nor PNG; only JPEG and PNG panoramas are accepted",
            {"filename": name},
        )
    suffix = name.rsplit(".", 1)[-1].lower()
    if (suffix == "png") != (kind == "png"):
        raise ApiError(
            415,
            "unsupported_media_type",
            f"{name}: the content is {kind.upper()} but the name ends .{suffix}; rename it",
            {"filename": name, "content": kind},
        )
    try:
        header = validate.panorama_header(data, name)
    except validate.InputError as error:
        raise ApiError(422, error.code, str(error), {"filename": name}) from None
    if header.width * header.height > settings.max_image_pixels:
        raise ApiError(
            413,
            "image_too_large",
            f"{name}: {header.width}x{header.height} is over the limit of "
            f"{settings.max_image_pixels} pixels per image (PANOPLAN_MAX_IMAGE_PIXELS); "
            "downscale it",
            {"filename": name, "width": header.width, "height": header.height},
        )
    try:
        validate.check_complete(data, name, header)
    except validate.InputError as error:
        raise ApiError(422, error.code, str(error), {"filename": name}) from None
    return header


def layout_target(name: str) -> str:
    """Where a layout file goes in the tour: zind_data.json at the root, else horizon_net/."""
    if name == ZIND_NAME:
        return ZIND_NAME
    if not LAYOUT_NAME.match(name) or ".." in name:
        raise ApiError(
            422,
            "invalid_filename",
            f"layout name {name!r} is not allowed: send zind_data.json or <pano stem>.json",
            {"filename": name},
        )
    return f"horizon_net/{name}"


def check_layout(data: bytes, name: str, settings: Settings) -> str:
    target = layout_target(name)
    if len(data) > settings.max_layout_bytes:
        raise ApiError(
            413,
            "layout_too_large",
            f"{name}: {len(data)} bytes is over the limit of {settings.max_layout_bytes} bytes "
            "per layout file (PANOPLAN_MAX_LAYOUT_BYTES)",
            {"filename": name},
        )
    try:
        value = validate.load_layout_json(data, name, "ZInD zind_data.json or HorizonNet JSON")
    except validate.InputError as error:
        if error.code == "not_json":
            raise ApiError(415, "unsupported_media_type", str(error), {"filename": name}) from None
        raise ApiError(422, "invalid_layout", str(error), {"filename": name}) from None
    try:
        if target == ZIND_NAME:
            check_zind_document(value, name)
        else:
            check_horizon_net_document(value, name)
    except TourError as error:
        raise ApiError(422, "invalid_layout", str(error), {"filename": name}) from None
    return target


def sha256_hex(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


# SHA-256 of stored files by (path, mtime, size): listing 200 panos must not re-read 8 GB.
_digests: dict[tuple[str, int, int], str] = {}


def _file_key(path: Path) -> tuple[str, int, int]:
    info = path.stat()
    return (str(path), info.st_mtime_ns, info.st_size)


def remember_sha256(path: Path, digest: str) -> None:
    if len(_digests) > 100_000:
        _digests.clear()
    _digests[_file_key(path)] = digest


def file_sha256(path: Path) -> str:
    key = _file_key(path)
    digest = _digests.get(key)
    if digest is None:
        digest = _digests[key] = files.file_sha256(path)
    return digest


def check_free_space(settings: Settings, incoming: int) -> None:
    """507 where writing ``incoming`` bytes would leave less than ``min_free_bytes`` free."""
    if shutil.disk_usage(settings.data_dir).free - incoming < settings.min_free_bytes:
        raise insufficient_storage()


class Staging:
    """A private folder that becomes the job's tour folder in one rename, or vanishes."""

    def __init__(self, settings: Settings):
        settings.staging_dir.mkdir(parents=True, exist_ok=True)
        self.settings = settings
        self.root = settings.staging_dir / uuid.uuid4().hex
        (self.root / "panos").mkdir(parents=True)

    def write(self, relative: str, data: bytes) -> None:
        check_free_space(self.settings, len(data))
        path = self.root / relative
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(data)

    def move_to(self, tour_dir: Path) -> None:
        tour_dir.parent.mkdir(parents=True, exist_ok=True)
        os.rename(self.root, tour_dir)

    def discard(self) -> None:
        shutil.rmtree(self.root, ignore_errors=True)


def _zip_refusal(message: str, name: str | None = None) -> ApiError:
    return ApiError(422, "unsafe_zip", message, {"entry": name} if name else None)


def _read_entry(archive: zipfile.ZipFile, entry: zipfile.ZipInfo, name: str) -> bytes:
    """One entry's bytes (at most its header's size, CRC checked), or a 422 naming it."""
    if entry.flag_bits & 0x1:
        raise ApiError(
            422, "damaged_zip", f"tour zip entry {name!r} is encrypted; send it unencrypted",
            {"entry": name},
        )  # fmt: skip
    try:
        return archive.read(entry)
    except NotImplementedError:
        problem = "uses a compression method this server cannot read; use deflate or store"
    except (zipfile.BadZipFile, zlib.error, EOFError, RuntimeError, ValueError) as error:
        problem = f"is damaged ({error}); zip the tour again"
    raise ApiError(422, "damaged_zip", f"tour zip entry {name!r} {problem}", {"entry": name})


def extract_tour_zip(path: Path, staging: Staging, settings: Settings) -> tuple[int, int]:
    """Unpack a tour zip into staging, checking every entry; returns (panos, bytes)."""
    try:
        archive = zipfile.ZipFile(path)
    except zipfile.BadZipFile:
        raise ApiError(415, "unsupported_media_type", "tour: not a zip file") from None
    with archive:
        entries = archive.infolist()
        if len(entries) > settings.max_zip_entries:
            raise ApiError(
                413,
                "zip_too_many_entries",
                f"tour zip has {len(entries)} entries, over the limit of "
                f"{settings.max_zip_entries} (PANOPLAN_MAX_ZIP_ENTRIES)",
            )
        total = sum(entry.file_size for entry in entries)
        if total > settings.max_zip_uncompressed_bytes:
            raise ApiError(
                413,
                "zip_too_large",
                f"tour zip unpacks to {total} bytes, over the limit of "
                f"{settings.max_zip_uncompressed_bytes} (PANOPLAN_MAX_ZIP_UNCOMPRESSED_BYTES)",
            )
        names = []
        for entry in entries:
            name = entry.filename
            mode = entry.external_attr >> 16
            if stat.S_ISLNK(mode):
                raise _zip_refusal(f"tour zip entry {name!r} is a link; links are refused", name)
            pure = PurePosixPath(name.replace("\\", "/"))
            drive = bool(pure.parts) and ":" in pure.parts[0]  # C:/... on Windows zips
            if pure.is_absolute() or ".." in pure.parts or drive:
                raise _zip_refusal(
                    f"tour zip entry {name!r} escapes the tour directory; "
                    "use relative paths without '..'",
                    name,
                )
            if not entry.is_dir():
                names.append((entry, pure))
        # A zip of the folder itself (tour/panos/...) or of its content (panos/...).
        tops = {pure.parts[0] for _, pure in names if len(pure.parts) > 1}
        strip = 1 if len(tops) == 1 and not any(p.parts[0] == "panos" for _, p in names) else 0
        panos = 0
        size = 0
        for entry, pure in names:
            parts = pure.parts[strip:]
            if not parts or parts[-1].startswith(".") or "__MACOSX" in parts:
                continue
            if len(parts) == 2 and parts[0] == "panos":
                kind = "pano"
                limit, setting = settings.max_image_bytes, "PANOPLAN_MAX_IMAGE_BYTES"
            elif parts == (ZIND_NAME,) or (len(parts) == 2 and parts[0] == "horizon_net"):
                kind = "layout"
                limit, setting = settings.max_layout_bytes, "PANOPLAN_MAX_LAYOUT_BYTES"
            else:
                continue  # anything else in the zip (READMEs, thumbnails) is not even read
            name = "/".join(parts)
            if entry.file_size > limit:
                # Checked on the header, before anything is unpacked into memory.
                raise ApiError(
                    413,
                    "image_too_large" if kind == "pano" else "layout_too_large",
                    f"{name}: {entry.file_size} bytes is over the limit of {limit} ({setting})",
                    {"entry": name},
                )
            data = _read_entry(archive, entry, name)
            size += len(data)
            if size > settings.max_zip_uncompressed_bytes:
                raise ApiError(
                    413, "zip_too_large", "tour zip unpacks to more than its header says"
                )
            if kind == "pano":
                check_pano_name(parts[1])
                check_image(data, name, settings)
                panos += 1
                if panos > settings.max_panos:
                    raise too_many_panos(settings, panos)
                staging.write(f"panos/{parts[1]}", data)
            elif parts == (ZIND_NAME,):
                check_layout(data, ZIND_NAME, settings)
                staging.write(ZIND_NAME, data)
            else:
                staging.write(check_layout(data, parts[1], settings), data)
        return panos, size


def too_many_panos(settings: Settings, count: int) -> ApiError:
    return ApiError(
        413,
        "too_many_panos",
        f"{count} panoramas is over the limit of {settings.max_panos} per job (PANOPLAN_MAX_PANOS)",
        {"count": count, "limit": settings.max_panos},
    )


def duplicate_stems(names: list[str]) -> list[str]:
    seen: dict[str, str] = {}
    clashes = []
    for name in names:
        stem = name.rsplit(".", 1)[0]
        if stem in seen:
            clashes.append(f"{seen[stem]} / {name}")
        seen[stem] = name
    return clashes
