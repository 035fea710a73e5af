"""Validity of a tile: folds, boundary conditions, and overlap and gap of its tiling."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry import Polygon, box

from .groups import GroupSpec, get_group
from .mesh import TileMesh


def _as_numpy(V) -> np.ndarray:
    if hasattr(V, "detach"):
        V = V.detach().cpu().numpy()
    V = np.asarray(V, dtype=np.float64)
    if V.ndim != 2 or V.shape[1] != 2:
        raise ValueError(f"V must have shape (n, 2), got {V.shape}")
    if not np.all(np.isfinite(V)):
        raise ValueError("V must be finite, got NaN or inf entries")
    return V


def signed_areas(V, F) -> np.ndarray:
    """(m,) signed areas of triangles F (m,3) at positions V (n,2); positive = CCW."""
    V = _as_numpy(V)
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    return 0.5 * ((b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1])
                  - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0]))


def tile_copies(group: GroupSpec | str, V=None, rings: int = 1):
    """Affine maps of the copies of the tile around it.

    Parameters
    ----------
    group : GroupSpec or str
    V : (n,2) array or tensor, optional
        The tile; its centroid picks, for each copy in a lattice cell, the representative
        nearest to the tile.  Left out: the basic tile's reference point.
    rings : int
        Rings of lattice cells around the tile's cell (0: one cell).

    Returns
    -------
    (K, 2, 3) float64 ndarray (or tensor on ``V``'s device if ``V`` is a tensor)
        ``[A | t]`` per copy, the tile itself first; copy k is ``V @ A_k.T + t_k``.
        ``K = copies_per_cell * (2 * rings + 1)^2``.
    """
    group = get_group(group)
    if not isinstance(rings, (int, np.integer)) or rings < 0:
        raise ValueError(f"rings must be a non-negative int, got {rings!r}")
    c = group.reference_point if V is None else _as_numpy(V).mean(axis=0)
    L = group.lattice
    cells = [group._reduce(g, L, c) for g in group.cell_isometries]
    ij = np.array([(i, j) for i in range(-rings, rings + 1) for j in range(-rings, rings + 1)])
    ij = ij[np.argsort(np.abs(ij).max(axis=1) * 1000 + np.abs(ij).sum(axis=1), kind="stable")]
    out = []
    for shift in ij @ L:
        for g in cells:
            h = g.copy()
            h[:, 2] += shift
            out.append(h)
    maps = np.stack(out)
    if V is not None and hasattr(V, "detach"):
        import torch

        return torch.as_tensor(maps, dtype=torch.float64, device=V.device)
    return maps


def outline(mesh: TileMesh, V) -> np.ndarray:
    """(b,2) boundary polygon of the tile at positions V, counter-clockwise."""
    return _as_numpy(V)[mesh.boundary_loop]


def tiling_overlap_gap(polygons, window) -> tuple[float, float]:
    """Overlap and gap of ``polygons`` (list of (b,2) arrays) inside ``window``.

    Returns ``(overlap, gap)`` relative to the window's area: overlap is the area covered
    twice or more (sum of clipped areas minus the area of their union), gap the area of
    the window covered by none.
    """
    W = window if hasattr(window, "area") else box(*window)
    clipped = [shapely.make_valid(Polygon(p)).intersection(W) for p in polygons]
    total = sum(c.area for c in clipped)
    union = shapely.union_all(clipped).area
    return (total - union) / W.area, (W.area - union) / W.area


@dataclass(frozen=True)
class TileReport:
    """Result of :func:`check_tile`.

    Attributes
    ----------
    flipped : int
        Triangles with non-positive signed area.
    boundary_residual : float
        Largest violation of the group's boundary conditions (paper, Eq. 1).
    overlap, gap : float
        Of the tiling, measured exactly on a window covered by the copies, relative to
        the window's area.
    simple : bool
        The outline is a simple polygon and its area equals the mesh's area (no part of
        the mesh covers the plane twice).
    n_copies : int
        Copies used for the measurement.
    """

    flipped: int
    boundary_residual: float
    overlap: float
    gap: float
    simple: bool
    n_copies: int
    tol: float = 1e-9

    @property
    def ok(self) -> bool:
        return (self.flipped == 0 and self.simple and self.boundary_residual < self.tol
                and self.overlap < self.tol and self.gap < self.tol)

    def __str__(self) -> str:
        verdict = "valid" if self.ok else "INVALID"
        return (f"{verdict} tile: {self.flipped} folded triangles, boundary residual "
                f"{self.boundary_residual:.2e}, overlap {self.overlap:.2e}, gap "
                f"{self.gap:.2e} ({self.n_copies} copies)")


def check_tile(mesh: TileMesh, group: GroupSpec | str, V, maps=None,
               tol: float = 1e-9) -> TileReport:
    """Check that positions V (n,2) of ``mesh`` make a valid tile of ``group``.

    ``group`` may be deformed (:meth:`GroupSpec.deformed`, e.g. ``ek.load_run(d).group``)
    with ``mesh`` made for its canonical base: the boundary conditions are then checked
    on ``V @ inv(A).T`` against the base group's system (the embedding is
    affine-covariant) and the overlap and gap on the deformed group's copies of ``V``.

    ``maps`` (K,2,3) replaces the copies of :func:`tile_copies` (for experiments, e.g. a
    copy moved on purpose); by default enough rings are used to cover the window, a
    box of the size of one lattice cell around the tile.
    """
    from .embedding import tutte_system

    group = get_group(group)
    V = _as_numpy(V)
    if V.shape[0] != mesh.n_vertices:
        raise ValueError(f"V must have {mesh.n_vertices} rows for this mesh, got {V.shape[0]}")
    areas = signed_areas(V, mesh.faces)
    flipped = int(np.sum(areas <= 0))
    if mesh.group != group.base.name:
        raise ValueError(f"mesh was made for group {mesh.group!r}, got group {group.name!r}")
    canonical = V if not group.is_deformed else V @ np.linalg.inv(group.linear).T
    residual = tutte_system(mesh, group.base).boundary_residual(canonical)
    P = outline(mesh, V)
    poly = Polygon(P)
    simple = bool(poly.is_valid and abs(poly.area - areas.sum()) < 1e-9 * max(1.0, poly.area))
    c = V.mean(axis=0)
    half = 0.5 * float(np.max(np.abs(group.lattice).sum(axis=0)))
    window = box(c[0] - half, c[1] - half, c[0] + half, c[1] + half)
    if maps is None:
        reach = np.sqrt(2) * half + 2 * float(np.max(np.linalg.norm(P - c, axis=1)))
        shortest = float(np.min(np.linalg.norm(group.lattice, axis=1)))
        maps = tile_copies(group, V, rings=int(np.ceil(reach / shortest)) + 1)
    maps = np.asarray(maps)
    copies = [P @ g[:, :2].T + g[:, 2] for g in maps]
    lo, hi = np.array(window.bounds[:2]), np.array(window.bounds[2:])
    copies = [q for q in copies if np.all(q.max(axis=0) >= lo) and np.all(q.min(axis=0) <= hi)]
    try:
        overlap, gap = tiling_overlap_gap(copies, window)
    except shapely.errors.GEOSException:  # only for outlines that are far from valid
        overlap = gap = float("inf")
    return TileReport(flipped, residual, max(overlap, 0.0), max(gap, 0.0), simple,
                      len(copies), tol)
