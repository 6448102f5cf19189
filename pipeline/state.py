"""Stage results on disk: one versioned zip per result, JSON for the structure and ``.npy``
members for the arrays, no pickles.

A result is a tree of the pipeline's own dataclasses and pydantic models, dicts, lists,
tuples, numpy arrays and scalars, paths and shapely geometries. :func:`save_state` writes
``state.json`` (the tree, with each array replaced by its member's index) and
``arrays/<i>.npy``; :func:`load_state` rebuilds it. Only the types in :data:`TYPES` can be
rebuilt and arrays are read with ``allow_pickle=False``, so reading a job's state runs no
code that the file names. A file of another format version is refused, never misread.
"""

from __future__ import annotations

import dataclasses
import io
import json
import zipfile
from enum import Enum
from pathlib import Path, PurePath
from typing import Any

import numpy as np
import shapely
from pydantic import BaseModel
from shapely.geometry.base import BaseGeometry

from pipeline import assemble, data, hypotheses, options, posegraph, stitch, verify
from pipeline.data import StateError
from pipeline.files import atomic_writer

__all__ = ["STATE_FORMAT", "STATE_VERSION", "StateError", "load_state", "save_state"]

STATE_FORMAT = "panoplan-stage-result"
STATE_VERSION = 2
#: Arrays of at most this many numbers are written inside ``state.json``.
INLINE_MAX = 64

#: The classes a stage result may hold, by name; nothing else is rebuilt.
TYPES: dict[str, type] = {
    cls.__qualname__: cls
    for cls in (
        data.WDO,
        data.RoomLayout,
        data.Pano,
        data.GroundTruth,
        data.Tour,
        hypotheses.Hypotheses,
        verify.ScoredHypotheses,
        assemble.AssemblyResult,
        assemble.Arrangement,
        assemble.Cluster,
        posegraph.PairEdge,
        posegraph.PoseGraphResult,
        stitch.Room,
        stitch.Floorplan,
        options.ReconstructOptions,
        options.GeoReference,
    )
}


def save_state(path: Path, value: Any) -> None:
    """Write ``value`` to ``path`` atomically."""
    arrays: list[np.ndarray] = []
    tree = _encode(value, arrays)
    document = {"format": STATE_FORMAT, "version": STATE_VERSION, "value": tree}
    with atomic_writer(path) as handle:
        with zipfile.ZipFile(handle, "w", zipfile.ZIP_DEFLATED, compresslevel=1) as archive:
            archive.writestr("state.json", json.dumps(document, separators=(",", ":")))
            for index, array in enumerate(arrays):
                with archive.open(f"arrays/{index}.npy", "w", force_zip64=True) as out:
                    np.lib.format.write_array(out, array, allow_pickle=False)


def load_state(path: Path) -> Any:
    """Read what :func:`save_state` wrote; :class:`StateError` for anything else."""
    try:
        with zipfile.ZipFile(path) as archive:
            document = json.loads(archive.read("state.json"))
            if not isinstance(document, dict) or document.get("format") != STATE_FORMAT:
                raise StateError(f"{path}: not a panoplan stage result")
            if document.get("version") != STATE_VERSION:
                raise StateError(
                    f"{path}: a stage result of format version {document.get('version')!r}, "
                    f"this panoplan reads version {STATE_VERSION}; run again without --resume "
                    "(or restart the job from scratch)"
                )

            def array(index: int) -> np.ndarray:
                raw = archive.read(f"arrays/{index}.npy")
                return np.lib.format.read_array(io.BytesIO(raw), allow_pickle=False)

            return _decode(document["value"], array)
    except StateError:
        raise
    except (OSError, KeyError, ValueError, TypeError, zipfile.BadZipFile) as error:
        raise StateError(f"{path}: not a readable panoplan stage result ({error})") from None


