"""Escherization on held-out targets: procrustes distance, validity and time per target.

For every outline of ``benchmarks/heldout`` (see its README; never used for tuning), or
every picture of a folder such as ``benchmarks/heldout_pictures`` (``--targets``; PNG,
JPEG, WebP: the outline of the figure), the fit tries every group whose tile can change
shape (``--group auto``) with the default settings and keeps the best valid tile.
Printed per target: the group chosen, its procrustes distance, validity, the time of the
global stage (every group) and of the refinement; with ``--save`` also the saved tile's
quality (slivers, texture stretch, and for pictures the colour error) and the time of
saving.  Then the medians and a breakdown: meshing (once per process: made anew, and
read from the disk cache, ``escherkit.fit.setup_cache``), global stage, refinement, and
with ``--save`` the clean interior, the inverse (parameters), the picture map and the
writing of the folder.

Two references run in the same process:

- ``--previous COMMIT`` (default ``PREVIOUS``, the state before the last speed work;
  ``--no-previous`` to skip): the fit of that commit, its ``fit/escherize.py`` and
  ``fit/outline.py`` read from git and run on the same targets against this checkout's
  other modules: the ratio of its time to ours, and its distance beside ours.  Its
  distance is measured with its own procrustes distance; ours is also given in that
  measure (``old-measure``), so that the two are compared on one scale.
- ``--rest``: the fit without the global start and the lattice (the rest tile refined by
  the same loss, the issue's prototype), on the group the full method chose.

``--cli N`` also times the whole command line (``escherkit escherize --target X --group
auto --out DIR``, start-up and import included) on the first N targets, and the import
of ``escherkit.cli`` alone.  On a shared machine the absolute seconds are noisy: the
ratios are what to compare (the run says how loaded the machine was).

    .venv/bin/python benchmarks/bench_escherize.py            # all 12, every group
    .venv/bin/python benchmarks/bench_escherize.py --targets benchmarks/tuning
    .venv/bin/python benchmarks/bench_escherize.py --quick    # 2 targets, 2 groups
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
import types
from pathlib import Path

import numpy as np

from escherkit.fit import setup_cache
from escherkit.fit.escherize import (
    METHODS,
    FitConfig,
    _setup,
    escherize_groups,
    fit_group,
    shape_groups,
    single_thread,
)
from escherkit.fit.outline import (
    PICTURE_SUFFIXES,
    best_phase,
    canonical_start,
    load_outline,
    picture_outline,
    resample_closed,
)
from escherkit.fit.saving import save_fit
from escherkit.fit.workers import MODES as PARALLEL_MODES
from escherkit.fit.workers import parallel_mode
from escherkit.groups import get_group
from escherkit.guidance.image_target import load_picture

HELDOUT = Path(__file__).resolve().parent / "heldout"
ROOT = Path(__file__).resolve().parent.parent
#: the commit whose escherize is the "previous method" by default: the last before the
#: fourth round of issue 20's speed work (worker processes, ...); 5a33407 was the third's
PREVIOUS = "abb6a90"


def heldout_targets(folder=HELDOUT) -> dict:
    """``{name: (path, (m,2) outline, picture or None)}`` of a held-out folder: its
    outline files (``*.txt``) and its pictures (the outline of the figure)."""
    out = {}
    for p in sorted(Path(folder).iterdir()):
        if p.suffix == ".txt":
            out[p.stem] = (p, load_outline(p), None)
        elif p.suffix.lower() in PICTURE_SUFFIXES:
            picture = load_picture(p)
            out[p.stem] = (p, picture_outline(picture), picture)
    return out


def baseline_config(cfg: FitConfig) -> FitConfig:
    """The same budget without the global start (one uniform start) and the lattice."""
    d = cfg.to_dict()
    d.update(lattice=False, starts=1, offsets=1, rotations=1, refine_corners=0, fit_steps=0,
             weight_range=tuple(d["weight_range"]))
    return FitConfig(**d)


def previous_method(commit: str = PREVIOUS):
    """``(escherize, outline)`` modules of ``commit``, read with ``git show`` and run
    against this checkout's other modules (None when git or the commit is missing)."""
    mods = {}
    for name in ("outline", "escherize"):
        try:
            src = subprocess.run(["git", "show", f"{commit}:escherkit/fit/{name}.py"],
                                 cwd=ROOT, capture_output=True, text=True, check=True).stdout
        except (OSError, subprocess.CalledProcessError):
            return None
        src = src.replace("from .outline import", "from ._previous_outline import")
        full = f"escherkit.fit._previous_{name}"
        mod = types.ModuleType(full)
        mod.__package__, mod.__file__ = "escherkit.fit", f"<{commit}:escherkit/fit/{name}.py>"
        sys.modules[full] = mod
        try:
            exec(compile(src, mod.__file__, "exec"), mod.__dict__)
        except ImportError as err:   # the commit needs modules this checkout moved
            print(f"previous method (commit {commit}) skipped: {err}")
            return None
        mods[name] = mod
    return mods["escherize"], mods["outline"]


