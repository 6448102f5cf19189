"""Running the stages: one function per stage over a workspace on disk.

The CLI runs :func:`reconstruct`; the Celery worker runs :func:`run_stage` one
stage at a time (and :func:`verify_chunk` / :func:`join_verify` to fan the
verification out). A stage's output is written atomically to
``OUT_DIR/.work/<stage>.pkl``, so an interrupted job resumes at the first
unfinished stage. Big arrays stay on disk, never in a broker message.
"""

from __future__ import annotations

import pickle
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pipeline import assemble, bev, export, hypotheses, posegraph, stitch, verify
from pipeline.data import TourError
from pipeline.files import atomic_write_bytes, atomic_write_json
from pipeline.options import ReconstructOptions
from pipeline.tour import load_tour

STAGES = (
    "layout", "bev", "hypotheses", "verify", "assemble", "posegraph", "stitch", "export",
)  # fmt: skip
#: What an annotator's decisions change: the assembly and every stage after it.
RESOLVED_STAGES = STAGES[STAGES.index("assemble") :]

#: progress(stage, fraction of that stage done in [0, 1])
Progress = Callable[[str, float], None]


def _no_progress(stage: str, fraction: float) -> None:
    return None


@dataclass(frozen=True)
class Workspace:
    """Where a job's stage outputs live: ``out_dir/.work``."""

    out_dir: Path

    @property
    def work_dir(self) -> Path:
        return self.out_dir / ".work"

    def path(self, name: str) -> Path:
        return self.work_dir / f"{name}.pkl"

    def done(self, name: str) -> bool:
        return self.path(name).is_file()

    def save(self, name: str, value: Any) -> None:
        atomic_write_bytes(self.path(name), pickle.dumps(value, protocol=pickle.HIGHEST_PROTOCOL))

    def load(self, name: str) -> Any:
        with self.path(name).open("rb") as handle:
            return pickle.load(handle)

    def first_unfinished(self) -> str | None:
        return next((stage for stage in STAGES if not self.done(stage)), None)

    def clear(self, keep: tuple[str, ...] = ()) -> None:
        for path in self.work_dir.glob("*.pkl"):
            if path.stem not in keep:
                path.unlink()


@dataclass(frozen=True)
class StageResult:
    stage: str
    seconds: float
    count: int


def _stage_count(stage: str, value: Any) -> int:
    if stage == "layout":
        return len(value.panos)
    if stage == "bev":
        return len(value)
    if stage == "hypotheses":
        return len(value)
    if stage == "verify":
        return int(len(value.scores))
    if stage == "assemble":
        return 0 if value is None else int(value.selected.sum())
    if stage == "posegraph":
        return len(value.components)
    if stage == "stitch":
        return len(value.rooms)
    return 4  # export: the four output files


def _compute(
    stage: str,
    tour_dir: Path,
    workspace: Workspace,
    options: ReconstructOptions,
    progress: Progress,
    assemble_settings: assemble.AssembleSettings | None = None,
) -> Any:
    def report(fraction: float) -> None:
        progress(stage, fraction)

    if stage == "layout":
        return load_tour(
            tour_dir,
            options.layouts,
            options.camera_height_m,
            zind_layout_key=options.zind_layout,
            progress=report,
        )
    tour = workspace.load("layout")
    if stage == "bev":
        return bev.render_tour_bevs(tour, progress=report)
    if stage == "hypotheses":
        return hypotheses.generate(tour.pano_ids, tour.layouts, progress=report)
    if stage == "verify":
        return verify.score_hypotheses(
            verify.make_verifier(options, tour),
            workspace.load("hypotheses"),
            tour,
            workspace.load("bev"),
            threshold=options.threshold,
            progress=report,
        )
    decisions = None
    if stage in ("assemble", "posegraph") and workspace.done("decisions"):
        decisions = workspace.load("decisions")
    if stage == "assemble":
        if options.assembly == "threshold":
            return None
        return assemble.assemble(
            tour.pano_ids,
            workspace.load("hypotheses"),
            workspace.load("verify").scores,
            [tour.layouts[pid] for pid in tour.pano_ids],
            settings=assemble_settings,
            decisions=decisions,
            progress=report,
        )
    if stage == "posegraph":
        scored = workspace.load("verify")
        assembly = workspace.load("assemble")
        return posegraph.estimate_poses(
            tour.pano_ids,
            workspace.load("hypotheses"),
            scored.scores,
            scored.threshold,
            progress=report,
            # the threshold's way: a clash-free forest of the passing hypotheses
            rooms=posegraph.RoomShapes.of([tour.layouts[pid] for pid in tour.pano_ids])
            if assembly is None
            else None,
            decisions=decisions,
            selected=None if assembly is None else assembly.selected,
        )
    if stage == "stitch":
        return stitch.stitch_floorplan(tour.layouts, workspace.load("posegraph"), progress=report)
    if stage == "export":
        return export.write_outputs(
            workspace.out_dir,
            tour,
            workspace.load("hypotheses"),
            workspace.load("verify"),
            workspace.load("posegraph"),
            workspace.load("stitch"),
            timings=workspace.load("timings") if workspace.done("timings") else {},
            options=options,
            assembly=workspace.load("assemble"),
        )
    raise ValueError(f"unknown stage {stage!r}; stages are {', '.join(STAGES)}")


