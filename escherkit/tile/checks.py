"""Validity of a tile: folds, boundary conditions, and overlap and gap of its tiling."""

from __future__ import annotations

import warnings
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
from .mesh import TileMesh
from .tutte import tutte_system


def tile_copies(group: GroupSpec | str, V=None, rings: int = 1):
    """Affine maps of the copies of the tile around it.

    Parameters
    ----------
    group : GroupSpec or str
    V : (n,2) array or tensor, optional
        The tile; its centroid picks, for each copy in a lattice cell, the representative
        nearest to the tile.  Left out: the basic tile's reference point.
    rings : int or (int, int)
        Rings of lattice cells around the tile's cell (0: one cell); a pair ``(ri, rj)``
        takes ``ri`` cells each way along the first lattice vector and ``rj`` along the
        second (a window over an elongated lattice needs few along its long vector).

    Returns
    -------
    (K, 2, 3) float64 ndarray (or tensor on ``V``'s device if ``V`` is a tensor)
        ``[A | t]`` per copy, the tile itself first, then ring by ring; copy k is
        ``V @ A_k.T + t_k``.  ``K = copies_per_cell * (2 * rings + 1)^2`` (``(2 ri + 1)
        (2 rj + 1)`` cells for a pair).
    """
    group = get_group(group)
    pair = rings if isinstance(rings, (tuple, list)) and len(rings) == 2 else (rings, rings)
    if not all(isinstance(r, (int, np.integer)) and not isinstance(r, bool) and r >= 0
               for r in pair):
        raise ValueError(f"rings: expected a non-negative int or a pair of them, got "
                         f"{rings!r}")
    ri, rj = (int(r) for r in pair)
    c = group.reference_point if V is None else as_numpy(V).mean(axis=0)
    L = group.lattice
    cells = [group._reduce(g, L, c) for g in group.cell_isometries]
    ij = np.array([(i, j) for i in range(-ri, ri + 1) for j in range(-rj, rj + 1)])
    # ring by ring (then by taxicab distance), however many rings
    ij = ij[np.lexsort((np.abs(ij).sum(axis=1), np.abs(ij).max(axis=1)))]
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


def tile_outline(mesh: TileMesh, V) -> np.ndarray:
    """(b,2) boundary polygon of the tile at positions V, counter-clockwise."""
    return as_numpy(V)[mesh.boundary_loop]


def outline(mesh: TileMesh, V) -> np.ndarray:
    """Deprecated name of :func:`tile_outline` (it hid the module
    :mod:`escherkit.fit.outline`); warns, and goes in the next release."""
    warnings.warn("escherkit.tile.checks.outline is deprecated; use tile_outline",
                  DeprecationWarning, stacklevel=2)
    return tile_outline(mesh, V)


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
    rect = shapely.equals_exact(W, box(x0, y0, x1, y1), tolerance=0.0) or W.equals(
        box(x0, y0, x1, y1))
    clipped = None
    if rect:  # a rectangle: clip, then snap the cut points to the grid
        try:
            clipped = shapely.set_precision(shapely.clip_by_rect(polys, x0, y0, x1, y1), grid)
        except shapely.errors.GEOSException:
            # clip_by_rect can build a degenerate ring from a valid polygon (issue 18: a
            # saturated tile under a lattice map); the snap-rounding overlay cannot
            clipped = None
    if clipped is None:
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
    return float(_angle_defects(mesh, group, V)[0].max())


