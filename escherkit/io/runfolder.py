"""Run folders are data: safe loading, a writer's lock, a marker for unfinished runs.

A run folder (``optimize(..., out_dir=...)``, ``escherkit escherize --out``) holds
``config.json``, ``checkpoint.pt``, ``params.pt`` and pictures.  Opening one never runs
code: ``.pt`` files are read with ``torch.load(weights_only=True)`` (tensors, numbers,
strings and plain containers only), so a crafted pickle is refused.  While a run writes
into a folder it holds ``.escherkit.lock`` (its process id and host); a second writer is
refused, and a lock left by a process that has died is detected and taken over.  Until a
run's results are all written the folder holds ``INCOMPLETE``; such a folder is not taken
for a finished run.  A ``config.json`` that escherkit did not write is never overwritten.
"""

from __future__ import annotations

import contextlib
import json
import os
import socket
import threading
import time
from pathlib import Path

try:
    import fcntl
except ImportError:  # Windows: the lock file alone
    fcntl = None

from .atomic import atomic_write_text

__all__ = [
    "INCOMPLETE",
    "LOCK",
    "RUN_FORMAT",
    "RunExistsError",
    "RunFolderError",
    "RunLock",
    "claim_run_dir",
    "holds_run",
    "is_finished",
    "load_pt",
    "read_config_dict",
]

#: Value of the ``"format"`` key that marks a config.json as written by escherkit.
RUN_FORMAT = "escherkit-run/1"
LOCK = ".escherkit.lock"
INCOMPLETE = "INCOMPLETE"


class RunFolderError(ValueError):
    """A run folder that cannot be used as asked (corrupt, foreign, locked, unfinished).

    ``cli_message`` is the same message worded for the command line (flags instead of
    Python arguments).
    """

    def __init__(self, message: str, cli_message: str | None = None):
        super().__init__(message)
        self.cli_message = cli_message or message


class RunExistsError(RunFolderError, FileExistsError):
    """The folder holds a run already, and neither resuming nor overwriting was asked."""


#: Files of which any one means that a folder holds a run (finished, stopped or saving).
RUN_MARKS = ("result.json", "params.pt", "checkpoint.pt")


def holds_run(run_dir) -> bool:
    """True when ``run_dir`` holds a run: its results (finished or half-saved) or a
    checkpoint."""
    run = Path(run_dir)
    return any((run / f).exists() for f in RUN_MARKS)


def refuse_existing_run(run_dir, overwrite: bool = False, legacy=None) -> None:
    """Refuse to start a new run in ``run_dir`` when it holds one (:func:`holds_run`: a
    finished or half-saved run's results, or a checkpoint), unless ``overwrite``; a
    ``config.json`` that escherkit did not write is refused even then
    (:func:`read_config_dict`)."""
    run = Path(run_dir)
    if run.exists() and not run.is_dir():
        raise NotADirectoryError(f"out_dir: expected a folder, got the file {run}")
    read_config_dict(run, legacy)
    if not overwrite and holds_run(run):
        raise RunExistsError(
            f"{run} holds a run already; pass overwrite=True to replace it, or choose "
            "another out_dir",
            cli_message=f"{run} holds a run already; add --overwrite to replace it, or "
                        "choose another --out")


# ------------------------------------------------------------------------------ loading
def load_pt(path, what: str, required=()) -> dict:
    """Read a ``.pt`` file of a run folder without running code from it.

    Parameters
    ----------
    path : path
        ``checkpoint.pt`` or ``params.pt``.
    what : str
        What the file is, for messages ("checkpoint", "parameters").
    required : sequence of str
        Keys the file's dict must hold.

    Returns
    -------
    dict
        On the CPU (``map_location="cpu"``), whatever device it was saved from.

    Raises
    ------
    RunFolderError
        The file is missing, truncated or corrupt, is not a dict with ``required``, or
        holds objects other than tensors and plain containers (a pickle that would run
        code is refused, never executed).
    """
    import pickle

    import torch

    path = Path(path)
    if not path.is_file():
        raise RunFolderError(f"{what} file not found: expected {path}")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
        raise RunFolderError(
            f"refusing to load the {what} {path}: it holds objects other than tensors and "
            f"plain containers, which could run code (torch.load weights_only=True: {first})"
        ) from None
    except Exception as exc:  # zip/EOF/runtime errors of a truncated or corrupt file
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
        raise RunFolderError(
            f"cannot read the {what} {path}: the file is truncated or corrupt "
            f"({type(exc).__name__}: {first[:200]})"
        ) from None
    if not isinstance(state, dict):
        raise RunFolderError(f"{what} {path}: expected a dict, got {type(state).__name__}")
    missing = [k for k in required if k not in state]
    if missing:
        raise RunFolderError(f"{what} {path}: expected keys {list(required)}, missing "
                             f"{missing}")
    return state


