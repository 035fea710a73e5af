"""Loading a finished run folder (written by :func:`escherkit.fit.optimize` or the CLI).

    run = ek.load_run("runs/bird")
    ek.check_tile(run.mesh, run.group, run.V).ok
    maps = ek.tile_copies(run.group, run.V)

Nothing in the folder is executed: ``params.pt`` is read with
``torch.load(weights_only=True)`` (tensors only) and the rest is JSON and OBJ text.
"""

from __future__ import annotations

import csv
import dataclasses
import json
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np
import torch

from ..groups import GroupSpec, get_group
from ..groups.lattice import lattice_matrix, n_lattice_params
from ..io.runfolder import INCOMPLETE, RUN_FILES, load_pt, read_config_dict
from ..tile.checks import check_tile
from ..tile.embedding import OrbifoldTutte
from ..tile.mesh import TileMesh, mesh_from_saved
from .optimize import OptimizeConfig, TileOptimizer, legacy_config


@dataclass(eq=False)
class Run:
    """A finished run, as saved.

    Attributes
    ----------
    mesh : TileMesh
        The tile mesh (made for the canonical group, as in the run).
    V : (n, 2) float64 ndarray
        The final tile, exactly the vertices of ``mesh.obj``: lattice map applied, display
        rotation ``phi`` not.
    group : GroupSpec
        The run's group deformed by its lattice map (the canonical group when the lattice
        was fixed); accepted by :func:`escherkit.tile_copies` and
        :func:`escherkit.check_tile` together with ``mesh`` and ``V``.
    phi : float
        Display rotation of the tiling pictures, radians.
    texture : (C, T, T) float32 ndarray
        In [0.05, 0.95], C = 1 (greyscale) or 3.
    config : OptimizeConfig
    theta : (E,) float64 ndarray
        Edge parameters of the embedding.
    lattice : (2, 2) float64 ndarray
        The lattice map ``A`` (``group.linear``); ``V = OrbifoldTutte(theta) @ A.T``.
    result : dict
        ``result.json`` (steps, validity, final loss, ...).
    run_dir : Path
    history : list of dict
        ``history.csv``, one row per step (numbers as floats).
    potential : (F,) float64 ndarray or None
        The face potential of the balanced Laplacian (translation groups), else None.
    report : TileReport
        :func:`escherkit.check_tile` of the saved tile (computed when first asked for).
    """

    mesh: TileMesh
    V: np.ndarray
    group: GroupSpec
    phi: float
    texture: np.ndarray
    config: OptimizeConfig
    theta: np.ndarray
    lattice: np.ndarray
    result: dict
    run_dir: Path
    history: list = field(default_factory=list)
    potential: np.ndarray | None = None

    @cached_property
    def report(self):

        return check_tile(self.mesh, self.group, self.V)


def _check_tensor(params: dict, key: str, path) -> None:
    """``params[key]`` (when there) is a real, finite tensor: weights_only loading also lets
    lists, dicts and strings through, which must be refused with a message, not an
    AttributeError deep in the loader."""
    if key not in params:
        return
    x = params[key]
    if not isinstance(x, torch.Tensor):
        raise ValueError(f"{path}: expected {key!r} to be a tensor, got a "
                         f"{type(x).__name__}")
    if not (x.dtype.is_floating_point and torch.isfinite(x).all()):
        raise ValueError(f"{path}: expected {key!r} to be a finite real tensor, got "
                         f"{x.dtype}" + ("" if not x.dtype.is_floating_point else
                                         " with NaN or inf entries"))


def read_obj_vertices(path) -> tuple[np.ndarray, np.ndarray]:
    """``(V, F)`` of an OBJ written by :func:`escherkit.pictures.export.save_obj`: (n, 2) float64
    positions (x, y) and (m, 3) int64 faces (0-based, vertex indices only)."""
    V, F = [], []
    for k, ln in enumerate(Path(path).read_text(encoding="utf-8").splitlines()):
        parts = ln.split()
        try:
            if parts and parts[0] == "v":
                V.append((float(parts[1]), float(parts[2])))
            elif parts and parts[0] == "f":
                F.append([int(p.split("/")[0]) - 1 for p in parts[1:4]])
        except (ValueError, IndexError):
            raise ValueError(f"{path}: line {k + 1}: expected an OBJ vertex ('v x y z') "
                             "or face ('f i j k')") from None
    return np.array(V, dtype=np.float64).reshape(-1, 2), np.array(F, dtype=np.int64)


