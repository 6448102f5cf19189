"""Running the stages: one function per stage over a workspace on disk.

Every stage is declared once, in :data:`PIPELINE`: its name, its function, the earlier
outputs it reads, what its count counts, its share of a run's time (for progress) and
whether an annotator's decisions make it run again. The CLI runs :func:`reconstruct`; the
Celery worker runs :func:`run_stage` one stage at a time (and :func:`verify_chunk` /
:func:`join_verify` to fan the verification out). A stage's output is written atomically
to ``OUT_DIR/.work/<stage>.npz``, a versioned zip of JSON and arrays (:mod:`pipeline.state`;
the BEV views in an archive of their own, read per pano), so an interrupted job resumes at
the first unfinished stage. Big arrays stay on disk, never in a broker message.
"""

from __future__ import annotations

import dataclasses
import os
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pipeline import (
    assemble,
    bev,
    export,
    hypotheses,
    parallel,
    posegraph,
    stitch,
    verifiers,
    verify,
    walls,
)
from pipeline.data import TourError
from pipeline.files import atomic_write_json
from pipeline.options import ReconstructOptions
from pipeline.state import load_state, save_state
from pipeline.tour import load_tour

#: progress(stage, fraction of that stage done in [0, 1])
Progress = Callable[[str, float], None]


def _no_progress(stage: str, fraction: float) -> None:
    return None


#: Stage results kept in an archive of their own: (save, load). The BEV views, the bulk of
#: a job's state, are an npz-layout zip that a reader opens per pano (bev.BevArchive).
ARCHIVED: dict[str, tuple[Callable[[Path, Any], None], Callable[[Path], Any]]] = {
    "bev": (bev.save_bevs, bev.BevArchive),
}


@dataclass(frozen=True)
class Workspace:
    """Where a job's stage outputs live: ``out_dir/.work``.

    An archived result (the BEV views) that this object saved is kept in memory too, so a
    run in one process (the CLI) does not read back the tens of MB it has just written; it
    is used only while the file is the one written (same inode, size and modification time)."""

    out_dir: Path
    _kept: dict[str, tuple[Any, tuple[int, int, int]]] = field(
        default_factory=dict, compare=False, repr=False
    )

    @property
    def work_dir(self) -> Path:
        return self.out_dir / ".work"

    def path(self, name: str) -> Path:
        return self.work_dir / f"{name}.npz"

    def done(self, name: str) -> bool:
        return self.path(name).is_file()

    @classmethod
    def branch(cls, base: Workspace, out_dir: Path, first: str) -> Workspace:
        """A fresh workspace at ``out_dir`` (whatever was there removed) holding ``base``'s
        results of the stages before ``first`` and its timings: the stages from ``first``
        on can run again with other settings."""
        if out_dir.exists():
            shutil.rmtree(out_dir)
        workspace = cls(Path(out_dir))
        workspace.work_dir.mkdir(parents=True)
        for name in [*STAGES[: STAGES.index(first)], "timings"]:
            shutil.copy(base.path(name), workspace.path(name))
        return workspace

    def _stamp(self, name: str) -> tuple[int, int, int] | None:
        try:
            status = self.path(name).stat()
        except FileNotFoundError:
            return None
        # written atomically (a new file renamed over the old): a new inode every time
        return status.st_ino, status.st_size, status.st_mtime_ns

    def save(self, name: str, value: Any) -> None:
        if name in ARCHIVED:
            ARCHIVED[name][0](self.path(name), value)
            self._kept[name] = (value, self._stamp(name))
            return
        save_state(self.path(name), value)

    def load(self, name: str) -> Any:
        path = self.path(name)
        if name in ARCHIVED:
            kept = self._kept.get(name)
            if kept is not None and kept[1] == self._stamp(name):
                return kept[0]
            return ARCHIVED[name][1](path)
        return load_state(path)

    def remove_partial(self, name: str) -> None:
        """Delete what a killed writer of ``name`` left half-written: its temporary files (a
        stage's result; for export, the output files too). Finished files stay."""
        folders = [self.work_dir] + (
            [self.out_dir, self.out_dir / "layouts"] if name == "export" else []
        )
        for folder in folders:
            pattern = ".*.tmp" if folder != self.work_dir else f".{name}.*.tmp"
            for path in folder.glob(pattern):
                path.unlink(missing_ok=True)

    def first_unfinished(self) -> str | None:
        return next((stage for stage in STAGES if not self.done(stage)), None)

    def clear(self, keep: tuple[str, ...] = ()) -> None:
        for path in self.work_dir.glob("*.npz"):
            if path.stem not in keep:
                path.unlink()


