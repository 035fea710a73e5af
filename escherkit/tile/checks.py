"""Validity of a tile: folds, boundary conditions, and overlap and gap of its tiling."""

from __future__ import annotations

import weakref
from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry import Polygon, box

from ..groups import GroupSpec, get_group
from ..groups.orbifold import corner_classes
from .bounds import (  # min_area_ratio, representable_margin: their old home was here
    MAX_EXTENT_RATIO,
    MIN_AREA_RATIO,
    as_numpy,
    extent_ratio,
    min_area_ratio,  # noqa: F401
    representable_margin,  # noqa: F401
    signed_areas,
    triangle_angles,
)
from .embedding import tutte_system
from .mesh import TileMesh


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
    c = group.reference_point if V is None else as_numpy(V).mean(axis=0)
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
    return as_numpy(V)[mesh.boundary_loop]


def tiling_overlap_gap(polygons, window) -> tuple[float, float]:
    """Overlap and gap of ``polygons`` (list of (b,2) arrays) inside ``window``.

    Returns ``(overlap, gap)`` relative to the window's area.  Overlap is the sum of the
    areas of the pairwise intersections (clipped to the window); gap is the window's area
    minus the area covered, ``sum of clipped areas - overlap`` (exact where no point is
    covered three times or more; never below the true gap).  Only pairwise intersections
    and sums are used, in GEOS's snap-rounding overlay on a grid of 1e-12 of the window
    (fully robust; the snapping changes areas by about 1e-12 of the window): in floating
    overlay, copies whose common edges differ in the last bit can come back with a wrong
    area (issue 9: a union 6% short, an intersection of two neighbours of 95% of a tile).
    """
    W = window if hasattr(window, "area") else box(*window)
    x0, y0, x1, y1 = W.bounds
    grid = 1e-12 * max(x1 - x0, y1 - y0)
    if len({np.shape(p) for p in polygons}) == 1:
        polys = shapely.polygons(np.asarray(polygons, dtype=np.float64))
    else:
        polys = np.array([Polygon(p) for p in polygons], dtype=object)
    polys = shapely.set_precision(polys, grid)
    if shapely.equals_exact(W, box(x0, y0, x1, y1), tolerance=0.0) or W.equals(
            box(x0, y0, x1, y1)):  # a rectangle: clip, then snap the cut points to the grid
        clipped = shapely.set_precision(shapely.clip_by_rect(polys, x0, y0, x1, y1), grid)
    else:
        clipped = shapely.intersection(polys, shapely.set_precision(W, grid), grid_size=grid)
    clipped = clipped[~shapely.is_empty(clipped)]
    total = float(shapely.area(clipped).sum())
    overlap = 0.0
    if len(clipped) > 1:
        i, j = shapely.STRtree(clipped).query(clipped, predicate="intersects")
        i, j = i[i < j], j[i < j]
        # copies that share an edge touch but have disjoint interiors (an exact predicate
        # on the snapped coordinates); only the others can add area
        hit = shapely.relate_pattern(clipped[i], clipped[j], "T********")
        if hit.any():
            overlap = float(shapely.area(shapely.intersection(
                clipped[i[hit]], clipped[j[hit]], grid_size=grid)).sum())
    return overlap / W.area, max(W.area - (total - overlap), 0.0) / W.area


def angle_defect(mesh: TileMesh, group: GroupSpec | str, V) -> float:
    """Largest deviation of an orbifold point's total angle from the one it must have.

    The angles of the triangles around each point of the orbifold are summed over all of
    its copies in the tile: an interior vertex, a vertex of a paired side with its twin,
    a mirror vertex (pi), a class of corners (the rest total: 2 pi / n at a cone point,
    pi / n at a mirror corner).  With every triangle positive, each total is a positive
    integer multiple of the required one (the fan closes): a defect of 0 means the map
    wraps once around every vertex, i.e. it is a local homeomorphism of the orbifold.
    """
    group = get_group(group)
    V = as_numpy(V)
    per_mesh = _ANGLE_TARGETS.setdefault(mesh, {})
    if group.name not in per_mesh:
        roles = tutte_system(mesh, group).roles
        classes = corner_classes(group)
        members = [np.array([int(mesh.corners[c]) for c in cc.members]) for cc in classes]
        # each orbifold point: its vertex ids (1 or 2, or a class of corners), its angle
        points = ([np.array([i]) for i in roles.interior]
                  + [np.array([a, b]) for a, b in zip(roles.pair_a, roles.pair_b)]
                  + [np.array([i]) for i in roles.mirror] + members)
        target = np.concatenate([np.full(len(roles.interior) + len(roles.pair_a), 2 * np.pi),
                                 np.full(len(roles.mirror), np.pi), [cc.angle for cc in classes]])
        sizes = np.array([len(p) for p in points])
        per_mesh[group.name] = (np.concatenate(points), np.cumsum(sizes) - sizes, target)
    ids, starts, target = per_mesh[group.name]
    angles = triangle_angles(V, mesh.faces, signed=True)
    ang = np.bincount(mesh.faces.ravel(), weights=angles.ravel(), minlength=mesh.n_vertices)
    return float(np.abs(np.add.reduceat(ang[ids], starts) - target).max())