def load_run(run_dir) -> Run:
    """Load the finished run in ``run_dir``.

    Parameters
    ----------
    run_dir : str or Path
        A folder written by :func:`escherkit.fit.optimize` (``out_dir``) or by the
        ``escherkit generate`` / ``escherize`` commands, after the run finished.

    Returns
    -------
    Run
        ``.mesh``, ``.V``, ``.group``, ``.phi``, ``.texture``, ``.config``, ``.theta``,
        ``.lattice``, ``.result``, ``.run_dir``.

    Raises
    ------
    FileNotFoundError
        For a folder that does not exist or lacks a file of a finished run (a run that is
        still going or was interrupted has a checkpoint but no ``mesh.obj`` /
        ``result.json``); the message lists what is missing.
    ValueError
        For files that do not fit together (another mesh size, a tile that the saved
        parameters do not reproduce, parameters of the wrong shape).
    """

    run_dir = Path(run_dir)
    config, result, params = _read_files(run_dir)
    base = get_group(config.group)
    mesh = mesh_from_saved(params, base, config.mesh_resolution, str(run_dir / "params.pt"))
    theta = params["theta"].to(torch.float64)
    if theta.shape != (mesh.n_edges,):
        raise ValueError(f"{run_dir / 'params.pt'}: theta of shape {tuple(theta.shape)} does "
                         f"not fit the config's mesh ({mesh.n_edges} edges)")
    lattice_params = params.get("lattice")
    if lattice_params is None or not config.lattice or n_lattice_params(base) == 0:
        group = base
    else:
        group = base.deformed(lattice_matrix(base, lattice_params.to(torch.float64)).numpy())
    mesh = _with_uv(mesh, params.get("uv"), run_dir)
    V, potential = _check_tile_of(run_dir, config, mesh, base, group, theta,
                                  params.get("potential"))
    return Run(mesh=mesh, V=V, group=group, phi=float(params["phi"]),
               texture=_texture(params, run_dir), config=config, theta=theta.numpy(),
               lattice=group.linear.copy(), result=result, run_dir=run_dir,
               history=read_history(run_dir / "history.csv"), potential=potential)


def _read_files(run_dir: Path) -> tuple[OptimizeConfig, dict, dict]:
    """``(config, result, params)`` of a finished run folder, each file checked: every
    file of :data:`RUN_FILES` there and no ``INCOMPLETE`` mark (FileNotFoundError), an
    escherkit config.json, JSON in result.json, params.pt with its tensors (ValueError)."""
    if not run_dir.is_dir():
        raise FileNotFoundError(f"run_dir: expected a run folder, got {str(run_dir)!r} "
                                "(no such folder)")
    missing = [f for f in RUN_FILES if not (run_dir / f).is_file()]
    if (run_dir / INCOMPLETE).exists():
        missing.append(f"(marked {INCOMPLETE})")
    if missing:
        hint = (" (it has a checkpoint: the run has not finished; resume it with "
                "--resume / optimize(..., resume=True))" if (run_dir / "checkpoint.pt").exists()
                else "")
        raise FileNotFoundError(f"{run_dir}: expected a finished run folder "
                                f"({', '.join(RUN_FILES)}), missing {', '.join(missing)}"
                                f"{hint}")
    config = OptimizeConfig.from_dict(read_config_dict(run_dir, legacy_config),
                                      check_files=False)  # a foreign config.json: refused
    try:
        result = json.loads((run_dir / "result.json").read_text())
    except json.JSONDecodeError as err:
        raise ValueError(f"{run_dir / 'result.json'}: expected JSON, got text that is not "
                         f"(line {err.lineno}, column {err.colno}: {err.msg})") from None
    params = load_pt(run_dir / "params.pt", "parameters")
    for key in ("theta", "phi", "texture_logits" if "texture" not in params else "texture"):
        if key not in params:
            raise ValueError(f"{run_dir / 'params.pt'}: expected a tensor {key!r}, got keys "
                             f"{sorted(map(str, params))}")
    for key in ("theta", "phi", "texture_logits", "lattice", "potential"):
        _check_tensor(params, key, run_dir / "params.pt")
    return config, result, params


def _check_tile_of(run_dir: Path, config: OptimizeConfig, mesh: TileMesh, base: GroupSpec,
                   group: GroupSpec, theta: torch.Tensor, potential):
    """``(V, potential)``: mesh.obj's tile, checked to be the tile that the parameters
    give (ValueError naming the file otherwise), and the potential as the embedding
    holds it (None for an embedding without one)."""
    V, F = read_obj_vertices(run_dir / "mesh.obj")
    if V.shape != (mesh.n_vertices, 2) or not np.array_equal(F, mesh.faces):
        raise ValueError(f"{run_dir / 'mesh.obj'}: expected the config's mesh "
                         f"({mesh.n_vertices} vertices, {len(mesh.faces)} faces), got "
                         f"{len(V)} vertices, {len(F)} faces")
    emb = OrbifoldTutte(mesh, base, laplacian=config.laplacian,
                        weight_range=config.weight_range)
    if emb.potential is not None and potential is not None:
        if not isinstance(potential, torch.Tensor) or potential.shape != emb.potential.shape:
            raise ValueError(f"{run_dir / 'params.pt'}: expected a potential of shape "
                             f"{tuple(emb.potential.shape)} for the config's mesh, got "
                             f"{tuple(getattr(potential, 'shape', ()))}")
        with torch.no_grad():
            emb.potential.copy_(potential.to(torch.float64))
    with torch.no_grad():
        again = emb(theta).numpy() @ group.linear.T
    scale = float(np.max(np.abs(again))) + 1.0
    err = float(np.max(np.abs(again - V)))
    if err > 1e-9 * scale:
        raise ValueError(f"{run_dir}: mesh.obj is not the tile of params.pt and config.json "
                         f"(largest difference {err:.3g}); the files come from different runs")
    return V, None if emb.potential is None else emb.potential.detach().numpy()


