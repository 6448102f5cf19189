"""``pipeline.run`` for the service tests: the real stages, or timed stand-ins on request.

A real tour (e.g. from ``panoplan synth``) runs the real ``pipeline.run`` stages.
A tour whose zind_data.json holds a ``"fake"`` object runs stand-in stages with
controllable times instead, for the tests where timing matters (killing a worker
in the middle of verification, cancelling a running stage): they read panos/ and
zind_data.json, refuse bad input with ``TourError``, and write the four result
files in the output contract's format. Stage times come from a ``"fake"`` object in the
tour's zind_data.json (``{"stage_s": 1, "bev": 5, "chunk_s": 2}``), else from
``PANOPLAN_FAKE_STAGE_S`` / ``PANOPLAN_FAKE_CHUNK_S``.
"""

from __future__ import annotations

import json
import os
import tempfile
import time
import zlib
from collections.abc import Callable
from pathlib import Path
from typing import Any

from pipeline import run as real
from pipeline.data import TourError
from pipeline.options import ReconstructOptions

STAGES = ("layout", "bev", "hypotheses", "verify", "posegraph", "stitch", "export")
Progress = Callable[[str, float], None]


def _no_progress(stage: str, fraction: float) -> None:
    return None


def _timing(tour_dir: Path) -> dict:
    """Per-tour stage times: a ``"fake"`` object in zind_data.json (tests only)."""
    try:
        return json.loads((tour_dir / "zind_data.json").read_text()).get("fake", {})
    except (OSError, ValueError, AttributeError):
        return {}


def is_fake(tour_dir: Path | str) -> bool:
    try:
        data = json.loads((Path(tour_dir) / "zind_data.json").read_text())
    except (OSError, ValueError):
        return False
    return isinstance(data, dict) and "fake" in data


def _stage_s(tour_dir: Path, stage: str) -> float:
    timing = _timing(tour_dir)
    default = float(os.environ.get("PANOPLAN_FAKE_STAGE_S", "0.05"))
    return float(timing.get(stage, timing.get("stage_s", default)))


def _chunk_s(tour_dir: Path) -> float:
    default = float(os.environ.get("PANOPLAN_FAKE_CHUNK_S", "0.1"))
    return float(_timing(tour_dir).get("chunk_s", default))


