"""Speed of escherkit.render on the CPU, against a per-triangle Python-loop rasteriser.

Measured: forward + backward of ``render_tiles`` for a batch of renders of a deformed
square tile (the paper's 40 x 40-vertex regular triangulation) with a greyscale texture,
gradients w.r.t. the vertices, the rotation phi and the texture. Baseline, in the same
process: a plain rasteriser that loops over the triangles in Python (bounding box,
point-in-triangle test, write ids and barycentrics), forward only, timed on ONE image and
multiplied by the batch size. Both are reported in ms with their ratio.

    .venv/bin/python benchmarks/bench_render.py            # 8 x 512^2, 40 x 40 mesh, 1024 texture
    .venv/bin/python benchmarks/bench_render.py --quick    # small smoke run
"""

from __future__ import annotations

import argparse
import math
import time

import torch

from escherkit.render import frame_tile, random_similarity, rasterize, render_tiles


def grid_mesh(n: int):
    """Regular triangulation of the unit square with a smooth, non-convex deformation."""
    t = torch.linspace(0.0, 1.0, n, dtype=torch.float64)
    y, x = torch.meshgrid(t, t, indexing="ij")
    uv = torch.stack((x.reshape(-1), y.reshape(-1)), dim=1)
    idx = torch.arange(n * n).view(n, n)
    a, b = idx[:-1, :-1].reshape(-1), idx[:-1, 1:].reshape(-1)
    c, d = idx[1:, 1:].reshape(-1), idx[1:, :-1].reshape(-1)
    faces = torch.cat((torch.stack((a, b, c), 1), torch.stack((a, c, d), 1)))
    w = 2.0 * math.pi
    V = uv + 0.08 * torch.stack((torch.sin(w * uv[:, 1]), torch.sin(w * uv[:, 0])), dim=1)
    return V.float(), faces, uv


def loop_rasterize(P: torch.Tensor, faces: torch.Tensor, height: int, width: int):
    """Baseline: one triangle at a time, (H, W) ids and (H, W, 3) barycentrics."""
    tri_id = torch.full((height, width), -1, dtype=torch.int64)
    bary = torch.zeros(height, width, 3)
    for f, (i, j, k) in enumerate(faces.tolist()):
        a, b, c = P[i], P[j], P[k]
        lo = torch.minimum(torch.minimum(a, b), c)
        hi = torch.maximum(torch.maximum(a, b), c)
        x0, x1 = max(int(math.ceil(lo[0] - 0.5)), 0), min(int(math.floor(hi[0] - 0.5)), width - 1)
        y0, y1 = max(int(math.ceil(lo[1] - 0.5)), 0), min(int(math.floor(hi[1] - 0.5)), height - 1)
        if x1 < x0 or y1 < y0:
            continue
        ys, xs = torch.meshgrid(
            torch.arange(y0, y1 + 1) + 0.5, torch.arange(x0, x1 + 1) + 0.5, indexing="ij"
        )
        area = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
        w0 = ((b[0] - xs) * (c[1] - ys) - (b[1] - ys) * (c[0] - xs)) / area
        w1 = ((c[0] - xs) * (a[1] - ys) - (c[1] - ys) * (a[0] - xs)) / area
        w2 = 1.0 - w0 - w1
        inside = (w0 >= 0) & (w1 >= 0) & (w2 >= 0)
        tri_id[y0 : y1 + 1, x0 : x1 + 1][inside] = f
        bary[y0 : y1 + 1, x0 : x1 + 1][inside] = torch.stack((w0, w1, w2), -1)[inside]
    return tri_id, bary


def best_of(fn, repeats: int) -> tuple[float, float]:
    """Best wall-clock and best process CPU time (all threads) of ``repeats`` runs, seconds.

    The CPU time is the figure to trust on a machine shared with other jobs.
    """
    wall, cpu = [], []
    for _ in range(repeats):
        start, start_cpu = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - start)
        cpu.append(time.process_time() - start_cpu)
    return min(wall), min(cpu)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="small run: 2 x 128^2, 10 x 10")
    parser.add_argument("--batch", type=int, default=8)
    parser.add_argument("--size", type=int, default=512, help="render height = width")
    parser.add_argument("--mesh", type=int, default=40, help="vertices per side of the tile")
    parser.add_argument("--texture", type=int, default=1024, help="greyscale texture side")
    parser.add_argument("--repeats", type=int, default=5, help="timed runs (best is kept)")
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    args = parser.parse_args(argv)
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    if args.quick:
        args.batch, args.size, args.mesh, args.texture, args.repeats = 2, 128, 10, 256, 2

    gen = torch.Generator().manual_seed(0)
    V0, faces, uv = grid_mesh(args.mesh)
    tex = torch.rand(1, args.texture, args.texture, generator=gen).requires_grad_(True)
    H = W = args.size
    phi = torch.zeros(args.batch, requires_grad=True)
    cams = random_similarity(
        frame_tile(V0, H, W, margin=0.05, phi=phi), gen, scale_range=(0.7, 1.0)
    )
    background = torch.rand(args.batch, 1, generator=gen)

    def ours():
        V = V0.clone().requires_grad_(True)
        out = render_tiles(V, faces, uv, tex, cams, H, W, background)
        out.image.square().mean().backward()

    def ours_rasterize():
        rasterize(cams.to_pixels(V0, H, W), faces, H, W)

    P1 = cams.to_pixels(V0, H, W)[0].detach()
    ours()  # warm-up
    t_full, c_full = best_of(ours, args.repeats)
    t_rast, c_rast = best_of(ours_rasterize, args.repeats)
    t_loop, c_loop = best_of(lambda: loop_rasterize(P1, faces, H, W), max(1, args.repeats // 2))
    t_loop_batch, c_loop_batch = t_loop * args.batch, c_loop * args.batch

    print(
        f"escherkit.render CPU benchmark, torch {torch.__version__}, "
        f"{torch.get_num_threads()} threads"
    )
    print(
        f"batch {args.batch} x {H}x{W}, tile {args.mesh}x{args.mesh} vertices "
        f"({faces.shape[0]} triangles), greyscale texture {args.texture}^2"
    )
    print(f"{'':46s}{'wall ms':>10s}{'CPU ms':>10s}")
    rows = [
        ("render_tiles forward+backward (batch)", t_full, c_full),
        ("rasterize forward, ids + bary (batch)", t_rast, c_rast),
        (f"baseline loop rasteriser, 1 image x {args.batch}", t_loop_batch, c_loop_batch),
    ]
    for name, wall, cpu in rows:
        print(f"  {name:44s}{1e3 * wall:10.1f}{1e3 * cpu:10.1f}")
    print(f"  ratio baseline / our rasterize              {t_loop_batch / t_rast:9.1f} x (wall)")
    print(f"  ratio baseline / our full forward+backward  {t_loop_batch / t_full:9.1f} x (wall)")
    print(f"  target < 1000 ms wall per batch: {'met' if t_full < 1.0 else 'NOT met'}")

if __name__ == "__main__":
    main()
