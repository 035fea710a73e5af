"""Escherization on held-out outlines: procrustes distance, validity and time per target.

For every outline of ``benchmarks/heldout`` (see its README; never used for tuning) the
fit tries every group whose tile can change shape (``--group auto``) with the default
settings and keeps the best valid tile.  Printed per target: the group chosen, its
procrustes distance, validity, wall and CPU seconds; then the median distance.  The
reference in the same process is the fit without the global start and the lattice (the
rest tile refined by the same loss, the issue's prototype), on the group the full method
chose: the ratio of their distances.

    .venv/bin/python benchmarks/bench_escherize.py            # all 12, every group
    .venv/bin/python benchmarks/bench_escherize.py --quick    # 2 targets, 2 groups
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import numpy as np

from escherkit.fit.escherize import FitConfig, escherize_groups, fit_group, shape_groups
from escherkit.fit.outline import load_outline

HELDOUT = Path(__file__).resolve().parent / "heldout"


def heldout_targets(folder=HELDOUT) -> dict:
    """``{name: (m,2) outline}`` of the held-out set."""
    return {p.stem: load_outline(p) for p in sorted(Path(folder).glob("*.txt"))}


def baseline_config(cfg: FitConfig) -> FitConfig:
    """The same budget without the global start (one uniform start) and the lattice."""
    d = cfg.to_dict()
    d.update(lattice=False, starts=1, offsets=1, rotations=1, refine_corners=0, fit_steps=0,
             weight_range=tuple(d["weight_range"]))
    return FitConfig(**d)


def main(argv=None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--targets", default=str(HELDOUT), help="folder of outline files")
    ap.add_argument("--groups", default="auto", help="comma-separated groups or auto")
    ap.add_argument("--steps", type=int, default=None, help="refinement steps per group")
    ap.add_argument("--quick", action="store_true", help="2 targets, 2 groups, few steps")
    ap.add_argument("--no-baseline", action="store_true", help="skip the reference fit")
    ap.add_argument("--json", help="also write the rows to this JSON file")
    ap.add_argument("--save", help="save each winner as a run folder under this folder")
    args = ap.parse_args(argv)
    targets = heldout_targets(args.targets)
    groups = shape_groups() if args.groups == "auto" else args.groups.split(",")
    kw = {}
    if args.quick:
        targets = dict(list(targets.items())[:2])
        groups = ["2222", "632"]
        kw = {"steps": 5, "explore_steps": 2, "fit_steps": 5, "offsets": 4, "starts": 1}
    if args.steps is not None:
        kw["steps"] = args.steps
    cfg = FitConfig(**kw)
    print(f"{len(targets)} held-out targets, groups: {', '.join(groups)}")
    print(f"{'target':16s} {'pts':>4s} {'group':>10s} {'distance':>9s} {'valid':>6s} "
          f"{'wall s':>7s} {'cpu s':>6s} {'ref dist':>9s} {'ref/ours':>8s}")
    rows = []
    for name, P in targets.items():
        t0, c0 = time.perf_counter(), time.process_time()
        best, table = escherize_groups(P, groups, cfg)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        ref = None if args.no_baseline else fit_group(P, best.group, baseline_config(cfg))
        row = {"target": name, "points": len(P), "group": best.group,
               "distance": best.distance, "valid": bool(best.valid), "wall_s": wall,
               "cpu_s": cpu, "ref_distance": None if ref is None else ref.distance,
               "groups": table}
        rows.append(row)
        if args.save:
            from escherkit.fit.escherize import save_fit

            save_fit(best, Path(args.save) / name, None, table, overwrite=True)
        refs = "" if ref is None else f"{ref.distance:9.4f} {ref.distance / best.distance:8.1f}"
        print(f"{name:16s} {len(P):4d} {best.group:>10s} {best.distance:9.4f} "
              f"{str(best.valid):>6s} {wall:7.1f} {cpu:6.1f} {refs}", flush=True)
    d = [r["distance"] for r in rows]
    print(f"median procrustes distance {statistics.median(d):.4f} (mean {np.mean(d):.4f}, "
          f"max {max(d):.4f}); all valid: {all(r['valid'] for r in rows)}; "
          f"median time {statistics.median(r['wall_s'] for r in rows):.1f} s wall, "
          f"{statistics.median(r['cpu_s'] for r in rows):.1f} s CPU per target")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2))
    return rows


if __name__ == "__main__":
    main()
