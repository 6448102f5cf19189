"""Work over forked processes (pipeline.parallel), and verification split over them giving
the scores that one process gives."""

from __future__ import annotations

import dataclasses
import os

import cv2
import numpy as np
import pytest

from pipeline import run
from pipeline.bev import render_tour_bevs
from pipeline.cli import main
from pipeline.options import ReconstructOptions
from pipeline.parallel import map_forked, opencv_threads
from pipeline.tour import load_tour
from tests.scenes import two_room_scene, write_tour


def test_parts_come_back_in_order_with_their_progress() -> None:
    heard: list[float] = []

    def work(part: int, report) -> tuple[int, int]:  # noqa: ANN001
        report(0.5)
        return part, os.getpid()

    results = map_forked(work, parts=5, processes=2, progress=heard.append)
    assert [part for part, _ in results] == [0, 1, 2, 3, 4]
    pids = {pid for _, pid in results}
    assert len(pids) == 2 and os.getpid() not in pids, "two forked children did the work"
    assert heard and max(heard) == pytest.approx(0.5) and heard == sorted(heard)
    # one process asked for: the parts run here, in order
    assert map_forked(work, parts=2, processes=1) == [(0, os.getpid()), (1, os.getpid())]


def test_a_failing_part_raises_here_and_a_dead_child_is_reported() -> None:
    def fails(part: int, report) -> int:  # noqa: ANN001
        if part == 3:
            raise ValueError("part 3 is broken")
        return part

    with pytest.raises(ValueError, match="part 3 is broken"):
        map_forked(fails, parts=4, processes=2)

    def dies(part: int, report) -> int:  # noqa: ANN001
        if part == 1:
            os._exit(9)
        return part

    with pytest.raises(RuntimeError, match=r"parts \[1\] ended without a result"):
        map_forked(dies, parts=2, processes=2)


def test_verification_over_two_processes_scores_as_one_does(tmp_path, monkeypatch) -> None:
    tour = write_tour(tmp_path / "tour", *two_room_scene())
    one = tmp_path / "one"
    assert main(["reconstruct", str(tour), "--out", str(one), "--quiet", "--jobs", "1"]) == 0
    workspace = run.Workspace(one)
    n = len(workspace.load("hypotheses"))
    monkeypatch.setattr(run, "MIN_HYPOTHESES_PER_PROCESS", max(1, n // 2))
    run.run_stage("verify", tour, workspace, ReconstructOptions(), processes=1)
    alone = workspace.load("verify")
    run.run_stage("verify", tour, workspace, ReconstructOptions(), processes=2)
    split = workspace.load("verify")
    assert n >= 2 and np.array_equal(alone.scores, split.scores)
    assert np.array_equal(alone.labels, split.labels) and split.verifier == alone.verifier
    assert main(["reconstruct", str(tour), "--out", str(tmp_path / "x"), "--jobs", "0"]) == 2


def test_opencv_threads_are_set_for_the_block_and_given_back() -> None:
    before = cv2.getNumThreads()
    with opencv_threads(1):
        assert cv2.getNumThreads() == 1
        assert map_forked(lambda k, report: cv2.getNumThreads(), 2, 2) == [1, 1]
    assert cv2.getNumThreads() == before


def test_bev_views_rendered_on_two_threads_are_those_of_one_with_the_same_progress(
    tmp_path,
) -> None:
    tour = load_tour(write_tour(tmp_path / "tour", *two_room_scene()), layouts="gt")
    heard_one: list[float] = []
    heard_two: list[float] = []
    one = render_tour_bevs(tour, heard_one.append)
    two = render_tour_bevs(tour, heard_two.append, threads=2)
    assert list(one) == list(two) == tour.pano_ids
    n = len(tour.pano_ids)
    assert heard_one == heard_two == [(k + 1) / n for k in range(n)]  # pano by pano
    for pano in tour.pano_ids:
        for plane in ("floor", "floor_mask", "ceiling", "ceiling_mask"):
            assert np.array_equal(getattr(one[pano], plane), getattr(two[pano], plane))


def test_a_workspace_reads_back_the_bev_views_it_wrote_only_while_the_file_is_its_own(
    tmp_path,
) -> None:
    tour = load_tour(write_tour(tmp_path / "tour", *two_room_scene()), layouts="gt")
    views = render_tour_bevs(tour)
    writer = run.Workspace(tmp_path / "out")
    writer.work_dir.mkdir(parents=True)
    writer.save("bev", views)
    assert writer.load("bev") is views  # not read back from disk
    other = run.Workspace(tmp_path / "out")
    read = other.load("bev")
    assert read is not views and np.array_equal(
        read[tour.pano_ids[0]].floor, views[tour.pano_ids[0]].floor
    )
    # another writer replaces the file: the views kept in memory are no longer used
    changed = {pano: view for pano, view in views.items()}
    first = tour.pano_ids[0]
    changed[first] = dataclasses.replace(views[first], floor=np.zeros_like(views[first].floor))
    other.save("bev", changed)
    assert not writer.load("bev")[first].floor.any()
