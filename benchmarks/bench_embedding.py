"""Forward + backward of the orbifold Tutte embedding: sparse adjoint vs dense solve.

The baseline is what the paper's original code does: the same linear system built as a
dense matrix and solved with ``torch.linalg.solve`` under autograd.  It runs in the same
process, where the dense matrix fits (resolution 20 and 40).

    .venv/bin/python benchmarks/bench_embedding.py [--group 442] [--repeat 5] [--quick]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

import escherkit as ek


def best_of(fn, repeat):
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)


def sparse_step(emb, theta):
    def run():
        theta.grad = None
        V = emb(theta)
        (V ** 2).sum().backward()
    return run


def dense_step(emb, theta):
    s = emb.system
    coef = torch.sparse_csr_tensor(
        torch.from_numpy(s.coef.indptr), torch.from_numpy(s.coef.indices),
        torch.from_numpy(s.coef.data), size=s.coef.shape, dtype=torch.float64)
    const = torch.from_numpy(s.const)
    rows, cols = torch.from_numpy(s.rows), torch.from_numpy(s.cols)
    rhs = torch.from_numpy(s.rhs)
    N = 2 * s.n

    def run():
        theta.grad = None
        w = emb.weights(theta)
        data = const + (coef @ w[:, None])[:, 0]
        A = torch.zeros(N, N, dtype=torch.float64).index_put((rows, cols), data)
        x = torch.linalg.solve(A, rhs)
        (x ** 2).sum().backward()
    return run


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--group", default="442")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--quick", action="store_true", help="resolutions 20 and 40 only")
    args = ap.parse_args(argv)
    torch.manual_seed(0)
    resolutions = [20, 40] if args.quick else [20, 40, 80, 160]
    print(f"group {args.group}, torch threads {torch.get_num_threads()}, best of "
          f"{args.repeat}")
    print(f"{'res':>5} {'vertices':>9} {'sparse ms':>10} {'dense ms':>10} {'speed-up':>9}")
    ns, ts = [], []
    for res in resolutions:
        mesh = ek.make_mesh(args.group, res)
        emb = ek.OrbifoldTutte(mesh, args.group)
        theta = torch.randn(mesh.n_edges, dtype=torch.float64, requires_grad=True)
        # small solves are noisy: more repeats where they are cheap
        t_sparse = best_of(sparse_step(emb, theta), args.repeat * (6 if res <= 40 else 1))
        g_sparse = theta.grad.clone()
        dense = ""
        ratio = ""
        if res <= 40:
            t_dense = best_of(dense_step(emb, theta), max(1, args.repeat // 2))
            assert torch.allclose(theta.grad, g_sparse, atol=1e-8), "dense and sparse disagree"
            dense, ratio = f"{1e3 * t_dense:10.1f}", f"{t_dense / t_sparse:8.0f}x"
        print(f"{res:>5} {mesh.n_vertices:>9} {1e3 * t_sparse:10.1f} {dense:>10} {ratio:>9}")
        ns.append(mesh.n_vertices)
        ts.append(t_sparse)
    slope = np.polyfit(np.log(ns[1:]), np.log(ts[1:]), 1)[0]
    print(f"growth of the sparse time with the vertex count: log-log slope {slope:.2f}")


if __name__ == "__main__":
    main()