def read_config_dict(run_dir, legacy=None) -> dict | None:
    """The config dict stored in ``run_dir/config.json`` (``"format"`` key removed).

    Returns ``None`` when there is no config.json.  Raises :class:`RunFolderError` for a
    config.json that escherkit did not write (not JSON, not an object, or without the
    ``"format": "escherkit-run/1"`` key and not a valid escherkit config either).

    ``legacy`` judges a config written before the format key: a callable that raises
    ``TypeError`` or ``ValueError`` for a dict that is no escherkit config (the fit wing
    passes its config parser; this wing knows no config schema). Without it such a file
    is refused as foreign.
    """
    path = Path(run_dir) / "config.json"
    if not path.exists():
        return None
    foreign = (f"{path} was not written by escherkit (expected a JSON object with "
               f'"format": "{RUN_FORMAT}"); refusing to use or overwrite it: choose another '
               "output folder")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError):
        raise RunFolderError(foreign) from None
    if not isinstance(data, dict):
        raise RunFolderError(foreign)
    fmt = data.pop("format", None)
    if fmt is not None and fmt != RUN_FORMAT:
        raise RunFolderError(f"{path}: expected format {RUN_FORMAT!r}, got {fmt!r}")
    if fmt is None:  # written before the format key: accept a valid escherkit config only
        if legacy is None:
            raise RunFolderError(foreign)
        try:
            legacy(data)
        except (TypeError, ValueError):
            raise RunFolderError(foreign) from None
    return data


def config_json(config_dict: dict) -> str:
    """The text of config.json for ``config_dict`` (with the format key first)."""
    return json.dumps({"format": RUN_FORMAT, **config_dict}, indent=2)


#: Files every finished run folder holds.
RUN_FILES = ("config.json", "params.pt", "mesh.obj", "result.json")


def is_finished(run_dir) -> bool:
    """True when ``run_dir`` holds the results of a run that finished saving them."""
    run = Path(run_dir)
    return all((run / f).is_file() for f in RUN_FILES) and not (run / INCOMPLETE).exists()


def mark_incomplete(run_dir, why: str) -> None:
    """Write the ``INCOMPLETE`` marker (removed by :func:`mark_complete`)."""
    atomic_write_text(Path(run_dir) / INCOMPLETE,
                      f"{why}\nThis run folder's results are not (all) written yet; a run "
                      "stopped before they were is resumed with --resume.\n")


def mark_complete(run_dir) -> None:
    with contextlib.suppress(FileNotFoundError):
        os.remove(Path(run_dir) / INCOMPLETE)


# --------------------------------------------------------------------------------- lock
def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, owned by someone else
        return True
    except OSError:
        return False
    return True


class _Held:
    """A lock this process holds: its owner, how deep it is nested, and the thread it is
    lent to (:meth:`RunLock.lent`)."""

    def __init__(self, owner):
        self.owner, self.depth, self.lent_to = owner, 1, None


_HELD: dict[str, _Held] = {}
_HELD_GUARD = threading.Lock()