def _angle_defects(mesh: TileMesh, group: GroupSpec | str, V):
    """Per orbifold point: (its angle defect, the sum over its angles of
    ``1/|u| + 1/|w|``, ``u`` and ``w`` the angle's two edges, and its required angle).

    Moving each vertex by at most ``eps`` turns an angle by at most
    ``2 eps (1/|u| + 1/|w|)``: the second array times ``2 eps`` bounds how far round-off
    of size ``eps`` in the positions can move the point's total."""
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
    F = mesh.faces
    angles = triangle_angles(V, F, signed=True)
    lengths = np.stack([np.linalg.norm(V[F[:, (k + 1) % 3]] - V[F[:, k]], axis=1)
                        for k in range(3)], axis=1)       # edge k -> k+1
    with np.errstate(divide="ignore"):
        inv = 1.0 / lengths
    sens = inv + np.roll(inv, 1, axis=1)                  # corner k: edges k and k-1
    n = mesh.n_vertices
    ang = np.bincount(F.ravel(), weights=angles.ravel(), minlength=n)
    sen = np.bincount(F.ravel(), weights=sens.ravel(), minlength=n)
    return (np.abs(np.add.reduceat(ang[ids], starts) - target),
            np.add.reduceat(sen[ids], starts), target)


#: Safety factor of the angle tolerance over the round-off bound (:func:`angle_tolerance`).
ANGLE_SAFETY = 100.0
#: Smallest angle tolerance (radians), the fixed one of earlier versions.
ANGLE_TOL_MIN = 1e-6


def angle_tolerance(sensitivity: np.ndarray, target: np.ndarray, eps: float) -> np.ndarray:
    """How far each orbifold point's total angle may be off in a valid float64 tile.

    ``2 eps * sensitivity`` bounds the change of the total when every position moves by
    ``eps`` (see :func:`_angle_defects`); times :data:`ANGLE_SAFETY`, at least
    :data:`ANGLE_TOL_MIN`, and at most a hundredth of the required angle: with every
    triangle positive and the boundary conditions met, a total is an integer multiple of
    its required angle, so a defect below half that angle already means "once around"; a
    point where round-off could blur this is not judged valid.
    """
    tol = np.maximum(ANGLE_TOL_MIN, 2.0 * ANGLE_SAFETY * eps * sensitivity)
    return np.minimum(tol, 0.01 * target)


_ANGLE_TARGETS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


