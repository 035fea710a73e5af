"""Stress test of validity: >= 10^4 hostile tiles, check_tile against an independent exact check.

Every group variant, resolutions 3-30, five kinds of tile:

- ``random``: theta from ``random_theta`` (std 0.5-8, smooth and i.i.d.);
- ``potential``: random face potentials of scale 1-1000 on the groups with a balanced
  Laplacian (the translation groups), over a random_theta field (elsewhere: ``random``);
- ``saturated``: theta = +-30 by edge direction, set directly, no step guard (the float64
  bounds refuse many of these: counted apart);
- ``saturated+guard``: the same pattern reached by one guarded optimiser step
  (``safe_step``);
- ``lattice``: a random_theta tile under a random legal lattice map (stretch up to e^3,
  shear up to 3, any angle for o and 2222; a stretch of the axes for the rectangular and
  rhombic groups).

Each tile is judged by ``check_tile`` and by an independent exact check that uses none of
check_tile's machinery: every triangle positive by an exact orientation test (a float
filter with Shewchuk's error bound, exact rationals where it cannot decide), the outline a
simple polygon of the mesh's area, and the tile's copies over a lattice cell - every lattice
shift that can bring a copy over it - clipped to it and unioned (GEOS snap-rounding overlay):
overlap = sum of areas - union, gap = cell - union, both below 1e-8 of the cell.

Reported per kind: trials, valid by each, **false passes** (check_tile valid, exact
check not), **false alarms** (exact check valid, check_tile not, though within its stated
float64 bounds), tiles beyond those bounds (a triangle below MIN_AREA_RATIO of the mean
or a tile stretched past MAX_EXTENT_RATIO: refused by design, counted apart), tiles the
exact check could not cover (more than --max-copies copies over a cell), and check_tile's
time per tile (mean and worst).

    .venv/bin/python benchmarks/stress_validity.py [--trials 10000] [--seed 0] [--shard k/n]
"""

from __future__ import annotations

import argparse
import time
from fractions import Fraction

import numpy as np
import shapely
import torch

import escherkit as ek
from escherkit.groups.lattice import lattice_kind, lattice_matrix
from escherkit.tile.bounds import MAX_EXTENT_RATIO, MIN_AREA_RATIO
from escherkit.tile.checks import tile_copies
from escherkit.tile.embedding import safe_step

RESOLUTIONS = (3, 5, 8, 12, 18, 24, 30)
KINDS = ("random", "potential", "saturated", "saturated+guard", "lattice")
EXACT_TOL = 1e-8
#: Shewchuk's bound on the float error of the 2x2 orientation determinant.
ORIENT_ERR = (3.0 + 16.0 * np.finfo(np.float64).eps) * np.finfo(np.float64).eps


def saturated(mesh, direction, level=30.0):
    X = mesh.vertices
    d = X[mesh.edges[:, 1]] - X[mesh.edges[:, 0]]
    return torch.as_tensor(np.where(d @ direction > 0, level, -level))


