"""Time of one optimisation step and its stages (CPU, offline image guidance).

Settings of the issue: renders 256 x 256, batch 4, a 40 x 40 mesh, the image-target
guidance.  The baseline for the ratio is the whole step, run in the same process; each
stage is reported as its share of it.

    .venv/bin/python benchmarks/bench_step.py [--repeat 10] [--group 442]
"""

from __future__ import annotations

import argparse
import time

import torch

from escherkit.fit.optimize import OptimizeConfig, TileOptimizer


def timed(fn, repeat):
    best = float("inf")
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--group", default="442")
    ap.add_argument("--repeat", type=int, default=10)
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--batch", type=int, default=4)
    ap.add_argument("--mesh", type=int, default=40)
    args = ap.parse_args(argv)
    cfg = OptimizeConfig(group=args.group, guidance={"kind": "image", "target": "bird"},
                         mesh_resolution=args.mesh, render_size=args.size,
                         batch_size=args.batch, texture_size=512, steps=10 ** 6,
                         texture_drop=0.0)
    opt = TileOptimizer(cfg)
    guidance = opt.guidances[0]
    opt.step()  # warm-up

    t_step, _ = timed(opt.step, args.repeat)
    t_emb, V = timed(opt.vertices, args.repeat)
    upstream = torch.ones_like(V)
    t_emb_bwd, _ = timed(lambda: torch.autograd.grad(V, opt.embedding.theta, upstream,
                                                     retain_graph=True), args.repeat)
    Vd = V.detach().requires_grad_()
    t_render, out = timed(lambda: opt.render(Vd, textured=True), args.repeat)
    img = out.image.detach().requires_grad_()
    alpha = out.alpha.detach().requires_grad_()
    t_guid, g = timed(lambda: guidance(img, alpha), args.repeat)

    def render_backward():
        o = opt.render(Vd, textured=True)
        loss = guidance(o.image, o.alpha).loss
        loss.backward()
    t_rb, _ = timed(render_backward, args.repeat)
    t_back = max(t_rb - t_render - t_guid, 0.0)
    print(f"group {args.group}, mesh {args.mesh}x{args.mesh} ({opt.mesh.n_vertices} vertices),"
          f" {args.batch} renders of {args.size}^2, torch threads {torch.get_num_threads()}")
    print(f"whole step                       {1e3 * t_step:8.1f} ms  (baseline, 100%)")
    rows = [("embedding solve (forward)", t_emb), ("embedding adjoint (backward)", t_emb_bwd),
            ("render forward", t_render), ("guidance forward", t_guid),
            ("render + guidance backward", t_back)]
    for name, t in rows:
        print(f"{name:32s} {1e3 * t:8.1f} ms  {100 * t / t_step:5.1f}%")
    share = (t_emb + t_emb_bwd) / t_step
    print(f"embedding share of the step: {100 * share:.1f}%")


if __name__ == "__main__":
    main()