def sampling_residual(tile_loop: np.ndarray, target: np.ndarray, n: int = 120) -> float:
    """How much the distance moves when the target's samples slide by a fraction of a
    sample (1/4, 1/2, 3/4): the quadrature error that no choice of start removes."""
    Q = canonical_start(target)
    d = []
    for f in (0.0, 0.25, 0.5, 0.75):
        w = resample_closed(Q, n, phase=f)
        d.append(best_phase(tile_loop, w - w.mean(0))[0])
    return max(d) - min(d)


def _loadavg() -> str:
    try:
        return ", ".join(f"{x:.1f}" for x in os.getloadavg())
    except OSError:
        return "?"


def time_cli(target_file: Path) -> float:
    """Wall seconds of the whole ``escherkit escherize`` command on one target."""
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "escherkit.cli", "escherize", "--target",
                        str(target_file), "--group", "auto", "--out", str(Path(tmp) / "run")],
                       check=True, capture_output=True, env={**os.environ, "MPLBACKEND": "Agg"})
        return time.perf_counter() - t0


def time_import() -> float:
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", "import escherkit.cli"], check=True)
    return time.perf_counter() - t0


def _arguments(argv):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--targets", default=str(HELDOUT),
                    help="folder of outline files and/or pictures")
    ap.add_argument("--groups", default="auto", help="comma-separated groups or auto")
    ap.add_argument("--steps", type=int, default=None, help="refinement steps per group")
    ap.add_argument("--method", default="tutte", choices=METHODS,
                    help="the refinement (FitConfig.method)")
    ap.add_argument("--parallel", default="auto", choices=PARALLEL_MODES,
                    help="worker processes or threads (FitConfig.parallel)")
    ap.add_argument("--workers", type=int, default=0,
                    help="threads of the fit (0: one per core; 1: the serial fit)")
    ap.add_argument("--quick", action="store_true", help="2 targets, 2 groups, few steps")
    ap.add_argument("--previous", default=PREVIOUS, help="commit of the previous method")
    ap.add_argument("--no-previous", action="store_true", help="skip the previous method")
    ap.add_argument("--rest", action="store_true", help="also fit the rest-tile reference")
    ap.add_argument("--no-baseline", action="store_true", help="skip both references")
    ap.add_argument("--cli", type=int, default=0, help="time the CLI on this many targets")
    ap.add_argument("--json", help="also write the rows to this JSON file")
    ap.add_argument("--save", help="save each winner as a run folder under this folder "
                    "(adds its quality and the saving's time)")
    return ap.parse_args(argv)


def _save_row(best, table, path, picture, outline, out: Path) -> dict:
    """Save the winner as a run folder; its quality and the saving's seconds."""
    t0 = time.perf_counter()
    save_fit(best, out, str(path), table, picture=picture, outline=outline, overwrite=True)
    seconds = time.perf_counter() - t0
    result = json.loads((out / "result.json").read_text())
    q, parts = result.get("quality", {}), result.get("save_seconds", {})
    return {"save_s": seconds, "slivers": q.get("slivers"), "stretch": q.get("stretch"),
            "stretch_above_4": q.get("stretch_above_4"),
            "colour_error": q.get("colour_error"), "save_parts": parts}