@dataclass(frozen=True)
class StageResult:
    stage: str
    seconds: float
    count: int


@dataclass(frozen=True)
class StageInputs:
    """What a stage's function is given: the tour, its workspace (earlier stages' outputs,
    by name), the options, the stage's progress callback and, for benchmarks, other
    assembly settings."""

    stage: Stage
    tour_dir: Path
    workspace: Workspace
    options: ReconstructOptions
    report: Callable[[float], None]
    assemble_settings: assemble.AssembleSettings | None = None
    #: processes a stage may fork to use more cores (verification only)
    processes: int = 1

    def load(self, name: str) -> Any:
        """An earlier stage's output; only those the stage declares (and the run's timings)."""
        if name not in self.stage.inputs and name != "timings":
            raise RuntimeError(f"stage {self.stage.name} reads {name} but does not declare it")
        return self.workspace.load(name)

    def decisions(self) -> np.ndarray | None:
        """An annotator's decisions, where the job has them."""
        done = self.workspace.done("decisions")
        return self.workspace.load("decisions") if done else None


def _layout(given: StageInputs) -> Any:
    options = given.options
    return load_tour(given.tour_dir, options.layouts, options.camera_height_m,
                     zind_layout_key=options.zind_layout, progress=given.report)  # fmt: skip


def _bev(given: StageInputs) -> Any:
    return bev.render_tour_bevs(
        given.load("layout"), progress=given.report, threads=given.processes
    )


def _hypotheses(given: StageInputs) -> Any:
    tour = given.load("layout")
    return hypotheses.generate(tour.pano_ids, tour.layouts, progress=given.report)


#: Fewer hypotheses than this per process are verified in one process: forking, and each
#: child's own verifier, would cost more than they save.
MIN_HYPOTHESES_PER_PROCESS = 200


