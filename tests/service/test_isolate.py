"""worker.isolate: a stage in a child process of its own, stopped even inside a C call."""

from __future__ import annotations

import os
import threading
import time

import pytest

from pipeline.data import TourError
from worker.isolate import ChildDied, StageTimeout, Stopped, run_isolated


def test_the_value_and_the_exception_come_back() -> None:
    stop = threading.Event()
    assert run_isolated(lambda report: {"n": 3}, stop)["n"] == 3
    assert run_isolated(lambda report: os.getpid(), stop) != os.getpid()  # another process

    def bad_tour(report) -> None:  # noqa: ANN001
        raise TourError("panos/a.jpg: not a panorama")

    with pytest.raises(TourError, match="panos/a.jpg"):
        run_isolated(bad_tour, stop)


def test_progress_comes_back_and_a_cancel_seen_there_stops_the_child() -> None:
    heard = []

    def work(report) -> int:  # noqa: ANN001
        for k in range(5):
            report("verify", k / 5)
        return 7

    assert run_isolated(work, threading.Event(), on_progress=lambda *a: heard.append(a)) == 7
    assert heard == [("verify", k / 5) for k in range(5)]

    def cancelled(*_args) -> None:
        raise RuntimeError("cancelled")

    def forever(report) -> None:  # noqa: ANN001
        report("bev", 0.1)
        time.sleep(60)

    started = time.monotonic()
    with pytest.raises(RuntimeError, match="cancelled"):
        run_isolated(forever, threading.Event(), on_progress=cancelled)
    assert time.monotonic() - started < 2.0


def test_a_stop_kills_a_child_blocked_in_a_c_call() -> None:
    # time.sleep blocks in C: no exception raised into a thread could end it early
    stop = threading.Event()
    threading.Timer(0.3, stop.set).start()
    started = time.monotonic()
    with pytest.raises(Stopped):
        run_isolated(lambda report: time.sleep(60), stop)
    assert time.monotonic() - started < 2.0


def test_the_time_limit_kills_the_child() -> None:
    started = time.monotonic()
    with pytest.raises(StageTimeout, match="time limit of 0.5 s"):
        run_isolated(lambda report: time.sleep(60), threading.Event(), limit_s=0.5)
    assert time.monotonic() - started < 2.0


def test_a_child_killed_from_outside_is_reported() -> None:
    with pytest.raises(ChildDied, match="signal 9"):
        run_isolated(lambda report: os.kill(os.getpid(), 9), threading.Event())
