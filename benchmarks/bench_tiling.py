"""Speed of the tiling picture: ``tiling_image`` against naive full-image warps, same run.

The baseline does what a first attempt would: for every copy that reaches the window, warp
the tile image over the *whole* output (one ``grid_sample`` of H x W pixels per copy) and
accumulate.  ``tiling_image`` warps each copy over its bounding box only and gets the
union's coverage from one exact pass; both start from the same rendered tile image.  A
second reference times matplotlib drawing the flat-coloured outlines of the same copies
(no texture) at the same size.

    .venv/bin/python benchmarks/bench_tiling.py --group 632 --size 2048
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
import torch
import torch.nn.functional as F

import escherkit as ek
from escherkit.pictures import tiling as T


def stripes_and_rings(n: int = 1024) -> torch.Tensor:
    """(1, n, n) greyscale test drawing: rings in a disc, diagonal stripes around it, with
    soft (antialiased) edges."""
    y, x = torch.meshgrid(torch.linspace(-1, 1, n), torch.linspace(-1, 1, n), indexing="ij")
    r = (x**2 + y**2).sqrt()
    pattern = torch.where(r < 0.55, torch.cos(r * 40), torch.sin((x + 0.5 * y) * 30))
    return (0.2 + 0.8 * ((pattern + 0.3) * 6).clamp(0, 1))[None]


def naive_tiling(mesh, V, texture, group, size: int) -> np.ndarray:
    """Baseline: one full-image warp per copy (orientation tints, no outline)."""
    V = np.asarray(V)
    xmin, xmax, ymin, ymax = T.default_extent(group, V)
    ppu = size / (xmax - xmin)
    maps = T.shown_maps(ek.tile_copies(group, V, T.rings_to_cover(group, V,
                                                                  (xmin, xmax, ymin, ymax))))
    tints = T.copy_colours(maps)
    tile = T.render_tile_image(mesh, V, texture, ppu)
    h, w = tile.shape
    stack = torch.from_numpy(np.concatenate([tile.colour, tile.alpha]))[None]
    xs = torch.arange(size, dtype=torch.float32) + 0.5
    num, weight = torch.zeros(3, size, size), torch.zeros(1, size, size)
    for g, tint in zip(maps, tints):
        A, t = g[:, :2], g[:, 2]
        # output pixel -> shown point -> tile frame -> tile pixel -> grid coordinates
        px = np.array([[1 / ppu, 0, xmin], [0, -1 / ppu, ymax], [0, 0, 1]])
        inv = np.r_[np.c_[A.T, -A.T @ t], [[0, 0, 1]]]
        tp = np.array([[ppu, 0, -ppu * tile.origin[0]], [0, -ppu, ppu * tile.origin[1]],
                       [0, 0, 1]])
        gr = np.array([[2 / w, 0, -1], [0, 2 / h, -1], [0, 0, 1]])
        M = torch.as_tensor((gr @ tp @ inv @ px)[:2].T, dtype=torch.float32)
        grid = xs[:, None] * M[0] + (xs[:, None, None] * M[1] + M[2])
        s = F.grid_sample(stack, grid[None], align_corners=False)[0]
        num += torch.as_tensor(tint, dtype=torch.float32)[:, None, None] * s[:1]
        weight += s[1:2]
    return (num / weight.clamp(min=1e-4)).clamp(0, 1).permute(1, 2, 0).numpy()


def matplotlib_tiling(mesh, V, group, size: int) -> np.ndarray:
    """Second reference: flat-coloured outlines (no texture) drawn by matplotlib's Agg."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    V = np.asarray(V)
    xmin, xmax, ymin, ymax = T.default_extent(group, V)
    fig = plt.figure(figsize=(size / 100, size / 100), dpi=100)
    ax = fig.add_axes([0, 0, 1, 1])
    T.plot_tiling(ax, mesh, group, V, rings=T.rings_to_cover(group, V,
                                                             (xmin, xmax, ymin, ymax)))
    ax.set_xlim(xmin, xmax)
    ax.set_ylim(ymin, ymax)
    fig.canvas.draw()
    image = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
    plt.close(fig)
    return image


def best_of(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--group", default="632")
    ap.add_argument("--size", type=int, default=2048)
    ap.add_argument("--resolution", type=int, default=40)
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    g = ek.get_group(args.group)
    mesh = ek.make_mesh(g, args.resolution)
    gen = torch.Generator().manual_seed(0)
    with torch.no_grad():
        V = ek.OrbifoldTutte(mesh, g)(1.5 * torch.randn(mesh.n_edges, generator=gen,
                                                        dtype=torch.float64)).numpy()
    tex = stripes_and_rings()
    T.tiling_image(mesh, V, tex, g, size=256)  # warm-up
    fast = best_of(lambda: T.tiling_image(mesh, V, tex, g, size=args.size), args.repeat)
    plain = best_of(lambda: T.tiling_image(mesh, V, tex, g, size=args.size, outline=False),
                    args.repeat)
    naive = best_of(lambda: naive_tiling(mesh, V, tex, g, args.size), 1)  # slow: once
    vector = best_of(lambda: matplotlib_tiling(mesh, V, g, args.size), args.repeat)
    mp = args.size**2 / 1e6
    print(f"group {g.name}, {args.size}x{args.size} ({mp:.1f} Mpx), mesh {mesh.n_vertices} "
          f"vertices, {args.threads} threads, best of {args.repeat} (naive: one run)")
    print(f"  tiling_image (outlines)     {fast:7.2f} s")
    print(f"  tiling_image (no outlines)  {plain:7.2f} s")
    print(f"  naive full-image warps      {naive:7.2f} s")
    print(f"  matplotlib flat outlines    {vector:7.2f} s  (no texture, for scale)")
    print(f"  speed-up vs naive: {naive / plain:.1f}x (same work, no outlines); "
          f"{math.ceil(naive / fast * 10) / 10:.1f}x with outlines")
    print(f"  vs matplotlib's untextured outlines: {fast / vector:.1f}x their time")


if __name__ == "__main__":
    main()
