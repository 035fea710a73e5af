"""The pictures and params.pt of a saved run, numpy against torch, in one process.

escherize saves without torch: its pictures are drawn by the numpy rasteriser
(``escherkit.pictures._raster``) and params.pt is written by ``escherkit.io.ptfile``.  The
baseline is the torch path of ``--previous COMMIT`` (default ``PREVIOUS``, the last commit
before the change): that commit's ``pictures/tiling.py`` read with ``git show`` and run
against this checkout's render wing (the differentiable renderer, ``grid_sample``), and
``torch.save``.  Both draw the same tiles (held-out outlines fitted once, the saved clean
tile), interleaved, best of ``--repeat``; printed per picture: seconds of each, the ratio
and the largest difference of the pictures in 8-bit levels.

Not counted: torch's import (about 2 s here), which the numpy path no longer pays at all.

Then the whole save (``save_fit``, the clean tile made again each time): the tiling picture
drawn beside the rest (``parallel="auto"``, :func:`escherkit.fit.workers.beside`) against
the same save on one core, where the job runs first in this process (the order before
beside), interleaved, best of ``--repeat``, and whether the folders' pictures, mesh and
SVG are the same bytes.

    .venv/bin/python benchmarks/bench_saving.py              # 4 held-out outlines
    .venv/bin/python benchmarks/bench_saving.py --targets 2 --repeat 3
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
import types
from pathlib import Path

import numpy as np

from escherkit.fit.escherize import FitConfig, escherize_groups
from escherkit.fit.outline import load_outline
from escherkit.fit.saving import prepare_tile
from escherkit.io.ptfile import save_pt
from escherkit.pictures import tiling as T

ROOT = Path(__file__).resolve().parents[1]
PREVIOUS = "8cbf3f4"


def previous_tiling(commit: str):
    """The ``pictures/tiling.py`` module of ``commit`` (torch), or None."""
    try:
        src = subprocess.run(["git", "show", f"{commit}:escherkit/pictures/tiling.py"],
                             cwd=ROOT, capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return None
    full = "escherkit.pictures._previous_tiling"
    mod = types.ModuleType(full)
    mod.__package__, mod.__file__ = "escherkit.pictures", f"<{commit}:pictures/tiling.py>"
    sys.modules[full] = mod
    exec(compile(src, mod.__file__, "exec"), mod.__dict__)
    return mod


def best(fn, repeat: int) -> tuple[float, object]:
    times, out = [], None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    return min(times), out


def level_difference(a, b) -> float:
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    return float(np.abs(np.round(a * 255) - np.round(b * 255)).max())


def compare(path: Path, old, repeat: int) -> dict:
    """One held-out outline fitted and its tile prepared, then each picture and params.pt
    made both ways: {name: (numpy seconds, previous seconds, largest difference)}."""
    import torch

    fit, _ = escherize_groups(load_outline(path), None, FitConfig())
    saved = prepare_tile(fit, outline=load_outline(path))
    mesh, V, tex, g, phi = saved.mesh, saved.V, saved.texture, saved.group, saved.phi
    ttex = torch.from_numpy(tex)
    row = {"target": path.stem, "group": fit.group, "faces": len(mesh.faces)}
    jobs = {
        "tile.png 512": (lambda: T.render_tile_image(mesh, V, tex, size=512, phi=phi,
                                                     band=None).rgba(),
                         lambda: old.render_tile_image(mesh, V, ttex, size=512, phi=phi,
                                                       band=None).rgba()),
        "tiling.png 1024": (lambda: T.tiling_image(mesh, V, tex, g, phi=phi, size=1024),
                            lambda: old.tiling_image(mesh, V, ttex, g, phi=phi, size=1024)),
    }
    for name, (new_fn, old_fn) in jobs.items():
        t_new, a = best(new_fn, repeat)
        t_old, b = best(old_fn, repeat)
        # (the colour of a pixel the tile does not cover is no colour: weighted by alpha)
        if a.shape[-1] == 4:
            a, b = a * a[..., 3:], b * b[..., 3:]
        row[name] = (t_new, t_old, level_difference(a, b))
    params = {"theta": saved.theta, "uv": mesh.uv, "faces": mesh.faces.astype(np.int64),
              "texture_logits": np.zeros(tex.shape, np.float32)}
    tp = {k: torch.from_numpy(np.ascontiguousarray(v)) for k, v in params.items()}
    with tempfile.TemporaryDirectory() as tmp:
        t_new, _ = best(lambda: save_pt(Path(tmp) / "a.pt", params), repeat)
        t_old, _ = best(lambda: torch.save(tp, Path(tmp) / "b.pt"), repeat)
        back = torch.load(Path(tmp) / "a.pt", weights_only=True)
        same = all(torch.equal(x, back[k]) for k, x in tp.items())
    row["params.pt"] = (t_new, t_old, 0.0 if same else float("nan"))
    row["save_fit"] = whole_save(fit, load_outline(path), repeat)
    print(f"{path.stem:14s} {fit.group:12s} {len(mesh.faces):5d} faces  " + "  ".join(
        f"{k}: {n:.3f} s vs {o:.3f} s ({o / n:.2f}x, diff {d:.0f})"
        for k, (n, o, d) in ((k, v) for k, v in row.items() if isinstance(v, tuple))))
    return row


def whole_save(fit, outline, repeat: int) -> tuple[float, float, float]:
    """``save_fit`` with the tiling picture drawn beside it, and on one core: (seconds,
    seconds on one core, 0 where the folders hold the same bytes else nan)."""
    from unittest import mock

    from escherkit.fit import workers
    from escherkit.fit.saving import save_fit

    def folder(tmp, name):
        save_fit(fit, Path(tmp) / name, outline=outline, overwrite=True)
        return {p.name: p.read_bytes() for p in (Path(tmp) / name).iterdir()
                if p.suffix in (".png", ".svg", ".obj")}

    times = {"beside": [], "one core": []}
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(repeat):
            t = time.perf_counter()
            a = folder(tmp, "beside")
            times["beside"].append(time.perf_counter() - t)
            with mock.patch.object(workers.os, "sched_getaffinity", lambda pid: {0},
                                   create=True):
                t = time.perf_counter()
                b = folder(tmp, "one")
                times["one core"].append(time.perf_counter() - t)
    return min(times["beside"]), min(times["one core"]), 0.0 if a == b else float("nan")


def main(argv=None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--previous", default=PREVIOUS)
    ap.add_argument("--targets", type=int, default=4)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)
    old = previous_tiling(args.previous)
    if old is None:
        raise SystemExit(f"no commit {args.previous} to compare with")

    outlines = sorted((ROOT / "benchmarks" / "heldout").glob("*.txt"))[:args.targets]
    rows = [compare(path, old, args.repeat) for path in outlines]
    print("median ratio (previous torch path / numpy, best of "
          f"{args.repeat}, same process; save_fit: one core / beside):")
    for k in ("tile.png 512", "tiling.png 1024", "params.pt", "save_fit"):
        r = [row[k][1] / row[k][0] for row in rows]
        new = statistics.median(row[k][0] for row in rows)
        previous = statistics.median(row[k][1] for row in rows)
        print(f"  {k:16s} {statistics.median(r):.2f}x  (new {new:.3f} s, previous "
              f"{previous:.3f} s; largest difference {max(row[k][2] for row in rows):.0f} "
              "of 255)")
    return rows


if __name__ == "__main__":
    main()
