"""Stage results on disk (pipeline.state): every stage's real output comes back as written,
and nothing but a result of this format version is read."""

from __future__ import annotations

import dataclasses
import json
import pickle
import zipfile

import numpy as np
import pytest
from pydantic import BaseModel
from shapely.geometry.base import BaseGeometry

from pipeline.cli import main
from pipeline.run import STAGES, Workspace
from pipeline.state import STATE_FORMAT, StateError, load_state, save_state
from tests.scenes import two_room_scene, write_tour


def _same(a, b, where="value") -> None:
    assert type(a) is type(b), f"{where}: {type(a)} != {type(b)}"
    if isinstance(a, np.ndarray):
        assert a.dtype == b.dtype and a.shape == b.shape, where
        assert np.array_equal(a, b, equal_nan=a.dtype.kind == "f"), where
    elif isinstance(a, BaseModel):
        assert a == b, where
    elif dataclasses.is_dataclass(a):
        for field in dataclasses.fields(a):
            _same(getattr(a, field.name), getattr(b, field.name), f"{where}.{field.name}")
    elif isinstance(a, dict):
        assert list(a) == list(b), where
        for key in a:
            _same(a[key], b[key], f"{where}[{key!r}]")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _same(x, y, f"{where}[{i}]")
    elif isinstance(a, BaseGeometry):
        assert a.equals_exact(b, 0.0), where
    elif isinstance(a, float) and np.isnan(a):
        assert np.isnan(b), where
    else:
        assert a == b, where


@pytest.fixture(scope="module")
def workspace(tmp_path_factory):
    root = tmp_path_factory.mktemp("state")
    rooms, panos = two_room_scene()
    tour = write_tour(root / "tour", rooms, panos)
    out = root / "out"
    assert main(["reconstruct", str(tour), "--out", str(out), "--quiet"]) == 0
    return Workspace(out)


@pytest.mark.parametrize("stage", [s for s in STAGES if s != "bev"])
def test_every_stage_result_comes_back_as_written(workspace, stage, tmp_path):
    value = workspace.load(stage)
    # What a pickle would keep is kept: types, dtypes, shapes, geometry, every field.
    copy = tmp_path / "copy.npz"
    save_state(copy, value)
    _same(value, load_state(copy), stage)
    # The file is JSON and plain .npy arrays, nothing pickled.
    with zipfile.ZipFile(workspace.path(stage)) as archive:
        assert json.loads(archive.read("state.json"))["format"] == STATE_FORMAT
        for name in archive.namelist():
            assert name == "state.json" or name.startswith("arrays/")


def test_values_of_every_kind_round_trip(tmp_path):
    value = {
        "nan": float("nan"),
        "ints": {3: "three", (1, 2): [np.float32(0.5), np.int64(7)]},
        "$odd": None,
        "small": np.arange(6, dtype=np.float32).reshape(2, 3) / 7,
        "big": np.random.default_rng(0).normal(size=(50, 40)),
        "names": np.array(["door", "window"]),
        "flags": np.array([True, False]),
        "empty": np.zeros((0, 2)),
    }
    save_state(tmp_path / "v.npz", value)
    _same(value, load_state(tmp_path / "v.npz"))


def test_only_known_types_are_written_or_read(tmp_path):
    @dataclasses.dataclass
    class Stranger:
        x: int

    with pytest.raises(TypeError, match="cannot hold a .*Stranger"):
        save_state(tmp_path / "v.npz", {"a": Stranger(1)})
    assert not (tmp_path / "v.npz").exists(), "nothing half-written"
    with pytest.raises(TypeError, match="cannot hold a builtins.set"):
        save_state(tmp_path / "v.npz", {1, 2})

    # A file naming a class that is not a pipeline result type builds nothing.
    document = {"format": STATE_FORMAT, "version": 2, "value": {"$type": "Popen", "v": {}}}
    with zipfile.ZipFile(tmp_path / "evil.npz", "w") as archive:
        archive.writestr("state.json", json.dumps(document))
    with pytest.raises(StateError, match="unknown type 'Popen'"):
        load_state(tmp_path / "evil.npz")


def test_a_field_added_since_a_result_was_written_reads_as_its_default(workspace, tmp_path):
    scored = workspace.load("verify")
    path = tmp_path / "older.npz"
    save_state(path, scored)
    with zipfile.ZipFile(path) as archive:
        members = {name: archive.read(name) for name in archive.namelist()}
    document = json.loads(members["state.json"])
    del document["value"]["v"]["refuted"]  # as written before the field was added
    members["state.json"] = json.dumps(document).encode()
    with zipfile.ZipFile(path, "w") as archive:
        for name, raw in members.items():
            archive.writestr(name, raw)
    older = load_state(path)
    np.testing.assert_array_equal(older.scores, scored.scores)
    assert older.refuted.dtype == bool and older.refuted.size == 0


def test_other_files_are_refused_clearly(tmp_path):
    path = tmp_path / "v.npz"
    with zipfile.ZipFile(path, "w") as archive:
        archive.writestr("state.json", json.dumps({"format": STATE_FORMAT, "version": 99}))
    with pytest.raises(StateError, match="format version 99, this panoplan reads version 2"):
        load_state(path)
    path.write_bytes(pickle.dumps({"a": 1}))
    with pytest.raises(StateError, match="v.npz: not a readable panoplan stage result"):
        load_state(path)
    # an array member that would need unpickling is refused
    with zipfile.ZipFile(path, "w") as archive:
        archive.writestr(
            "state.json", json.dumps({"format": STATE_FORMAT, "version": 2, "value": {"$array": 0}})
        )
        with archive.open("arrays/0.npy", "w") as out:
            np.lib.format.write_array(out, np.array([{"x": 1}], dtype=object), allow_pickle=True)
    with pytest.raises(StateError, match="not a readable panoplan stage result"):
        load_state(path)