def atomic_write_bytes(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    with os.fdopen(fd, "wb") as handle:
        handle.write(data)
    os.replace(tmp, path)


Workspace = real.Workspace
StageResult = real.StageResult


def _sleep(seconds: float, stage: str, progress: Progress) -> None:
    steps = max(1, int(seconds / 0.05))
    for step in range(steps):
        time.sleep(seconds / steps)
        progress(stage, (step + 1) / steps)


def _load_tour(tour_dir: Path, options: ReconstructOptions) -> list[str]:
    panos = sorted(
        p for p in (tour_dir / "panos").glob("*") if p.suffix.lower() in (".jpg", ".png")
    )
    if not panos:
        raise TourError(f"{tour_dir / 'panos'}: no .jpg or .png panoramas found")
    if options.layouts == "gt":
        path = tour_dir / "zind_data.json"
        try:
            data = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as error:
            raise TourError(f"{path}: cannot be read: {error}") from None
        if "merger" not in data:
            raise TourError(f"{path}: no 'merger' object; is this a ZInD zind_data.json?")
    return [p.stem for p in panos]


def _pairs(pano_ids: list[str]) -> list[tuple[str, str]]:
    return [(a, b) for i, a in enumerate(pano_ids) for b in pano_ids[i + 1 :]] * 4


def run_stage(
    stage: str,
    tour_dir: Path | str,
    workspace: Workspace,
    options: ReconstructOptions,
    progress: Progress = _no_progress,
) -> StageResult:
    if not is_fake(tour_dir):
        return real.run_stage(stage, tour_dir, workspace, options, progress)
    start = time.perf_counter()
    progress(stage, 0.0)
    tour_dir = Path(tour_dir)
    if stage == "layout":
        value: Any = _load_tour(tour_dir, options)
    else:
        pano_ids = workspace.load("layout")
        _sleep(_stage_s(tour_dir, stage), stage, progress)
        if stage == "bev":
            value = len(pano_ids)
        elif stage == "hypotheses":
            value = _pairs(pano_ids)
        elif stage == "verify":
            value = [_score(a, b, i) for i, (a, b) in enumerate(workspace.load("hypotheses"))]
        elif stage in ("posegraph", "stitch"):
            value = 1
        else:
            value = _export(workspace, pano_ids)
    seconds = time.perf_counter() - start
    workspace.work_dir.mkdir(parents=True, exist_ok=True)
    workspace.save(stage, value)
    count = value if isinstance(value, int) else len(value)
    progress(stage, 1.0)
    return StageResult(stage, seconds, count)


def _score(a: str, b: str, index: int) -> float:
    return (zlib.crc32(f"{a}-{b}-{index}".encode()) % 1000) / 1000


def verify_chunk(
    tour_dir: Path | str,
    workspace: Workspace,
    options: ReconstructOptions,
    chunk: int,
    n_chunks: int,
) -> int:
    if not is_fake(tour_dir):
        return real.verify_chunk(tour_dir, workspace, options, chunk, n_chunks)
    hypotheses = workspace.load("hypotheses")
    lo = len(hypotheses) * chunk // n_chunks
    hi = len(hypotheses) * (chunk + 1) // n_chunks
    time.sleep(_chunk_s(Path(tour_dir)))
    scores = [_score(a, b, i) for i, (a, b) in enumerate(hypotheses) if lo <= i < hi]
    workspace.save(f"verify.chunk-{chunk:04d}-of-{n_chunks:04d}", scores)
    return hi - lo


def join_verify(workspace: Workspace, n_chunks: int, seconds: float | None = None) -> StageResult:
    if not isinstance(workspace.load("layout"), list):  # a real tour's layout stage output
        return real.join_verify(workspace, n_chunks, seconds)
    names = [f"verify.chunk-{c:04d}-of-{n_chunks:04d}" for c in range(n_chunks)]
    missing = [n for n in names if not workspace.done(n)]
    if missing:
        raise RuntimeError(f"verification chunks not finished: {', '.join(missing)}")
    scores = [s for n in names for s in workspace.load(n)]
    workspace.save("verify", scores)
    for name in names:
        workspace.path(name).unlink(missing_ok=True)
    return StageResult("verify", seconds or 0.0, len(scores))


def _export(workspace: Workspace, pano_ids: list[str]) -> int:
    out = workspace.out_dir
    hypotheses = workspace.load("hypotheses")
    scores = workspace.load("verify")
    alignments = [
        {
            "id": f"h{i:05d}",
            "pano_a": a,
            "pano_b": b,
            "wdo_type": ("door", "window", "opening")[i % 3],
            "wdo_a": i % 2,
            "wdo_b": (i + 1) % 2,
            "rotation_case": 0 if i % 2 == 0 else 180,
            "relative_pose": {"x": 1.0, "y": 0.5, "yaw_deg": 90.0},
            "score": scores[i],
            "accepted": scores[i] >= 0.93,
            "decision": None,
        }
        for i, (a, b) in enumerate(hypotheses)
    ]
    alignments.sort(key=lambda item: -item["score"])
    features = [
        {
            "type": "Feature",
            "geometry": {"type": "Point", "coordinates": [float(i), 0.0]},
            "properties": {"kind": "pano", "pano_id": p, "yaw_deg": 0.0, "component": 0, "room": i},
        }
        for i, p in enumerate(pano_ids)
    ]
    geojson = {
        "type": "FeatureCollection",
        "features": features,
        "properties": {
            "units": "meters",
            "components": [{"component": 0, "panos": pano_ids}],
            "version": "fake",
        },
    }
    atomic_write_bytes(out / "alignments.json", json.dumps(alignments).encode())
    atomic_write_bytes(out / "floorplan.geojson", json.dumps(geojson).encode())
    atomic_write_bytes(out / "report.json", json.dumps({"panos": len(pano_ids)}).encode())
    atomic_write_bytes(out / "floorplan.png", _tiny_png())
    return len(features)


def _tiny_png() -> bytes:
    import cv2
    import numpy as np

    return cv2.imencode(".png", np.full((32, 64, 3), 200, np.uint8))[1].tobytes()


def reconstruct(
    tour_dir: Path | str,
    out_dir: Path | str,
    options: ReconstructOptions | None = None,
    progress: Progress = _no_progress,
    resume: bool = False,
) -> dict:
    if not is_fake(tour_dir):
        return real.reconstruct(tour_dir, out_dir, options, progress, resume)
    options = options or ReconstructOptions()
    workspace = Workspace(Path(out_dir))
    for stage in STAGES:
        run_stage(stage, tour_dir, workspace, options, progress)
    return json.loads((Path(out_dir) / "report.json").read_text())