def _fit_row(name, path, P, picture, groups, cfg, previous, prev_cfg, args) -> dict:
    """One target: ours (and the references) fitted, the row of numbers."""
    t0, c0 = time.perf_counter(), _cpu_seconds()
    walls = {}
    best, table = escherize_groups(P, groups, cfg, timings=walls)
    wall, cpu = time.perf_counter() - t0, _cpu_seconds() - c0
    loop = best.tile[best.mesh.boundary_loop]
    row = {"target": name, "points": len(P), "group": best.group,
           "distance": best.distance, "valid": bool(best.valid), "wall_s": wall,
           "cpu_s": cpu, "global_s": walls["global"],
           "refine_s": walls["explore"] + walls["finish"],
           "explore_s": walls["explore"], "finish_s": walls["finish"],
           "check_s": walls["results"] + walls["check"],
           "sampling_residual": sampling_residual(loop, P, cfg.n_samples), "groups": table}
    if previous is not None:
        row["old_measure"] = previous[1].procrustes_distance(loop, P, cfg.n_samples)
        t1 = time.perf_counter()
        pb, _ = previous[0].escherize_groups(P, groups, prev_cfg)
        row.update(prev_group=pb.group, prev_distance=pb.distance,
                   prev_wall_s=time.perf_counter() - t1, prev_valid=bool(pb.valid))
    if args.rest and not args.no_baseline:
        row["rest_distance"] = fit_group(P, best.group, baseline_config(cfg)).distance
    if args.save:
        row.update(_save_row(best, table, path, picture, P, Path(args.save) / name))
    return row


def _line(row: dict, previous: bool, save: bool) -> str:
    def num(key, fmt, width):
        v = row.get(key)
        return f"{'' if v is None else format(v, fmt):>{width}s}"

    text = (f"{row['target']:16s} {row['points']:4d} {row['group']:>12s} "
            f"{row['distance']:9.4f} {num('old_measure', '9.4f', 9)} {str(row['valid']):>6s} "
            f"{row['global_s']:7.2f} {row['refine_s']:7.2f} {row['wall_s']:7.2f}")
    if save:
        text += (f" {num('slivers', '7.1%', 7)} {num('stretch', '7.2f', 7)} "
                 f"{num('colour_error', '7.3f', 7)} {num('save_s', '6.2f', 6)}")
    if previous:
        text += (f" {row['prev_group']:>12s} {row['prev_distance']:8.4f} "
                 f"{row['prev_wall_s']:7.1f} {row['prev_wall_s'] / row['wall_s']:6.2f}")
    return text


def _header(previous: bool, save: bool) -> str:
    head = (f"{'target':16s} {'pts':>4s} {'group':>12s} {'distance':>9s} {'old-meas':>9s} "
            f"{'valid':>6s} {'global':>7s} {'refine':>7s} {'wall s':>7s}")
    if save:
        head += f" {'slivers':>7s} {'stretch':>7s} {'colour':>7s} {'save s':>6s}"
    if previous:
        head += f" {'prev grp':>12s} {'prev d':>8s} {'prev s':>7s} {'ratio':>6s}"
    return head


def cfg_threads(args) -> int:
    """The workers the fit runs on (``--workers``, 0: one per core)."""
    return FitConfig(workers=args.workers).thread_count()


def _cpu_seconds() -> float:
    """CPU seconds of this process and of its ended children (the fit's worker
    processes, counted once the pool has stopped them)."""
    try:
        import resource
    except ImportError:   # (not POSIX: no children's times)
        return time.process_time()
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.process_time() + kids.ru_utime + kids.ru_stime


def _meshing(groups: list, cfg) -> tuple[float, float]:
    """Seconds of every group's mesh, Tutte system, boundary space and ordering (once per
    process): ``(made, read)``, made anew (the disk cache off) and read from the disk
    cache (``fit.setup_cache``; made first where it has none).  ``_setup`` then holds
    them for the rest of the run."""
    names = [(get_group(g).name, cfg.resolution_for(g)) for g in groups]
    f = cfg.graded_faces()
    saved = os.environ.get(setup_cache.CACHE_ENV)
    with single_thread():
        os.environ[setup_cache.CACHE_ENV] = "off"
        try:
            t0 = time.perf_counter()
            for g, r in names:
                _setup.__wrapped__(g, r, f)
            made = time.perf_counter() - t0
        finally:
            if saved is None:
                del os.environ[setup_cache.CACHE_ENV]
            else:
                os.environ[setup_cache.CACHE_ENV] = saved
        for g, r in names:     # (stored where the cache has none)
            if setup_cache.load(g, r, f) is None:
                _setup.__wrapped__(g, r, f)
        t0 = time.perf_counter()
        for g, r in names:
            _setup(g, r, f)
        return made, time.perf_counter() - t0