def _with_uv(mesh: TileMesh, uv, run_dir: Path) -> TileMesh:
    """``mesh`` with the run's own texture coordinates (params.pt ``uv``: a picture mapped
    onto the tile), or as made."""
    if uv is None:
        return mesh
    if not isinstance(uv, torch.Tensor) or tuple(uv.shape) != (mesh.n_vertices, 2) or \
            not torch.isfinite(uv).all():
        raise ValueError(f"{run_dir / 'params.pt'}: expected uv of shape "
                         f"({mesh.n_vertices}, 2), finite, got "
                         f"{tuple(getattr(uv, 'shape', ()))}")
    return dataclasses.replace(mesh, uv=uv.to(torch.float64).numpy())


def _texture(params: dict, run_dir: Path) -> np.ndarray:
    """(C, H, W) float32 texture: a picture's own pixels (``texture``, uint8) or the
    raster loop's ``0.05 + 0.9 sigmoid(texture_logits)``."""
    if "texture" in params:
        tex = params["texture"]
        if not isinstance(tex, torch.Tensor) or tex.dtype != torch.uint8 or tex.ndim != 3 \
                or tex.shape[0] not in (1, 3):
            raise ValueError(f"{run_dir / 'params.pt'}: expected a texture (C, H, W) uint8, "
                             f"C = 1 or 3, got {getattr(tex, 'dtype', type(tex).__name__)} "
                             f"{tuple(getattr(tex, 'shape', ()))}")
        return tex.numpy().astype(np.float32) / 255.0
    return (0.05 + 0.9 * torch.sigmoid(params["texture_logits"].float())).numpy()


def optimizer_from_run(run: Run, **changes):
    """A :class:`~escherkit.TileOptimizer` that goes on from a finished run: its config
    with ``changes`` (e.g. ``steps``, ``guidance``, ``lr_theta``), the run's theta,
    potential, lattice and rotation (the tile exactly), its texture coordinates, and its
    texture as the loop's texture (a picture's pixels enter the loop's range [0.05,
    0.95]; a different ``texture_size`` resamples it)."""
    config = OptimizeConfig.from_dict({**run.config.to_dict(), **changes})
    opt = TileOptimizer(config, mesh=run.mesh)
    with torch.no_grad():
        opt.embedding.theta.copy_(torch.from_numpy(run.theta))
        if opt.embedding.potential is not None and run.potential is not None:
            opt.embedding.potential.copy_(torch.from_numpy(run.potential))
        if len(opt.lattice_params):
            params = load_pt(run.run_dir / "params.pt", "parameters")
            if "lattice" in params:
                opt.lattice_params.copy_(params["lattice"].to(torch.float64))
        opt.phi.fill_(run.phi)
        tex = torch.from_numpy(run.texture)[None]
        T = config.texture_size
        if tuple(tex.shape[-2:]) != (T, T):
            tex = torch.nn.functional.interpolate(tex, size=(T, T), mode="area")
        tex = tex[0].clamp(0.05 + 1e-4, 0.95 - 1e-4)
        if tex.shape[0] != config.channels:
            tex = tex.mean(0, keepdim=True).expand(config.channels, -1, -1)
        p = (tex - 0.05) / 0.9
        opt.texture_logits.copy_((torch.log(p) - torch.log1p(-p)).to(opt.device))
    opt.mesh = run.mesh
    opt.uv = torch.as_tensor(run.mesh.uv, dtype=torch.float32, device=opt.device)
    return opt


def read_history(path) -> list[dict]:
    """Rows of a run's ``history.csv`` (numbers as floats; [] when there is none)."""
    path = Path(path)
    if not path.is_file():
        return []
    with open(path, newline="") as f:
        rows = []
        for row in csv.DictReader(f):
            try:
                rows.append({k: float(v) for k, v in row.items() if v not in ("", None)})
            except (TypeError, ValueError):
                raise ValueError(f"{path}: line {len(rows) + 2}: expected numbers in every "
                                 "column") from None
        return rows
