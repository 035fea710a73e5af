"""Sweeps: a grid of runs, one run folder each, on Ray (a laptop or a cluster) or in-process.

    import escherkit as ek
    spec = {"base": {"guidance": {"kind": "image", "target": "bird"}, "steps": 400},
            "grid": {"group": ["632", "442"], "seed": [0, 1, 2]}}
    df = ek.sweep(spec, "runs/my_sweep")            # local Ray: all CPUs and GPUs
    df = ek.sweep(spec, "/shared/sweep", address="auto")   # an existing Ray cluster

A sweep root holds one folder per config (named by its group and a hash of its fields, so a
config keeps its folder when the list changes), ``sweep.json`` (the sweep's state, written
atomically after every change) and ``results.csv`` (one row per config: labels, config
fields, ``status``, ``error``, ``run_dir``, ``seconds``, ``reused`` and the metrics of
:func:`escherkit.metrics.tile_metrics`).

Running a sweep again does only what is missing: a run whose folder holds its result and
metrics is reused, an interrupted run resumes from its checkpoint (exact resume, the same
numbers as an uninterrupted run), a failed run is tried again (``retry_failed``).  A run
whose worker process dies is retried by Ray (``retries``) and resumes from its checkpoint;
a run that raises is recorded as failed with its message and the others go on.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import itertools
import json
import os
import signal
import socket
import threading
import time
import traceback
import warnings
from pathlib import Path

from .._optional import install_command, require
from ..fit.optimize import CHECKPOINT, OptimizeConfig, optimize
from ..fit.runs import load_run
from ..io.atomic import atomic_open, atomic_write_text
from ..io.runfolder import is_finished
from . import RESULTS
from .metrics import tile_metrics

__all__ = ["expand", "load_metrics", "run_name", "sweep"]

STATE = "sweep.json"
METRICS = "metrics.json"
ATTEMPT = "attempt.json"
ERROR = "error.txt"
#: Ray task options a ``resources`` dict may set.
RESOURCE_KEYS = ("num_cpus", "num_gpus", "memory", "resources", "accelerator_type")
SPEC_KEYS = ("base", "grid", "configs")


# ------------------------------------------------------------------------------ specs
#: Guidance kinds a sweep can build in its workers (from the config alone).
GUIDANCE_KINDS = ("image", "composite", "sds")


def _config(item, where: str) -> OptimizeConfig:
    if isinstance(item, OptimizeConfig):
        cfg = item
    elif isinstance(item, dict):
        try:
            cfg = OptimizeConfig.from_dict(item)
        except (TypeError, ValueError) as err:
            raise ValueError(f"{where}: {err}") from None
    else:
        raise TypeError(f"{where}: expected an OptimizeConfig or a dict of its fields, got "
                        f"{type(item).__name__}")
    kind = cfg.guidance.get("kind")
    if kind not in GUIDANCE_KINDS:  # caught here, not inside the run
        raise ValueError(f"{where}: guidance kind: expected one of {list(GUIDANCE_KINDS)}, "
                         f"got {kind!r}")
    return cfg


def _kind(x) -> str:
    """What ``x`` is, for a message that must not quote a file's contents."""
    if isinstance(x, (list, tuple, dict)):
        return f"a {type(x).__name__} of {len(x)}"
    return f"a {type(x).__name__}"


