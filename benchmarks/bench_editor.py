"""The tile editor's drag update (fit + redraw): ours vs an Adam fit, in the same process.

A mouse gesture is simulated: one handle moves outward and sideways in ``--moves`` steps of
1 % of the tile's size (what a pointer sends while it is dragged), the other handles held.
One update of the editor is what a pointer message costs the kernel:

* ours: ``LIVE_STEPS`` Levenberg-Marquardt steps on the weights (and the lattice map)
  warm-started from the last state (:mod:`escherkit.studio.shaping`), then the redraw -
  the copies for the tiling panel, ``check_tile`` of the new tile, the colouring and the
  message to the browser (its JSON);
* baseline: the machinery that escherize uses, Adam on theta (and the lattice
  parameters) through the autograd embedding, warm-started too, stepped until its cost is
  as low as ours at that update (at most ``--adam-cap`` steps), then the same redraw.

Both run interleaved update by update (a busy machine slows both alike); the medians and
their ratio are printed.  The drawing in the browser is not timed here (it runs in the
browser, off the kernel).

    .venv/bin/python benchmarks/bench_editor.py [--groups 442,2222,o,632] [--mesh 16]
        [--moves 12] [--quick]
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np
import torch

import escherkit as ek
from escherkit.groups.lattice import lattice_matrix
from escherkit.studio.editor import LIVE_STEPS
from escherkit.studio.shaping import ShapeState, serial


class AdamFollower:
    """The baseline: Adam through OrbifoldTutte's autograd on the same cost."""

    def __init__(self, shaper, lr=0.05, lr_lattice=0.01):
        self.shaper = shaper
        self.emb = ek.OrbifoldTutte(shaper.mesh, shaper.base, weight_range=shaper.weight_range)
        self.theta = torch.zeros(shaper.mesh.n_edges, dtype=torch.float64, requires_grad=True)
        self.lat = torch.zeros(shaper.n_lattice, dtype=torch.float64,
                               requires_grad=shaper.lattice_on)
        params = [{"params": [self.theta], "lr": lr}]
        params += [{"params": list(p for p in [self.emb.potential] if p is not None), "lr": lr}]
        if shaper.lattice_on:
            params.append({"params": [self.lat], "lr": lr_lattice})
        self.opt = torch.optim.Adam([p for p in params if p["params"]])

    def vertices(self):
        return self.emb(self.theta) @ lattice_matrix(self.shaper.base, self.lat).T

    def follow(self, verts, T, w, goal, cap):
        verts, T, w = torch.from_numpy(verts), torch.from_numpy(T), torch.from_numpy(w)
        cost = None
        for step in range(cap):
            self.opt.zero_grad()
            cost = (w[:, None] * (self.vertices()[verts] - T) ** 2).sum()
            if float(cost.detach()) <= goal:
                return step, float(cost.detach())
            cost.backward()
            self.opt.step()
        return cap, float(cost.detach())


def gesture(editor, k, moves):
    H = editor.handles
    c = editor.V.mean(axis=0)
    size = np.sqrt(abs(editor.shaper.base.area))
    out = (H[k] - c) / np.linalg.norm(H[k] - c)
    side = np.array([-out[1], out[0]])
    return [H[k] + 0.01 * size * i * (out + 0.5 * side) for i in range(1, moves + 1)]


def redraw(editor, state):
    editor._show(state)
    return len(json.dumps(editor._geometry))