class RunLock:
    """Exclusive writer's lock on a run folder (a context manager).

    The lock is the file ``.escherkit.lock`` holding the owner's process id and host, and
    on POSIX an ``fcntl.flock`` on it: the kernel gives the lock to one process only, and
    takes it back when that process ends, however it ends (a kill -9 leaves the file,
    which the next writer takes over; no one can take over a lock that is still held, so
    two writers can never both hold it).  A lock file that no process holds but that
    names a live process on this host (or another host) is respected (a writer without
    flock, e.g. an older escherkit); one whose process is gone is taken.  Where there is
    no ``fcntl`` (Windows) the file is created atomically (a hard link of a complete
    file, ``O_EXCL`` where links are not supported) and a stale one taken over.

    A live owner - another process or another run in this process - gets
    :class:`RunFolderError`; the same thread may nest a lock inside one it holds only
    within :meth:`lent` (a command line that holds the folder for a whole run and calls
    code that takes the lock itself).
    """

    def __init__(self, run_dir):
        self.run_dir = Path(run_dir)
        self.path = self.run_dir / LOCK
        self.held = False
        self._fd = None
        self._nested = None

    @property
    def _key(self) -> str:
        return os.path.realpath(self.path)

    def _busy(self, owner) -> RunFolderError:
        who = "" if owner is None else f"process {owner[0]} on {owner[1]}, "
        return RunFolderError(
            f"{self.run_dir} is in use by another run ({who}lock file {self.path}); wait "
            "for it to finish or choose another output folder. If that process is gone, "
            "delete the lock file.")

    def _owner(self):
        try:
            info = json.loads(self.path.read_text(encoding="utf-8"))
            return int(info["pid"]), str(info["host"])
        except (OSError, ValueError, KeyError, TypeError):
            return None

    @staticmethod
    def _me() -> dict:
        return {"pid": os.getpid(), "host": socket.gethostname(), "since": time.time()}

    def _live_other(self, owner) -> bool:
        """``owner`` (pid, host) of a lock file is a live process other than this one."""
        if owner is None:
            return False
        pid, host = owner
        if host != socket.gethostname():
            return True
        return pid != os.getpid() and _alive(pid)

    # ----------------------------------------------------------------- with flock
    def _acquire_flock(self) -> None:
        text = json.dumps(self._me()).encode()
        for _ in range(5):
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                os.close(fd)
                raise self._busy(self._owner()) from None
            # the file locked must still be the one at the path: a writer releasing its
            # lock removes the file first, so one who locked the removed file retries
            try:
                here = os.stat(self.path)
            except FileNotFoundError:
                here = None
            mine = os.fstat(fd)
            if here is None or (here.st_ino, here.st_dev) != (mine.st_ino, mine.st_dev):
                os.close(fd)
                continue
            owner = self._owner()
            if self._live_other(owner):  # a writer that does not use flock
                os.close(fd)
                raise self._busy(owner)
            os.pwrite(fd, text, 0)
            os.ftruncate(fd, len(text))
            self._fd = fd
            return
        raise RunFolderError(f"could not take the lock {self.path}: it keeps reappearing")

    # ------------------------------------------------------ without flock (Windows)
    def _create(self, text: str) -> None:
        """Create the lock file holding ``text`` at once (FileExistsError if it exists):
        written under a temporary name, then hard-linked onto the lock's name, so that no
        one ever reads a lock file without its owner in it."""
        tmp = self.run_dir / f".escherkit.lock.{os.getpid()}.{time.monotonic_ns()}"
        tmp.write_text(text, encoding="utf-8")
        try:
            os.link(tmp, self.path)
        except FileExistsError:
            raise
        except OSError:  # no hard links on this file system: exclusive create instead
            fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            with os.fdopen(fd, "w", encoding="utf-8") as f:
                f.write(text)
        finally:
            with contextlib.suppress(FileNotFoundError):
                os.remove(tmp)

    def _acquire_link(self) -> None:
        for _ in range(3):
            try:
                self._create(json.dumps(self._me()))
            except FileExistsError:
                owner = self._owner()
                if self._live_other(owner):
                    raise self._busy(owner) from None
                with contextlib.suppress(FileNotFoundError):  # stale: its writer is dead
                    os.remove(self.path)
                continue
            return
        raise RunFolderError(f"could not take the lock {self.path}: it keeps reappearing")

    # ---------------------------------------------------------------------- public
    def acquire(self) -> RunLock:
        if self.held:
            raise RunFolderError(f"the lock {self.path} is held already by this RunLock")
        key = self._key
        with _HELD_GUARD:
            entry = _HELD.get(key)
            if entry is not None:
                if entry.lent_to != threading.get_ident():
                    raise RunFolderError(
                        f"{self.run_dir} is in use by another run in this process (lock file "
                        f"{self.path}); wait for it to finish or choose another output "
                        "folder.")
                entry.depth += 1
                self._nested, self.held = entry, True
                return self
            if fcntl is not None:
                self._acquire_flock()
            else:
                self._acquire_link()
            _HELD[key] = _Held(self)
            self.held = True
            return self

    def release(self) -> None:
        if not self.held:
            return
        with _HELD_GUARD:
            self.held = False
            if self._nested is not None:
                self._nested.depth -= 1
                self._nested = None
                return
            _HELD.pop(self._key, None)
            with contextlib.suppress(FileNotFoundError):
                os.remove(self.path)  # first, while it is held (see _acquire_flock)
            if self._fd is not None:
                os.close(self._fd)
                self._fd = None

    @contextlib.contextmanager
    def lent(self):
        """Within the block, a :class:`RunLock` on the same folder taken by this thread
        nests inside this one instead of being refused."""
        if not self.held:
            raise RunFolderError(f"the lock {self.path} is not held: nothing to lend")
        entry = _HELD[self._key] if self._nested is None else self._nested
        previous, entry.lent_to = entry.lent_to, threading.get_ident()
        try:
            yield self
        finally:
            entry.lent_to = previous

    def __enter__(self) -> RunLock:
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()


@contextlib.contextmanager
def claim_run_dir(run_dir):
    """Hold ``run_dir``'s lock for a block, creating the folder (and its parents) if need
    be; on the way out the lock is released and the folders this created are removed
    again when they are empty: a refused, failed or stopped run leaves no empty folder
    behind (one that wrote a checkpoint or results keeps them)."""
    run = Path(run_dir)
    if run.exists() and not run.is_dir():
        raise NotADirectoryError(f"out_dir: expected a folder, got the file {run}")
    created = []
    for d in reversed([run, *run.parents]):
        if not d.exists():
            d.mkdir()
            created.append(d)
    try:
        with RunLock(run) as lock:
            yield lock
    finally:
        for d in reversed(created):
            try:
                d.rmdir()
            except OSError:  # not empty: it holds what the run wrote (or another's)
                break