def run_stage(
    stage: str,
    tour_dir: Path | str,
    workspace: Workspace,
    options: ReconstructOptions,
    progress: Progress = _no_progress,
    assemble_settings: assemble.AssembleSettings | None = None,
) -> StageResult:
    """Run one stage from the outputs of the previous ones, and save its output.
    ``assemble_settings``: other search settings than the chosen ones (for benchmarks)."""
    start = time.perf_counter()
    progress(stage, 0.0)
    value = _compute(stage, Path(tour_dir), workspace, options, progress, assemble_settings)
    seconds = time.perf_counter() - start
    result = StageResult(stage, seconds, _stage_count(stage, value))
    timings = workspace.load("timings") if workspace.done("timings") else {}
    timings[stage] = {"seconds": round(seconds, 4), "count": result.count}
    if stage == "export":
        # The report written by the stage could not know the stage's own time yet.
        value["stages"] = timings
        atomic_write_json(workspace.out_dir / "report.json", value)
    workspace.save("timings", timings)
    workspace.save(stage, value)  # last: a stage counts as done once everything it owes is on disk
    progress(stage, 1.0)
    return result


def verify_chunk(
    tour_dir: Path | str,
    workspace: Workspace,
    options: ReconstructOptions,
    chunk: int,
    n_chunks: int,
) -> int:
    """Score one slice of the hypotheses (for fanning out); returns how many were scored."""
    tour = workspace.load("layout")
    all_hypotheses = workspace.load("hypotheses")
    bounds = np.linspace(0, len(all_hypotheses), n_chunks + 1).astype(int)
    part = all_hypotheses.subset(np.arange(bounds[chunk], bounds[chunk + 1]))
    scored = verify.score_hypotheses(
        verify.make_verifier(options, tour),
        part,
        tour,
        workspace.load("bev"),
        threshold=options.threshold,
    )
    workspace.save(f"verify.chunk-{chunk:04d}-of-{n_chunks:04d}", scored)
    return len(part)


def join_verify(workspace: Workspace, n_chunks: int, seconds: float | None = None) -> StageResult:
    """Join the chunks of :func:`verify_chunk` into the verify stage's output."""
    names = [f"verify.chunk-{chunk:04d}-of-{n_chunks:04d}" for chunk in range(n_chunks)]
    missing = [name for name in names if not workspace.done(name)]
    if missing:
        raise RuntimeError(f"verification chunks not finished: {', '.join(missing)}")
    joined = verify.join_scored([workspace.load(name) for name in names])
    workspace.save("verify", joined)
    timings = workspace.load("timings") if workspace.done("timings") else {}
    timings["verify"] = {
        "seconds": round(seconds or joined.seconds, 4),
        "count": len(joined.scores),
    }
    workspace.save("timings", timings)
    for name in names:
        workspace.path(name).unlink(missing_ok=True)
    return StageResult("verify", seconds or joined.seconds, len(joined.scores))


def apply_decisions(workspace: Workspace, decisions: np.ndarray) -> None:
    """Keep an annotator's decisions (``posegraph.ACCEPT`` / ``REJECT`` / 0 per hypothesis)
    for the pose graph; if they changed, its stage and those after it must run again."""
    if workspace.done("decisions") and np.array_equal(workspace.load("decisions"), decisions):
        return
    workspace.save("decisions", decisions)
    for stage in RESOLVED_STAGES:
        workspace.path(stage).unlink(missing_ok=True)


def reconstruct(
    tour_dir: Path | str,
    out_dir: Path | str,
    options: ReconstructOptions | None = None,
    progress: Progress = _no_progress,
    resume: bool = False,
    decisions: Path | str | None = None,
) -> dict:
    """Run every stage; returns the report (also written to OUT_DIR/report.json).

    The tour is validated before anything is written, so bad input leaves OUT_DIR untouched.
    ``decisions``: an ``alignments.json`` of the same run whose accept / reject decisions
    override the verifier in the pose graph (with ``resume``, only the stages from the pose
    graph on run again).
    """
    options = options or ReconstructOptions()
    workspace = Workspace(Path(out_dir))
    if resume and workspace.done("options") and workspace.load("options") != options:
        raise TourError(
            f"{workspace.work_dir}: was run with other options ({workspace.load('options')!r}); "
            "resume it with the same options, or run without --resume"
        )
    for stage in STAGES:
        if stage == "assemble" and decisions is not None:
            apply_decisions(
                workspace, export.read_decisions(decisions, workspace.load("hypotheses"))
            )
        if resume and workspace.done(stage):
            continue
        run_stage(stage, tour_dir, workspace, options, progress)
        if stage == "layout" and not resume:
            # Only now, with the input validated, drop what an earlier run left.
            workspace.clear(keep=("layout", "timings"))
            workspace.save("options", options)
    return workspace.load("export")
