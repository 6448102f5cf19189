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
    assert run_isolated(lambda: {"pid": os.getpid(), "n": 3}, stop)["n"] == 3
    assert run_isolated(os.getpid, stop) != os.getpid()  # it ran in another process

    def bad_tour() -> None:
        raise TourError("panos/a.jpg: not a panorama")

    with pytest.raises(TourError, match="panos/a.jpg"):
        run_isolated(bad_tour, stop)


def test_a_stop_kills_a_child_blocked_in_a_c_call() -> None:
    # time.sleep blocks in C: no exception raised into a thread could end it early
    stop = threading.Event()
    threading.Timer(0.3, stop.set).start()
    started = time.monotonic()
    with pytest.raises(Stopped):
        run_isolated(lambda: time.sleep(60), stop)
    assert time.monotonic() - started < 2.0


def test_the_time_limit_kills_the_child() -> None:
    started = time.monotonic()
    with pytest.raises(StageTimeout, match="time limit of 0.5 s"):
        run_isolated(lambda: time.sleep(60), threading.Event(), limit_s=0.5)
    assert time.monotonic() - started < 2.0


def test_a_child_killed_from_outside_is_reported() -> None:
    with pytest.raises(ChildDied, match="signal 9"):
        run_isolated(lambda: os.kill(os.getpid(), 9), threading.Event())