def _encode(value: Any, arrays: list[np.ndarray]) -> Any:
    if value is None or isinstance(value, (bool, str)) or type(value) in (int, float):
        return value
    if isinstance(value, np.ndarray):
        if value.dtype.hasobject:
            return {"$list_array": [_encode(v, arrays) for v in value.tolist()]}
        if value.size <= INLINE_MAX and value.dtype.kind in "biuf":
            # Small arrays inline (JSON floats round-trip exactly): a zip member each would
            # be mostly headers.
            return {"$inline": value.dtype.str, "shape": value.shape, "v": value.ravel().tolist()}
        arrays.append(np.ascontiguousarray(value))
        return {"$array": len(arrays) - 1}
    if isinstance(value, np.generic):
        return {"$scalar": value.dtype.str, "v": value.item()}
    if isinstance(value, Enum):
        return {"$enum": _type_name(type(value)), "v": value.value}
    if isinstance(value, BaseModel):
        return {"$model": _type_name(type(value)), "v": value.model_dump(mode="json")}
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        fields = {
            f.name: _encode(getattr(value, f.name), arrays) for f in dataclasses.fields(value)
        }
        return {"$type": _type_name(type(value)), "v": fields}
    if isinstance(value, dict):
        if all(isinstance(k, str) and not k.startswith("$") for k in value):
            return {k: _encode(v, arrays) for k, v in value.items()}
        return {"$dict": [[_encode(k, arrays), _encode(v, arrays)] for k, v in value.items()]}
    if isinstance(value, list):
        return [_encode(v, arrays) for v in value]
    if isinstance(value, tuple):
        return {"$tuple": [_encode(v, arrays) for v in value]}
    if isinstance(value, PurePath):
        return {"$path": str(value)}
    if isinstance(value, BaseGeometry):
        return {"$wkb": shapely.to_wkb(value, hex=True)}
    raise TypeError(f"a stage result cannot hold a {type(value).__module__}.{type(value).__name__}")


def _type_name(cls: type) -> str:
    name = cls.__qualname__
    if TYPES.get(name) is not cls:
        raise TypeError(f"a stage result cannot hold a {cls.__module__}.{name}; add it to TYPES")
    return name


def _decode(tree: Any, array: Any) -> Any:
    if isinstance(tree, list):
        return [_decode(v, array) for v in tree]
    if not isinstance(tree, dict):
        return tree
    if "$array" in tree:
        return array(tree["$array"])
    if "$inline" in tree:
        return np.array(tree["v"], dtype=np.dtype(tree["$inline"])).reshape(tree["shape"])
    if "$type" in tree:
        cls = _known(tree["$type"])
        # Rebuilt field by field, as written: __init__ and __post_init__ ran when it was made.
        obj = object.__new__(cls)
        for name, v in tree["v"].items():
            object.__setattr__(obj, name, _decode(v, array))
        # a field added since it was written, with a default, reads as that default
        for f in dataclasses.fields(cls):
            if f.name in tree["v"]:
                continue
            if f.default_factory is not dataclasses.MISSING:
                object.__setattr__(obj, f.name, f.default_factory())
            elif f.default is not dataclasses.MISSING:
                object.__setattr__(obj, f.name, f.default)
        return obj
    if "$model" in tree:
        return _known(tree["$model"]).model_validate(tree["v"])
    if "$scalar" in tree:
        return np.dtype(tree["$scalar"]).type(tree["v"])
    if "$tuple" in tree:
        return tuple(_decode(v, array) for v in tree["$tuple"])
    if "$dict" in tree:
        return {_decode(k, array): _decode(v, array) for k, v in tree["$dict"]}
    if "$list_array" in tree:
        items = [_decode(v, array) for v in tree["$list_array"]]
        out = np.empty(len(items), dtype=object)
        out[:] = items
        return out
    if "$path" in tree:
        return Path(tree["$path"])
    if "$wkb" in tree:
        return shapely.from_wkb(tree["$wkb"])
    if "$enum" in tree:
        return _known(tree["$enum"])(tree["v"])
    return {k: _decode(v, array) for k, v in tree.items()}


def _known(name: Any) -> type:
    cls = TYPES.get(name) if isinstance(name, str) else None
    if cls is None:
        raise StateError(f"a stage result names an unknown type {name!r}")
    return cls
