"""Loading a finished run folder (written by :func:`escherkit.fit.optimize` or the CLI).

    run = ek.load_run("runs/bird")
    ek.check_tile(run.mesh, run.group, run.V).ok
    maps = ek.tile_copies(run.group, run.V)

Nothing in the folder is executed: ``params.pt`` is read with
``torch.load(weights_only=True)`` (tensors only) and the rest is JSON and OBJ text.
"""

from __future__ import annotations

import csv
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
from ..tile.mesh import TileMesh, make_mesh
from .optimize import OptimizeConfig, legacy_config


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
    config: object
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
        raise FileNotFoundError(f"{run_dir} is not a finished run: expected "
                                f"{', '.join(RUN_FILES)}, missing {', '.join(missing)}{hint}")
    try:
        config = OptimizeConfig.from_dict(read_config_dict(run_dir, legacy_config),
                                          check_files=False)
        result = json.loads((run_dir / "result.json").read_text())
    except json.JSONDecodeError as err:
        raise ValueError(f"{run_dir}: config.json or result.json is not valid JSON ({err})"
                         ) from err
    params = load_pt(run_dir / "params.pt", "parameters")
    for key in ("theta", "phi", "texture_logits"):
        if key not in params:
            raise ValueError(f"{run_dir / 'params.pt'}: expected a tensor {key!r}, got keys "
                             f"{sorted(map(str, params))}")
    for key in ("theta", "phi", "texture_logits", "lattice", "potential"):
        _check_tensor(params, key, run_dir / "params.pt")

    base = get_group(config.group)
    mesh = make_mesh(base, config.mesh_resolution)
    theta = params["theta"].to(torch.float64)
    if theta.shape != (mesh.n_edges,):
        raise ValueError(f"{run_dir / 'params.pt'}: theta of shape {tuple(theta.shape)} does "
                         f"not fit the config's mesh ({mesh.n_edges} edges)")
    lattice_params = params.get("lattice")
    if lattice_params is None or not config.lattice or n_lattice_params(base) == 0:
        group = base
    else:
        group = base.deformed(lattice_matrix(base, lattice_params.to(torch.float64)).numpy())

    V, F = read_obj_vertices(run_dir / "mesh.obj")
    if V.shape != (mesh.n_vertices, 2) or not np.array_equal(F, mesh.faces):
        raise ValueError(f"{run_dir / 'mesh.obj'}: expected the config's mesh "
                         f"({mesh.n_vertices} vertices, {len(mesh.faces)} faces), got "
                         f"{len(V)} vertices, {len(F)} faces")
    emb = OrbifoldTutte(mesh, base, laplacian=config.laplacian,
                        weight_range=config.weight_range)
    potential = params.get("potential")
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
    texture = (0.05 + 0.9 * torch.sigmoid(params["texture_logits"].float())).numpy()
    return Run(mesh=mesh, V=V, group=group, phi=float(params["phi"]), texture=texture,
               config=config, theta=theta.numpy(), lattice=group.linear.copy(), result=result,
               run_dir=run_dir, history=read_history(run_dir / "history.csv"),
               potential=None if emb.potential is None else emb.potential.detach().numpy())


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
