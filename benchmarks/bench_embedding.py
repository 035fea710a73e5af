"""Forward + backward of the orbifold Tutte embedding: dense vs previous sparse vs new sparse.

Three implementations of one optimisation step (weights -> positions -> loss -> dL/dtheta)
run side by side in the same process, interleaved round by round (so a busy machine slows
all of them alike), and the best round of each is reported:

* dense: what the paper's original code does, the same linear system built as a dense
  matrix and solved with ``torch.linalg.solve`` under autograd (where it fits: up to 40);
* previous: the sparse adjoint path as it was: SuperLU with its minimum-degree ordering
  (``TutteSystem(..., ordering="mmd")``) and BLAS on as many threads as it likes;
* new: the default system (``ordering="auto"``: METIS nested dissection where it gives a
  cheaper LU, see ``TutteSystem.fill_ordering``), and SuperLU's BLAS on one thread for
  systems of ``SERIAL_BLAS_MIN`` unknowns or more (``embedding._serial_blas``).

    .venv/bin/python benchmarks/bench_embedding.py [--groups 442,4*2] [--repeat 5] [--quick]
        [--clock wall|cpu]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

import escherkit as ek
from escherkit.tile import embedding
from escherkit.tile.embedding import solve_tutte


def sparse_step(emb, system, theta, serial_blas=True):
    def run():
        theta.grad = None
        saved = embedding.SERIAL_BLAS_MIN
        if not serial_blas:  # the previous path let SuperLU's BLAS use all its threads
            embedding.SERIAL_BLAS_MIN = float("inf")
        try:
            V = solve_tutte(system, emb.weights(theta))
            (V ** 2).sum().backward()
        finally:
            embedding.SERIAL_BLAS_MIN = saved
    return run


def dense_step(emb, theta):
    s = emb.system
    c = s.coef.tocoo()  # COO: torch's CSR tensors warn that they are in beta
    coef = torch.sparse_coo_tensor(np.vstack([c.row, c.col]), c.data, size=c.shape,
                                   dtype=torch.float64, check_invariants=True).coalesce()
    const = torch.from_numpy(s.const)
    rows, cols = torch.from_numpy(s.rows), torch.from_numpy(s.cols)
    rhs = torch.from_numpy(s.rhs)
    N = 2 * s.n

    def run():
        theta.grad = None
        w = emb.weights(theta)
        data = const + torch.sparse.mm(coef, w[:, None])[:, 0]
        A = torch.zeros(N, N, dtype=torch.float64).index_put((rows, cols), data)
        x = torch.linalg.solve(A, rhs)
        (x ** 2).sum().backward()
    return run


def interleaved(fns, rounds, limit, clock=time.perf_counter):
    """Best time of each function over ``rounds`` rounds that call each one once (the
    functions named in ``limit`` only in the first ``limit[name]`` rounds)."""
    best = {k: float("inf") for k in fns}
    grads = {}
    for r in range(rounds):
        for k, (fn, theta) in fns.items():
            if r >= limit.get(k, rounds):
                continue
            t = clock()
            fn()
            best[k] = min(best[k], clock() - t)
            grads[k] = theta.grad.clone()
    return best, grads


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--groups", default="442,4*2",
                    help="comma-separated groups (442: complex form, 4*2: real form)")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--quick", action="store_true", help="resolution 40 only")
    ap.add_argument("--clock", choices=("wall", "cpu"), default="wall",
                    help="wall: elapsed time; cpu: CPU time of this process (steadier on a "
                    "shared machine; the dense solve then runs on one thread)")
    args = ap.parse_args(argv)
    torch.manual_seed(0)
    clock = time.perf_counter
    if args.clock == "cpu":
        clock = time.process_time
        torch.set_num_threads(1)
    resolutions = [40] if args.quick else [20, 40, 80, 160]
    print(f"torch threads {torch.get_num_threads()}, {args.clock} clock, best of "
          "interleaved rounds; ms per forward + backward")
    print(f"{'group':>6} {'res':>4} {'vertices':>8} {'order':>6} {'dense':>8} {'previous':>9} "
          f"{'new':>8} {'dense/new':>10} {'prev/new':>9}")
    for group in args.groups.split(","):
        ns, ts = [], []
        for res in resolutions:
            mesh = ek.make_mesh(group, res)
            emb = ek.OrbifoldTutte(mesh, group)
            previous = ek.TutteSystem(mesh, group, ordering="mmd")
            theta = torch.randn(mesh.n_edges, dtype=torch.float64)
            fns = {}
            for name in ("previous", "new"):
                th = theta.clone().requires_grad_()
                system = previous if name == "previous" else emb.system
                fns[name] = (sparse_step(emb, system, th, serial_blas=name == "new"), th)
            if res <= 40:
                th = theta.clone().requires_grad_()
                fns["dense"] = (dense_step(emb, th), th)
            # small solves are noisy: more rounds where they are cheap
            rounds = args.repeat * (6 if res <= 40 else 1)
            for k, (fn, _) in fns.items():  # warm-up (orderings, first allocations)
                if k != "dense":
                    fn()
            # the dense solve is slow: a few rounds of it suffice
            best, grads = interleaved(fns, rounds, {"dense": max(1, args.repeat // 2)},
                                      clock)
            for k in fns:
                assert torch.allclose(grads[k], grads["new"], rtol=1e-9, atol=1e-9), (
                    f"{k} and new disagree")
            ms = {k: f"{1e3 * v:8.2f}" for k, v in best.items()}
            dense = ms.get("dense", "")
            ratio = f"{best['dense'] / best['new']:9.0f}x" if "dense" in best else ""
            print(f"{group:>6} {res:>4} {mesh.n_vertices:>8} {emb.system.ordering_used:>6} "
                  f"{dense:>8} {ms['previous']:>9} {ms['new']:>8} {ratio:>10} "
                  f"{best['previous'] / best['new']:8.2f}x", flush=True)
            ns.append(mesh.n_vertices)
            ts.append(best["new"])
        if len(ns) > 2:
            slope = np.polyfit(np.log(ns[1:]), np.log(ts[1:]), 1)[0]
            print(f"{group}: growth of the new time with the vertex count: log-log slope "
                  f"{slope:.2f}")


if __name__ == "__main__":
    main()
