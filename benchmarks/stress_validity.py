"""Stress test of validity: >= 10^4 random tiles through the public API, judged by check_tile.

Every group variant, resolutions 3-30, theta from ``random_theta`` (std 0.5-8, smooth and
i.i.d.), random face potentials (scale up to 20) on the translation groups, and the issue's
saturated patterns (theta = +-30 by edge direction) reached by one guarded optimiser step
from theta = 0 (``safe_step``).  Prints the number of invalid tiles per kind, how often
random_theta had to scale a field down, how often and how far the guard shortened the step,
the smallest triangle seen, and the time per tile.

    .venv/bin/python benchmarks/stress_validity.py [--trials 10000] [--seed 0]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

import escherkit as ek
from escherkit.tile.embedding import safe_step

RESOLUTIONS = (3, 5, 8, 12, 18, 24, 30)


def saturated(mesh, direction, level=30.0):
    X = mesh.vertices
    d = X[mesh.edges[:, 1]] - X[mesh.edges[:, 0]]
    return torch.as_tensor(np.where(d @ direction > 0, level, -level))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=10_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--progress", action="store_true", help="a line per group and resolution")
    ap.add_argument("--max-resolution", type=int, default=30)
    ap.add_argument("--shard", default="0/1", help="k/n: run every n-th setting from the k-th "
                    "(to spread the trials over processes; the totals add up)")
    args = ap.parse_args(argv)
    names = ek.group_names()
    resolutions = tuple(r for r in RESOLUTIONS if r <= args.max_resolution)
    settings = [(n, r) for n in names for r in resolutions]
    per = int(np.ceil(args.trials / len(settings)))
    k0, n_shards = (int(x) for x in args.shard.split("/"))
    settings = settings[k0::n_shards]
    counts = {"random": [0, 0], "saturated+guard": [0, 0]}
    scaled = shortened = undone = 0
    smallest, first_bad = np.inf, None
    t0 = time.perf_counter()
    for si, (name, res) in enumerate(settings):
        rng = np.random.default_rng([args.seed, k0 + n_shards * si])
        g = ek.get_group(name)
        mesh = ek.make_mesh(g, res)
        emb = ek.OrbifoldTutte(mesh, g)
        for k in range(per):
            with torch.no_grad():
                emb.theta.zero_()
                if emb.potential is not None:
                    emb.potential.copy_(torch.as_tensor(
                        rng.uniform(0, 20) * rng.standard_normal(len(mesh.faces))))
            if k % 10 == 9:  # a saturated pattern, reached by a guarded step
                kind = "saturated+guard"
                a = rng.uniform(0, 2 * np.pi)
                target = saturated(mesh, np.array([np.cos(a), np.sin(a)]))
                opt = torch.optim.SGD([emb.theta], lr=1.0)
                emb.theta.grad = -target
                frac = safe_step(emb, opt.step)
                shortened += frac < 1
                undone += frac == 0
                with torch.no_grad():
                    V = emb()
            else:
                kind = "random"
                std = float(rng.uniform(0.5, 8.0))
                theta = ek.random_theta(mesh, std, int(rng.integers(1 << 30)),
                                        smooth=k % 3 != 0)
                scaled += float(theta.numpy().std()) < 0.999 * std
                with torch.no_grad():
                    V = emb(theta)
            r = ek.check_tile(mesh, g, V)
            counts[kind][0] += 1
            counts[kind][1] += not r.ok
            smallest = min(smallest, r.min_area_ratio)
            if not r.ok and first_bad is None:
                first_bad = (name, res, kind, str(r))
        if args.progress:
            done = sum(c[0] for c in counts.values())
            print(f"  {name} res {res}: {done} tiles, "
                  f"{sum(c[1] for c in counts.values())} invalid so far", flush=True)
    dt = time.perf_counter() - t0
    total = sum(c[0] for c in counts.values())
    print(f"{total} tiles, {len(names)} variants, resolutions {resolutions}: "
          f"{sum(c[1] for c in counts.values())} invalid")
    for kind, (n, bad) in counts.items():
        print(f"  {kind:16s} {n:6d} tiles, {bad} invalid")
    print(f"  random_theta scaled the field down in {scaled} of {counts['random'][0]}")
    print(f"  the guard shortened {shortened} of {counts['saturated+guard'][0]} saturated "
          f"steps ({undone} undone)")
    print(f"  smallest triangle over the mean: {smallest:.2e} "
          f"(bound {ek.tile.bounds.MIN_AREA_RATIO:.0e})")
    print(f"  {1e3 * dt / total:.1f} ms per tile (solve, guard and check), {dt:.0f} s in all")
    if first_bad:
        print("  first invalid:", first_bad)
    return counts


if __name__ == "__main__":
    main()