# ----------------------------------------------------------------- the exact check
def exact_positive(V: np.ndarray, F: np.ndarray) -> bool:
    """Every triangle counter-clockwise, decided exactly for the stored float64 points."""
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    left = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1])
    right = (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    det = left - right
    bound = ORIENT_ERR * (np.abs(left) + np.abs(right))
    if np.any(det < -bound):
        return False
    for k in np.nonzero(np.abs(det) <= bound)[0]:  # the float filter cannot decide
        (ax, ay), (bx, by), (cx, cy) = (map(Fraction, p) for p in (a[k], b[k], c[k]))
        if (bx - ax) * (cy - ay) - (by - ay) * (cx - ax) <= 0:
            return False
    return True


def exact_check(mesh, group, V: np.ndarray, max_copies: int):
    """``(valid, overlap, gap)``, or ``None`` when the cell needs more than ``max_copies``
    copies."""
    F = mesh.faces
    if not exact_positive(V, F):
        return False, np.nan, np.nan
    P = V[mesh.boundary_loop]
    poly = shapely.Polygon(P)
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    mesh_area = 0.5 * float(np.sum((b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1])
                                   - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])))
    if not poly.is_valid or abs(poly.area - mesh_area) > 1e-9 * max(1.0, mesh_area):
        return False, np.nan, np.nan
    # the window: a lattice cell's bounding box around the tile; the copies: each copy in
    # a cell shifted by every lattice vector i l1 + j l2 whose shifted bounding box can
    # meet it (the box of (i, j) that the corners of the shift box map to)
    L = group.lattice
    centre = V.mean(axis=0)
    half = 0.5 * np.abs(L).sum(axis=0)
    lo, hi = centre - half, centre + half
    cells = tile_copies(group, V, rings=0)
    blocks = []
    for g in cells:
        q = P @ g[:, :2].T + g[:, 2]
        smin, smax = lo - q.max(axis=0), hi - q.min(axis=0)
        corners = np.array([[x, y] for x in (smin[0], smax[0]) for y in (smin[1], smax[1])])
        ij = np.linalg.solve(L.T, corners.T).T
        i0, j0 = np.floor(ij.min(axis=0)).astype(int) - 1
        i1, j1 = np.ceil(ij.max(axis=0)).astype(int) + 1
        count = (i1 - i0 + 1) * (j1 - j0 + 1)
        if sum(len(b) for b in blocks) + count > max_copies:
            return None
        ii, jj = np.meshgrid(np.arange(i0, i1 + 1), np.arange(j0, j1 + 1), indexing="ij")
        h = np.repeat(g[None], count, axis=0)
        h[:, :, 2] += np.stack([ii.ravel(), jj.ravel()], axis=1) @ L
        blocks.append(h)
    maps = np.concatenate(blocks)
    Q = np.matmul(P[None], maps[:, :, :2].transpose(0, 2, 1)) + maps[:, None, :, 2]
    near = (Q.max(axis=1) >= lo).all(axis=1) & (Q.min(axis=1) <= hi).all(axis=1)
    W = shapely.box(*lo, *hi)
    grid = 1e-12 * float(np.max(hi - lo))
    copies = shapely.set_precision(shapely.polygons(Q[near]), grid)
    clipped = shapely.intersection(copies, shapely.set_precision(W, grid), grid_size=grid)
    union = shapely.union_all(clipped, grid_size=grid)
    overlap = (float(shapely.area(clipped).sum()) - union.area) / W.area
    gap = (W.area - union.area) / W.area
    return bool(overlap < EXACT_TOL and gap < EXACT_TOL), overlap, gap


# ------------------------------------------------------------------------- tiles
def random_lattice_map(group, rng) -> np.ndarray | None:
    kind = lattice_kind(group)
    if kind == "similarity":
        p = torch.tensor([rng.uniform(-3, 3), rng.uniform(-3, 3)])
        a = rng.uniform(0, np.pi)
        R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
        return R @ lattice_matrix(group, p).numpy() @ R.T  # any det-1 map keeps o, 2222
    if kind == "stretch":
        return lattice_matrix(group, torch.tensor([rng.uniform(-3, 3)])).numpy()
    return None