@dataclass(frozen=True)
class TileReport:
    r"""Result of :func:`check_tile`.

    Attributes
    ----------
    flipped : int
        Triangles with non-positive signed area.
    boundary_residual : float
        Largest violation of the group's boundary conditions (paper, Eq. 1), after the
        tile is moved back along the gauge (a translation that commutes with the group,
        o, xx, \*\*, ...: it keeps every boundary condition, so it is no violation).
    overlap, gap : float
        Of the tiling, measured exactly on a window covered by the copies, relative to
        the window's area (NaN when no measure could be made, :attr:`note` says why).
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
    angle_ratio : float
        Largest angle defect over its point's tolerance (:func:`angle_tolerance`: what
        float64 can hold there, given the tile's smallest edges and its residual); valid
        needs below 1.
    window : float
        Side of the measured window over the side of the full one (a box the size of a
        lattice cell): below 1 when the copies over the full window would have been more
        than :data:`MAX_CHECK_COPIES` (``copies_capped``).
    note : str
        What was not measured as usual, and why (empty when everything was).

    ``ok`` is decided by the combinatorics, not by polygon unions: positive triangles
    above the float64 bound, boundary conditions, total angle right at every orbifold
    point (a local homeomorphism of the orbifold), area ratio 1 (degree one, hence a
    homeomorphism: the copies tile the plane).  No copies are needed for that.  Overlap
    and gap of the copies (pairwise intersections and area sums,
    :func:`tiling_overlap_gap`) must vanish too when they are measured: they catch copies
    placed wrongly (``maps``).  A tile whose copies over a cell are too many is measured
    on a smaller window (``copies_capped``); one whose copies the polygon library cannot
    intersect is judged by the combinatorics alone (NaN overlap and gap, and a note) when
    the copies are the group's own.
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
    angle_ratio: float = 0.0
    window: float = 1.0
    note: str = ""
    own_copies: bool = True

    @property
    def copies_capped(self) -> bool:
        """The overlap and gap were measured on a window smaller than a lattice cell."""
        return self.window < 1.0

    @property
    def measured(self) -> bool:
        """Overlap and gap were measured (not NaN)."""
        return not (np.isnan(self.overlap) or np.isnan(self.gap))

    @property
    def ok(self) -> bool:
        combinatorial = (
            self.flipped == 0 and self.min_area_ratio >= MIN_AREA_RATIO and self.simple
            and self.extent_ratio <= MAX_EXTENT_RATIO
            and self.boundary_residual < self.tol and self.angle_ratio < 1.0
            and abs(self.area_ratio - 1.0) < 1e-6)
        if not self.measured:
            return combinatorial and self.own_copies
        return combinatorial and self.overlap < self.tol and self.gap < self.tol

    def __str__(self) -> str:
        verdict = "valid" if self.ok else "INVALID"
        return (f"{verdict} tile: {self.flipped} folded triangles, smallest triangle "
                f"{self.min_area_ratio:.2e} of the mean (needs {MIN_AREA_RATIO:.0e}), "
                f"boundary residual {self.boundary_residual:.2e}, angle defect "
                f"{self.angle_defect:.2e} ({self.angle_ratio:.2g} of its float64 "
                f"tolerance), area ratio {self.area_ratio:.9g}, overlap "
                f"{self.overlap:.2e}, gap {self.gap:.2e} ({self.n_copies} copies)"
                + ("" if self.extent_ratio <= MAX_EXTENT_RATIO else
                   f", stretched {self.extent_ratio:.3g} times its size (at most "
                   f"{MAX_EXTENT_RATIO:g})")
                + (f"; {self.note}" if self.note else ""))


MAX_CHECK_COPIES = 4000
"""Most copies :func:`check_tile` measures the overlap and gap over.  A tile whose copies
over a window the size of a lattice cell are more (a tile stretched hundreds of times its
cell) is measured on a smaller window, centred on it (``report.copies_capped``)."""

MAX_CHECK_PAIRS = 50_000
"""Most pairs of copies whose bounding boxes meet that :func:`check_tile` intersects (the
time of a measure grows with them: about 10 microseconds a pair); more, and the window is
made smaller."""


def _reduced_basis(L: np.ndarray) -> np.ndarray:
    """(2, 2) a Lagrange-Gauss reduced basis (rows) of the lattice spanned by the rows of
    ``L``: its two vectors are the shortest, so a box holds about as many lattice points
    as its area allows, also for a sheared lattice."""
    a, b = np.array(L[0], dtype=np.float64), np.array(L[1], dtype=np.float64)
    if a @ a > b @ b:
        a, b = b, a
    for _ in range(200):
        mu = np.round((a @ b) / (a @ a))
        b = b - mu * a
        if b @ b >= a @ a:
            break
        a, b = b, a
    return np.stack([a, b])


def _segments_meet_box(p0, p1, lo, hi, pad) -> np.ndarray:
    """(m,) whether segments ``p0 -> p1`` (m, 2) meet the boxes ``[lo, hi]`` (m, 2),
    grown by ``pad`` (Liang-Barsky clipping, vectorised)."""
    d = p1 - p0
    t0 = np.zeros(len(p0))
    t1 = np.ones(len(p0))
    ok = np.ones(len(p0), dtype=bool)
    for k in range(2):
        a, b = lo[:, k] - pad - p0[:, k], hi[:, k] + pad - p0[:, k]
        dk = d[:, k]
        flat = np.abs(dk) < 1e-300
        ok &= ~flat | ((a <= 0) & (b >= 0))
        with np.errstate(divide="ignore", invalid="ignore"):
            ta, tb = a / dk, b / dk
        t0 = np.where(flat, t0, np.maximum(t0, np.minimum(ta, tb)))
        t1 = np.where(flat, t1, np.minimum(t1, np.maximum(ta, tb)))
    return ok & (t0 <= t1)


def _shifts_over(cells: np.ndarray, L: np.ndarray, P: np.ndarray, lo: np.ndarray,
                 hi: np.ndarray, limit: int | None = None):
    """(K,2,3) every copy ``cells[k]`` shifted by a vector of the lattice ``L`` (rows) whose
    outline (``P`` mapped) meets the box ``[lo, hi]``, the copies of ``cells[0]`` first,
    each by shift length; ``None`` as soon as they are known to be more than ``limit``.

    Exact and only as many as needed, also for a long thin tile: each edge of each copy,
    cut into pieces no longer than the box, gives the shifts that bring it over the box (a
    few points of a reduced lattice basis each).  A copy whose outline misses the box but
    which holds the whole box would need more area than a tile of area ratio 1 has (the
    box is at least a cell), so every copy a valid tile has over the box is found.
    """
    Lr = _reduced_basis(L)
    Li = np.linalg.inv(Lr)
    side = float(np.max(hi - lo))
    pad = 1e-9 * max(side, float(np.ptp(P, axis=0).max()))
    out, total = [], 0
    for g in cells:
        Q = P @ g[:, :2].T + g[:, 2]
        a, b = Q, np.roll(Q, -1, axis=0)
        pieces = np.maximum(1, np.ceil(np.linalg.norm(b - a, axis=1) / side)).astype(np.int64)
        e = np.repeat(np.arange(len(a)), pieces)
        k = (np.arange(len(e)) - np.repeat(np.cumsum(pieces) - pieces, pieces))[:, None]
        p0 = a[e] + (k / pieces[e][:, None]) * (b[e] - a[e])
        p1 = a[e] + ((k + 1) / pieces[e][:, None]) * (b[e] - a[e])
        smin = lo - np.maximum(p0, p1) - pad   # shifts that bring the piece's box over
        smax = hi - np.minimum(p0, p1) + pad
        corners = np.stack([smin, np.stack([smin[:, 0], smax[:, 1]], 1),
                            np.stack([smax[:, 0], smin[:, 1]], 1), smax], axis=1) @ Li
        i0 = np.floor(corners[..., 0].min(axis=1)).astype(np.int64)
        j0 = np.floor(corners[..., 1].min(axis=1)).astype(np.int64)
        ni = np.ceil(corners[..., 0].max(axis=1)).astype(np.int64) - i0 + 1
        nj = np.ceil(corners[..., 1].max(axis=1)).astype(np.int64) - j0 + 1
        cnt = ni * nj
        if limit is not None and int(cnt.sum()) > 100 * limit + 10**6:
            return None  # (the candidates alone would not fit)
        piece = np.repeat(np.arange(len(p0)), cnt)
        r = np.arange(len(piece)) - np.repeat(np.cumsum(cnt) - cnt, cnt)
        ij = np.stack([i0[piece] + r // nj[piece], j0[piece] + r % nj[piece]], axis=1)
        shifts = ij @ Lr
        hit = _segments_meet_box(p0[piece] + shifts, p1[piece] + shifts,
                                 np.broadcast_to(lo, shifts.shape),
                                 np.broadcast_to(hi, shifts.shape), pad)
        ij = ij[hit]
        if len(ij):  # unique rows, through one int64 key per row (faster than axis=0)
            base = ij.min(axis=0)
            span = int(ij[:, 1].max() - base[1]) + 1
            key = np.unique((ij[:, 0] - base[0]) * span + (ij[:, 1] - base[1]))
            ij = np.stack([key // span + base[0], key % span + base[1]], axis=1)
        total += len(ij)
        if limit is not None and total > limit:
            return None
        shifts = ij @ Lr
        shifts = shifts[np.argsort(np.linalg.norm(shifts, axis=1), kind="stable")]
        h = np.repeat(g[None], len(shifts), axis=0)
        h[:, :, 2] += shifts
        out.append(h)
    return np.concatenate(out) if out else np.zeros((0, 2, 3))


def _copies_over(group: GroupSpec, V, P: np.ndarray, lo: np.ndarray,
                 hi: np.ndarray) -> np.ndarray:
    """(K,2,3) every copy of the tile (outline ``P``) whose outline meets the box
    ``[lo, hi]`` (see :func:`_shifts_over`), the tile itself first when it does."""
    return _shifts_over(tile_copies(group, V, rings=0), group.lattice, P,
                        np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64))


def _box_pairs(lo: np.ndarray, hi: np.ndarray) -> int:
    """Pairs ``i < j`` of boxes ``[lo_i, hi_i]`` (n, 2) that meet."""
    n = len(lo)
    if n < 2:
        return 0
    # up to 256 boxes against all: exact for a few copies, an estimate for many
    sample = np.unique(np.linspace(0, n - 1, min(n, 256)).astype(np.int64))
    meet = np.all((lo[sample, None] <= hi[None]) & (lo[None] <= hi[sample, None]), axis=2)
    return int((meet.sum() - len(sample)) * n / len(sample) / 2)


def _whitening(P: np.ndarray) -> np.ndarray:
    """(2, 2) a linear map of determinant 1 taking the outline ``P`` (centred) to equal
    second moments in every direction: a stretched tile becomes a round one, so that its
    copies' bounding boxes hold little but the copy (overlap and gap are ratios of areas,
    the same for the image of the tiling under any linear map)."""
    C = np.cov(P.T)
    w, U = np.linalg.eigh(C)
    if not np.all(np.isfinite(w)) or w.min() <= 0:
        return np.eye(2)
    B = U @ np.diag(w ** -0.5) @ U.T
    return B / np.sqrt(np.linalg.det(B))


def _check_maps(maps) -> np.ndarray:
    try:
        maps = np.asarray(maps, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"maps: expected a (K, 2, 3) array of affine maps, got "
                         f"{type(maps).__name__}") from None
    if maps.ndim != 3 or maps.shape[1:] != (2, 3) or len(maps) == 0:
        raise ValueError(f"maps: expected a (K, 2, 3) array of affine maps with K >= 1, got "
                         f"shape {maps.shape}")
    if not np.all(np.isfinite(maps)):
        raise ValueError("maps: expected finite values, got NaN or inf entries")
    return maps


def check_tile(mesh: TileMesh, group: GroupSpec | str, V, maps=None,
               tol: float = 1e-9) -> TileReport:
    """Check that positions V (n,2) of ``mesh`` make a valid tile of ``group``.

    ``group`` may be deformed (:meth:`GroupSpec.deformed`, e.g. ``ek.load_run(d).group``)
    with ``mesh`` made for its canonical base: the boundary conditions are then checked
    on ``V @ inv(A).T`` against the base group's system (the embedding is
    affine-covariant) and the overlap and gap on the deformed group's copies of ``V``.

    Valid is decided combinatorially (see :class:`TileReport`): every triangle positive
    and above :data:`MIN_AREA_RATIO` of the mean, the tile no more than
    :data:`MAX_EXTENT_RATIO` times its size, the boundary conditions (up to the gauge
    translation of the groups that have one), the total angle at every orbifold point
    (within what float64 can hold there, :func:`angle_tolerance`), the area (degree
    one).  No copies are needed for that.  The overlap and gap of the copies are measured
    too, from snap-rounded pairwise intersections (:func:`tiling_overlap_gap`), on the
    image of the tiling under a linear map that makes the tile round (areas keep their
    ratios) and over at most :data:`MAX_CHECK_COPIES` copies and
    :data:`MAX_CHECK_PAIRS` pairs (a smaller window when a cell needs more:
    ``report.copies_capped``, and a note).  It never raises for a tile of the right
    shape: a tile it cannot measure is reported so.

    ``maps`` (K,2,3), K >= 1, replaces the copies of :func:`tile_copies` (for experiments,
    e.g. a copy moved on purpose); by default the copies are those whose outline meets
    the window, a box of the area of a lattice cell or more, around the tile.
    """

    group = get_group(group)
    V = as_numpy(V)
    if V.shape[0] != mesh.n_vertices:
        raise ValueError(f"V: expected {mesh.n_vertices} rows for this mesh, got {V.shape[0]}")
    if mesh.group != group.base.name:
        raise ValueError(f"mesh was made for group {mesh.group!r}, got group {group.name!r}")
    own = maps is None
    if not own:
        maps = _check_maps(maps)
    areas = signed_areas(V, mesh.faces)
    flipped = int(np.sum(areas <= 0))
    canonical = V if not group.is_deformed else V @ np.linalg.inv(group.linear).T
    system = tutte_system(mesh, group.base)
    residual = system.boundary_residual(_gauge_fixed(system, canonical))
    c = V.mean(axis=0)
    P = tile_outline(mesh, V) - c          # everything below is measured about the centroid
    simple = _is_simple(P, float(areas.sum()))
    size = float(np.ptp(canonical, axis=0).max())
    defects, sensitivity, target = _angle_defects(mesh, group, V)
    # the positions' round-off: the solve leaves about the boundary residual (measured:
    # its harmonic rows are off by no more), and never less than 1e-13 of the tile
    eps = max(residual, 1e-13 * size)
    ratio = defects / angle_tolerance(sensitivity, target, eps)
    fields = dict(tol=tol, min_area_ratio=float(areas.min() / (group.area / len(areas))),
                  angle_defect=float(defects.max()), area_ratio=float(areas.sum() / group.area),
                  extent_ratio=extent_ratio(group, V), angle_ratio=float(ratio.max()),
                  own_copies=own)
    if own and fields["extent_ratio"] > MAX_EXTENT_RATIO:
        return TileReport(flipped, residual, float("inf"), float("inf"), simple, 0, **fields,
                          note="beyond the extent bound: no copies gathered")
    try:
        overlap, gap, n, scale, note = _measure(mesh, group, V, P, c, maps)
    except (shapely.errors.GEOSException, ValueError, FloatingPointError,
            np.linalg.LinAlgError) as err:
        # the measure is a cross-check: a tile it cannot make is judged without it
        overlap = gap = float("nan")
        n, scale = 0, 1.0
        note = (f"overlap and gap not measured ({type(err).__name__}: "
                f"{str(err)[:120]})")
    return TileReport(flipped, residual, overlap, gap, simple, n, **fields, window=scale,
                      note=note)


def _measure(mesh: TileMesh, group: GroupSpec, V, P, c, maps):
    """``(overlap, gap, n_copies, window, note)`` of the tiling's copies (``maps``, or the
    group's own when None) over a window around the tile (see :func:`check_tile`)."""
    own = maps is None
    # the tiling's image under B (about the centroid): copies h -> B h B^-1
    B = _whitening(P)
    Bi = np.linalg.inv(B)

    def conj(h):
        M = B @ h[:, :, :2] @ Bi
        t = (B @ (h[:, :, :2] @ c + h[:, :, 2] - c)[..., None])[..., 0]
        return np.concatenate([M, t[..., None]], axis=2)

    Pb = P @ B.T
    Lb = _reduced_basis(group.lattice @ B.T)
    cells = conj(tile_copies(group, V, rings=0)) if own else None
    given = conj(maps) if not own else None
    half = 0.5 * float(np.max(np.abs(Lb).sum(axis=0)))
    # the window's centre: the incentre of the tile's fattest triangle (a point inside
    # the tile, where its copies are fewest around it when the window must shrink)
    T = (V - c)[mesh.faces] @ B.T
    edge = np.linalg.norm(T[:, [1, 2, 0]] - T[:, [2, 0, 1]], axis=2)   # opposite each corner
    u, w = T[:, 1] - T[:, 0], T[:, 2] - T[:, 0]
    inradius = np.zeros(len(T))
    per = edge.sum(axis=1)
    fine = per > 0
    inradius[fine] = np.abs(u[fine, 0] * w[fine, 1] - u[fine, 1] * w[fine, 0]) / per[fine]
    k = int(np.argmax(inradius))
    centre = (edge[k] @ T[k]) / per[k] if per[k] > 0 else np.zeros(2)
    scale, copies = 1.0, np.zeros((0,) + Pb.shape)
    for halvings in range(60):
        last = halvings == 59
        lo, hi = centre - scale * half, centre + scale * half
        chosen = (_shifts_over(cells, Lb, Pb, lo, hi, None if last else MAX_CHECK_COPIES)
                  if own else given)
        if own and chosen is not None and not (len(chosen) and np.array_equal(
                chosen[0], cells[0])):
            # the window's centre lies in the tile: the tile meets it, also when its
            # outline does not (a window smaller than the tile)
            chosen = np.concatenate([cells[:1], chosen])
        if chosen is not None:
            Q = np.matmul(Pb[None], chosen[:, :, :2].transpose(0, 2, 1)) + chosen[:, None, :, 2]
            qlo, qhi = Q.min(axis=1), Q.max(axis=1)
            keep = (qhi >= lo).all(axis=1) & (qlo <= hi).all(axis=1)
            copies, qlo, qhi = Q[keep], np.maximum(qlo[keep], lo), np.minimum(qhi[keep], hi)
            if last or (len(copies) <= MAX_CHECK_COPIES
                        and _box_pairs(qlo, qhi) <= MAX_CHECK_PAIRS):
                break
        # too many copies over this window: measure a smaller one (pairs fall about as
        # the square of its side)
        scale *= 0.5 if chosen is None else float(np.clip(0.9 * np.sqrt(
            MAX_CHECK_PAIRS / max(_box_pairs(qlo, qhi), 1)), 0.2, 0.7))
    copies = copies[:MAX_CHECK_COPIES]
    note = "" if scale == 1.0 else (
        f"overlap and gap measured on a window {scale:.2g} of a cell's side (at most "
        f"{MAX_CHECK_COPIES} copies and {MAX_CHECK_PAIRS} pairs)")
    overlap, gap = tiling_overlap_gap(list(copies), (lo[0], lo[1], hi[0], hi[1]))
    overlap, gap = max(overlap, 0.0), max(gap, 0.0)
    return overlap, gap, len(copies), scale, note


def _gauge_fixed(system, V: np.ndarray) -> np.ndarray:
    """``V`` moved along the gauge directions (translations that commute with the group)
    so that the pinned vertex is where the system pins it: such a translation keeps every
    boundary condition, the pin is only the solve's choice among them."""
    roles = system.roles
    G = np.asarray(roles.gauge, dtype=np.float64).reshape(-1, 2)
    if not len(G) or not roles.regular:
        return V
    r = int(roles.regular[0].members[0])
    shift = G.T @ (G @ (system.mesh.vertices[r] - V[r]))
    return V + shift


def _is_simple(P: np.ndarray, mesh_area: float) -> bool:
    """The outline ``P`` (centred) is a simple polygon whose area is the mesh's: equal up
    to the round-off of the shoelace sums (a tile stretched far from round has large
    terms that cancel)."""
    poly = Polygon(P)
    if not poly.is_valid:
        return False
    x, y = P[:, 0], P[:, 1]
    terms = float(np.abs(x * np.roll(y, -1)).sum() + np.abs(np.roll(x, -1) * y).sum())
    slack = 1e-9 * max(1.0, abs(poly.area)) + 64 * np.finfo(np.float64).eps * terms
    return bool(abs(poly.area - mesh_area) < slack)