def _summary(rows: list, meshing: tuple, args, commit: str | None):
    med = statistics.median
    d = [r["distance"] for r in rows]
    print(f"median procrustes distance {med(d):.4f} (mean {np.mean(d):.4f}, max {max(d):.4f}); "
          f"all valid: {all(r['valid'] for r in rows)}; median time "
          f"{med(r['wall_s'] for r in rows):.2f} s wall, {med(r['cpu_s'] for r in rows):.2f} s "
          "CPU per target")
    parts = ""
    if args.save:
        keys = sorted({k for r in rows for k in r["save_parts"]})
        parts = ", saving " + f"{med(r['save_s'] for r in rows):.2f} (" + ", ".join(
            f"{k} {med(r['save_parts'].get(k, 0.0) for r in rows):.2f}" for k in keys) + ")"
    print(f"breakdown (median wall s per target, {cfg_threads(args)} workers, "
          f"{parallel_mode(args.parallel, cfg_threads(args))}): meshing "
          f"{meshing[0]:.2f} made, {meshing[1]:.2f} from the disk cache (once per "
          f"process), global stage "
          f"{med(r['global_s'] for r in rows):.2f}, refinement "
          f"{med(r['refine_s'] for r in rows):.2f} (exploration "
          f"{med(r['explore_s'] for r in rows):.2f}, finish {med(r['finish_s'] for r in rows):.2f}"
          f"), results and check {med(r['check_s'] for r in rows):.2f}{parts}")
    if args.save:
        def m(key):
            v = [r[key] for r in rows if r.get(key) is not None]
            return f"{med(v):.3g}" if v else "-"
        print(f"saved tiles (median): slivers {m('slivers')}, texture stretch {m('stretch')}, "
              f"area beyond 4:1 {m('stretch_above_4')}, colour error {m('colour_error')}")
    print(f"sampling residual (target samples slid by 1/4..3/4 sample): median "
          f"{med(r['sampling_residual'] for r in rows):.1e}, max "
          f"{max(r['sampling_residual'] for r in rows):.1e}")
    if commit is not None:
        ratios = [r["prev_wall_s"] / r["wall_s"] for r in rows]
        pd = [r["prev_distance"] for r in rows]
        om = [r["old_measure"] for r in rows]
        print(f"previous method (commit {commit}): median distance {med(pd):.4f} (ours in its "
              f"measure {med(om):.4f}), median time {med(r['prev_wall_s'] for r in rows):.2f} s; "
              f"time ratio previous/ours: median {med(ratios):.2f}x (min {min(ratios):.2f}x); "
              f"ours closer (its measure) on {sum(o <= p for o, p in zip(om, pd))} of {len(rows)}"
              f", farther by more than 1e-4 on {sum(o > p + 1e-4 for o, p in zip(om, pd))}")


def main(argv=None) -> list[dict]:
    args = _arguments(argv)
    folder = Path(args.targets)
    targets = heldout_targets(folder)
    groups = shape_groups() if args.groups == "auto" else args.groups.split(",")
    kw = {}
    if args.quick:
        targets = dict(list(targets.items())[:2])
        groups = ["2222", "632"]
        kw = {"steps": 5, "explore_steps": 2, "fit_steps": 5, "offsets": 4, "starts": 1}
    if args.steps is not None:
        kw["steps"] = args.steps
    cfg = FitConfig(**kw, workers=args.workers, parallel=args.parallel,
                    method=args.method)
    previous = None if (args.no_previous or args.no_baseline) else previous_method(
        args.previous)
    prev_cfg = previous[0].FitConfig(**kw) if previous is not None else None
    print(f"{len(targets)} targets from {folder.name}, groups: {', '.join(groups)}; "
          f"load average {_loadavg()} on {os.cpu_count()} cores")
    meshing = _meshing(groups, cfg)
    print(_header(previous is not None, bool(args.save)))
    rows = []
    for name, (path, P, picture) in targets.items():
        rows.append(_fit_row(name, path, P, picture, groups, cfg, previous, prev_cfg, args))
        print(_line(rows[-1], previous is not None, bool(args.save)), flush=True)
    _summary(rows, meshing, args, None if previous is None else args.previous)
    if args.cli:
        cli = [time_cli(path) for path, _, _ in list(targets.values())[:args.cli]]
        imp = time_import()
        print(f"CLI (escherize --group auto, start-up included) on {len(cli)} targets: median "
              f"{statistics.median(cli):.2f} s wall (import of escherkit.cli alone {imp:.2f} "
              f"s); load average {_loadavg()}")
        for row, s in zip(rows, cli):
            row["cli_s"] = s
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2, default=float))
    return rows


if __name__ == "__main__":
    main()