def bench_group(group, mesh, moves, cap):
    editor = ek.TileEditor(group, resolution=mesh)
    shaper = editor.shaper
    sides = [i for i, h in enumerate(shaper.handle_info) if h.kind == "side"]
    k = next((i for i in sides if shaper.handle_info[i].freedom == "free"), sides[0])
    path = gesture(editor, k, moves)
    adam = AdamFollower(shaper)
    h = shaper.handle_info[k]
    holds = [o.vertex for o in shaper.handle_info if o.vertex not in set(h.orbit)]
    verts = np.array([h.vertex] + holds, dtype=np.int64)
    w = np.array([1.0] + [shaper.hold] * len(holds))
    anchor = shaper.state
    ours, base, capped, sizes, valid = [], [], 0, [], True
    ours_cpu, base_cpu = [], []
    redraw(editor, shaper.state)  # warm caches (colouring, angle targets)
    for p in path:
        T = np.vstack([p[None], anchor.V[holds]])
        with serial():
            t0, c0 = time.perf_counter(), time.process_time()
            res = shaper.drag(k, p, steps=LIVE_STEPS, anchor=anchor)
            sizes.append(redraw(editor, res.state))
            ours.append(time.perf_counter() - t0)
            ours_cpu.append(time.process_time() - c0)
            valid &= bool(editor.report.ok)
            goal = float((w[:, None] * (res.state.V[verts] - T) ** 2).sum())
            t0, c0 = time.perf_counter(), time.process_time()
            n, _ = adam.follow(verts, T, w, goal * (1 + 1e-9), cap)
            with torch.no_grad():
                Vb = adam.vertices().numpy()
            redraw(editor, ShapeState(adam.theta.detach().numpy(), None, adam.lat.detach(
                ).numpy(), Vb, Vb))
            base.append(time.perf_counter() - t0)
            base_cpu.append(time.process_time() - c0)
            capped += n >= cap
        editor._show(res.state)
    end = shaper.drag(k, path[-1], steps=40, anchor=anchor)
    return {"group": group, "vertices": shaper.mesh.n_vertices, "handles": len(verts),
            "ours_ms": 1e3 * float(np.median(ours)), "ours_p90_ms": 1e3 * float(
                np.percentile(ours, 90)), "adam_ms": 1e3 * float(np.median(base)),
            "ours_cpu_ms": 1e3 * float(np.median(ours_cpu)),
            "adam_cpu_ms": 1e3 * float(np.median(base_cpu)), "adam_capped": int(capped),
            "moves": len(path), "message_kb": np.mean(sizes) / 1e3,
            "valid": valid and bool(shaper.check().ok), "end_distance": end.distance}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--groups", default="442,2222,o,632,*442")
    ap.add_argument("--mesh", type=int, default=16)
    ap.add_argument("--moves", type=int, default=12)
    ap.add_argument("--adam-cap", type=int, default=200)
    ap.add_argument("--quick", action="store_true", help="mesh 6, 3 moves, 442 only")
    args = ap.parse_args(argv)
    groups, mesh, moves, cap = args.groups.split(","), args.mesh, args.moves, args.adam_cap
    if args.quick:
        groups, mesh, moves, cap = ["442"], 6, 3, 20
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"tile editor drag update at mesh {mesh}, {moves} pointer moves, load average "
          f"{load:.1f} on {os.cpu_count()} CPUs")
    print("wall-clock medians (ms), and CPU time (ms: the process's, on one thread - what an "
          "idle core takes)")
    print(f"{'group':>8} {'verts':>5} {'hdl':>3} {'ours ms':>8} {'p90':>6} {'cpu':>6} "
          f"{'adam ms':>8} {'cpu':>7} {'ratio':>6} {'capped':>6} {'msg kB':>6} valid  "
          "end distance")
    rows = []
    for g in groups:
        r = bench_group(g, mesh, moves, cap)
        rows.append(r)
        print(f"{r['group']:>8} {r['vertices']:>5} {r['handles']:>3} {r['ours_ms']:>8.1f} "
              f"{r['ours_p90_ms']:>6.1f} {r['ours_cpu_ms']:>6.1f} {r['adam_ms']:>8.1f} "
              f"{r['adam_cpu_ms']:>7.1f} "
              f"{r['adam_ms'] / r['ours_ms']:>5.1f}x {r['adam_capped']:>3}/{r['moves']:<2} "
              f"{r['message_kb']:>6.1f} {str(r['valid']):>5}  {r['end_distance']:.2e}")
    med = float(np.median([r["ours_ms"] for r in rows]))
    cpu = float(np.median([r["ours_cpu_ms"] for r in rows]))
    print(f"median over groups: ours {med:.1f} ms wall, {cpu:.1f} ms CPU per drag update "
          "(goal <= 100 ms)")
    return rows


if __name__ == "__main__":
    main()
