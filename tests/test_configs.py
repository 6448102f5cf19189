"""Every kept training config loads and validates; overlays merge onto their base."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from pipeline.training.config import ConfigError, LayoutConfig, VerifierConfig, load_config

CONFIGS = sorted((Path(__file__).resolve().parents[1] / "configs").glob("*.json"))


@pytest.mark.parametrize("path", CONFIGS, ids=[p.name for p in CONFIGS])
def test_every_config_validates(path: Path) -> None:
    config = load_config(path)
    model = VerifierConfig if "input" in config else LayoutConfig
    assert model.model_validate(config)


def test_an_overlay_changes_only_what_it_names(tmp_path: Path) -> None:
    base = load_config(Path(__file__).resolve().parents[1] / "configs" / "layout.json")
    (tmp_path / "base.json").write_text(json.dumps(base))
    (tmp_path / "more.json").write_text(json.dumps({"base": "base.json", "train": {"lr": 0.01}}))
    merged = load_config(tmp_path / "more.json")
    assert merged["train"]["lr"] == 0.01
    assert {k: v for k, v in merged["train"].items() if k != "lr"} == {
        k: v for k, v in base["train"].items() if k != "lr"
    }
    assert merged["data"] == base["data"] and merged["model"] == base["model"]


def test_a_bad_config_is_refused_naming_the_field(tmp_path: Path) -> None:
    (tmp_path / "base.json").write_text(
        (Path(__file__).resolve().parents[1] / "configs" / "layout.json").read_text()
    )
    (tmp_path / "typo.json").write_text(json.dumps({"base": "base.json", "train": {"epoch": 3}}))
    with pytest.raises(ConfigError, match=r"typo.json.*train.epoch"):
        load_config(tmp_path / "typo.json")
    (tmp_path / "loop.json").write_text(json.dumps({"base": "loop.json"}))
    with pytest.raises(ConfigError, match="comes back to itself"):
        load_config(tmp_path / "loop.json")


def test_zind_like_training_tours_are_drawn_as_hard_as_real_homes() -> None:
    from pipeline.synth.generate import ZIND_LIKE_ROOMS
    from pipeline.training.dataset import synth_options, tour_seeds

    data = load_config(Path(__file__).resolve().parents[1] / "configs" / "verifier_zind_like.json")[
        "data"
    ]
    seeds = tour_seeds(data)
    extra = list(range(720000, 720040))
    assert seeds["train"][-len(extra) :] == extra and not set(seeds["val"]) & set(extra)
    hard, usual = synth_options(extra[0], data), synth_options(seeds["train"][0], data)
    assert hard.rooms >= ZIND_LIKE_ROOMS[0] and hard.twin_share > 0 and hard.small_closet_share > 0
    assert hard.door_width_m is not None
    assert usual.rooms <= 10 and usual.twin_share == 0 and usual.door_width_m is None
