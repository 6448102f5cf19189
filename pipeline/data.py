"""The data model shared by every stage. Frames and units: see ``pipeline.conventions``."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np


class TourError(ValueError):
    """Bad input: the message names the file or field and says what to fix."""


class StateError(TourError):
    """A saved stage result that cannot be read: of another format version, damaged, or not
    one at all. The run must start again from the tour (the message says so)."""


class ModelError(RuntimeError):
    """A deployed model is missing, corrupt or not the one its card describes: the
    installation's problem, never the user's tour. The message names the file."""


@dataclass(frozen=True)
class WDO:
    """A window, door or opening as a wall segment in its pano's frame (meters).

    ``start`` and ``end`` are ordered as the pano sees them left to right (image
    column increasing), so the camera, i.e. the room's interior, lies on the
    left of ``start -> end``.
    """

    kind: str  # "door" | "window" | "opening"
    start: np.ndarray
    end: np.ndarray
    bottom_m: float | None = None  # heights above the floor, when known
    top_m: float | None = None

    @property
    def width(self) -> float:
        return float(np.linalg.norm(self.end - self.start))

    @property
    def centre(self) -> np.ndarray:
        return 0.5 * (self.start + self.end)


@dataclass
class RoomLayout:
    """One pano's room: floor-wall boundary polygon in the pano frame, meters.

    ``confidence`` has one value in [0, 1] per polygon vertex; for per-column
    predictions the polygon has one vertex per image column.
    """

    pano_id: str
    polygon: np.ndarray  # (N, 2)
    confidence: np.ndarray  # (N,)
    wdos: list[WDO]
    camera_height_m: float
    ceiling_height_m: float  # floor to ceiling
    source: str  # "gt" | "horizon_net" | ...


@dataclass(frozen=True)
class Pano:
    pano_id: str  # the image file's stem
    image_path: Path
    width: int
    height: int


@dataclass
class GroundTruth:
    """What a ZInD-format ``zind_data.json`` knows, converted to our frames (meters)."""

    wTi: dict[str, np.ndarray]  # pano_id -> (x, y, yaw)
    complete_rooms: dict[str, np.ndarray]  # pano_id -> layout_complete polygon in the world
    room_of: dict[str, str]  # pano_id -> "complete_room_xx/partial_room_yy"
    camera_height_m: dict[str, float]
    scale_meters_per_coordinate: float
    source_path: Path


@dataclass
class Tour:
    root: Path
    panos: list[Pano]
    layouts: dict[str, RoomLayout]
    camera_height_m: float
    camera_height_source: str  # "option" | "zind_data.json" | "default"
    layout_source: str
    ground_truth: GroundTruth | None = None
    warnings: list[str] = field(default_factory=list)
    #: pano_id -> the layout model's HorizonNet-format document (layouts "model" only)
    predicted_layouts: dict[str, dict] = field(default_factory=dict)
    #: pano_id -> the tour's own room label (ZInD's ``label``), where it has one
    room_labels: dict[str, str] = field(default_factory=dict)

    @property
    def pano_ids(self) -> list[str]:
        return [p.pano_id for p in self.panos]