_ANGLE_TARGETS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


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
    min_area_ratio : float
        Smallest triangle area over the mean one; valid needs :data:`MIN_AREA_RATIO`.
    angle_defect : float
        Largest deviation of an orbifold point's total angle (:func:`angle_defect`).
    area_ratio : float
        Sum of the triangle areas over the group's tile area: 1 for a tile, k when the
        mesh covers the orbifold k times.
    extent_ratio : float
        Bounding-box diagonal over sqrt(area) (:func:`extent_ratio`); valid needs at most
        :data:`MAX_EXTENT_RATIO`.  Beyond it the copies are not gathered (``n_copies``
        0, overlap and gap infinite).

    ``ok`` is decided by the combinatorics, not by polygon unions: positive triangles
    above the float64 bound, boundary conditions, total angle right at every orbifold
    point (a local homeomorphism of the orbifold), area ratio 1 (degree one, hence a
    homeomorphism: the copies tile the plane).  Overlap and gap of the given copies
    (pairwise intersections and area sums, :func:`tiling_overlap_gap`) must vanish too:
    they catch copies placed wrongly (``maps``).
    """

    flipped: int
    boundary_residual: float
    overlap: float
    gap: float
    simple: bool
    n_copies: int
    tol: float = 1e-9
    min_area_ratio: float = 1.0
    angle_defect: float = 0.0
    area_ratio: float = 1.0
    extent_ratio: float = 1.0

    @property
    def ok(self) -> bool:
        return (self.flipped == 0 and self.min_area_ratio >= MIN_AREA_RATIO and self.simple
                and self.extent_ratio <= MAX_EXTENT_RATIO
                and self.boundary_residual < self.tol and self.angle_defect < 1e-6
                and abs(self.area_ratio - 1.0) < 1e-6
                and self.overlap < self.tol and self.gap < self.tol)

    def __str__(self) -> str:
        verdict = "valid" if self.ok else "INVALID"
        return (f"{verdict} tile: {self.flipped} folded triangles, smallest triangle "
                f"{self.min_area_ratio:.2e} of the mean (needs {MIN_AREA_RATIO:.0e}), "
                f"boundary residual {self.boundary_residual:.2e}, angle defect "
                f"{self.angle_defect:.2e}, area ratio {self.area_ratio:.9g}, overlap "
                f"{self.overlap:.2e}, gap {self.gap:.2e} ({self.n_copies} copies)"
                + ("" if self.extent_ratio <= MAX_EXTENT_RATIO else
                   f", stretched {self.extent_ratio:.3g} times its size (at most "
                   f"{MAX_EXTENT_RATIO:g})"))


MAX_CHECK_COPIES = 200_000
"""Most copies :func:`check_tile` gathers to cover its window (a tile stretched a thousand
times its lattice cell needs thousands)."""


def _copies_over(group: GroupSpec, V, P: np.ndarray, lo: np.ndarray,
                 hi: np.ndarray) -> np.ndarray:
    """(K,2,3) every copy of the tile (outline ``P``) whose bounding box meets the box
    ``[lo, hi]``: for each copy in a lattice cell, the lattice shifts in the box of shifts
    that bring its bounding box over the window (exact, and only as many as needed, also
    for a long thin tile)."""
    L = group.lattice
    Li = np.linalg.inv(L)
    out = []
    for g in tile_copies(group, V, rings=0):
        Q = P @ g[:, :2].T + g[:, 2]
        smin, smax = lo - Q.max(axis=0), hi - Q.min(axis=0)   # shifts that overlap
        corners = np.array([[x, y] for x in (smin[0], smax[0]) for y in (smin[1], smax[1])])
        ij = corners @ Li                                    # shift = (i, j) @ L
        i0, j0 = np.floor(ij.min(axis=0)).astype(np.int64)
        i1, j1 = np.ceil(ij.max(axis=0)).astype(np.int64)
        count = (i1 - i0 + 1) * (j1 - j0 + 1)
        if count * len(group.cell_isometries) > MAX_CHECK_COPIES:
            raise ValueError(
                f"check_tile: the tile spans {np.ptp(P, axis=0).round(1).tolist()} against a "
                f"lattice cell of {np.abs(L).sum(axis=0).round(2).tolist()}: covering one "
                f"cell would take about {count * len(group.cell_isometries)} copies (at most "
                f"{MAX_CHECK_COPIES}); a tile this stretched cannot be checked or drawn")
        ii, jj = np.meshgrid(np.arange(i0, i1 + 1), np.arange(j0, j1 + 1), indexing="ij")
        shifts = np.stack([ii.ravel(), jj.ravel()], axis=1) @ L
        shifts = shifts[np.all((shifts >= smin - 1e-9) & (shifts <= smax + 1e-9), axis=1)]
        shifts = shifts[np.argsort(np.linalg.norm(shifts, axis=1), kind="stable")]
        h = np.repeat(g[None], len(shifts), axis=0)
        h[:, :, 2] += shifts
        out.append(h)
    # the identity comes first in tile_copies and its zero shift first: the tile itself
    return np.concatenate(out)


def check_tile(mesh: TileMesh, group: GroupSpec | str, V, maps=None,
               tol: float = 1e-9) -> TileReport:
    """Check that positions V (n,2) of ``mesh`` make a valid tile of ``group``.

    ``group`` may be deformed (:meth:`GroupSpec.deformed`, e.g. ``ek.load_run(d).group``)
    with ``mesh`` made for its canonical base: the boundary conditions are then checked
    on ``V @ inv(A).T`` against the base group's system (the embedding is
    affine-covariant) and the overlap and gap on the deformed group's copies of ``V``.

    Valid is decided combinatorially (see :class:`TileReport`): every triangle positive
    and above :data:`MIN_AREA_RATIO` of the mean, the tile no more than
    :data:`MAX_EXTENT_RATIO` times its size, the boundary conditions, the total angle
    at every orbifold point, the area (degree one).  The overlap and gap of the copies are
    measured too, from snap-rounded pairwise intersections (:func:`tiling_overlap_gap`).

    ``maps`` (K,2,3) replaces the copies of :func:`tile_copies` (for experiments, e.g. a
    copy moved on purpose); by default enough rings are used to cover the window, a
    box of the size of one lattice cell around the tile.
    """

    group = get_group(group)
    V = as_numpy(V)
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
    lo, hi = np.array(window.bounds[:2]), np.array(window.bounds[2:])
    extent = extent_ratio(group, V)
    if maps is None and extent > MAX_EXTENT_RATIO:
        return TileReport(flipped, residual, float("inf"), float("inf"), simple, 0, tol,
                          float(areas.min() / (group.area / len(areas))),
                          angle_defect(mesh, group, V), float(areas.sum() / group.area),
                          extent)
    if maps is None:
        maps = _copies_over(group, V, P, lo, hi)
    maps = np.asarray(maps, dtype=np.float64)
    # copies whose disc around the moved centroid misses the window cannot touch it
    radius = float(np.max(np.linalg.norm(P - c, axis=1)))
    centre = maps[:, :, :2] @ c + maps[:, :, 2]
    near = np.all((centre + radius >= lo) & (centre - radius <= hi), axis=1)
    near[0] = True
    maps = maps[near]
    Q = np.matmul(P[None], maps[:, :, :2].transpose(0, 2, 1)) + maps[:, None, :, 2]
    copies = list(Q[(Q.max(axis=1) >= lo).all(axis=1) & (Q.min(axis=1) <= hi).all(axis=1)])
    try:
        overlap, gap = tiling_overlap_gap(copies, window)
    except shapely.errors.GEOSException:  # only for outlines that are far from valid
        overlap = gap = float("inf")
    return TileReport(flipped, residual, max(overlap, 0.0), max(gap, 0.0), simple,
                      len(copies), tol, float(areas.min() / (group.area / len(areas))),
                      angle_defect(mesh, group, V), float(areas.sum() / group.area), extent)