def make_tile(kind, mesh, g, emb, rng):
    """(group to check against, V) for one trial of ``kind``."""
    with torch.no_grad():
        emb.theta.zero_()
        if emb.potential is not None:
            emb.potential.zero_()
    if kind == "potential" and emb.potential is not None:
        with torch.no_grad():
            emb.potential.copy_(torch.as_tensor(
                10 ** rng.uniform(0, 3) * rng.standard_normal(len(mesh.faces))))
    if kind in ("saturated", "saturated+guard"):
        a = rng.uniform(0, 2 * np.pi)
        target = saturated(mesh, np.array([np.cos(a), np.sin(a)]))
        if kind == "saturated":
            with torch.no_grad():
                return g, emb(target).numpy(), 1.0
        opt = torch.optim.SGD([emb.theta], lr=1.0)
        emb.theta.grad = -target
        frac = safe_step(emb, opt.step)
        with torch.no_grad():
            return g, emb().numpy(), frac
    std = float(rng.uniform(0.5, 8.0))
    theta = ek.random_theta(mesh, std, int(rng.integers(1 << 30)), smooth=rng.random() < 0.67)
    with torch.no_grad():
        V = emb(theta).numpy()
    if kind == "lattice":
        A = random_lattice_map(g, rng)
        if A is not None:
            return g.deformed(A), V @ A.T, 1.0
    return g, V, 1.0


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=10_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--progress", action="store_true", help="a line per group and resolution")
    ap.add_argument("--max-resolution", type=int, default=30)
    ap.add_argument("--max-copies", type=int, default=20_000,
                    help="most copies the exact check unions (more: not judged)")
    ap.add_argument("--shard", default="0/1", help="k/n: run every n-th setting from the k-th "
                    "(to spread the trials over processes; the totals add up)")
    args = ap.parse_args(argv)
    names = ek.group_names()
    resolutions = tuple(r for r in RESOLUTIONS if r <= args.max_resolution)
    settings = [(n, r) for n in names for r in resolutions]
    per = int(np.ceil(args.trials / len(settings)))
    k0, n_shards = (int(x) for x in args.shard.split("/"))
    settings = settings[k0::n_shards]
    rows = {k: dict(trials=0, ek_valid=0, exact_valid=0, false_pass=0, false_alarm=0,
                    beyond_bounds=0, not_judged=0, raised=0) for k in KINDS}
    times, firsts = [], {}
    t0 = time.perf_counter()
    for si, (name, res) in enumerate(settings):
        rng = np.random.default_rng([args.seed, k0 + n_shards * si])
        g = ek.get_group(name)
        mesh = ek.make_mesh(g, res)
        emb = ek.OrbifoldTutte(mesh, g)
        for k in range(per):
            kind = KINDS[(si * per + k) % len(KINDS)]
            if kind == "potential" and emb.potential is None:
                kind = "random"  # (a directed Laplacian has no potential)
            group, V, _ = make_tile(kind, mesh, g, emb, rng)
            t1 = time.perf_counter()
            row = rows[kind]
            row["trials"] += 1
            try:
                r = ek.check_tile(mesh, group, V)
            except Exception as err:  # check_tile must judge every tile, never raise
                row["raised"] += 1
                firsts.setdefault("raised", (name, res, kind, repr(err)))
                continue
            times.append(time.perf_counter() - t1)
            row["ek_valid"] += r.ok
            beyond = r.min_area_ratio < MIN_AREA_RATIO or r.extent_ratio > MAX_EXTENT_RATIO
            exact = None if r.extent_ratio > MAX_EXTENT_RATIO else exact_check(
                mesh, group, V, args.max_copies)
            if exact is None:
                row["not_judged"] += 1
                row["beyond_bounds"] += beyond
                continue
            valid = exact[0]
            row["exact_valid"] += valid
            if r.ok and not valid:
                row["false_pass"] += 1
                firsts.setdefault("false pass", (name, res, kind, str(r), exact))
            elif valid and not r.ok:
                if beyond:
                    row["beyond_bounds"] += 1
                else:
                    row["false_alarm"] += 1
                    firsts.setdefault("false alarm", (name, res, kind, str(r), exact))
            elif beyond:
                row["beyond_bounds"] += 1
        if args.progress:
            done = sum(x["trials"] for x in rows.values())
            print(f"  {name} res {res}: {done} tiles, false passes "
                  f"{sum(x['false_pass'] for x in rows.values())}, false alarms "
                  f"{sum(x['false_alarm'] for x in rows.values())}, raised "
                  f"{sum(x['raised'] for x in rows.values())}", flush=True)
    dt = time.perf_counter() - t0
    total = {key: sum(x[key] for x in rows.values()) for key in rows["random"]}
    print(f"{total['trials']} tiles, {len(names)} variants, resolutions {resolutions}: "
          f"{total['false_pass']} false passes, {total['false_alarm']} false alarms, "
          f"{total['raised']} raised")
    print(f"  {'kind':16s} {'tiles':>6s} {'valid':>6s} {'exact':>6s} {'f.pass':>6s} "
          f"{'f.alarm':>7s} {'bounds':>6s} {'unjudged':>8s} {'raised':>6s}")
    for kind, x in rows.items():
        print(f"  {kind:16s} {x['trials']:6d} {x['ek_valid']:6d} {x['exact_valid']:6d} "
              f"{x['false_pass']:6d} {x['false_alarm']:7d} {x['beyond_bounds']:6d} "
              f"{x['not_judged']:8d} {x['raised']:6d}")
    print("  (valid: check_tile; exact: the independent check; bounds: beyond the float64 "
          "bounds, refused by design; unjudged: too many copies for the exact check; "
          "raised: check_tile raised instead of judging)")
    times = np.array(times)
    print(f"  check_tile {1e3 * times.mean():.1f} ms per tile (worst {times.max():.2f} s); "
          f"{dt:.0f} s in all (solves and the exact check included)")
    for what, first in firsts.items():
        print(f"  first {what}:", first)
    return rows


if __name__ == "__main__":
    main()
