"""The worker pool of the outline fit: processes or threads, the same answers in order,
errors and Ctrl-C brought back to the caller, no worker left behind."""

import multiprocessing
import os
import signal
import sys
import time

import pytest

import escherkit.fit.workers as W
from escherkit.fit.escherize import FitConfig
from escherkit.fit.workers import parallel_mode, worker_pool

linux_only = pytest.mark.skipif(not sys.platform.startswith("linux"),
                                reason="worker processes are forked on Linux only")


def _square_and_pid(x):
    return x * x, os.getpid()


def _fails(x):
    if x == 3:
        raise ValueError(f"job {x} failed")
    return x


def _interrupts_the_parent(x):
    if x == 0:
        os.kill(os.getppid(), signal.SIGINT)
    time.sleep(0.2 if x else 0.0)
    return x


def _mode_in_a_daemon(_):
    out = [parallel_mode("auto", 2)]
    try:
        parallel_mode("processes", 2)
    except ValueError as err:
        out.append(str(err))
    return out


@pytest.mark.parametrize("mode", ["threads", pytest.param("processes", marks=linux_only)])
def test_jobs_come_back_in_order_from_their_workers(mode):
    with worker_pool(2, mode) as pool:
        assert pool.kind == mode
        out = pool.map(_square_and_pid, list(range(12)))
        wait = pool.start(_square_and_pid, [5, 6])
        assert [v for v, _ in wait()] == [25, 36]
    assert [v for v, _ in out] == [x * x for x in range(12)]
    pids = {pid for _, pid in out}
    if mode == "processes":
        assert os.getpid() not in pids and len(pids) <= 2
        assert multiprocessing.active_children() == []   # none left behind
    else:
        assert pids == {os.getpid()}


@pytest.mark.parametrize("mode", ["threads", pytest.param("processes", marks=linux_only)])
def test_a_failing_job_raises_its_error_in_the_caller(mode):
    with pytest.raises(ValueError, match="job 3 failed"):
        with worker_pool(2, mode) as pool:
            pool.map(_fails, list(range(6)))
    assert multiprocessing.active_children() == []


@linux_only
def test_ctrl_c_stops_the_workers_and_reaches_the_caller():
    # Ctrl-C reaches the parent (the workers ignore it) while it waits for their jobs, and
    # at once: the jobs take 4 s (39 of 0.2 s on 2 workers), a signal that the kernel
    # hands to one of the pool's threads used to wait for all of them
    clock = time.perf_counter()
    with pytest.raises(KeyboardInterrupt):
        with worker_pool(2, "processes") as pool:
            pool.map(_interrupts_the_parent, list(range(40)))
    assert time.perf_counter() - clock < 2.0
    assert multiprocessing.active_children() == []


def test_one_worker_runs_here_and_modes_are_checked():
    with worker_pool(1, "processes") as pool:
        assert pool.kind == "serial"
        assert pool.map(_square_and_pid, [2]) == [(4, os.getpid())]
    for bad in ("process", "fork", None):
        with pytest.raises(ValueError, match="parallel: expected one of 'auto'"):
            parallel_mode(bad, 2)
        with pytest.raises(ValueError, match="parallel: expected one of 'auto'"):
            FitConfig(parallel=bad)


@linux_only
def test_a_daemonic_process_falls_back_to_threads():
    # a multiprocessing pool's worker may not have children of its own
    with multiprocessing.get_context("fork").Pool(1) as pool:
        auto, refused = pool.map(_mode_in_a_daemon, [0])[0]
    assert auto == "threads"
    assert "'processes' needs the fork start method" in refused and "daemon=True" in refused


@linux_only
def test_no_process_pool_here_means_threads(monkeypatch):
    # a container without /dev/shm has no semaphores: multiprocessing's Pool raises OSError
    class NoPool:
        def Pool(self, *args, **kwargs):
            raise OSError(38, "Function not implemented")

    monkeypatch.setattr(W.multiprocessing, "get_context", lambda method: NoPool())
    with worker_pool(2, "auto") as pool:
        assert pool.kind == "threads"
        assert [v for v, _ in pool.map(_square_and_pid, [1, 2, 3])] == [1, 4, 9]
    with pytest.raises(OSError, match="not implemented"):
        with worker_pool(2, "processes"):
            pass


def _dies(_):
    os._exit(3)


def _sleeps(seconds):
    time.sleep(seconds)
    return seconds


def _raises(fault):
    raise fault


@pytest.mark.parametrize("mode", ["threads", pytest.param("auto", marks=linux_only)])
def test_a_job_beside_this_process_gives_its_result_or_its_error(mode):
    with W.beside(_square_and_pid, 7, mode) as wait:
        value, pid = wait()
    assert value == 49 and (pid != os.getpid()) == (mode == "auto")
    for fault in (ValueError("drawing failed"), KeyboardInterrupt()):
        with pytest.raises(type(fault)):
            with W.beside(_raises, fault, mode) as wait:
                wait()
    assert multiprocessing.active_children() == []
    with pytest.raises(ValueError, match="parallel: expected one of 'auto'"):
        with W.beside(_square_and_pid, 1, "fork"):
            pass


@linux_only
def test_a_job_beside_whose_process_dies_or_is_left_is_an_error_or_stopped():
    with pytest.raises(RuntimeError, match=r"_dies: its worker process stopped \(exit code 3\)"):
        with W.beside(_dies, None) as wait:
            wait()
    # the block left before the job is waited for: its process is stopped, not waited on
    t0 = time.perf_counter()
    with pytest.raises(ValueError, match="the caller's own error"):
        with W.beside(_sleeps, 30.0):
            raise ValueError("the caller's own error")
    assert time.perf_counter() - t0 < 10 and multiprocessing.active_children() == []


def test_one_core_runs_the_job_beside_first_and_here(monkeypatch):
    monkeypatch.setattr(W.os, "sched_getaffinity", lambda pid: {0}, raising=False)
    with W.beside(_square_and_pid, 3) as wait:
        assert wait() == (9, os.getpid())