def _verify(given: StageInputs) -> Any:
    tour, hypotheses, bevs = given.load("layout"), given.load("hypotheses"), given.load("bev")
    options = given.options
    processes = min(given.processes, len(hypotheses) // MIN_HYPOTHESES_PER_PROCESS)
    if processes <= 1 or options.verifier == "oracle":  # the oracle is faster than a fork
        return verify.score_hypotheses(verifiers.make_verifier(options), hypotheses, tour, bevs,
                                       threshold=options.threshold, progress=given.report)  # fmt: skip
    # Every pano's views read before the fork: the children share them.
    bevs = {pano_id: bevs[pano_id] for pano_id in bevs}
    start = time.perf_counter()

    def part(k: int, report: Callable[[float], None]) -> verify.ScoredHypotheses:
        # Its own verifier, one thread: an onnxruntime session is not shared across a fork.
        verifier = verifiers.make_verifier(options, threads=1)
        return verify.score_hypotheses(verifier, _slice(hypotheses, k, processes), tour, bevs,
                                       threshold=options.threshold, progress=report)  # fmt: skip

    with parallel.opencv_threads(1):  # each child has a core: no pool of its own needed
        parts = parallel.map_forked(part, processes, processes, given.report)
    joined = verify.join_scored(parts)
    return dataclasses.replace(joined, seconds=time.perf_counter() - start)


def _slice(all_hypotheses: hypotheses.Hypotheses, part: int, parts: int) -> hypotheses.Hypotheses:
    """The ``part``-th of ``parts`` contiguous slices of the hypotheses."""
    bounds = np.linspace(0, len(all_hypotheses), parts + 1).astype(int)
    return all_hypotheses.subset(np.arange(bounds[part], bounds[part + 1]))


def _assemble(given: StageInputs) -> Any:
    if given.options.assembly == "threshold":
        return None
    tour = given.load("layout")
    return assemble.assemble(
        tour.pano_ids,
        given.load("hypotheses"),
        given.load("verify").scores,
        [tour.layouts[pid] for pid in tour.pano_ids],
        settings=given.assemble_settings,
        decisions=given.decisions(),
        progress=given.report,
    )


def _posegraph(given: StageInputs) -> Any:
    tour, scored, assembly = given.load("layout"), given.load("verify"), given.load("assemble")
    # the threshold's way: a clash-free forest of the passing hypotheses
    rooms = (
        posegraph.RoomShapes.of([tour.layouts[pid] for pid in tour.pano_ids])
        if assembly is None
        else None
    )
    decisions = given.decisions()

    def place(chosen: hypotheses.Hypotheses, final: bool) -> posegraph.PoseGraphResult:
        return posegraph.estimate_poses(
            tour.pano_ids,
            chosen,
            scored.scores,
            scored.threshold,
            progress=given.report if final else None,
            rooms=rooms,
            decisions=decisions,
            selected=None if assembly is None else assembly.selected,
        )

    return walls.place_fitting_walls(given.load("hypotheses"), tour.layouts, place)


def _stitch(given: StageInputs) -> Any:
    return stitch.stitch_floorplan(
        given.load("layout").layouts, given.load("posegraph"), progress=given.report
    )


def _export(given: StageInputs) -> Any:
    workspace = given.workspace
    return export.write_outputs(
        workspace.out_dir,
        given.load("layout"),
        given.load("hypotheses"),
        given.load("verify"),
        given.load("posegraph"),
        given.load("stitch"),
        timings=given.load("timings") if workspace.done("timings") else {},
        options=given.options,
        assembly=given.load("assemble"),
    )


@dataclass(frozen=True)
class Stage:
    """One stage of the method, declared once for the CLI, the worker and the benchmarks."""

    name: str
    run: Callable[[StageInputs], Any]
    #: the earlier stages' outputs it reads
    inputs: tuple[str, ...]
    #: what its count in report.json's ``stages`` counts, from its output
    count: Callable[[Any], int]
    #: rough share of a whole run's time, for one overall progress figure
    weight: float
    #: runs again when an annotator's decisions change
    resolves: bool = False
    #: its output is the run's report (``report.json``), which gets every stage's timings
    reports: bool = False


PIPELINE = (
    Stage("layout", _layout, (), lambda tour: len(tour.panos), 0.05),
    Stage("bev", _bev, ("layout",), len, 0.15),
    Stage("hypotheses", _hypotheses, ("layout",), len, 0.10),
    Stage("verify", _verify, ("layout", "hypotheses", "bev"), lambda v: int(len(v.scores)), 0.45),
    Stage("assemble", _assemble, ("layout", "hypotheses", "verify"),
          lambda a: 0 if a is None else int(a.selected.sum()), 0.05, resolves=True),
    Stage("posegraph", _posegraph, ("layout", "hypotheses", "verify", "assemble"),
          lambda p: len(p.components), 0.10, resolves=True),
    Stage("stitch", _stitch, ("layout", "posegraph"), lambda f: len(f.rooms), 0.05,
          resolves=True),
    Stage("export", _export, ("layout", "hypotheses", "verify", "assemble", "posegraph", "stitch"),
          lambda _: 4, 0.05, resolves=True, reports=True),  # the four output files
)  # fmt: skip
STAGE = {stage.name: stage for stage in PIPELINE}
STAGES = tuple(STAGE)
#: What an annotator's decisions change: the assembly and every stage after it.
RESOLVED_STAGES = tuple(stage.name for stage in PIPELINE if stage.resolves)
STAGE_WEIGHTS = {stage.name: stage.weight for stage in PIPELINE}


def run_stage(
    stage: str,
    tour_dir: Path | str,
    workspace: Workspace,
    options: ReconstructOptions,
    progress: Progress = _no_progress,
    assemble_settings: assemble.AssembleSettings | None = None,
    processes: int = 1,
) -> StageResult:
    """Run one stage from the outputs of the previous ones, and save its output.
    ``assemble_settings``: other search settings than the chosen ones (for benchmarks);
    ``processes``: how many a stage may fork to use more cores."""
    if stage not in STAGE:
        raise ValueError(f"unknown stage {stage!r}; stages are {', '.join(STAGES)}")
    declared = STAGE[stage]

    def report(fraction: float) -> None:
        progress(stage, fraction)

    start = time.perf_counter()
    progress(stage, 0.0)
    missing = [name for name in declared.inputs if not workspace.done(name)]
    if missing:
        raise RuntimeError(f"stage {stage} needs {', '.join(missing)} first ({workspace.work_dir})")
    given = StageInputs(
        declared, Path(tour_dir), workspace, options, report, assemble_settings, processes
    )
    value = declared.run(given)
    seconds = time.perf_counter() - start
    result = StageResult(stage, seconds, declared.count(value))
    timings = workspace.load("timings") if workspace.done("timings") else {}
    timings[stage] = {"seconds": round(seconds, 4), "count": result.count}
    if declared.reports:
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
    progress: Callable[[float], None] | None = None,
) -> int:
    """Score one slice of the hypotheses (for fanning out); returns how many were scored.
    ``progress`` hears the fraction of this slice done."""
    tour = workspace.load("layout")
    part = _slice(workspace.load("hypotheses"), chunk, n_chunks)
    scored = verify.score_hypotheses(
        verifiers.make_verifier(options),
        part,
        tour,
        workspace.load("bev"),
        threshold=options.threshold,
        progress=progress,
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


def available_cores() -> int:
    """The cores this process may run on."""
    return len(os.sched_getaffinity(0))


def reconstruct(
    tour_dir: Path | str,
    out_dir: Path | str,
    options: ReconstructOptions | None = None,
    progress: Progress = _no_progress,
    resume: bool = False,
    decisions: Path | str | None = None,
    processes: int | None = None,
) -> dict:
    """Run every stage; returns the report (also written to OUT_DIR/report.json).

    The tour is validated before anything is written, so bad input leaves OUT_DIR untouched.
    ``decisions``: an ``alignments.json`` of the same run whose accept / reject decisions
    override the verifier in the pose graph (with ``resume``, only the stages from the pose
    graph on run again). ``processes``: how many the run may use (default: the cores this
    process may run on).
    """
    options = options or ReconstructOptions()
    processes = processes or available_cores()
    workspace = Workspace(Path(out_dir))
    if resume and workspace.done("options") and workspace.load("options") != options:
        raise TourError(
            f"{workspace.work_dir}: was run with other options ({workspace.load('options')!r}); "
            "resume it with the same options, or run without --resume"
        )
    for stage in STAGES:
        if stage == RESOLVED_STAGES[0] and decisions is not None:
            # before the first stage the decisions change
            apply_decisions(
                workspace, export.read_decisions(decisions, workspace.load("hypotheses"))
            )
        if resume and workspace.done(stage):
            continue
        run_stage(stage, tour_dir, workspace, options, progress, processes=processes)
        if stage == STAGES[0] and not resume:
            # Only now, with the input validated by the first stage, drop what an earlier
            # run left.
            workspace.clear(keep=("layout", "timings"))
            workspace.save("options", options)
    return workspace.load("export")
