"""Training configs: one base file per model (``configs/verifier.json``,
``configs/layout.json``) and small overlays that name a ``base`` and change a few values
(``configs/layout_finetune.json``), validated by the pydantic models below.

:func:`load_config` resolves the overlay (nested objects merge key by key, everything else
replaces), checks the result against :class:`VerifierConfig` or :class:`LayoutConfig`
(unknown keys, missing keys and wrong types are refused, naming the file and the field)
and returns it as the plain dict the training code reads.
"""

from __future__ import annotations

import json
from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field, ValidationError


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


# ------------------------------------------------------------------ verifier


class SeedRange(_Strict):
    first_seed: int = Field(ge=0)
    tours: int = Field(gt=0)


class VerifierData(_Strict):
    cache_dir: str
    train_tours: int = Field(gt=0)
    val_tours: int = Field(gt=0)
    first_seed: int = Field(ge=0)
    val_first_seed: int | None = Field(None, ge=0)
    extra_train: SeedRange | None = None
    zind_like_train: SeedRange | None = None
    rooms: tuple[int, int]
    panos_per_room: tuple[int, int]
    furnished_fraction: float = Field(ge=0, le=1)
    layout_noise: tuple[float, float]
    width: int = Field(gt=0)
    height: int = Field(gt=0)
    negatives_per_positive: int = Field(ge=0)
    perturbed_per_positive: int = Field(ge=0)
    jitter_share: float | None = Field(None, ge=0, le=1)
    near_miss_share: tuple[float, float] | None = None
    workers: int = Field(1, ge=1)
    #: every room its own light level and colour, each pano exposed for its own room
    room_lighting: bool = False
    #: the share of tours lit so, each tour drawn by its seed (where room_lighting is false)
    room_lighting_share: float = Field(0.0, ge=0, le=1)
    #: chance that a closet is photographed from its doorway, the camera outside it
    doorway_share: float = Field(0.0, ge=0, le=1)
    #: chance that a bedroom or kitchen has a reach-in closet or pantry as small as real ones
    small_closet_share: float = Field(0.0, ge=0, le=1)


class GeometryInput(_Strict):
    name: str
    features: list[str]


class VerifierInput(_Strict):
    name: str
    size: int = Field(gt=0)
    resolution_m: float = Field(gt=0)
    door_resolution_m: float | None = Field(None, gt=0)
    channels: list[str]
    mean: float
    std: float = Field(gt=0)
    geometry: GeometryInput | None = None


class VerifierModel(_Strict):
    widths: list[int]
    blocks: list[int]
    dropout: float = Field(0.0, ge=0, lt=1)
    geometry_hidden: int | None = Field(None, gt=0)


class VerifierTrain(_Strict):
    epochs: int = Field(gt=0)
    batch_size: int = Field(gt=0)
    lr: float = Field(gt=0)
    weight_decay: float = Field(ge=0)
    positive_fraction: float = Field(gt=0, lt=1)
    threads: int = Field(1, ge=1)
    checkpoint_dir: str
    target_precision: float = Field(gt=0, le=1)
    checkpoint_every: int = Field(gt=0)
    validate_every: int | None = Field(None, gt=0)
    pr_curve: str | None = None


class VerifierConfig(_Strict):
    seed: int
    data: VerifierData
    input: VerifierInput
    model: VerifierModel
    train: VerifierTrain


# ------------------------------------------------------------------ layout model


class LayoutData(_Strict):
    cache_dir: str
    first_seed: int = Field(ge=0)
    train_homes: int = Field(gt=0)
    val_first_seed: int = Field(ge=0)
    val_homes: int = Field(gt=0)
    homes_per_shard: int = Field(gt=0)
    rooms: tuple[int, int]
    panos_per_room: tuple[int, int]
    furnished_fraction: float = Field(ge=0, le=1)
    render_size: tuple[int, int]
    input_size: tuple[int, int]
    workers: int = Field(1, ge=1)
    #: kitchen counters, vanities and tubs in every home, the layout following their fronts
    built_ins: bool = False
    #: hallways as narrow as real ones
    corridors: bool = False


class LayoutModel(_Strict):
    widths: list[int]
    column_channels: int = Field(gt=0)
    column_blocks: int = Field(gt=0)


class OnnxStart(_Strict):
    path: str
    sha256: str = Field(pattern=r"^[0-9a-f]{64}$")


class LayoutTrain(_Strict):
    epochs: int = Field(gt=0)
    batch_size: int = Field(gt=0)
    lr: float = Field(gt=0)
    weight_decay: float = Field(ge=0)
    threads: int = Field(1, ge=1)
    checkpoint_dir: str
    checkpoint_every: int = Field(gt=0)
    surface_randomisation: bool = False
    detail_texture: bool = False
    #: photographs' clutter painted on the renders (``pipeline.training.clutter``)
    clutter: bool = False
    #: share of training images given another image's ceiling (``layout_train.augment``)
    ceiling_paste: float = Field(0.0, ge=0, le=1)
    init_from_config: str | None = None
    #: start from an exported model (its file and sha256) instead of a run's checkpoint
    init_from_onnx: OnnxStart | None = None


class LayoutConfig(_Strict):
    seed: int
    data: LayoutData
    model: LayoutModel
    train: LayoutTrain


class ConfigError(ValueError):
    """A config file that cannot be read or does not validate."""


def _merge(base: dict, overlay: dict) -> dict:
    merged = dict(base)
    for key, value in overlay.items():
        if isinstance(value, dict) and isinstance(merged.get(key), dict):
            merged[key] = _merge(merged[key], value)
        else:
            merged[key] = value
    return merged


def _read(path: Path, seen: tuple[Path, ...] = ()) -> dict:
    path = Path(path)
    if path.resolve() in seen:
        raise ConfigError(f"{path}: its base chain comes back to itself")
    try:
        document = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as error:
        raise ConfigError(f"{path}: cannot read the config ({error})") from None
    if not isinstance(document, dict):
        raise ConfigError(f"{path}: a config is a JSON object")
    base = document.pop("base", None)
    if base is None:
        return document
    return _merge(_read(path.parent / base, (*seen, path.resolve())), document)


def load_config(path: Path | str) -> dict:
    """The config at ``path``, its overlay resolved and validated; a plain dict."""
    path = Path(path)
    config = _read(path)
    model = VerifierConfig if "input" in config else LayoutConfig
    try:
        model.model_validate(config)
    except ValidationError as error:
        problems = "; ".join(
            f"{'.'.join(str(p) for p in e['loc'])}: {e['msg']}" for e in error.errors()
        )
        raise ConfigError(f"{path}: not a valid {model.__name__} ({problems})") from None
    return config
