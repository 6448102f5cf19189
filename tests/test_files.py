"""Crash-safe writes and the readable JSON every output file is written as."""

from __future__ import annotations

import json
import math

import pytest

from pipeline.files import atomic_write_json, readable_json


def test_readable_json_is_the_same_document_one_member_per_line(tmp_path):
    geojson = {
        "type": "FeatureCollection",
        "crs": {"type": "name", "properties": {"name": "local"}},
        "features": [
            {"type": "Feature", "properties": {"kind": "room", "area_m2": 12.5}},
            {"type": "Feature", "properties": {"kind": "pano", "yaw_deg": -3.25}},
        ],
        "empty": [],
        "nan": math.nan,
    }
    text = readable_json(geojson)
    back = json.loads(text)
    assert back["features"] == geojson["features"] and math.isnan(back["nan"])
    lines = text.splitlines()
    # each top-level member on its own line, each feature whole on its own line
    assert lines[0] == "{" and lines[-1] == "}"
    assert '  {"type": "Feature", "properties": {"kind": "room", "area_m2": 12.5}},' in lines
    assert ' "empty": [],' in lines and len(lines) == 13
    # a list of records (alignments.json): one record per line
    records = [{"id": f"h{i}", "score": i / 7} for i in range(5)]
    assert readable_json(records).count("\n") == 7
    assert json.loads(readable_json(records)) == records
    # scalars and empty containers are plain JSON
    assert readable_json(3) == "3\n" and readable_json({}) == "{}\n"


def test_a_failed_write_leaves_the_old_file(tmp_path):
    path = tmp_path / "report.json"
    atomic_write_json(path, {"a": 1})
    with pytest.raises(TypeError):
        atomic_write_json(path, {"a": object()})
    assert json.loads(path.read_text()) == {"a": 1}
    assert [p.name for p in tmp_path.iterdir()] == ["report.json"], "no temporary file left"