def expand(spec) -> list[tuple[dict, OptimizeConfig]]:
    """The runs of a sweep spec, as ``(labels, config)`` pairs in order.

    ``spec`` is one of

    - a list of :class:`OptimizeConfig` or dicts of its fields;
    - a dict with any of ``base`` (fields shared by every run), ``configs`` (a list of
      dicts, each merged over ``base``) and ``grid`` (``{field: [values]}``: the cartesian
      product, the last key varying fastest; a dict value ``{label: {field: value}}`` is an
      axis of named variants, and its key becomes a label column of the results);
    - a path to a JSON file holding either of the above.
    """
    if isinstance(spec, (str, os.PathLike)):
        spec = _read_spec(Path(spec))
    if isinstance(spec, OptimizeConfig):
        spec = [spec]
    if isinstance(spec, (list, tuple)):
        return [({}, _config(c, f"configs[{i}]")) for i, c in enumerate(spec)]
    if not isinstance(spec, dict):
        raise TypeError(f"sweep spec: expected a list of configs, a dict with keys "
                        f"{list(SPEC_KEYS)} or a JSON file, got {type(spec).__name__}")
    unknown = set(spec) - set(SPEC_KEYS)
    if unknown:
        raise ValueError(f"sweep spec: unknown keys {sorted(unknown)}; expected some of "
                         f"{list(SPEC_KEYS)}")
    base = spec.get("base", {})
    if isinstance(base, OptimizeConfig):
        base = base.to_dict()
    if not isinstance(base, dict):
        raise ValueError(f"sweep spec: 'base': expected a dict of config fields, got "
                         f"{_kind(base)}")
    configs = spec.get("configs", [{}])
    if not isinstance(configs, (list, tuple)) or not configs:
        raise ValueError(f"sweep spec: 'configs': expected a non-empty list, got "
                         f"{_kind(configs)}")
    grid = spec.get("grid", {})
    if not isinstance(grid, dict):
        raise ValueError(f"sweep spec: 'grid': expected a dict of axes, got {_kind(grid)}")
    axes = _grid_axes(grid)
    out = []
    for j, item in enumerate(configs):
        item = item.to_dict() if isinstance(item, OptimizeConfig) else item
        if not isinstance(item, dict):
            raise ValueError(f"sweep spec: configs[{j}]: expected a dict, got {_kind(item)}")
        for combo in itertools.product(*axes):
            labels, fields_ = {}, {**base, **item}
            for lab, change in combo:
                labels.update(lab)
                fields_.update(change)
            out.append((labels, _config(fields_, f"sweep spec run {len(out)}")))
    return out


def _read_spec(path: Path):
    """The JSON of a sweep spec file (a one-line error for a missing, binary, invalid or
    too deeply nested file)."""
    if not path.exists():
        raise FileNotFoundError(f"sweep spec: no such file {str(path)!r}")
    if not path.is_file():
        raise ValueError(f"sweep spec: expected a JSON file, got {str(path)!r}, which is "
                         f"{'a folder' if path.is_dir() else 'not a regular file'}")
    try:
        spec = json.loads(path.read_text(encoding="utf-8"))
    except UnicodeDecodeError:
        raise ValueError(f"sweep spec {str(path)!r}: expected a JSON text file, got "
                         "bytes that are not UTF-8") from None
    except json.JSONDecodeError as err:
        raise ValueError(f"sweep spec {str(path)!r} is not valid JSON: {err.msg} (line "
                         f"{err.lineno}, column {err.colno})") from None
    except RecursionError:
        raise ValueError(f"sweep spec {str(path)!r}: expected a JSON list or object, got "
                         "one nested too deeply to read") from None
    return spec


def _grid_axes(grid: dict) -> list[list[tuple[dict, dict]]]:
    """The axes of a sweep grid, each a list of ``(labels, changed fields)``: a list of
    values of a config field, or named variants ``{label: {field: value}}``."""
    fields = {f.name for f in dataclasses.fields(OptimizeConfig)}
    axes = []
    for key, values in grid.items():
        if isinstance(values, dict):
            if key in fields:
                raise ValueError(f"sweep spec: grid axis {key!r} is a config field, so it "
                                 f"takes a list of values, got a dict")
            bad = [k for k, v in values.items() if not isinstance(v, dict)]
            if bad or not values:
                raise ValueError(f"sweep spec: named-variant axis {key!r}: expected a map of "
                                 f"labels to dicts of config fields, got {_kind(values)}")
            axes.append([({key: label}, change) for label, change in values.items()])
        elif isinstance(values, (list, tuple)) and values:
            if key not in fields:
                raise ValueError(f"sweep spec: grid axis {key!r} is not a config field; "
                                 f"expected one of {sorted(fields)} (or a dict of named "
                                 f"variants)")
            axes.append([({}, {key: v}) for v in values])
        else:
            raise ValueError(f"sweep spec: grid axis {key!r}: expected a non-empty list (or a "
                             f"dict of named variants), got {_kind(values)}")
    return axes


def config_hash(config: OptimizeConfig) -> str:
    """12 hex digits identifying what a run computes (every field but checkpoint_every)."""
    d = config.to_dict()
    d.pop("checkpoint_every")
    return hashlib.sha1(json.dumps(d, sort_keys=True).encode()).hexdigest()[:12]


def run_name(config: OptimizeConfig) -> str:
    """The run folder's name: the group (``*`` spelled ``star``) and the config's hash."""
    group = config.group.replace("*", "star").replace("/", "-")
    return f"{group}-{config_hash(config)}"


