"""A finished run written as a run folder: config.json, params.pt, history.csv, the
texture, the tile and tiling pictures, mesh.obj and result.json (:func:`write_run`).

numpy only (no torch): the generation loop (:mod:`escherkit.fit.optimize`) and the
escherize command (:func:`escherkit.fit.saving.save_fit`) both write here; params.pt is
written in torch's format by :func:`escherkit.io.ptfile.save_pt` and the pictures by the
numpy rasteriser of :mod:`escherkit.pictures`, so a command that never needed torch does
not import it to save.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..groups import GroupSpec
from ..io.atomic import atomic_open, atomic_write_text
from ..io.ptfile import save_pt
from ..io.runfolder import config_json, mark_complete, mark_incomplete
from ..pictures.export import png_bytes, save_obj, save_png, save_tiling_svg
from ..pictures.tiling import render_tile_image, tiling_image
from ..tile.checks import TileReport, check_tile
from ..tile.mesh import TileMesh
from .configs import OptimizeConfig
from .workers import beside

__all__ = ["OptimizeResult", "tile_picture", "write_run"]


@dataclass
class OptimizeResult:
    """A finished (or interrupted) run.

    ``V`` (n,2) float64 is the final tile with the lattice map applied (the frame of
    ``tile_copies(group, V)``); ``group`` is the group deformed by that map
    (``group.linear``; the canonical group when the lattice was fixed).  Pictures apply
    the global rotation ``phi`` (radians) on top.
    """

    mesh: TileMesh
    group: GroupSpec
    V: np.ndarray
    phi: float
    theta: np.ndarray
    texture: np.ndarray
    history: list
    report: TileReport
    run_dir: Path | None
    config: OptimizeConfig | None = None
    potential: np.ndarray | None = None  # per face, for the balanced Laplacian


def _as_array(value) -> np.ndarray:
    """A tensor of params.pt (a torch tensor, on any device, or an array) as an array."""
    if hasattr(value, "detach"):  # a torch tensor: the caller has torch, we need not
        value = value.detach().cpu().numpy()
    return np.asarray(value)


def _write_history(path: Path, history: list[dict]) -> None:
    keys: list[str] = []
    for row in history:
        keys += [k for k in row if k not in keys]
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=keys)
    w.writeheader()
    w.writerows(history)
    atomic_write_text(path, buf.getvalue())


def write_run(run_dir, config: OptimizeConfig, mesh: TileMesh, V: np.ndarray,
              group: GroupSpec, phi: float, texture: np.ndarray, params: dict,
              history: list, summary: dict, tiling_size: int = 1024,
              report: TileReport | None = None,
              note: str = "saving the results", colouring: str = "proper",
              parallel: str = "threads", tiling=None) -> TileReport:
    """Write a finished run: config.json, params.pt, history.csv, texture.png, tile.png,
    mesh.obj (+ .mtl, .png), tiling.png, tiling.svg and result.json (``summary`` plus
    the validity numbers), the folder marked INCOMPLETE until the last is written.

    ``V`` (n, 2) is the tile of ``group`` (deformed), ``mesh.uv`` its texture coordinates
    into ``texture`` (C, H, W) in [0, 1]; ``params`` the tensors of params.pt.  The tile
    is checked (:func:`escherkit.check_tile`) unless its ``report`` is given; an invalid
    one is refused before anything is written.  ``colouring``: of the tiling pictures
    (``"none"`` shows a picture texture untinted).  ``parallel``: where the tiling
    picture is drawn while the rest is written (:func:`~escherkit.fit.workers.beside`):
    "threads" (the default: a process that holds a model or a GPU context is not forked)
    or "auto" (a forked process on Linux, as the escherize command's save does).
    ``tiling``: a function that gives the tiling picture's PNG bytes, drawn elsewhere
    (:func:`~escherkit.fit.saving.save_fit` draws an outline tile's from the fit's tile
    while it makes the clean one); None: drawn here.  The caller holds the folder's lock.
    """
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    report = check_tile(mesh, group, V) if report is None else report
    if not report.ok:
        raise RuntimeError(f"refusing to save an invalid tile: {report}")
    # until result.json is written the folder is marked incomplete (a run killed while
    # saving is not taken for a finished one)
    mark_incomplete(run_dir, note)
    atomic_write_text(run_dir / "config.json", config_json(config.to_dict()))
    save_pt(run_dir / "params.pt", {k: _as_array(v) for k, v in params.items()})
    _write_history(run_dir / "history.csv", history)
    save_png(run_dir / "texture.png", np.moveaxis(texture, 0, -1))
    save_png(run_dir / "tile.png", tile_picture(mesh, V, texture, phi, size=512))
    tex = np.ascontiguousarray(texture, dtype=np.float32)
    # the tiling picture (the longest part of saving: 0.3 s at 1024 px) is drawn beside
    # this process while it writes the rest; the same bytes as drawn here
    drawing = contextlib.nullcontext(tiling) if tiling is not None else beside(
        _tiling_png, (mesh, V, tex, group, phi, tiling_size, colouring), parallel)
    with drawing as tiling:
        save_obj(run_dir / "mesh.obj", mesh, V, texture=texture)
        ppu = 512 / float(np.max(np.ptp(V, axis=0)))
        picture = render_tile_image(mesh, V, tex, pixels_per_unit=ppu, band=None)
        save_tiling_svg(run_dir / "tiling.svg", mesh, V, group, tile_png=picture, phi=phi,
                        colouring=colouring)
        data = tiling()
    with atomic_open(run_dir / "tiling.png", "wb") as f:
        f.write(data)
    out = {"steps": 0, "phi": phi, "lattice": group.linear.tolist(), "valid": report.ok,
           "flipped": report.flipped, "boundary_residual": report.boundary_residual,
           "overlap": report.overlap, "gap": report.gap, **summary}
    atomic_write_text(run_dir / "result.json", json.dumps(out, indent=2))
    mark_complete(run_dir)
    return report


def _tiling_png(job) -> bytes:
    """The PNG bytes of a run's tiling picture (a job of :func:`write_run`)."""
    mesh, V, tex, group, phi, size, colouring = job
    return png_bytes(tiling_image(mesh, V, tex, group, phi=phi, size=size,
                                  colouring=colouring))


def tile_picture(mesh: TileMesh, V, texture, phi: float = 0.0, size: int = 512) -> np.ndarray:
    """(size, size, 4) RGBA float image (straight colour) of the textured tile ``V``
    (``mesh.uv`` into ``texture`` (C, H, W)), turned by ``phi``, transparent around it:
    :func:`escherkit.pictures.tiling.render_tile_image` in a square."""
    return render_tile_image(mesh, V, texture, size=size, phi=phi, band=None).rgba()
