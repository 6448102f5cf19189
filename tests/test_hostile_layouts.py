"""Layout files mutated at random (wrong JSON types, huge or absurd numbers, missing parts):
the loader answers each with a TourError naming the file, never a traceback, and what it
does accept holds only finite, plausible geometry."""

from __future__ import annotations

import copy
import json
import random
from pathlib import Path

import numpy as np
import pytest

from pipeline.data import TourError
from pipeline.tour import load_tour
from tests.scenes import two_room_scene, write_tour
from tests.service.conftest import horizon_net_bytes

#: what a mutation puts in place of a value
VALUES = [None, True, "x", "", [], {}, [1], [[1, 2]], {"a": 1}, -1, 0, 10**30, 10**400, 1e300,
          -1e-300, [None], [["a", "b"]], [[1e308, 1e308], [-1e308, 0], [0, 1e308]], [1e300, 0.5],
          [0.2, 7.0]]  # fmt: skip


def _places(node: object, prefix: tuple = ()) -> list[tuple]:
    places = [prefix]
    if isinstance(node, dict):
        for key, value in node.items():
            places += _places(value, (*prefix, key))
    elif isinstance(node, list):
        for index, value in enumerate(node[:4]):
            places += _places(value, (*prefix, index))
    return places


def _mutated(document: object, rng: random.Random) -> object:
    document = copy.deepcopy(document)
    places = _places(document)
    for _ in range(rng.randint(1, 3)):
        place = rng.choice(places)
        value = copy.deepcopy(rng.choice(VALUES))
        if not place:
            return value
        try:
            node = document
            for key in place[:-1]:
                node = node[key]
            node[place[-1]] = value
        except (KeyError, IndexError, TypeError):
            continue  # an earlier mutation replaced the way there
    return document


def _check_accepted(tour) -> None:  # noqa: ANN001
    for pano_id, layout in tour.layouts.items():
        values = [
            layout.polygon,
            layout.confidence,
            [layout.camera_height_m, layout.ceiling_height_m],
        ]
        values += [np.concatenate([w.start, w.end]) for w in layout.wdos]
        assert all(np.all(np.isfinite(v)) for v in values), pano_id
        assert np.abs(layout.polygon).max() <= 500, pano_id


@pytest.mark.parametrize("source", ["gt", "horizon_net"])
def test_randomly_broken_layout_files_are_refused_naming_the_file(tmp_path: Path, source: str):
    original = write_tour(tmp_path / "original", *two_room_scene())
    pano_ids = sorted(p.stem for p in (original / "panos").iterdir())
    if source == "horizon_net":
        (original / "horizon_net").mkdir()
        for pano_id in pano_ids:
            (original / "horizon_net" / f"{pano_id}.json").write_bytes(horizon_net_bytes())
        target = Path("horizon_net") / f"{pano_ids[0]}.json"
    else:
        target = Path("zind_data.json")
    document = json.loads((original / target).read_text())
    rng = random.Random(7)
    refused = 0
    for _ in range(200):
        (original / target).write_text(json.dumps(_mutated(document, rng)))
        try:
            tour = load_tour(original, source)
        except TourError as error:
            assert target.name in str(error), error
            refused += 1
        else:
            _check_accepted(tour)
    assert refused >= 60, "the mutations must reach the checks"
