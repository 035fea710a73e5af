"""Independent jobs spread over the cores: forked worker processes where the platform
has them, threads elsewhere.

The outline fit (:func:`~escherkit.fit.escherize.escherize_groups`) is many small,
independent, deterministic jobs: the groups' global starts and the Tutte runs. SuperLU
releases the GIL while it factorises, but about half of a run's step is numpy on small
arrays, which holds it. Two threads on two cores then gain only about 1.1x. Forked
processes share nothing and gain about 1.8x; a fork costs about 15 ms. Each job's
arithmetic is the same wherever it runs, so the result does not depend on the mode or
the number of workers.

``mode``:

- ``"auto"``: processes where ``fork`` exists (Linux) and this process may have children.
  It may not when it is itself a daemonic worker, as in a multiprocessing pool. Threads
  otherwise, and where a process pool cannot be made (no semaphores: a container
  without /dev/shm).
- ``"processes"``: processes, or a ValueError where there is no ``fork``.
- ``"threads"``: threads. Their GIL switch interval is shortened while they run
  (0.2 ms): a thread back from a factorisation then waits less for the GIL.

:func:`beside` runs one job beside the caller while it goes on (the save draws the tiling
picture so, while it writes the rest): a forked process that needs nothing pickled on the
way there, or a thread.

Jobs given to a process pool must be module-level functions of picklable arguments.
The workers ignore SIGINT: Ctrl-C reaches the parent, which stops them when it leaves
the pool.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import signal
import sys
import warnings
from concurrent.futures import ThreadPoolExecutor

__all__ = ["MODES", "Workers", "beside", "check_mode", "core_count", "parallel_mode",
           "worker_pool"]

MODES = ("auto", "processes", "threads")
"""The values of ``mode`` (:func:`worker_pool`) and of ``FitConfig.parallel``."""

SWITCH_INTERVAL = 2e-4
"""The GIL switch interval (s) while threads run jobs (Python's default is 5 ms)."""

WAKE = 0.05
"""How often (s) the parent wakes while it waits for a process pool's jobs, so that a
Ctrl-C reaches it within that time, not only once the jobs are done."""


def _can_fork() -> bool:
    return ("fork" in multiprocessing.get_all_start_methods()
            and not multiprocessing.current_process().daemon)


def check_mode(mode) -> str:
    """``mode`` if it is one of :data:`MODES` (``FitConfig.parallel``), else ValueError."""
    if mode not in MODES:
        raise ValueError(f"parallel: expected one of {', '.join(map(repr, MODES))}, got "
                         f"{mode!r}")
    return mode


def parallel_mode(mode: str = "auto", workers: int = 2) -> str:
    """What :func:`worker_pool` runs ``workers`` jobs at a time on: ``"serial"`` (one
    worker), ``"processes"`` or ``"threads"``."""
    check_mode(mode)
    if workers <= 1:
        return "serial"
    if mode == "processes" and not _can_fork():
        raise ValueError("parallel: 'processes' needs the fork start method and a process "
                         "that may have children; this one has "
                         f"{multiprocessing.get_all_start_methods()} and daemon="
                         f"{multiprocessing.current_process().daemon}")
    if mode == "auto":
        return "processes" if sys.platform.startswith("linux") and _can_fork() else "threads"
    return mode


def _in_worker():
    # Ctrl-C goes to the whole process group: the parent handles it and stops the workers;
    # SIGTERM (from Pool.terminate) ends a worker, whatever handler the parent had.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


class Workers:
    """What :func:`worker_pool` gives: ``map(fn, items)`` and ``start(fn, items)``."""

    def __init__(self, kind: str, pool=None):
        self.kind, self._pool = kind, pool

    def start(self, fn, items: list):
        """Begin ``[fn(x) for x in items]`` on the workers; returns a function that waits
        for the list (the caller may work meanwhile: a process pool's workers are other
        processes).  In order of ``items``."""
        items = list(items)
        if self.kind == "serial" or len(items) <= 1:
            out = [fn(x) for x in items]
            return lambda: out
        if self.kind == "threads":
            it = self._pool.map(fn, items)
            return lambda: list(it)
        pending = self._pool.map_async(fn, items, chunksize=1)

        def wait():
            # in short waits: a Ctrl-C that the kernel hands to one of the pool's own
            # threads only sets Python's flag, which this thread reads when it wakes
            while not pending.ready():
                pending.wait(WAKE)
            return pending.get()

        return wait

    def map(self, fn, items: list) -> list:
        """``[fn(x) for x in items]`` on the workers, in order of ``items``."""
        return self.start(fn, items)()


def core_count() -> int:
    """The cores this process may run on (its affinity on Linux, else the machine's)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:   # not on Linux
        return os.cpu_count() or 1


@contextlib.contextmanager
def _quiet_fork():
    # (Python 3.12+ warns of fork in a process with threads: the workers run only numpy
    # and SciPy on their own arrays and take no lock another thread may hold)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", category=DeprecationWarning, message=".*fork.*")
        yield


@contextlib.contextmanager
def worker_pool(workers: int, mode: str = "auto"):
    """:class:`Workers` that run jobs on up to ``workers`` workers (see the module docs).
    The workers last until the context ends.  In a process pool, ``fn`` and the items
    must be picklable, and whatever the parent cached before the pool began is already in
    the workers (they are forks)."""
    kind = parallel_mode(mode, workers)
    pool = None
    if kind == "processes":
        try:
            with _quiet_fork():
                pool = multiprocessing.get_context("fork").Pool(workers,
                                                                initializer=_in_worker)
        except OSError:   # no semaphores here (a container without /dev/shm): threads
            if mode == "processes":
                raise
            kind = "threads"
    if kind == "serial":
        yield Workers(kind)
        return
    if kind == "threads":
        saved = sys.getswitchinterval()
        sys.setswitchinterval(SWITCH_INTERVAL)
        try:
            with ThreadPoolExecutor(workers) as pool:
                yield Workers(kind, pool)
        finally:
            sys.setswitchinterval(saved)
        return
    try:
        yield Workers(kind, pool)
    finally:
        pool.terminate()
        pool.join()


def _run_beside(fn, item, conn):
    """In the forked process of :func:`beside`: ``fn(item)`` (or what it raised, Ctrl-C
    included) sent back on ``conn``."""
    _in_worker()
    try:
        out = ("done", fn(item))
    except BaseException as e:   # (to the parent, which raises it)
        out = ("raised", e)
    try:
        conn.send(out)
    except Exception as e:       # (a result or an error that does not pickle)
        conn.send(("raised", RuntimeError(f"{fn.__name__}: its result could not be sent "
                                          f"back ({type(e).__name__}: {e})")))
    finally:
        conn.close()


@contextlib.contextmanager
def beside(fn, item, mode: str = "auto"):
    """``fn(item)`` run beside this process while the block runs: yields a function that
    waits for its result (and raises what ``fn`` raised, or a RuntimeError naming ``fn``
    where its process died).  On a forked process where ``mode`` allows one (``fn``'s
    result picklable; nothing is pickled on the way there), else on a thread; a process
    not waited for is stopped when the block ends.  With one core, ``fn(item)`` runs
    first, in this process."""
    check_mode(mode)
    if core_count() < 2:
        out = fn(item)
        yield lambda: out
        return
    if parallel_mode(mode, 2) != "processes":
        with ThreadPoolExecutor(1) as ex:
            yield ex.submit(fn, item).result
        return
    ctx = multiprocessing.get_context("fork")
    recv, send = ctx.Pipe(duplex=False)
    with _quiet_fork():
        proc = ctx.Process(target=_run_beside, args=(fn, item, send), daemon=True)
        proc.start()
    send.close()

    def wait():
        try:
            kind, value = recv.recv()
        except EOFError:
            proc.join()
            raise RuntimeError(f"{fn.__name__}: its worker process stopped (exit code "
                               f"{proc.exitcode}) before it was done") from None
        if kind == "raised":
            raise value
        return value

    try:
        yield wait
    finally:
        if proc.is_alive():
            proc.terminate()
        proc.join()
        recv.close()
