"""The options of one reconstruction: one pydantic model for the CLI, the API and the worker."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field


class GeoReference(BaseModel):
    """Where the floor lies on Earth: the WGS 84 position of its origin and the compass
    bearing of its +y axis (component 0's frame of floorplan.geojson)."""

    model_config = ConfigDict(extra="forbid")

    latitude: float = Field(
        ge=-89.0, le=89.0, description="Latitude of the floor's origin, degrees."
    )
    longitude: float = Field(ge=-180.0, le=180.0, description="Longitude of the origin, degrees.")
    heading_deg: float = Field(
        0.0,
        ge=-360.0,
        le=360.0,
        description="Compass bearing of the floor's +y axis: degrees clockwise from true north.",
    )


class ReconstructOptions(BaseModel):
    """Every key mirrors a ``panoplan reconstruct`` flag (``--camera-height-m`` -> ``camera_height_m``)."""

    model_config = ConfigDict(extra="forbid")

    layouts: Literal["auto", "gt", "horizon_net", "model"] = Field(
        "auto",
        description="Layout source: ZInD annotations (zind_data.json), HorizonNet-format "
        "predictions (horizon_net/), the shipped layout model reading each panorama "
        "(model), or auto: the tour's own layout files when it has them, else the model.",
    )
    zind_layout: Literal["layout_raw", "layout_visible", "layout_complete"] = Field(
        "layout_raw", description="Which ZInD layout to read with layouts=gt."
    )
    verifier: Literal["oracle", "geometric", "onnx"] | None = Field(
        None,
        description="Alignment verifier; default: onnx when a model is named or the shipped "
        "models/verifier.onnx is present, else geometric.",
    )
    model: str | None = Field(None, description="ONNX verifier model file (verifier=onnx).")
    threshold: float | None = Field(
        None,
        ge=0.0,
        le=1.0,
        description="Minimum verifier score for a pose-graph edge; default 0.93 (the paper's) "
        "for oracle, 0.9 for geometric, the model card's edge threshold for verifier=onnx.",
    )
    assembly: Literal["floor", "threshold"] = Field(
        "floor",
        description="How the alignments are chosen: floor, the whole tour at once (verifier "
        "evidence, free-space clashes, doors, cycles; see docs/assembly.md), or threshold, "
        "each hypothesis scoring at least the threshold.",
    )
    camera_height_m: float | None = Field(
        None,
        ge=0.3,
        le=3.0,
        description="Camera height above the floor in meters; sets the metric scale. "
        "Default: the tour's zind_data.json calibration, else 1.45 m.",
    )
    seed: int = Field(0, ge=0, description="Seed of every random choice (RANSAC, sampling).")
    area_units: Literal["m2", "ft2"] = Field(
        "m2", description="Units of the drawing's areas and dimensions: m2 (meters) or ft2 (feet)."
    )
    georef: GeoReference | None = Field(
        None,
        description="Optional geo-reference of the floor; with it floorplan.wgs84.geojson is "
        "written too (RFC 7946, longitude / latitude).",
    )
