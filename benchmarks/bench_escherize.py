"""Escherization on held-out outlines: procrustes distance, validity and time per target.

For every outline of ``benchmarks/heldout`` (see its README; never used for tuning) the
fit tries every group whose tile can change shape (``--group auto``) with the default
settings and keeps the best valid tile.  Printed per target: the group chosen, its
procrustes distance, validity, the time of the global stage (every group) and of the
refinement, then the medians and a breakdown (meshing, global stage, refinement,
saving).

Two references run in the same process:

- ``--previous`` (default on): the method of commit ``PREVIOUS`` (before issue 20's
  speed work), its modules read from git and run on the same targets: the ratio of its
  time to ours, and its distance beside ours.  Its distance is measured with its own
  procrustes distance (whole-sample shifts); ours is also given in that measure
  (``old-measure``), so that the two are compared on one scale.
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

from escherkit.fit.escherize import (
    FitConfig,
    _setup,
    escherize_groups,
    fit_group,
    shape_groups,
    single_thread,
)
from escherkit.fit.outline import (
    best_phase,
    canonical_start,
    load_outline,
    resample_closed,
)
from escherkit.groups import get_group

HELDOUT = Path(__file__).resolve().parent / "heldout"
ROOT = Path(__file__).resolve().parent.parent
#: the commit whose escherize is the "previous method" (the last before issue 20)
PREVIOUS = "7f201be"


def heldout_targets(folder=HELDOUT) -> dict:
    """``{name: (m,2) outline}`` of the held-out set."""
    return {p.stem: load_outline(p) for p in sorted(Path(folder).glob("*.txt"))}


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
        exec(compile(src, mod.__file__, "exec"), mod.__dict__)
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


def main(argv=None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--targets", default=str(HELDOUT), help="folder of outline files")
    ap.add_argument("--groups", default="auto", help="comma-separated groups or auto")
    ap.add_argument("--steps", type=int, default=None, help="refinement steps per group")
    ap.add_argument("--quick", action="store_true", help="2 targets, 2 groups, few steps")
    ap.add_argument("--no-previous", action="store_true",
                    help=f"skip the previous method (commit {PREVIOUS})")
    ap.add_argument("--rest", action="store_true", help="also fit the rest-tile reference")
    ap.add_argument("--no-baseline", action="store_true", help="skip both references")
    ap.add_argument("--cli", type=int, default=0, help="time the CLI on this many targets")
    ap.add_argument("--json", help="also write the rows to this JSON file")
    ap.add_argument("--save", help="save each winner as a run folder under this folder")
    args = ap.parse_args(argv)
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
    cfg = FitConfig(**kw)
    previous = None if (args.no_previous or args.no_baseline) else previous_method()
    if previous is not None:
        prev_cfg = previous[0].FitConfig(**kw)
    print(f"{len(targets)} targets from {folder.name}, groups: {', '.join(groups)}; "
          f"load average {_loadavg()} on {os.cpu_count()} cores")
    # meshing: every group's mesh, Tutte system and null space, once per process
    t0 = time.perf_counter()
    with single_thread():
        for g in groups:
            _setup(get_group(g).name, cfg.resolution_for(g))
    meshing = time.perf_counter() - t0
    head = (f"{'target':16s} {'pts':>4s} {'group':>12s} {'distance':>9s} {'old-meas':>9s} "
            f"{'valid':>6s} {'global':>7s} {'refine':>7s} {'wall s':>7s}")
    if previous is not None:
        head += f" {'prev grp':>12s} {'prev d':>8s} {'prev s':>7s} {'ratio':>6s}"
    print(head)
    rows = []
    for name, P in targets.items():
        t0, c0 = time.perf_counter(), time.process_time()
        best, table = escherize_groups(P, groups, cfg)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        glob = sum(r["global_seconds"] for r in table)
        loop = best.tile[best.mesh.boundary_loop]
        row = {"target": name, "points": len(P), "group": best.group,
               "distance": best.distance, "valid": bool(best.valid), "wall_s": wall,
               "cpu_s": cpu, "global_s": glob, "refine_s": wall - glob,
               "sampling_residual": sampling_residual(loop, P, cfg.n_samples),
               "groups": table}
        line = ""
        if previous is not None:
            row["old_measure"] = previous[1].procrustes_distance(loop, P, cfg.n_samples)
            t1 = time.perf_counter()
            pb, _ = previous[0].escherize_groups(P, groups, prev_cfg)
            row.update(prev_group=pb.group, prev_distance=pb.distance,
                       prev_wall_s=time.perf_counter() - t1, prev_valid=bool(pb.valid))
            line = (f" {pb.group:>12s} {pb.distance:8.4f} {row['prev_wall_s']:7.1f} "
                    f"{row['prev_wall_s'] / wall:6.1f}")
        if args.rest and not args.no_baseline:
            row["rest_distance"] = fit_group(P, best.group, baseline_config(cfg)).distance
        if args.save:
            from escherkit.fit.escherize import save_fit

            t1 = time.perf_counter()
            save_fit(best, Path(args.save) / name, None, table, overwrite=True)
            row["save_s"] = time.perf_counter() - t1
        rows.append(row)
        om = row.get("old_measure")
        print(f"{name:16s} {len(P):4d} {best.group:>12s} {best.distance:9.4f} "
              f"{'' if om is None else f'{om:9.4f}':>9s} {str(best.valid):>6s} {glob:7.2f} "
              f"{wall - glob:7.2f} {wall:7.2f}{line}", flush=True)
    med = statistics.median
    d = [r["distance"] for r in rows]
    print(f"median procrustes distance {med(d):.4f} (mean {np.mean(d):.4f}, max {max(d):.4f}); "
          f"all valid: {all(r['valid'] for r in rows)}; median time "
          f"{med(r['wall_s'] for r in rows):.2f} s wall, {med(r['cpu_s'] for r in rows):.2f} s "
          "CPU per target")
    print(f"breakdown (median s per target): meshing {meshing:.2f} (once per process), global "
          f"stage {med(r['global_s'] for r in rows):.2f}, refinement "
          f"{med(r['refine_s'] for r in rows):.2f}"
          + (f", saving {med(r['save_s'] for r in rows):.2f}" if args.save else ""))
    print(f"sampling residual (target samples slid by 1/4..3/4 sample): median "
          f"{med(r['sampling_residual'] for r in rows):.1e}, max "
          f"{max(r['sampling_residual'] for r in rows):.1e}")
    if previous is not None:
        ratios = [r["prev_wall_s"] / r["wall_s"] for r in rows]
        pd = [r["prev_distance"] for r in rows]
        om = [r["old_measure"] for r in rows]
        print(f"previous method (commit {PREVIOUS}): median distance {med(pd):.4f} (ours in its "
              f"measure {med(om):.4f}), median time {med(r['prev_wall_s'] for r in rows):.2f} s; "
              f"time ratio previous/ours: median {med(ratios):.1f}x (min {min(ratios):.1f}x); "
              f"ours closer (its measure) on {sum(o <= p for o, p in zip(om, pd))} of {len(rows)}")
    if args.cli:
        names = list(targets)[:args.cli]
        cli = [time_cli(folder / f"{n}.txt") for n in names]
        imp = time_import()
        print(f"CLI (escherize --group auto, start-up included) on {len(cli)} targets: median "
              f"{med(cli):.2f} s wall (import of escherkit.cli alone {imp:.2f} s); load "
              f"average {_loadavg()}")
        for row, s in zip(rows, cli):
            row["cli_s"] = s
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2, default=float))
    return rows


if __name__ == "__main__":
    main()