# ----------------------------------------------------------------------- one run
def _read_json(path: Path):
    try:
        return json.loads(path.read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return None


def _complete(run_dir: Path, want_metrics: bool) -> bool:
    return is_finished(run_dir) and (
        not want_metrics or _read_json(run_dir / METRICS) is not None)


def _execute(config: dict, run_dir: str, want_metrics: bool, threads: int | None,
             return_files: bool = False, callback=None) -> dict:
    """Run (or resume, or only measure) one config in its folder; never raises for a failing
    run: returns ``{"status": "done" | "failed", ...}``.  Runs in a Ray worker or in-process.

    ``return_files``: ``run_dir`` is this node's scratch folder and the finished run's files
    (all but the checkpoint) come back in ``out["files"]`` for the driver to write.
    """
    import torch


    if threads is not None:
        torch.set_num_threads(threads)
    in_ray = threads is not None
    if in_ray and str(config.get("device", "cpu")).startswith("cuda:") and _ray_gpus():
        config = {**config, "device": "cuda"}  # Ray made its GPU the only visible one
    run = Path(run_dir)
    run.mkdir(parents=True, exist_ok=True)
    previous = _read_json(run / ATTEMPT) or {}
    attempt = {"attempt": int(previous.get("attempt", 0)) + 1, "host": socket.gethostname(),
               "pid": os.getpid(), "started": time.time()}
    atomic_write_text(run / ATTEMPT, json.dumps(attempt))
    t0 = time.perf_counter()
    try:
        cfg = OptimizeConfig.from_dict(config)
        if is_finished(run):
            result = load_run(run)  # escherkit.fit.runs: tensors only, never pickle
        else:
            result = optimize(cfg, out_dir=run, resume=(run / CHECKPOINT).is_file(),
                              progress=False, callback=callback)
        metrics = tile_metrics(result) if want_metrics else {}
        atomic_write_text(run / METRICS, json.dumps(metrics, indent=2))
    except Exception as err:  # a failing run is a result of the sweep, not its end
        atomic_write_text(run / ERROR, traceback.format_exc())
        out = {"status": "failed", "error": f"{type(err).__name__}: {err}",
               "seconds": time.perf_counter() - t0, "host": attempt["host"]}
    else:
        with contextlib.suppress(FileNotFoundError):
            (run / ERROR).unlink()
        out = {"status": "done", "error": "", "seconds": time.perf_counter() - t0,
               "metrics": metrics, "host": attempt["host"]}
    if return_files:
        out["files"] = {str(p.relative_to(run)): p.read_bytes() for p in sorted(run.rglob("*"))
                        if p.is_file() and p.name != CHECKPOINT and not p.name.startswith(".")}
    return out


def _ray_gpus() -> list:
    try:
        import ray

        return ray.get_gpu_ids() if ray.is_initialized() else []
    except (ImportError, RuntimeError):
        return []


def _scratch(root: Path, name: str) -> str:
    """A worker node's own folder for a run whose files are returned through Ray (stable, so
    a retry on the same node resumes from the checkpoint)."""
    import tempfile

    key = hashlib.sha1(str(root.resolve()).encode()).hexdigest()[:10]
    return str(Path(tempfile.gettempdir()) / "escherkit-sweep" / key / name)


def _write_files(run: Path, files: dict) -> None:

    for rel, data in files.items():
        path = run / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_open(path, "wb") as f:
            f.write(data)


def load_metrics(run_dir) -> dict:
    """The :func:`escherkit.metrics.tile_metrics` of a run folder that a sweep measured."""
    m = _read_json(Path(run_dir) / METRICS)
    if m is None:
        raise FileNotFoundError(f"{run_dir}: no {METRICS} (not measured by a sweep, or the "
                                "run did not finish)")
    return m


# ---------------------------------------------------------------------------- sweep
def _has_cuda() -> bool:
    import torch

    return torch.cuda.is_available()


def _ray_joined() -> bool:
    try:
        import ray
    except ImportError:
        return False
    return ray.is_initialized()


def _resources(config: OptimizeConfig, resources) -> dict:
    if callable(resources):
        res = resources(config)
    elif resources is not None:
        res = resources
    elif str(config.device).startswith("cuda") or (config.device == "auto" and _has_cuda()):
        res = {"num_cpus": 1, "num_gpus": 1}
    else:
        res = {"num_cpus": 1}
    if not isinstance(res, dict) or set(res) - set(RESOURCE_KEYS):
        raise ValueError(f"resources: expected a dict with keys among {list(RESOURCE_KEYS)} "
                         f"(or a callable returning one), got {res!r}")
    return dict(res)


def _flat(config: OptimizeConfig) -> dict:
    row = {}
    for k, v in config.to_dict().items():
        if isinstance(v, dict):
            row.update({f"{k}.{kk}": (json.dumps(vv) if isinstance(vv, (list, dict)) else vv)
                        for kk, vv in v.items()})
        else:
            row[k] = v
    return row


class _State:
    """The sweep's own record (``sweep.json``), rewritten atomically on every change."""

    def __init__(self, root: Path, entries):
        self.path = root / STATE
        old = _read_json(self.path) or {}
        self.previous = {r["name"]: r for r in old.get("runs", []) if "name" in r}
        self.runs = [{"name": name, "run_dir": name, "labels": labels,
                      "config": cfg.to_dict(), "status": "pending", "error": "",
                      "seconds": None, "reused": False}
                     for labels, cfg, name in entries]
        self.metrics: list[dict] = [{} for _ in self.runs]

    def save(self) -> None:
        atomic_write_text(self.path, json.dumps({"version": 1, "updated": time.time(),
                                                 "runs": self.runs}, indent=1))


def sweep(configs, out_dir, address: str | None = None, workers: int | None = None, *,
          resources=None, metrics: bool = True, retries: int = 3, retry_failed: bool = True,
          return_files: bool = False, backend: str | None = None, progress: bool = True):
    """Run every config of a sweep, each in its own folder under ``out_dir``.

    Parameters
    ----------
    configs : list, dict or path
        A list of :class:`OptimizeConfig` (or dicts), a grid spec or a JSON file of either
        (see :func:`expand`).
    out_dir : path
        The sweep root (on a cluster: storage that every node sees at the same path).
    address : str, optional
        A Ray cluster to join (``"auto"``, ``"ray://head:10001"``, ...).  ``None``: the
        Ray instance this process already joined, else a new local one (all CPUs and GPUs).
    workers : int, optional
        At most this many runs at a time (default: as many as the resources allow).
    resources : dict or callable(config) -> dict, optional
        Ray resources per run (``num_cpus``, ``num_gpus``, ``memory``, ``resources``,
        ``accelerator_type``).  Default: one GPU (and one CPU) for a CUDA config, one CPU
        otherwise.  A run uses as many torch threads as its ``num_cpus``.
    metrics : bool
        Compute :func:`escherkit.metrics.tile_metrics` of every run (in its worker).
    retries : int
        Ray retries of a run whose worker process died (``max_retries``).
    retry_failed : bool
        Try the runs that failed in an earlier call again (else report them as failed).
    return_files : bool
        For a cluster without shared storage: each run works in a scratch folder on its
        worker's node and its files (all but the checkpoint) come back through Ray into
        ``out_dir`` on this machine.  A retried run resumes only when it lands on the same
        node; otherwise it starts again (same numbers, more time).
    backend : "ray", "local" or None
        ``None``: Ray when it is installed, else in this process one run after another (with
        a warning).  ``"local"``: in this process, without Ray.
    progress : bool
        A progress bar of runs done / total and failures.

    Returns
    -------
    pandas.DataFrame
        One row per config, in order: its labels (named-variant axes), its fields
        (``guidance`` flattened to ``guidance.kind`` ...), ``status`` ("done", "failed" or,
        after a Ctrl-C, "pending"), ``error``, ``run_dir``, ``seconds``, ``reused`` and the
        metrics.  Also written to ``out_dir/results.csv``.

    A Ctrl-C (KeyboardInterrupt) stops the runs in flight (in-process: at the end of the
    step, with a checkpoint; on Ray: their processes, which resume from their last periodic
    checkpoint, ``checkpoint_every``), writes the state and the table of what is finished,
    and re-raises; call ``sweep`` again to go on with the same numbers.
    """
    if backend not in (None, "ray", "local"):
        raise ValueError(f"backend: expected 'ray', 'local' or None, got {backend!r}")
    if workers is not None and (not isinstance(workers, int) or workers < 1):
        raise ValueError(f"workers: expected a positive int or None, got {workers!r}")
    if not isinstance(retries, int) or retries < 0:
        raise ValueError(f"retries: expected a non-negative int, got {retries!r}")
    # 1. the runs, checked before anything runs
    runs = expand(configs)
    names = _run_names(runs)
    _check_resources(runs, resources, address)
    # 2. their state: those finished (or failed) in an earlier call are not run again
    root = Path(out_dir)
    root.mkdir(parents=True, exist_ok=True)
    state = _State(root, [(lab, cfg, n) for (lab, cfg), n in zip(runs, names)])
    todo = _pending(state, root, metrics, retry_failed)
    state.save()
    # 3. the rest, on Ray or in this process, each result recorded as it comes
    backend = _backend(backend, todo, address)
    record = _Recorder(root, state, names, len(runs) - len(todo), progress)
    try:
        if todo and backend == "local":
            with _StepBoundaryInterrupt() as stop:
                for i in todo:
                    state.runs[i]["status"] = "running"
                    state.save()
                    record(i, _execute(runs[i][1].to_dict(), str(root / names[i]), metrics,
                                       None, callback=stop))
                    stop.check()
        elif todo:
            _run_ray(todo, runs, names, root, state, record, address, workers, resources,
                     metrics, retries, return_files)
    except KeyboardInterrupt:
        for r in state.runs:
            if r["status"] == "running":
                r["status"] = "pending"
        state.save()
        _write_results(root, state)
        raise
    finally:
        record.bar.close()
    return _write_results(root, state)


def _run_names(runs) -> list[str]:
    """The run folders' names of ``expand``'s runs, refusing two configs of the same run."""
    if not runs:
        raise ValueError("sweep: no configs given")
    names = [run_name(cfg) for _, cfg in runs]
    seen: dict[str, int] = {}
    for i, n in enumerate(names):
        if n in seen:
            raise ValueError(f"sweep: configs {seen[n]} and {i} are the same run ({n}); "
                             "give each run a different field (e.g. seed)")
        seen[n] = i
    return names


def _check_resources(runs, resources, address) -> None:
    """Every run's resources resolve, and none asks a new local Ray for a GPU that this
    machine does not have (it would wait forever)."""
    for i, (_, cfg) in enumerate(runs):
        res = _resources(cfg, resources)
        if res.get("num_gpus", 0) and address is None and not _ray_joined() and \
                not _has_cuda():
            raise ValueError(f"sweep: run {i} asks for a GPU (device {cfg.device!r}), but "
                             "CUDA is not available on this machine; use device 'cpu' or "
                             "'auto', or give address= of a Ray cluster with GPUs")


def _pending(state: _State, root: Path, metrics: bool, retry_failed: bool) -> list[int]:
    """Indices of the runs still to do; marks the finished ones (and, unless
    ``retry_failed``, the failed ones) of an earlier call as reused."""
    todo = []
    for i, r in enumerate(state.runs):
        run = root / r["name"]
        old = state.previous.get(r["name"], {})
        if _complete(run, metrics):
            r.update(status="done", reused=True, seconds=old.get("seconds"))
            state.metrics[i] = _read_json(run / METRICS) if metrics else {}
        elif old.get("status") == "failed" and not retry_failed:
            r.update(status="failed", error=old.get("error", ""), reused=True)
        else:
            todo.append(i)
    return todo


def _backend(backend: str | None, todo: list[int], address) -> str | None:
    """Where the runs go: Ray when asked or installed, else this process (with a
    warning); refused combinations raise."""
    if todo and backend != "local":
        try:
            import ray  # noqa: F401

            return "ray"
        except ImportError:
            if address is not None or backend == "ray":
                raise ImportError("sweep: Ray is not installed (needed for address= and "
                                  "backend='ray'); install it with "
                                  f"`{install_command('cluster')}`") from None
            warnings.warn(f"Ray is not installed ({install_command('cluster')}): running "
                          f"the sweep's {len(todo)} runs one after another in this process",
                          stacklevel=3)
            return "local"
    if todo and address is not None:
        raise ValueError("sweep: address= needs backend='ray' (or None)")
    return backend


class _Recorder:
    """Records each finished run: its files (``return_files``), its state and metrics,
    the results table, and the progress bar of runs done and failed."""

    def __init__(self, root: Path, state: _State, names: list[str], done: int,
                 progress: bool):
        from tqdm.auto import tqdm

        self.root, self.state, self.names = root, state, names
        self.bar = tqdm(total=len(names), initial=done, desc="sweep", unit="run",
                        disable=not progress)
        self.failed = sum(r["status"] == "failed" for r in state.runs)
        self.bar.set_postfix(failed=self.failed)

    def __call__(self, i: int, out: dict) -> None:
        if out.get("files"):
            _write_files(self.root / self.names[i], out["files"])
        r = self.state.runs[i]
        r.update(status=out["status"], error=out.get("error", ""),
                 seconds=out.get("seconds"), host=out.get("host"))
        self.state.metrics[i] = out.get("metrics", {}) if out["status"] == "done" else {}
        self.failed += out["status"] == "failed"
        self.state.save()
        _write_results(self.root, self.state)
        self.bar.update(1)
        self.bar.set_postfix(failed=self.failed)


class _StepBoundaryInterrupt:
    """In-process runs: a Ctrl-C takes effect at the end of the current step (raised from the
    step callback, so the checkpoint that optimize saves is a state between two steps); a
    second Ctrl-C stops at once."""

    def __init__(self):
        self.requested = False
        self.previous = None

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            self.previous = signal.signal(signal.SIGINT, self._handler)
        return self

    def __exit__(self, *exc):
        if self.previous is not None:
            signal.signal(signal.SIGINT, self.previous)
        return False

    def _handler(self, signum, frame):
        self.requested = True
        print("sweep: stopping after this step (Ctrl-C again to stop at once)", flush=True)
        signal.signal(signal.SIGINT, self.previous)

    def check(self) -> None:
        if self.requested:
            raise KeyboardInterrupt

    def __call__(self, opt, row) -> None:
        self.check()


def _run_ray(todo, runs, names, root, state, record, address, workers, resources, metrics,
             retries, return_files) -> None:
    import ray

    own = not ray.is_initialized()
    if own:
        ray.init(address=address, include_dashboard=False, log_to_driver=False)
    pending: dict = {}
    try:
        gpus = float(ray.cluster_resources().get("GPU", 0))
        for i in todo:
            need = float(_resources(runs[i][1], resources).get("num_gpus", 0))
            if need > gpus:  # the task would wait for a GPU forever
                raise ValueError(f"sweep: run {i} asks for {need:g} GPU(s) (device "
                                 f"{runs[i][1].device!r}), but the Ray cluster has {gpus:g}; "
                                 "use device 'cpu' or 'auto', or a cluster with GPUs")
        task = ray.remote(_execute)
        queue = list(todo)
        limit = workers or len(queue)
        while queue or pending:
            while queue and len(pending) < limit:
                i = queue.pop(0)
                cfg = runs[i][1]
                res = _resources(cfg, resources)
                threads = max(1, int(res.get("num_cpus", 1)))
                run_dir = _scratch(root, names[i]) if return_files else \
                    str((root / names[i]).resolve())
                ref = task.options(max_retries=retries, retry_exceptions=False, **res).remote(
                    cfg.to_dict(), run_dir, metrics, threads, return_files)
                pending[ref] = i
                state.runs[i]["status"] = "running"
            state.save()
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                i = pending.pop(ref)
                try:
                    out = ray.get(ref)
                except ray.exceptions.RayError as err:  # worker died past its retries, ...
                    out = {"status": "failed", "error": f"{type(err).__name__}: {err}"}
                record(i, out)
    except KeyboardInterrupt:
        # stop the runs' processes; each resumes from its last checkpoint (written between
        # steps, so exactly) when the sweep is called again
        for ref in pending:
            ray.cancel(ref, force=True)
        if pending:
            ray.wait(list(pending), num_returns=len(pending), timeout=10)
        raise
    finally:
        if own:
            ray.shutdown()


def _write_results(root: Path, state: _State):

    pd = require("pandas", extra="cluster", purpose="the results table of a sweep")

    rows = []
    for r, m in zip(state.runs, state.metrics):
        # (a target file moved since the run must not stop the table from being written)
        cfg = OptimizeConfig.from_dict(r["config"], check_files=False)
        rows.append({**r["labels"], **_flat(cfg), "status": r["status"], "error": r["error"],
                     "run_dir": str(root / r["name"]), "seconds": r["seconds"],
                     "reused": r["reused"], **(m or {})})
    df = pd.DataFrame(rows)
    atomic_write_text(root / RESULTS, df.to_csv(index=False))
    return df
