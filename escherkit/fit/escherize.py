"""Escherization by outline fitting: the tileable shape closest to a target outline.

For one group the search runs in two stages (issue 8, items 3-6; issue 20, item 3):

1. **A global start.**  The group's boundary conditions are linear in the boundary
   vertices: every tileable boundary is ``x = x0 + N z`` (the null space ``N`` of the
   constraint rows of the embedding's system).  For a placement of the tile's corners
   along the target outline (vertices between corners spread evenly by arc length), the
   boundary closest to the target mapped into the canonical frame by ``Q`` is a linear
   least-squares problem in ``z`` and ``Q`` jointly - ``Q`` an affine map for the groups
   whose lattice may take any shape (o, 2222), an axis stretch after a fixed rotation for
   the rectangular and rhombic ones, a similarity for the rigid lattices (Koizumi &
   Sugihara 2011).  Eliminating ``z`` leaves at most six unknowns, so thousands of corner
   placements cost milliseconds: uniform placements at many offsets (and rotations), the
   best refined by coordinate descent on the corners.  ``Q`` gives the lattice
   parameters (``Q^-1 = similarity * A``).
2. **Refinement in boundary space** (``FitConfig.method="boundary"``, an alternative;
   :mod:`escherkit.fit.boundary`).  ``z`` and the lattice parameters minimise the
   procrustes distance to the target directly, by L-BFGS, the outline kept simple (a
   step that makes it cross itself is refused, and a barrier keeps its parts apart): no
   linear system per step.  A start that crosses itself is first followed by a Tutte
   tile (below; ``fit_steps`` steps), whose outline is simple.  Any simple outline that
   meets the boundary conditions bounds a valid tile (paper, Theorem 1, on a mesh made
   for it): the closest outline is triangulated anew
   (:func:`~escherkit.tile.remesh.remesh_outline`) and its weights found by the inverse
   (:func:`~escherkit.tile.inverse.tile_parameters`), so the tile is a point of the
   always-valid space with the fitted outline exactly.  Where that fails (an outline too
   thin for the weight range; ``FitConfig.realize`` outlines tried), the closest is
   refined as a Tutte tile of the regular mesh instead.
3. **Refinement in the always-valid space** (``method="tutte"``, the default, and the
   fallback of the other).  Edge
   parameters theta (weights in a wide range) are fitted so that the embedding's
   boundary follows the start (a vertex-wise loss, well conditioned), then theta and the
   lattice parameters minimise the differentiable procrustes distance to the target
   (:func:`escherkit.fit.outline.procrustes_loss`), plus what the outline pays for
   threads and needle tips (``FitConfig.min_width``, ``min_angle``: no mesh of those is
   free of slivers): every iterate is a valid tile (paper, Theorem 1), and a step costs
   one sparse factorisation and one adjoint solve.  The mesh it moves is graded
   (:func:`fit_mesh`, ``FitConfig.mesh_faces``): the regular mesh's boundary loop, which
   is all the distance sees, around a coarse interior, so that a factorisation costs a
   third to an eighth of the regular mesh's.

Several starts are refined (the better half of them simple boundaries: the closest
placements often self-intersect) and the best by procrustes distance is kept; every
result is checked with :func:`escherkit.check_tile`.
:func:`escherize_groups` gives every group its global start and refines only the groups
whose starts come closest to the target (``FitConfig.refine_groups``).

Speed (issue 20): what depends only on the group and the mesh resolution (the mesh, its
Tutte system and fill-reducing ordering, the null space ``N``) is made once per process
(:func:`_setup`); the target is resampled once for all groups; the placements of a
round are solved together (:func:`_solve_starts`: the normal equations of the projected
design, at most six unknowns, batched, and one batched resampling and FFT for their
scores), and the corner descent solves every offset a coordinate's moves can reach in
one batch, then replays the moves in turn (:func:`_refine_corners`); the refinement
runs in numpy (Adam on theta, the face potential and the lattice; one sparse
factorisation and one adjoint solve per step, no autograd); and of the groups explored
only the ``FitConfig.finish`` runs closest after the exploration are refined to the
end.  Every step of the refinement keeps the tile inside float64's extent bound under
its lattice map (:meth:`_Run.solve`, as :func:`~escherkit.tile.embedding.safe_step` does
for the optimiser).  For the translation groups the fit moves the balanced Laplacian's
face potential as well as theta (the symmetric weights alone do not reach every tile).
The groups' global starts and the runs are jobs of a worker per core
(``FitConfig.workers``; :mod:`escherkit.fit.workers`): forked processes on Linux (half of a
step is numpy on small arrays, which holds the GIL: threads gain 1.1x on two cores,
processes 1.8x), threads elsewhere.  A run's state goes to a worker and comes back
(:func:`_run_state`, :func:`_restored`); every run is independent, so the result is the
same for any count and either kind, and the long jobs are handed out first
(:func:`_cost_rank`) so that the workers end together; each run's distances are measured
by the worker that made it (:func:`_measures`).  Of the explored groups only
those closer than the best valid tile so far are checked (:func:`~escherkit.check_tile`,
closest first).
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import math
import sys
import time
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
import shapely
from threadpoolctl import threadpool_limits

from ..groups import GroupSpec, get_group, group_names
from ..groups.lattice import lattice_kind, n_lattice_params
from ..tile.bounds import MAX_EXTENT_RATIO
from ..tile.checks import check_tile
from ..tile.mesh import TileMesh, _shape_corners, make_mesh
from ..tile.remesh import remesh_tile
from ..tile.tutte import (
    TutteMap,
    shared_circulation,
    tutte_system,
)
from . import setup_cache
from .boundary import _is_simple, lattice_gradient, lattice_map, refine_boundary
from .configs import check_bool, check_int, check_number, check_weight_range, config_dict
from .outline import (
    _complex,
    _shift_scores,
    _spectrum,
    _spectrum_scores,
    as_outline,
    best_phase,
    procrustes_align,
    procrustes_distance,
    procrustes_value_grad,
    resample_batch,
    resample_closed,
    target_samples,
    thinness_value_grad,
)
from .saving import is_picture, save_fit, tile_from_outline
from .workers import check_mode, core_count, worker_pool

__all__ = ["FitConfig", "FitResult", "boundary_space", "escherize_groups", "fit_group",
           "global_starts", "is_picture", "save_fit", "shape_groups"]


def shape_groups() -> list[str]:
    """Every group whose tile can change shape (all but the four mirror-only ones)."""
    return [g for g in group_names() if not get_group(g).is_rigid]


METHODS = ("boundary", "tutte")
"""The refinements of :class:`FitConfig` (``method``)."""


@dataclass
class FitConfig:
    """Settings of :func:`fit_group` (JSON-serialisable).

    ``weight_range``: Laplacian weights ``lo + (hi - lo) sigmoid(theta)``; wider than the
    paper's (0.05, 0.95) so that thin features (ears, tails) are reachable; every tile is
    still valid (positive weights).
    ``starts``: global starts refined per group, the better half of them simple boundaries
    when ``simple_starts`` (see :func:`global_starts`).
    ``refine_groups``: :func:`escherize_groups` explores only this many groups, those whose
    global starts are closest to the target (0: every group); ``finish``: of their runs
    only this many, the closest after the exploration, are refined to the end (0: the
    best of each group).  5 groups, not 6 (issue 20, item 3): on the 25 tuning outlines
    every distance stayed the same to 4 digits (4 groups did too, but on the held-out set
    they lost otter and worm), a sixth of the exploration saved.
    ``rotations``: angles of the stretch axes tried, over [0, pi).  ``start_phases``:
    sub-sample phases of the start scores (1: whole-sample shifts).
    ``potential``: for the translation groups (balanced Laplacian) the face potential is
    fitted with theta (rate ``lr_potential``), not only the symmetric weights.
    ``workers``: workers for the groups' global starts and the runs (0: one per core);
    ``parallel``: what they are, "auto" (forked processes on Linux, else threads),
    "processes" or "threads" (:mod:`escherkit.fit.workers`).  Any count and either kind
    give the same result.
    ``min_width``, ``min_angle``: the refinement's loss also pays for an outline that
    comes nearer to itself than ``min_width`` times the square root of the tile's area
    (a thread) or has a corner under ``min_angle`` degrees (a needle's tip;
    :func:`~escherkit.fit.outline.thinness_value_grad`): no mesh of such an outline is
    free of slivers.  0 turns either off; the distance reported is the procrustes
    distance alone.
    ``mesh_faces``: the fit's mesh keeps the regular mesh's boundary loop (its resolution
    from ``mesh_resolution`` or ``boundary_vertices``) and takes a graded interior of about
    this many triangles, or as few as the boundary allows (:func:`fit_mesh`; 0: the
    regular mesh, also wherever it is no larger).  Only the loop enters the distance, so
    the fine boundary is what the fit needs; a coarse interior makes each step's
    factorisation 3-8x cheaper.  Every positive weight still gives a valid tile, and the
    saved tile is triangulated anew either way.  The "boundary" method keeps the regular
    mesh.
    ``method``: how the starts are explored: "tutte" (the default, below) or "boundary" (in
    the space of tileable boundaries, kept simple, ``boundary_steps`` L-BFGS steps,
    :mod:`escherkit.fit.boundary`; a start that crosses itself is first followed by a Tutte
    tile, ``fit_steps`` steps; then up to ``realize`` of the closest outlines, over all the
    groups explored, are made tiles of their own, the outline triangulated anew and the
    weights found by the inverse, until one is valid; if none is, the closest is followed by
    a Tutte tile of the regular mesh and refined ``steps`` steps as such); "tutte": every
    step a Tutte tile of the regular mesh (``fit_steps``, ``explore_steps``, ``steps``,
    ``finish``).  On the 12 held-out outlines "boundary" is closer on 8 (worm 0.0197 against
    0.0484) but farther on 3 (otter 0.155 against 0.087) and its median is 0.0162 against
    0.0117, so it is not the default.
    """

    boundary_vertices: int = 64
    mesh_resolution: int | None = None
    mesh_faces: int = 150
    n_samples: int = 120
    offsets: int = 32
    rotations: int = 12
    refine_corners: int = 6
    match_vertices: int = 0
    simple_starts: bool = True
    refine_groups: int = 5
    finish: int = 4
    starts: int = 4
    fit_steps: int = 40
    steps: int = 150
    explore_steps: int = 30
    lr: float = 0.15
    lr_lattice: float = 0.02
    lr_potential: float = 0.02
    lr_end: float = 1.0
    start_phases: int = 1
    potential: bool = True
    weight_range: tuple = (0.005, 0.995)
    lattice: bool = True
    seed: int = 0
    workers: int = 0
    parallel: str = "auto"
    method: str = "tutte"
    boundary_steps: int = 60
    realize: int = 2
    min_width: float = 0.01
    min_angle: float = 10.0

    def __post_init__(self):
        for name in ("boundary_vertices", "n_samples", "offsets", "rotations", "starts",
                     "start_phases"):
            check_int(name, getattr(self, name), 1)
        if self.mesh_resolution is not None:
            check_int("mesh_resolution", self.mesh_resolution, 3,
                      what="None (from boundary_vertices) or an int >= 3")
        for name in ("mesh_faces", "fit_steps", "steps", "explore_steps", "refine_corners",
                     "match_vertices", "refine_groups", "finish", "workers",
                     "boundary_steps", "realize"):
            check_int(name, getattr(self, name), 0)
        for name in ("lr", "lr_lattice", "lr_potential"):
            check_number(name, getattr(self, name), 0.0, low_open=True)
        check_number("lr_end", self.lr_end, 0.0)
        check_number("min_width", self.min_width, 0.0)
        check_number("min_angle", self.min_angle, 0.0, 90.0)
        for name in ("simple_starts", "potential", "lattice"):
            check_bool(name, getattr(self, name))
        check_int("seed", self.seed, 0, 2**63 - 9, what="an int in [0, 2**63 - 8)")
        self.weight_range = check_weight_range(self.weight_range)
        check_mode(self.parallel)
        if self.method not in METHODS:
            raise ValueError(f"method: expected one of {', '.join(map(repr, METHODS))}, got "
                             f"{self.method!r}")

    def resolution_for(self, group: GroupSpec | str) -> int:
        """Mesh resolution: ``mesh_resolution``, or the one whose boundary loop has about
        ``boundary_vertices`` vertices (so that triangles, squares and hexagons cost
        alike)."""
        if self.mesh_resolution is not None:
            return self.mesh_resolution

        k = len(_shape_corners(get_group(group).corners))
        return max(3, round(self.boundary_vertices / k) + 1)

    def graded_faces(self) -> int:
        """``mesh_faces`` for the Tutte method; 0 (the regular mesh) for "boundary",
        whose outlines are made tiles of their own mesh or, failing that, followed by a
        Tutte tile of the regular one."""
        return self.mesh_faces if self.method == "tutte" else 0

    def thread_count(self) -> int:
        """Workers of :func:`escherize_groups`: ``workers``, or with 0 one per core of
        this process (the result is the same for any count)."""
        return self.workers or core_count()

    def to_dict(self) -> dict:
        return config_dict(self)


@dataclass
class FitResult:
    """The best tile of one group for a target.

    ``V`` (n,2) is in the group's canonical frame; the tile is ``V @ A.T`` for the lattice
    map ``A = lattice_matrix(group, lattice_params)``, a valid tile of
    ``get_group(group).deformed(A)``.  ``phi`` turns that tile to the target's orientation.
    ``potential`` (F,): the face potential of the balanced Laplacian (the translation
    groups; ``OrbifoldTutte(mesh, group).potential``), None for the other groups.
    ``clean``: the mesh is already a clean triangulation of this tile (the "boundary"
    method's outline made a tile of its own); False for the fit's regular or graded
    mesh, which :func:`~escherkit.fit.saving.save_fit` triangulates anew.
    """

    group: str
    mesh: TileMesh
    theta: np.ndarray
    lattice_params: np.ndarray
    V: np.ndarray
    phi: float
    distance: float
    start_distance: float
    valid: bool | None   # None: not checked (escherize_groups: farther than a valid one)
    seconds: float
    config: FitConfig
    history: list = field(default_factory=list)
    potential: np.ndarray | None = None
    clean: bool = False

    @property
    def A(self) -> np.ndarray:
        return lattice_map(lattice_kind(self.group), self.lattice_params)

    @property
    def tile(self) -> np.ndarray:
        """(n,2) the deformed tile, ``V @ A.T`` (as in mesh.obj)."""
        return self.V @ self.A.T

    @property
    def deformed_group(self):
        return get_group(self.group).deformed(self.A)


# ------------------------------------------------------------------------ global start
@dataclass
class BoundarySpace:
    """Tileable boundaries of a mesh: loop vertex positions ``x = x0 + N z`` (2b,),
    interleaved ``[x_0, y_0, x_1, ...]`` over ``mesh.boundary_loop``."""

    loop: np.ndarray
    x0: np.ndarray
    N: np.ndarray
    corner_pos: np.ndarray   # (c,) index of each polygon corner in the loop
    rest_param: np.ndarray   # (b,) arc-length fraction of each loop vertex at rest
    Px0: np.ndarray = None   # x0 with the free directions projected out (set once)

    def __post_init__(self):
        if self.Px0 is None:
            self.Px0 = self.project_out(self.x0)
        # loop vertex k lies on the side from corner seg[k] to corner seg[k] + 1, at the
        # fraction frac[k] of its rest arc length (for the corner placements, batched)
        b, cp, rp = len(self.loop), self.corner_pos, self.rest_param
        self.seg = np.zeros(b, dtype=np.int64)
        self.frac = np.zeros(b)
        for k in range(len(cp)):
            i0, i1 = cp[k], cp[(k + 1) % len(cp)]
            idx = np.arange(i0, i1 if i1 > i0 else b)
            r1 = rp[i1] if i1 > i0 else 1.0
            self.seg[idx] = k
            self.frac[idx] = (rp[idx] - rp[i0]) / (r1 - rp[i0])
        # the translations of the boundary that the constraints see (the others are free
        # directions: a least-squares start takes none of them, as lstsq's minimum norm)
        T = np.zeros((2 * b, 2))
        T[0::2, 0], T[1::2, 1] = 1.0, 1.0
        _, sv, vt = np.linalg.svd(self.project_out(T), full_matrices=False)
        self.trans = T @ vt[sv > 1e-9 * math.sqrt(b)].T          # (2b, r) r <= 2
        self.Ntrans = self.N.T @ self.trans                       # (d, r)

    def project_out(self, v: np.ndarray) -> np.ndarray:
        """Component of v (2b, ...) orthogonal to the free directions N."""
        return v - self.N @ (self.N.T @ v)


def boundary_space(mesh: TileMesh, group: GroupSpec | str) -> BoundarySpace:
    """The affine space of boundaries that satisfy ``group``'s boundary conditions."""
    group = get_group(group)
    s = tutte_system(mesh, group)
    A0 = sp.csc_matrix((s.const, s.rows, s.indptr), shape=(2 * s.n,) * 2).tocsr()
    C = A0[s.constraint_rows]
    loop = mesh.boundary_loop
    cols = np.stack([2 * loop, 2 * loop + 1], axis=1).ravel()
    outside = np.setdiff1d(np.arange(2 * s.n), cols)
    if C.nnz and abs(C[:, outside]).max() > 0:
        raise RuntimeError(f"group {group.name}: a boundary condition involves an interior "
                           "vertex")
    Cb = C[:, cols].toarray()
    d = s.rhs[s.constraint_rows]
    x0 = np.linalg.lstsq(Cb, d, rcond=None)[0]
    N = sla.null_space(Cb)
    rest = mesh.vertices[loop]
    seg = np.linalg.norm(np.roll(rest, -1, axis=0) - rest, axis=1)
    param = np.concatenate([[0.0], np.cumsum(seg)[:-1]]) / seg.sum()
    corner_pos = np.array([int(np.nonzero(loop == c)[0][0]) for c in mesh.corners])
    return BoundarySpace(loop, x0, N, corner_pos, param)


def fit_mesh(group: GroupSpec | str, resolution: int, faces: int = 0) -> TileMesh:
    """The mesh the outline fit moves: :func:`~escherkit.tile.mesh.make_mesh`'s at
    ``resolution``, or, with ``faces``, its boundary loop (the same vertices, at the same
    rest positions, so the same boundary space) around a graded interior of about
    ``faces`` triangles, or as few as the boundary allows: the rest tile triangulated anew
    (:func:`~escherkit.tile.remesh.remesh_tile`, no boundary edge split).  Where that mesh
    would be no smaller, or cannot be made, the regular one."""
    g = get_group(group).base
    mesh = make_mesh(g, resolution)
    if not faces or faces >= len(mesh.faces):
        return mesh
    try:
        new, _ = remesh_tile(mesh, mesh.vertices, g, faces=faces, floors=(0.99,))
    except ValueError:   # (a rest mesh that folds in float64: the regular one)
        return mesh
    if new.n_vertices >= mesh.n_vertices or len(new.boundary_loop) != len(mesh.boundary_loop):
        return mesh
    return new


@functools.cache
def _setup(group: str, resolution: int, faces: int = 0):
    """``(mesh, space)`` of a group at a mesh resolution (and the graded interior of
    about ``faces`` triangles, :func:`fit_mesh`): made once per process (the mesh keeps
    its Tutte system and fill-reducing ordering, the space its null space), read from the
    disk cache where an earlier process made them (:mod:`.setup_cache`)."""
    g = get_group(group)
    found = _from_cache(g, resolution, setup_cache.load(g.name, resolution, faces))
    if found is None:
        mesh = fit_mesh(g, resolution, faces)
        space = boundary_space(mesh, g)
        system = tutte_system(mesh, g)
        system.fill_ordering()   # (before any thread factorises it)
        setup_cache.store(g.name, resolution, _cache_arrays(mesh, space, system), faces)
    else:
        mesh, space = found
    if len(tutte_system(mesh, g).roles.gauge):
        shared_circulation(mesh, g.name)
    _SPACES.setdefault((group, resolution, faces), space)
    return mesh, space


_SPACES: dict = {}
_SPACE_KEYS = ("sides", "side_sizes", "x0", "N", "corner_pos", "rest_param")


def _space(group: str, resolution: int, faces: int = 0) -> BoundarySpace:
    """:func:`_setup`'s boundary space alone, all that a group's global start needs: read
    from the disk cache without the mesh and its Tutte system, which only the groups
    explored need (a worker process starts every group, and explores five); made by
    :func:`_setup` where there is no cache, or already."""
    key = (group, resolution, faces)
    if key not in _SPACES:
        g = get_group(group)
        space = _space_from_cache(g, setup_cache.load(g.name, resolution, faces,
                                                      keys=_SPACE_KEYS))
        _SPACES.setdefault(key, space if space is not None else
                           _setup(group, resolution, faces)[1])
    return _SPACES[key]


def _space_from_cache(g: GroupSpec, z: dict | None) -> BoundarySpace | None:
    """The boundary space of the cached arrays ``z`` (:data:`_SPACE_KEYS`), or None where
    there are none or they do not fit together (:func:`_from_cache` reads the rest)."""
    if z is None:
        return None
    try:
        sizes = z["side_sizes"]
        sides = np.split(z["sides"], np.cumsum(sizes)[:-1])
        loop = np.concatenate([s[:-1] for s in sides])
        b = len(loop)
        if len(sides) != g.n_sides or z["x0"].shape != (2 * b,) or z["N"].ndim != 2 or \
                z["N"].shape[0] != 2 * b or z["rest_param"].shape != (b,) or \
                z["corner_pos"].ndim != 1:
            return None
        return BoundarySpace(loop, z["x0"], z["N"], z["corner_pos"], z["rest_param"])
    except (KeyError, ValueError, TypeError, IndexError):
        return None


def _cache_arrays(mesh: TileMesh, space: BoundarySpace, system) -> dict:
    """What :func:`_setup` keeps on disk: the mesh, the boundary space's own arrays (the
    rest is derived from them), the system's fill-reducing ordering."""
    costs = system.ordering_costs
    return {"vertices": mesh.vertices, "faces": mesh.faces, "uv": mesh.uv,
            "sides": np.concatenate(mesh.sides), "side_sizes": np.array(
                [len(x) for x in mesh.sides]), "corners": mesh.corners, "edges": mesh.edges,
            "resolution": np.array(mesh.resolution), "remeshed": np.array(mesh.remeshed),
            "x0": space.x0, "N": space.N,
            "corner_pos": space.corner_pos, "rest_param": space.rest_param,
            "perm": system.fill_ordering()[0], "ordering": np.array(system.ordering_used),
            "cost_names": np.array(sorted(costs), dtype=str),
            "cost_values": np.array([costs[k] for k in sorted(costs)], dtype=np.int64)}


def _from_cache(g: GroupSpec, resolution: int, z: dict | None):
    """``(mesh, space)`` from the cached arrays ``z`` (their system given its ordering),
    or None where there are none or they do not fit together."""
    space = _space_from_cache(g, z)
    if space is None:
        return None
    try:
        sides = tuple(np.split(z["sides"], np.cumsum(z["side_sizes"])[:-1]))
        mesh = TileMesh(vertices=z["vertices"], faces=z["faces"], uv=z["uv"], sides=sides,
                        corners=z["corners"], edges=z["edges"], group=g.name,
                        resolution=int(z["resolution"]), remeshed=bool(z["remeshed"]))
        if space.corner_pos.shape != (len(mesh.corners),) or \
                z["cost_names"].shape != z["cost_values"].shape:
            return None
        system = tutte_system(mesh, g)
        system.set_ordering(str(z["ordering"]), z["perm"], dict(zip(
            (str(k) for k in z["cost_names"]), (int(v) for v in z["cost_values"]))))
    except (KeyError, ValueError, TypeError, IndexError):
        return None
    return mesh, space


def _target_at(Wd: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Points of the densely resampled closed outline Wd (M,2) at parameters t (any
    shape) in R."""
    M = len(Wd)
    u = np.mod(t, 1.0) * M
    fl = np.floor(u)
    i = fl.astype(np.int64) % M
    f = u - fl
    g = 1 - f
    out = np.empty(t.shape + (2,))
    for c, (col, nxt) in enumerate(_columns(Wd)):   # from contiguous columns
        np.add(g * col[i], f * nxt[i], out=out[..., c])
    return out


def _columns(Wd: np.ndarray) -> tuple:
    """``((x, x rolled by one), (y, y rolled by one))`` of the outline Wd (M,2), contiguous:
    made once for the last outline given (a global stage reads one outline's thousands of
    times; it never changes it)."""
    last = _COLUMNS
    if last and last[0] is Wd:
        return last[1]
    cols = tuple((col, np.roll(col, -1)) for col in (np.ascontiguousarray(Wd[:, c])
                                                      for c in (0, 1)))
    _COLUMNS[:] = [Wd, cols]
    return cols


_COLUMNS: list = []


def _params_from_corners(space: BoundarySpace, tau: np.ndarray) -> np.ndarray:
    """Loop vertex parameters (..., b): corners at ``tau`` (..., c) (increasing, span < 1),
    the vertices between two corners spread by their rest arc length."""
    ext = np.concatenate([tau, tau[..., :1] + 1.0], axis=-1)
    t0, t1 = ext[..., space.seg], ext[..., space.seg + 1]
    return t0 + (t1 - t0) * space.frac


def _design(kind: str, w: np.ndarray, R: np.ndarray | None):
    """G (2b, p) with Q(w) = G q flattened, for the map family of ``kind``."""
    b = len(w)
    if kind == "similarity":          # any affine map
        G = np.zeros((b, 2, 6))
        G[:, 0, 0], G[:, 0, 1], G[:, 0, 4] = w[:, 0], w[:, 1], 1.0
        G[:, 1, 2], G[:, 1, 3], G[:, 1, 5] = w[:, 0], w[:, 1], 1.0
    elif kind == "stretch":           # diag(a, b) R w + t
        v = w @ R.T
        G = np.zeros((b, 2, 4))
        G[:, 0, 0], G[:, 0, 2] = v[:, 0], 1.0
        G[:, 1, 1], G[:, 1, 3] = v[:, 1], 1.0
    else:                             # similarity: [[a, -c], [c, a]] w + t
        G = np.zeros((b, 2, 4))
        G[:, 0, 0], G[:, 0, 1], G[:, 0, 2] = w[:, 0], -w[:, 1], 1.0
        G[:, 1, 0], G[:, 1, 1], G[:, 1, 3] = w[:, 1], w[:, 0], 1.0
    return G.reshape(2 * b, -1)


def _linear_part(kind: str, q: np.ndarray, R: np.ndarray | None) -> np.ndarray:
    if kind == "similarity":
        return np.array([[q[0], q[1]], [q[2], q[3]]])
    if kind == "stretch":
        return np.diag(q[:2]) @ R
    return np.array([[q[0], -q[1]], [q[1], q[0]]])


def _start_distance(kind: str, x: np.ndarray, L: np.ndarray, tw: np.ndarray) -> float:
    """Procrustes distance of the start x (b,2), deformed by its lattice map, to the
    target ``tw`` (n,2) (resampled, centred)."""

    A = lattice_map(kind, _lattice_params_from(kind, L))
    u = resample_closed(x @ A.T, len(tw))
    return float(_shift_scores(u - u.mean(0), tw).min())


def _are_simple(x: np.ndarray) -> np.ndarray:
    """:func:`_is_simple` of K polygons (K, b, 2) at once."""
    K, b = x.shape[:2]
    if K == 0:
        return np.zeros(0, dtype=bool)
    rings = shapely.linearrings(x.reshape(-1, 2), indices=np.repeat(np.arange(K), b))
    return np.asarray(shapely.is_simple(rings), dtype=bool)


def _solve_start(space: BoundarySpace, kind: str, w: np.ndarray, R, tw=None,
                 simple: bool = False):
    """Best tileable boundary for target points w (b,2) matched to the loop vertices:
    returns (score, x (b,2), linear part of Q, q).  The score is the procrustes distance
    of the deformed start to the target ``tw`` when given (scale-free: a start blown up
    along a free direction of the boundary scores badly), else the relative residual.
    ``simple``: a self-intersecting boundary scores infinity (no tile can follow it).
    One placement at a time; :func:`_solve_starts` solves many at once."""
    G = _design(kind, w, R)
    PG = space.project_out(G)
    Px0 = space.Px0
    q = np.linalg.lstsq(PG, Px0, rcond=None)[0]
    Gq = G @ q
    r = Px0 - PG @ q
    L = _linear_part(kind, q, R)
    det = float(np.linalg.det(L))
    spread = float(np.sum((Gq.reshape(-1, 2) - Gq.reshape(-1, 2).mean(0)) ** 2))
    if det <= 1e-12 or spread <= 1e-18:
        return np.inf, None, None, None
    z = space.N.T @ (Gq - space.x0)
    x = (space.x0 + space.N @ z).reshape(-1, 2)
    if simple and not _is_simple(x):
        return np.inf, None, None, None
    if tw is not None:
        return _start_distance(kind, x, L, tw), x, L, q
    return float(r @ r) / spread, x, L, q


def _lattice_params_from(kind: str, L: np.ndarray) -> np.ndarray:
    """Lattice parameters of ``A`` with ``L^-1 = similarity * A``."""
    if kind == "none":
        return np.zeros(0)
    Li = np.linalg.inv(L)
    if kind == "stretch":
        # L = diag(a, b) R  =>  L^-1 = R^T diag(1/a, 1/b): A ~ diag(1/a, 1/b)
        col = np.linalg.norm(Li, axis=0)  # |columns| of R^T diag(1/a, 1/b) = 1/a, 1/b
        return np.array([0.5 * math.log(col[0] / col[1])])
    Qr, Rr = np.linalg.qr(Li)
    sgn = np.sign(np.diag(Rr))
    Rr = sgn[:, None] * Rr
    Rr = Rr / math.sqrt(abs(np.linalg.det(Rr)))
    return np.array([math.log(Rr[0, 0]), Rr[0, 1]])


def _lattice_batch(kind: str, L: np.ndarray) -> np.ndarray:
    """The lattice maps ``A`` (K,2,2) of :func:`_lattice_params_from` for K linear parts
    (K,2,2) of positive determinant."""
    K = len(L)
    A = np.zeros((K, 2, 2))
    if kind == "none":
        A[:, 0, 0] = A[:, 1, 1] = 1.0
        return A
    det = L[:, 0, 0] * L[:, 1, 1] - L[:, 0, 1] * L[:, 1, 0]
    # L^-1 = adj(L) / det
    Li = np.stack([np.stack([L[:, 1, 1], -L[:, 0, 1]], -1),
                   np.stack([-L[:, 1, 0], L[:, 0, 0]], -1)], 1) / det[:, None, None]
    if kind == "stretch":
        col = np.sqrt((Li ** 2).sum(1))
        s = 0.5 * np.log(col[:, 0] / col[:, 1])
        A[:, 0, 0], A[:, 1, 1] = np.exp(s), np.exp(-s)
        return A
    # R of the QR of L^-1 with a positive diagonal (Gram-Schmidt), scaled to det 1
    r11 = np.sqrt(Li[:, 0, 0] ** 2 + Li[:, 1, 0] ** 2)
    r12 = (Li[:, 0, 0] * Li[:, 0, 1] + Li[:, 1, 0] * Li[:, 1, 1]) / r11
    r22 = (1.0 / det) / r11
    scale = np.sqrt(r11 * r22)
    s, h = np.log(r11 / scale), r12 / scale
    A[:, 0, 0], A[:, 0, 1], A[:, 1, 1] = np.exp(s), h, np.exp(-s)
    return A


def _solve_starts(space: BoundarySpace, kind: str, w: np.ndarray, R: np.ndarray | None,
                  tw: np.ndarray, sub: int = 1):
    """:func:`_solve_start` (with ``tw``) of K placements at once: target points w
    (K,b,2), rotations R (K,2,2) (stretch lattices) -> scores (K,) (infinity where the map
    degenerates), boundaries x (K,b,2) and linear parts L (K,2,2).  The least squares are
    the normal equations of the projected design (at most six unknowns each); the scores
    take the best of ``sub`` sub-sample phases of the whole-sample shifts."""
    K, b = w.shape[:2]
    N = space.N
    pl, r = {"stretch": 2, "similarity": 4}.get(kind, 2), space.trans.shape[1]
    # G (K, 2b, p): the linear part's columns, then the translations' (rows x0 y0 x1 ...)
    G = np.zeros((K, b, 2, pl + r))
    if kind == "stretch":
        v = w @ R.transpose(0, 2, 1)
        G[:, :, 0, 0], G[:, :, 1, 1] = v[..., 0], v[..., 1]
    elif kind == "similarity":      # any affine map (the lattice takes any shape)
        G[:, :, 0, 0], G[:, :, 0, 1] = w[..., 0], w[..., 1]
        G[:, :, 1, 2], G[:, :, 1, 3] = w[..., 0], w[..., 1]
    else:
        G[:, :, :, 0] = w
        G[:, :, 0, 1], G[:, :, 1, 1] = -w[..., 1], w[..., 0]
    G = G.reshape(K, 2 * b, pl + r)
    G[:, :, pl:] = space.trans
    NtG = N.T @ G                                                    # (K, d, p)
    # G^T P G = G^T G - (N^T G)^T (N^T G);  G^T P x0 = G^T Px0
    Gt = G.transpose(0, 2, 1)
    M = Gt @ G - NtG.transpose(0, 2, 1) @ NtG
    rhs = Gt @ space.Px0
    try:
        q = np.linalg.solve(M, rhs[..., None])                       # (K, p, 1)
    except np.linalg.LinAlgError:   # a degenerate placement (its map fails the det test)
        q = np.linalg.pinv(M, hermitian=True) @ rhs[..., None]
    # x = x0 + N N^T (G q - x0) = Px0 + N (N^T G q)
    x = (space.Px0[:, None] + N @ (NtG @ q))[..., 0].reshape(K, b, 2)
    Gq = (G @ q)[..., 0].reshape(K, b, 2)
    q = q[..., 0]
    ql = q[:, :pl]
    if kind == "stretch":
        L = ql[:, :, None] * R
    elif kind == "similarity":
        L = ql.reshape(K, 2, 2)
    else:
        L = np.stack([np.stack([ql[:, 0], -ql[:, 1]], -1),
                      np.stack([ql[:, 1], ql[:, 0]], -1)], 1)
    det = L[:, 0, 0] * L[:, 1, 1] - L[:, 0, 1] * L[:, 1, 0]
    spread = ((Gq - Gq.mean(1, keepdims=True)) ** 2).sum((1, 2))
    ok = (det > 1e-12) & (spread > 1e-18)
    scores = np.full(K, np.inf)
    if ok.any():
        A = _lattice_batch(kind, L[ok])
        u = x[ok] @ A.transpose(0, 2, 1)
        n = len(tw)
        best = np.full(int(ok.sum()), np.inf)
        for j in range(sub):
            us = resample_batch(u, n, j / sub)
            zu = _complex(us - us.mean(1, keepdims=True))
            best = np.minimum(best, _spectrum_scores(zu, *_spectrum(tw, keep=True)).min(-1))
        scores[ok] = best
    return scores, x, L


@dataclass
class Start:
    score: float
    x: np.ndarray        # (b,2) tileable boundary, canonical frame (may self-overlap)
    L: np.ndarray        # linear part of the target -> canonical map
    tau: np.ndarray      # corner parameters along the target
    rotation: float      # of the stretch axes, in [0, pi) (theta and theta + pi agree)


def _rotations(angles: np.ndarray) -> np.ndarray:
    c, s = np.cos(angles), np.sin(angles)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)


def _in_unit_frame(target: np.ndarray) -> np.ndarray:
    """The target outline moved and scaled to a frame of its own size (extent in [0.5, 2),
    its centre within about that of the origin), which the fit's thresholds and normal
    equations are made for: a figure in micrometres or in survey coordinates (1e6 units
    wide, 3e7 from the origin) fits as the same figure in unit coordinates does (the
    distance is that of a similarity-invariant measure).  Moves only by powers of two and
    multiples of them, so a target already in such a frame is returned as it is, bit for
    bit, and scaling is exact."""
    lo, hi = target.min(axis=0), target.max(axis=0)
    k = math.floor(math.log2(float((hi - lo).max())))
    q = 2.0 ** k                                 # extent / q in [1, 2)
    centre = np.round(0.5 * (lo + hi) / (2 * q)) * (2 * q)
    scale = 1.0 if k in (-1, 0) else 2.0 ** -k
    if scale == 1.0 and not centre.any():
        return target
    return (target - centre) * scale


def _target_sampling(target: np.ndarray, n: int = 120):
    """``(Wd, tw)``: the target read at 1024 points (for the corner placements) and its
    procrustes samples (n, centred; :func:`~escherkit.fit.outline.target_samples`), made
    once per target and shared by every group."""
    return resample_closed(target, 1024), target_samples(target, n)


def global_starts(space: BoundarySpace, kind: str, target: np.ndarray, offsets: int = 32,
                  rotations: int = 12, refine: int = 6, keep: int = 3,
                  match: int = 0, simple: bool = True, sampling=None,
                  sub: int = 1) -> list[Start]:
    """Corner placements along the target, each solved in closed form; the ``keep`` best
    (refined by coordinate descent on the corners), best first, no two the same.

    ``rotations``: angles of the stretch axes, in [0, pi) (a start at theta + pi is the one
    at theta).  ``simple``: the better half of the starts are boundaries without
    self-intersection (their corner steps may not make one), the rest the closest of any
    kind: a tile follows a simple start closely, while a self-intersecting one, however
    close to the target, often ends far from it.  ``sampling``: the target's
    :func:`_target_sampling`, when already made.  All placements of a round are solved at
    once (:func:`_solve_starts`)."""
    Wd, tw = sampling or _target_sampling(target)
    cp = space.corner_pos
    base_tau = space.rest_param[cp]
    stretch = kind == "stretch"
    angles = np.arange(rotations) * (np.pi / rotations) if stretch else np.zeros(1)
    offs = np.arange(offsets) / offsets
    tau = (base_tau[None, None, :] + offs[None, :, None]).repeat(len(angles), 0)
    ang = np.repeat(angles, offsets)
    tau = tau.reshape(-1, len(cp))
    R = _rotations(ang) if stretch else None
    w = _target_at(Wd, _params_from_corners(space, tau))
    scores, x, L = _solve_starts(space, kind, w, R, tw, sub)
    order = [i for i in np.argsort(scores, kind="stable") if np.isfinite(scores[i])]
    cands = [Start(float(scores[i]), x[i], L[i], tau[i], float(ang[i])) for i in order]

    def near(s, c, tol):
        return (abs(s.rotation - c.rotation) <= 1e-9
                and abs(((s.tau[0] - c.tau[0] + 0.5) % 1.0) - 0.5) <= tol)

    def distinct(pool, count, chosen=()):
        """The best of ``pool`` that are not near-duplicates (same rotation, neighbouring
        offset) of each other or of ``chosen``."""
        out = list(chosen)
        for s in pool:
            if len(out) == len(chosen) + count:
                break
            if not any(near(s, c, 1.5 / offsets) for c in out):
                out.append(s)
        return out[len(chosen):]

    angle_step = math.pi / (2 * len(angles)) if stretch else 0.0
    if not simple:
        chosen, flags = distinct(cands, 2 * keep), None
    else:
        # the better half of the starts simple, the rest the best of any kind
        n_simple = (keep + 1) // 2
        simple_pool = []
        for i in range(0, len(cands), 64):   # simplicity tested only until enough
            block = cands[i:i + 64]
            simple_pool += [s for s, ok in zip(block, _are_simple(np.stack(
                [s.x for s in block]))) if ok]
            if len(distinct(simple_pool, 2 * n_simple)) == 2 * n_simple:
                break
        first = distinct(simple_pool, 2 * n_simple)
        rest = distinct(cands, 2 * (keep - min(n_simple, len(first))), first)
        chosen, flags = first + rest, [True] * len(first) + [False] * len(rest)
    out = _refine_corners(space, kind, Wd, chosen, rounds=refine, step=0.5 / offsets,
                          angle_step=angle_step, tw=tw, simple=flags, sub=sub)
    if match:
        out = [_match_vertices(space, kind, Wd, s, _rotations(np.array(s.rotation)),
                               iters=match, tw=tw) for s in out]
    # the starts of each kind, best first; none twice (two placements may converge)
    result = []
    groups = [[s for s, f in zip(out, flags) if f], [s for s, f in zip(out, flags) if not f]] \
        if flags is not None else [out]
    quotas = [(keep + 1) // 2, keep] if flags is not None else [keep]
    for pool, quota in zip(groups, quotas):
        for s in sorted(pool, key=lambda s: s.score):
            if len(result) >= quota:
                break
            # (two placements may also give one boundary up to a symmetry of the tile:
            # the same score)
            if not any(abs(s.score - c.score) <= 1e-7 * c.score for c in result):
                result.append(s)
    return sorted(result, key=lambda s: s.score)


_MOVES = (-1, 1, -2, 2)
"""Moves of a coordinate in the corner descent, in steps, tried in turn, each from the
start's best so far."""
_REACH = (-3, -2, -1, 1, 2, 3)
"""Every offset (in steps, from where a coordinate's moves begin) that :data:`_MOVES`
can reach."""
_SPAN = sum(abs(d) for d in _MOVES)
_REACH_ROW = np.full(2 * _SPAN + 1, -1, dtype=np.int64)
_REACH_ROW[np.array(_REACH) + _SPAN] = np.arange(len(_REACH))
"""The row of :data:`_REACH` of each offset from ``-_SPAN`` to ``_SPAN`` (-1: none; any
sequence of the moves stays within ``_SPAN``)."""


def _refine_corners(space: BoundarySpace, kind: str, Wd: np.ndarray, starts: list,
                    rounds: int, step: float, angle_step: float = 0.0, tw=None,
                    simple=None, sub: int = 1) -> list:
    """Coordinate descent on the corner parameters (and, for the stretch lattices, the
    rotation before the stretch, kept in [0, pi)) of several starts at once, halving a
    start's steps when none of its moves improves.  Each coordinate tries the moves -1,
    +1, -2, +2 steps in turn, each from the start's best so far.  ``simple`` (one flag
    per start): its moves may not make the boundary self-intersect.

    The moves' outcomes depend only on where they land, so every offset they can reach
    (:data:`_REACH`) is solved in one batch over all the starts and the four moves are
    then replayed in turn (:func:`_replay_moves`): the descent of one move at a time,
    with one batched solve per coordinate instead of four."""
    S = len(starts)
    if S == 0 or rounds == 0:
        return list(starts)
    c = len(starts[0].tau)
    stretch = angle_step > 0
    tau = np.stack([s.tau for s in starts])
    ang = np.array([s.rotation for s in starts])
    score = np.array([s.score for s in starts])
    x = np.stack([s.x for s in starts])
    L = np.stack([s.L for s in starts])
    flags = np.zeros(S, dtype=bool) if simple is None else np.asarray(simple, dtype=bool)
    st = np.full(S, step)
    ast = np.full(S, angle_step)
    reach = np.array(_REACH, dtype=np.float64)[:, None]               # (R, 1)
    for _ in range(rounds):
        improved = np.zeros(S, dtype=bool)
        for k in range(c + (1 if stretch else 0)):
            ct = np.broadcast_to(tau, (len(_REACH), S, c)).copy()     # (R, S, c)
            ca = np.broadcast_to(ang, (len(_REACH), S)).copy()
            if k < c:
                ct[:, :, k] += reach * st
            else:
                ca = np.mod(ca + reach * ast, np.pi)
            ext = np.concatenate([ct, ct[..., :1] + 1.0], -1)
            ok = np.all(np.diff(ext, axis=-1) > 1e-3, -1)             # (R, S)
            if not ok.any():
                continue
            cs = np.full(ok.shape, np.inf)
            cx = np.zeros(ok.shape + x.shape[1:])
            cL = np.zeros(ok.shape + (2, 2))
            cs[ok], cx[ok], cL[ok] = _solve_starts(
                space, kind, _target_at(Wd, _params_from_corners(space, ct[ok])),
                _rotations(ca[ok]) if stretch else None, tw, sub)
            # a flagged start may not land on a self-intersecting boundary
            test = flags[None, :] & (cs < score[None, :])
            if test.any():
                cs[test] = np.where(_are_simple(cx[test]), cs[test], np.inf)
            j = _replay_moves(cs, score)
            moved = j >= 0
            if moved.any():
                i = np.nonzero(moved)[0]
                jm = j[moved]
                tau[i], ang[i], score[i] = ct[jm, i], ca[jm, i], cs[jm, i]
                x[i], L[i] = cx[jm, i], cL[jm, i]
                improved |= moved
        st[~improved] *= 0.5
        ast[~improved] *= 0.5
    return [Start(float(score[i]), x[i], L[i], tau[i], float(ang[i])) for i in range(S)]


def _replay_moves(cs: np.ndarray, score: np.ndarray) -> np.ndarray:
    """The moves :data:`_MOVES` of one coordinate made in turn, each kept when it lands
    closer than the start's best so far: ``cs`` (R, S) the scores at the offsets
    :data:`_REACH` (infinity where a move may not land), ``score`` (S,) where the moves
    begin.  Returns the index into ``_REACH`` of where each start ends, -1 where none of
    its moves was kept."""
    S = len(score)
    off = np.zeros(S, dtype=np.int64)
    best = score.copy()
    cols = np.arange(S)
    for d in _MOVES:
        to = off + d
        r = _REACH_ROW[to + _SPAN]
        # offset 0 is where the moves began: never closer than the best so far
        cand = np.where(r >= 0, cs[np.maximum(r, 0), cols], np.inf)
        better = cand < best
        off[better], best[better] = to[better], cand[better]
    return _REACH_ROW[off + _SPAN]


def _match_vertices(space: BoundarySpace, kind: str, Wd: np.ndarray, s: Start, R: np.ndarray,
                    iters: int, tw: np.ndarray | None = None) -> Start:
    """Free the vertices between the corners: each moves to the target point nearest to
    its solved position (within its neighbours' span, order kept), then solve again
    (a few rounds of an order-preserving ICP; kept while the residual drops)."""
    M, b = len(Wd), len(space.loop)
    t = _params_from_corners(space, s.tau)
    best, best_t = s, t
    for _ in range(iters):
        w = _target_at(Wd, best_t)
        score, x, L, q = _solve_start(space, kind, w, R)
        if x is None:
            break
        Cd = (_design(kind, Wd, R) @ q).reshape(-1, 2)  # the target in the canonical frame
        span = max(2, int(1.5 * M / b))
        j0 = np.round(best_t * M).astype(np.int64)
        cand = j0[:, None] + np.arange(-span, span + 1)[None, :]
        d2 = ((Cd[cand % M] - best.x[:, None, :]) ** 2).sum(-1)
        t_new = cand[np.arange(b), np.argmin(d2, axis=1)] / M
        t_new[space.corner_pos] = best_t[space.corner_pos]  # corners stay
        t_new = np.maximum.accumulate(t_new)                # keep the order
        t_new = np.minimum(t_new, best_t[0] + 1.0 - 1e-6)
        score, x, L, _ = _solve_start(space, kind, _target_at(Wd, t_new), R, tw)
        if x is None or score >= best.score:
            break
        best, best_t = Start(score, x, L, best.tau, best.rotation), t_new
    return best


# -------------------------------------------------------------------------- refinement
@contextlib.contextmanager
def single_thread():
    """Run the BLAS (and torch, where it is imported: the fit itself does not need it) on
    one thread inside: the arrays here are small (thousands of entries) and intra-op
    threads only add synchronisation, which costs milliseconds per op (10x the work) on a
    busy machine (a 70 x 128 SVD took 0.5 s with two busy BLAS threads)."""
    torch = sys.modules.get("torch")
    threads = torch.get_num_threads() if torch is not None else None
    if threads is not None:
        torch.set_num_threads(1)
    try:
        with threadpool_limits(1, user_api="blas"):
            yield
    finally:
        if threads is not None:
            torch.set_num_threads(threads)


def fit_group(target, group: str, config: FitConfig | None = None) -> FitResult:
    """The best tile of ``group`` for the target outline (m,2) (see the module docs)."""
    with single_thread():
        cfg = config or FitConfig()
        target = _in_unit_frame(as_outline(target, "target"))
        stage = _global_stage(target, group, cfg)
        if cfg.method == "boundary":
            rows, best = _pick_boundary([stage], cfg, {}, None)
            if best is not None:
                return best
            cfg = dataclasses.replace(cfg, method="tutte")   # none: the Tutte refinement
        runs = _explore(stage, cfg)
        _refine_runs(stage, runs[:1], cfg.steps - min(cfg.explore_steps, cfg.steps), cfg)
        return _result(stage, runs, cfg)


@dataclass
class _Stage:
    """A group's global start, before the refinement."""

    group: GroupSpec
    target: np.ndarray
    resolution: int               # of the group's mesh (:func:`_setup`)
    kind: str
    starts: list[Start]
    seconds: float
    samples: np.ndarray = None    # the target's procrustes samples (n_samples, centred)
    faces: int = 0                # of the graded interior (:func:`fit_mesh`; 0: regular)

    @property
    def mesh(self) -> TileMesh:
        return _setup(self.group.name, self.resolution, self.faces)[0]

    @property
    def space(self) -> BoundarySpace:
        return _setup(self.group.name, self.resolution, self.faces)[1]

    def __getstate__(self):    # (to a worker process: the group by its name; the mesh
        state = dict(self.__dict__)   # and space are made there once, by _setup)
        state["group"] = self.group.name
        return state

    def __setstate__(self, state):
        self.__dict__.update(state, group=get_group(state["group"]))

    @property
    def score(self) -> float:
        return min((s.score for s in self.starts), default=np.inf)

    @property
    def score_or_none(self) -> float | None:
        """:attr:`score` for a table (JSON has no infinity: None when no start)."""
        return float(self.score) if np.isfinite(self.score) else None


def _global_stage(target: np.ndarray, group: str, cfg: FitConfig, sampling=None) -> _Stage:
    t0 = time.perf_counter()
    g = get_group(group)
    if g.is_rigid:
        raise ValueError(f"group {g.name} has only mirrors: its tile cannot change shape; "
                         f"expected one of {', '.join(shape_groups())}")
    resolution = cfg.resolution_for(g)
    space = _space(g.name, resolution, cfg.graded_faces())
    kind = lattice_kind(g) if cfg.lattice else "none"
    sampling = sampling or _target_sampling(target)
    starts = global_starts(space, kind, target, offsets=cfg.offsets,
                           rotations=cfg.rotations, refine=cfg.refine_corners,
                           keep=cfg.starts, match=cfg.match_vertices,
                           simple=cfg.simple_starts, sampling=sampling,
                           sub=cfg.start_phases)
    samples = sampling[1] if cfg.n_samples == len(sampling[1]) else target_samples(
        target, cfg.n_samples)
    return _Stage(g, target, resolution, kind, starts, time.perf_counter() - t0, samples,
                  cfg.graded_faces())


class _Adam:
    """Adam on a few numpy arrays (torch.optim.Adam's update, bias-corrected), each with
    its own rate."""

    def __init__(self, params: list, rates: list, betas=(0.9, 0.999), eps: float = 1e-8):
        self.params, self.rates = params, list(rates)
        self.base = list(rates)
        self.m = [np.zeros_like(p) for p in params]
        self.v = [np.zeros_like(p) for p in params]
        self.b1, self.b2, self.eps, self.t = betas[0], betas[1], eps, 0

    def step(self, grads: list):
        self.t += 1
        c1, c2 = 1.0 - self.b1 ** self.t, math.sqrt(1.0 - self.b2 ** self.t)
        for p, g, m, v, lr in zip(self.params, grads, self.m, self.v, self.rates):
            m *= self.b1
            m += (1.0 - self.b1) * g
            v *= self.b2
            v += (1.0 - self.b2) * g * g
            p -= (lr / c1) * m / (np.sqrt(v) / c2 + self.eps)


class _Tile:
    """The tile of one group as a function of its parameters, in numpy: theta (E,), the
    face potential (F,) of the balanced Laplacian (translation groups; else None) and the
    lattice parameters.  ``value_grad`` gives a loss on the boundary loop and its
    gradient in all of them from one sparse factorisation and one adjoint solve
    (:class:`~escherkit.tile.embedding.Factorization`), without autograd."""

    def __init__(self, stage: _Stage, cfg: FitConfig):
        g = stage.group
        self.mesh, self.loop, self.kind = stage.mesh, stage.space.loop, stage.kind
        # the weights as OrbifoldTutte's "auto" makes them (TutteMap): the translation
        # groups' Laplacian is the balanced one, symmetric weights of theta plus |c| + c
        # for the potential's co-boundary c (fitted when cfg.potential)
        self.map = TutteMap(stage.mesh, g, weight_range=cfg.weight_range)
        self.system = self.map.system
        self.balanced = self.map.laplacian == "balanced"
        self.C = self.map.circulation if cfg.potential else None
        self.reverse = self.system.reverse
        self.n_lat = n_lattice_params(g) if cfg.lattice else 0
        self.root_area = math.sqrt(abs(g.area))   # of the tile, whatever its lattice map

    def weights(self, theta, phi):
        return self.map.weights_and_partials(theta, phi if self.C is not None else None)

    def weights_vjp(self, gw, cache):
        """(g_theta, g_phi) from the gradient in the weights."""
        g_phi = None
        if "dc" in cache:
            g_phi = self.C.T @ (gw * cache["dc"])
        if self.balanced:
            gw = 0.5 * (gw + gw[self.reverse])
        return gw * cache["dsig"], g_phi

    def lattice(self, lat):
        if lat is None or not self.n_lat:
            return np.eye(2)
        return lattice_map(self.kind, lat)

    def solve(self, theta, phi):
        w, cache = self.weights(theta, phi)
        factors = self.system.factorize(w)
        x = factors.solve()
        return x, factors, cache

    def within_extent(self, x: np.ndarray, lat) -> bool:
        """Whether the tile x (2n,), deformed by the lattice map of ``lat`` (None: the
        canonical tile), is no more than ``MAX_EXTENT_RATIO`` times its size (a legal
        lattice map can stretch a valid tile past what float64 holds; check_tile asks
        it).  Its thinnest triangles are left to :func:`check_tile` at the end: the fit
        passes near the area bound often and leaves it again, and the saved tile's
        interior is made anew."""
        V = x.reshape(-1, 2) @ self.lattice(lat).T
        # (extent_ratio, without its checks: a lattice map keeps the tile's area)
        return float(np.linalg.norm(V.max(0) - V.min(0))) <= MAX_EXTENT_RATIO * self.root_area

    def value_grad(self, solved, lat, loss):
        """``loss(P) -> (value, dvalue/dP)`` on the loop (b,2) of the deformed tile, given
        ``solved = solve(theta, phi)``: returns (value, g_theta, g_phi, g_lat)."""
        x, factors, cache = solved
        V = x.reshape(-1, 2)
        A = self.lattice(lat)
        Vl = V[self.loop]
        value, gP = loss(Vl @ A.T)
        gx = np.zeros_like(V)
        gx[self.loop] = gP @ A
        gw = factors.gradient(x, gx.ravel())
        g_theta, g_phi = self.weights_vjp(gw, cache)
        g_lat = (lattice_gradient(self.kind, A, gP.T @ Vl, self.n_lat) if lat is not None
                 else np.zeros(self.n_lat))
        return value, g_theta, g_phi, g_lat


@dataclass(eq=False)
class _Run:
    """One start of a group followed and refined: the tile's parameters (updated in
    place by the optimiser), the optimiser and how far the run has come."""

    start: Start
    tile: _Tile
    theta: np.ndarray              # (E,)
    phi: np.ndarray | None         # (F,) face potential (translation groups) or None
    lat: np.ndarray                # lattice parameters, (0,) when the lattice is fixed
    opt: _Adam | None = None       # of the procrustes stage (theta, phi, lattice)
    shift: float | None = None     # sub-sample phase of the tile outline (best_phase)
    loss: float = np.inf           # procrustes loss at the last step
    steps: int = 0                 # procrustes steps made
    before: list = field(default_factory=list)  # (parameter, its value before the step)
    measures: tuple | None = None  # (distance, start distance) where a worker measured it

    def params(self, lattice: bool = True) -> list:
        """The arrays the optimiser moves: theta, the potential, the lattice."""
        return [self.theta] + ([self.phi] if self.phi is not None else []) + (
            [self.lat] if lattice and self.tile.n_lat else [])

    def step(self, opt: _Adam, grads: list, params: list):
        """One step of ``opt`` on ``params``, remembered for :meth:`solve`'s guard."""
        self.before = [(p, p.copy()) for p in params]
        opt.step(grads)

    def solve(self, lattice: bool = True):
        """``tile.solve`` at the run's parameters, kept inside the extent bound under the
        lattice map (``lattice``, :meth:`_Tile.within_extent`): a last step that left the
        tile beyond it is halved, up to ten times, then undone (as
        :func:`~escherkit.tile.embedding.safe_step` does for the optimiser).  Costs nothing
        extra while the steps are fine."""
        lat = self.lat if lattice and self.tile.n_lat else None
        solved = self.tile.solve(self.theta, self.phi)
        for k in range(11):
            if not self.before or self.tile.within_extent(solved[0], lat):
                break
            for p, b in self.before:
                p[...] = b if k == 10 else 0.5 * (p + b)
            solved = self.tile.solve(self.theta, self.phi)
        self.before = []
        return solved


def _decayed(opt: _Adam, k: int, total: int, lr_end: float):
    """Set ``opt``'s rates to their start decayed linearly to ``lr_end`` of it over
    ``total`` steps, at step ``k``."""
    decay = 1.0 - (1.0 - lr_end) * k / max(total, 1)
    opt.rates = [r * decay for r in opt.base]


def _follow(run: _Run, steps: int, cfg: FitConfig):
    """``steps`` steps pulling the embedding's boundary onto the start's, vertex by
    vertex (in the canonical frame, no lattice; a well-conditioned loss)."""
    xs = run.start.x
    b = len(xs)
    scale2 = float(((xs - xs.mean(0)) ** 2).sum(1).mean())

    def follow(P):
        d = P - xs
        return float((d ** 2).sum(1).mean() / scale2), (2.0 / (b * scale2)) * d

    params = run.params(lattice=False)
    opt = _Adam(params, [cfg.lr] + ([cfg.lr_potential] if run.phi is not None else []))
    for k in range(steps):
        _decayed(opt, k, steps, cfg.lr_end)
        _, g_theta, g_phi, _ = run.tile.value_grad(run.solve(lattice=False), None, follow)
        run.step(opt, [g_theta] + ([g_phi] if run.phi is not None else []), params)
    run.solve(lattice=False)   # the last step judged too


def _explore(stage: _Stage, cfg: FitConfig) -> list[_Run]:
    """Every start of ``stage`` followed (``fit_steps`` steps, :func:`_follow`) and
    refined ``explore_steps`` steps; the runs, best first."""
    runs = _new_runs(stage, cfg)
    for run in runs:
        _explore_run(stage, run, cfg)
    runs.sort(key=lambda r: r.loss)
    return runs


def _new_runs(stage: _Stage, cfg: FitConfig) -> list[_Run]:
    """A run for every start of ``stage`` (one :class:`_Tile` shared: it holds no state
    of a run), at the rest weights and the start's lattice."""
    tile = _Tile(stage, cfg)
    return [_new_run(stage, s, tile) for s in stage.starts]


def _new_run(stage: _Stage, start: Start, tile: _Tile) -> _Run:
    return _Run(start=start, tile=tile, theta=np.zeros(stage.mesh.n_edges),
                phi=np.zeros(len(stage.mesh.faces)) if tile.C is not None else None,
                lat=_lattice_params_from(stage.kind, start.L) if tile.n_lat else np.zeros(0))


def _explore_run(stage: _Stage, run: _Run, cfg: FitConfig) -> float:
    """One run followed onto its start and refined ``explore_steps`` steps; its seconds
    (each run is independent of the others: runs are jobs of the worker pool,
    :func:`_explore_job`)."""
    t0 = time.perf_counter()
    _follow(run, cfg.fit_steps, cfg)
    run.opt = _procrustes_adam(run, cfg)
    _refine_runs(stage, [run], min(cfg.explore_steps, cfg.steps), cfg)
    return time.perf_counter() - t0


def _run_state(run: _Run) -> dict:
    """What a run has come to (its parameters, its optimiser's moments, its phase, loss
    and step count): all a run needs to go on elsewhere (:func:`_restored`)."""
    opt = run.opt
    return {"theta": run.theta, "phi": run.phi, "lat": run.lat, "shift": run.shift,
            "loss": run.loss, "steps": run.steps, "measures": run.measures,
            "adam": None if opt is None else (opt.m, opt.v, opt.t, opt.rates, opt.base)}


def _restored(stage: _Stage, index: int, state: dict, tile: _Tile) -> _Run:
    """The run of start ``index`` of ``stage`` as :func:`_run_state` left it, on ``tile``
    (the tile of this process)."""
    run = _Run(start=stage.starts[index], tile=tile, theta=state["theta"], phi=state["phi"],
               lat=state["lat"], shift=state["shift"], loss=state["loss"],
               steps=state["steps"], measures=state.get("measures"))
    if state["adam"] is not None:
        run.opt = _Adam(run.params(), [])
        run.opt.m, run.opt.v, run.opt.t, run.opt.rates, run.opt.base = state["adam"]
    return run


def _stage_job(job) -> _Stage:
    """A group's global start (a job of :func:`escherize_groups`'s worker pool)."""
    target, name, cfg, sampling = job
    return _global_stage(target, name, cfg, sampling)


def _explore_job(job) -> tuple[dict, float]:
    """Start ``index`` of a stage explored (:func:`_explore_run`): the run's state and
    its seconds (a job of the worker pool)."""
    stage, index, cfg = job
    run = _new_run(stage, stage.starts[index], _Tile(stage, cfg))
    seconds = _explore_run(stage, run, cfg)
    run.measures = _measures(stage, run, cfg)
    return _run_state(run), seconds


def _finish_job(job) -> tuple[dict, float]:
    """An explored run refined ``steps`` more steps: its state and seconds (a job of the
    worker pool)."""
    stage, index, state, steps, cfg = job
    t0 = time.perf_counter()
    run = _restored(stage, index, state, _Tile(stage, cfg))
    _refine_runs(stage, [run], steps, cfg)
    run.measures = _measures(stage, run, cfg)
    return _run_state(run), time.perf_counter() - t0


def _procrustes_adam(run: _Run, cfg: FitConfig) -> _Adam:
    """Adam of the procrustes stage on the run's theta, potential and lattice."""
    rates = [cfg.lr] + ([cfg.lr_potential] if run.phi is not None else []) + (
        [cfg.lr_lattice] if run.tile.n_lat else [])
    return _Adam(run.params(), rates)


def _pool_map(fn, items: list, workers: int) -> list:
    """``[fn(x) for x in items]``, on up to ``workers`` threads of this process (for
    jobs of closures or of this process's objects: the boundary runs, the results).
    Every item is independent of the others and deterministic, so the results do not
    depend on ``workers``; the BLAS stays on one thread (:func:`single_thread`)."""
    with worker_pool(min(workers, len(items)), "threads") as pool:
        return pool.map(fn, items)


#: Steps of the refinement between two searches of the tile outline's best phase.
PHASE_EVERY = 5


def _refine_runs(stage: _Stage, runs: list[_Run], steps: int, cfg: FitConfig):
    """``steps`` more steps of each run on the procrustes distance to the target plus
    the thinness of its outline (:func:`~escherkit.fit.outline.thinness_value_grad`;
    Adam; the rates decay linearly to ``lr_end`` of their start over ``cfg.steps``;
    the sub-sample phase of the tile outline found again every 5 steps; every tile kept
    inside the extent bound under its lattice map, :meth:`_Run.solve`)."""
    W = stage.samples
    n = cfg.n_samples
    for run in runs:
        params = run.params()
        width = cfg.min_width * run.tile.root_area
        sharp = math.radians(cfg.min_angle)
        for _ in range(steps):
            _decayed(run.opt, run.steps, cfg.steps, cfg.lr_end)
            recompute = run.steps % PHASE_EVERY == 0 or run.shift is None

            def loss(P, run=run, recompute=recompute, width=width, sharp=sharp):
                if recompute:
                    run.shift = best_phase(P, W)[1]
                value, grad = procrustes_value_grad(P, W, n, run.shift)
                if width or sharp:
                    v, g = thinness_value_grad(P, width, sharp)
                    value, grad = value + v, grad + g
                return value, grad

            value, g_theta, g_phi, g_lat = run.tile.value_grad(run.solve(), run.lat, loss)
            grads = [g_theta] + ([g_phi] if run.phi is not None else []) + (
                [g_lat] if run.tile.n_lat else [])
            run.step(run.opt, grads, params)
            run.steps += 1
            run.loss = value


def _measures(stage: _Stage, run: _Run, cfg: FitConfig, V: np.ndarray | None = None
              ) -> tuple[float, float]:
    """``(distance, start distance)`` of a run as it stands: the procrustes distance of its
    tile (``V``, solved here when None, as :meth:`_Run.solve` solves a run whose last step
    was judged) and of its start, both under the run's lattice map.  Measured by the worker
    that made the run (:func:`_explore_job`, :func:`_finish_job`), so that the results
    need one solve per group, not one per run."""
    if V is None:
        V = run.tile.solve(run.theta, run.phi)[0].reshape(-1, 2)
    A = run.tile.lattice(run.lat)
    return (procrustes_distance((V @ A.T)[stage.space.loop], stage.target, cfg.n_samples),
            procrustes_distance(run.start.x @ A.T, stage.target, cfg.n_samples))


def _checked(mesh: TileMesh, group: GroupSpec, V: np.ndarray, A: np.ndarray) -> bool:
    """:func:`check_tile` of the tile as it is saved: under its lattice map."""
    return check_tile(mesh, group.deformed(A), V @ A.T).ok


def _result(stage: _Stage, runs: list[_Run], cfg: FitConfig,
            t_refine: float = 0.0, check: bool = True) -> FitResult:
    """The best run of ``stage`` as a :class:`FitResult` (its history one row per run),
    checked unless not ``check`` (then ``valid`` is None)."""
    t0 = time.perf_counter()
    g, target, mesh, space = stage.group, stage.target, stage.mesh, stage.space
    history = []
    best = None
    for si, run in enumerate(runs):
        V = None
        if run.measures is None:   # (else measured where it ran: the same numbers)
            V = run.solve()[0].reshape(-1, 2)
        dist, start_dist = run.measures or _measures(stage, run, cfg, V)
        history.append({"start": si, "start_score": run.start.score,
                        "start_distance": start_dist, "distance": dist,
                        "steps": run.steps})
        if best is None or dist < best[0]:
            best = (dist, run, V, start_dist)
    dist, run, V, start_dist = best
    A = run.tile.lattice(run.lat)
    if V is None:
        V = run.tile.solve(run.theta, run.phi)[0].reshape(-1, 2)
    valid = _checked(mesh, g, V, A) if check else None
    phi = procrustes_align((V @ A.T)[space.loop], target, cfg.n_samples)["rotation"]
    lat = run.lat if run.tile.n_lat else np.zeros(n_lattice_params(g))
    potential = None if run.phi is None else run.phi.copy()
    seconds = stage.seconds + t_refine + time.perf_counter() - t0
    return FitResult(g.name, mesh, run.theta.copy(), np.array(lat, dtype=np.float64), V,
                     phi, dist, start_dist, valid, seconds, cfg, history,
                     potential=potential)


def escherize_groups(target, groups=None, config: FitConfig | None = None,
                     progress=None, timings: dict | None = None
                     ) -> tuple[FitResult, list[dict]]:
    """Fit every group of ``groups`` (default :func:`shape_groups`); the best valid one by
    procrustes distance and a table row per group (group, distance, valid, seconds).

    Every group gets its global start (the target resampled once for all of them); the
    ``config.refine_groups`` groups whose starts are closest to the target
    (``start_score``, the ranking) have every start explored, and only the
    ``config.finish`` runs that come closest after that, over all those groups, are
    refined to the end: a run that is behind after the exploration rarely wins.  The
    groups not explored keep ``distance`` None and ``refined`` False in the table.  If
    none of the explored groups gives a valid tile, the next ones are explored.  The
    explored groups are checked (:func:`~escherkit.check_tile`) closest first until one
    is valid; those farther keep ``valid`` None (not checked: they cannot win).
    ``timings`` (a dict, when given) receives the wall seconds of the stages: ``global``
    (every group's start), ``explore``, ``finish``, ``results`` (the best tile of each
    group solved and measured) and ``check``.
    """
    cfg = config or FitConfig()
    groups = shape_groups() if groups in (None, "auto") else list(groups)
    if not groups:
        raise ValueError("groups: expected at least one group name, got none")
    target = _in_unit_frame(as_outline(target, "target"))
    # (no more workers than the most jobs at once: a worker process costs a fork)
    workers = min(cfg.thread_count(), max(len(groups), (cfg.refine_groups or len(groups))
                                          * cfg.starts))
    with single_thread(), worker_pool(workers, cfg.parallel) as pmap:
        sampling = _target_sampling(target)
        if pmap.kind == "threads":
            for name in groups:   # the meshes and systems made once, before the threads
                _setup(get_group(name).name, cfg.resolution_for(name), cfg.graded_faces())
        clock = time.perf_counter()
        stages = _longest_first(pmap, _stage_job, [(target, name, cfg, sampling)
                                                   for name in groups], [
            _cost_rank(name) for name in groups])
        walls = {"global": time.perf_counter() - clock}
        order = sorted(range(len(stages)), key=lambda i: stages[i].score)
        quota = cfg.refine_groups or len(stages)
        rows: dict[int, dict] = {}
        best = None
        done = 0
        while done < len(order) and (best is None or done < quota):
            batch = order[done:max(quota, done + 1)]
            done += len(batch)
            if cfg.method == "boundary":
                results, best = _pick_boundary([stages[i] for i in batch], cfg, walls, best)
            else:
                results, best = _pick_tutte([stages[i] for i in batch], cfg, walls, best,
                                            pmap)
            for i, r in zip(batch, results):
                # (JSON has no infinity: None where no simple outline came of a group)
                dist = float(r.distance) if math.isfinite(r.distance) else None
                rows[i] = {"group": r.group, "distance": dist, "valid": r.valid,
                           "start_score": stages[i].score_or_none,
                           "start_distance": r.start_distance,
                           "seconds": r.seconds, "global_seconds": stages[i].seconds,
                           "refined": True, "steps": max(h["steps"] for h in r.history)}
                if progress is not None:
                    progress(rows[i])
    for i, st in enumerate(stages):
        if i not in rows:
            rows[i] = {"group": st.group.name, "distance": None, "valid": None,
                       "start_score": st.score_or_none, "start_distance": st.score_or_none,
                       "seconds": st.seconds, "global_seconds": st.seconds,
                       "refined": False}
            if progress is not None:
                progress(rows[i])
    table = [rows[i] for i in range(len(stages))]
    if timings is not None:
        timings.update(walls)
    if best is None and cfg.method == "boundary":   # none: the Tutte refinement
        return escherize_groups(target, groups, dataclasses.replace(cfg, method="tutte"),
                                progress, timings)
    if best is None:
        raise RuntimeError("no group gave a valid tile for this target: "
                           + ", ".join(f"{row['group']}" for row in table))
    return best, table


def _pick_tutte(stages: list[_Stage], cfg: FitConfig, walls: dict, best, pmap=None):
    """The Tutte refinement of a batch of groups (:func:`_fit_batch`, its runs on
    ``pmap``): their results, checked closest first until one is valid (those farther
    cannot win); and the best valid result so far."""
    results = _fit_batch(stages, cfg, walls, check=False, pmap=pmap)
    clock = time.perf_counter()
    for r in sorted(results, key=lambda r: r.distance):
        if best is not None and r.distance >= best.distance:
            break
        r.valid = _checked(r.mesh, get_group(r.group), r.V, r.A)
        if r.valid:
            best = r
    walls["check"] = walls.get("check", 0.0) + time.perf_counter() - clock
    return results, best


@dataclass
class _Row:
    """What the table says of a group refined in boundary space."""

    group: str
    distance: float
    valid: bool | None
    start_distance: float | None
    seconds: float
    history: list


def _pick_boundary(stages: list[_Stage], cfg: FitConfig, walls: dict, best):
    """The boundary exploration of a batch of groups (:func:`_boundary_batch`); the
    closest outlines over all of them made tiles of their own (:func:`_realized`, up to
    ``cfg.realize`` of them) until one is valid; if none is, the closest refined as a
    Tutte tile of the regular mesh (:func:`_polish`).  Returns a row per group (the tile
    made where one was) and the best valid result so far."""
    per = _boundary_batch(stages, cfg, walls)
    clock = time.perf_counter()
    order = sorted(((c.fit.distance, i, k) for i, cs in enumerate(per)
                    for k, c in enumerate(cs)), key=lambda t: t[0])
    made, found, failed = {}, False, set()
    for d, i, k in order[:cfg.realize]:
        if best is not None and d >= best.distance:
            break
        r = _realized(per[i][k], per[i], cfg)
        if r is None:
            failed.add(i)
            continue
        if i not in made or r.distance < made[i].distance:
            made[i] = r
        if r.valid:
            best, found = r, True
            break
    walls["check"] = walls.get("check", 0.0) + time.perf_counter() - clock
    if not found and order and (best is None or order[0][0] < best.distance):
        clock = time.perf_counter()
        _, i, k = order[0]
        r = _polish(per[i][k], per[i], cfg)
        r.valid = _checked(r.mesh, get_group(r.group), r.V, r.A)
        if r.valid and (best is None or r.distance < best.distance):
            best = r
        if i not in made or r.valid:
            made[i] = r
        walls["finish"] = walls.get("finish", 0.0) + time.perf_counter() - clock
    rows = []
    for i, (st, cs) in enumerate(zip(stages, per)):
        if i in made:
            rows.append(made[i])
            continue
        # valid False: its closest outline made no tile; None: not tried (farther)
        rows.append(_Row(st.group.name, cs[0].fit.distance if cs else math.inf,
                         False if i in failed else None,
                         st.score_or_none, sum(c.seconds for c in cs),
                         _history(st, cs) or [{"steps": 0}]))
    return rows, best


def _realized(c: _Candidate, cands: list, cfg: FitConfig) -> FitResult | None:
    """The candidate's outline made a tile of its own
    (:func:`~escherkit.fit.saving.tile_from_outline`: the outline triangulated anew, the
    weights by the inverse) and checked; None where that fails (an outline too thin to
    triangulate, or beyond the weight range)."""
    t0 = time.perf_counter()
    st, g = c.stage, c.stage.group
    lat = c.fit.lattice
    A = lattice_map(st.kind, lat)
    deformed = g.deformed(A) if len(lat) else g
    try:
        mesh, theta, potential, V, report = tile_from_outline(
            st.mesh, c.fit.outline, g, A, cfg.weight_range, deformed)
    except (ValueError, ArithmeticError):   # (a degenerate outline: the next candidate)
        return None
    loop = (V @ A.T)[mesh.boundary_loop]
    dist = procrustes_distance(loop, st.target, cfg.n_samples)
    phi = procrustes_align(loop, st.target, cfg.n_samples)["rotation"]
    params = np.array(lat if len(lat) else np.zeros(n_lattice_params(g)), dtype=np.float64)
    seconds = st.seconds + sum(x.seconds for x in cands) + time.perf_counter() - t0
    return FitResult(g.name, mesh, np.asarray(theta), params, V, phi, dist,
                     st.starts[c.index].score, bool(report.ok), seconds, cfg,
                     _history(st, cands),
                     potential=None if potential is None else np.asarray(potential),
                     clean=True)


def _polish(c: _Candidate, cands: list, cfg: FitConfig) -> FitResult:
    """The candidate's outline followed by a Tutte tile of the regular mesh
    (``cfg.fit_steps`` steps, :func:`_follow`) and refined ``cfg.steps`` steps on the
    procrustes distance as such (:func:`_refine_runs`): a valid tile (every step is one)
    near the outline; unchecked (``valid`` None)."""
    t0 = time.perf_counter()
    st = c.stage
    s = st.starts[c.index]
    run = _new_run(st, Start(c.fit.distance, c.fit.x, s.L, s.tau, s.rotation), _Tile(st, cfg))
    if run.tile.n_lat:
        run.lat = c.fit.lattice.copy()   # (the refined lattice, not the start's)
    _follow(run, cfg.fit_steps, cfg)
    run.opt = _procrustes_adam(run, cfg)
    _refine_runs(st, [run], cfg.steps, cfg)
    seconds = sum(x.seconds for x in cands) + time.perf_counter() - t0
    r = _result(st, [run], cfg, seconds, check=False)
    r.history = _history(st, cands) + r.history
    return r


def _history(stage: _Stage, cands: list) -> list[dict]:
    return [{"start": c.index, "start_score": stage.starts[c.index].score,
             "start_distance": stage.starts[c.index].score, "distance": c.fit.distance,
             "steps": c.fit.steps, "followed": c.followed} for c in cands]


@dataclass(eq=False)
class _Candidate:
    """A start of a group refined in boundary space (:func:`_boundary_run`)."""

    stage: _Stage
    index: int          # of the start in ``stage.starts``
    fit: object         # its BoundaryFit
    followed: bool      # the start crossed itself: a Tutte tile followed it first
    seconds: float


def _boundary_run(stage: _Stage, index: int, cfg: FitConfig) -> _Candidate | None:
    """Start ``index`` of ``stage`` refined in boundary space
    (:func:`~escherkit.fit.boundary.refine_boundary`); a start that crosses itself is
    first followed by a Tutte tile (``cfg.fit_steps`` steps, :func:`_follow`), whose
    outline is simple.  None when no simple outline came of it."""
    t0 = time.perf_counter()
    s = stage.starts[index]
    n_lat = n_lattice_params(stage.group) if cfg.lattice else 0
    lat = _lattice_params_from(stage.kind, s.L) if n_lat else np.zeros(0)
    x = s.x
    followed = not _is_simple(x @ lattice_map(stage.kind, lat).T)
    if followed:
        run = _new_run(stage, s, _Tile(stage, cfg))
        _follow(run, cfg.fit_steps, cfg)
        x = run.solve(lattice=False)[0].reshape(-1, 2)[stage.space.loop]
    fit = refine_boundary(stage.space, stage.kind, x, lat, stage.samples,
                          cfg.boundary_steps, stage.group.area)
    if fit is None:
        return None
    return _Candidate(stage, index, fit, followed, time.perf_counter() - t0)


def _boundary_batch(stages: list[_Stage], cfg: FitConfig, walls: dict | None = None
                    ) -> list[list[_Candidate]]:
    """Every start of each stage refined in boundary space (on ``cfg.workers``
    threads); each stage's candidates, closest first."""
    clock = time.perf_counter()
    jobs = [(i, k) for i, st in enumerate(stages) for k in range(len(st.starts))]
    done = _pool_map(lambda j: _boundary_run(stages[j[0]], j[1], cfg), jobs,
                     cfg.thread_count())
    per = [[] for _ in stages]
    for (i, _), c in zip(jobs, done):
        if c is not None:
            per[i].append(c)
    for cs in per:
        cs.sort(key=lambda c: c.fit.distance)
    if walls is not None:
        walls["explore"] = walls.get("explore", 0.0) + time.perf_counter() - clock
        walls.setdefault("finish", 0.0)
        walls.setdefault("results", 0.0)
    return per


def _fit_batch(stages: list[_Stage], cfg: FitConfig, walls: dict | None = None,
               check: bool = True, pmap=None) -> list[FitResult]:
    """Every start of each stage explored; of all their runs the ``cfg.finish`` closest
    (0: the best of each stage) refined to the end; the best run of each stage as a
    result, checked when ``check``.  The runs are jobs of ``pmap``
    (:func:`~escherkit.fit.workers.worker_pool`; None: a pool of ``cfg.workers`` made
    here), the results are made on threads.  ``walls``: the wall seconds of the
    exploration, the finish and the results are added to it."""
    if pmap is None:
        with worker_pool(cfg.thread_count(), cfg.parallel) as pmap:
            return _fit_batch(stages, cfg, walls, check, pmap)
    walls = {} if walls is None else walls
    clock = [time.perf_counter()]

    def lap(key):
        now = time.perf_counter()
        walls[key] = walls.get(key, 0.0) + now - clock[0]
        clock[0] = now

    jobs = [(i, k) for i, st in enumerate(stages) for k in range(len(st.starts))]
    wait = _longest_first(pmap, _explore_job, [(stages[i], k, cfg) for i, k in jobs],
                          [_cost_rank(stages[i].group.name) for i, _ in jobs], wait=False)
    tiles = [_Tile(st, cfg) for st in stages]   # (meanwhile: this process's meshes)
    done = wait()
    explored = [[] for _ in stages]
    seconds = [0.0] * len(stages)
    for (i, k), (state, t) in zip(jobs, done):
        explored[i].append(_restored(stages[i], k, state, tiles[i]))
        seconds[i] += t
    for runs in explored:
        runs.sort(key=lambda r: r.loss)
    lap("explore")
    # the runs closest after the exploration, over all these groups, go on
    pool = sorted(((r.loss, i, k) for i, runs in enumerate(explored)
                   for k, r in enumerate(runs)), key=lambda t: t[0])
    finish = pool[:cfg.finish] if cfg.finish else [(0.0, i, 0) for i in range(len(stages))]
    rest = cfg.steps - min(cfg.explore_steps, cfg.steps)
    # the longest first (a step's cost differs fourfold between the groups' systems), so
    # that the workers end together
    per_step = [seconds[i] / max(1, sum(r.steps + cfg.fit_steps for r in explored[i]))
                for i in range(len(stages))]
    finish.sort(key=lambda job: -per_step[job[1]])
    done = pmap.map(_finish_job, [(stages[i], _start_index(stages[i], explored[i][k]),
                               _run_state(explored[i][k]), rest, cfg)
                              for _, i, k in finish])
    for (_, i, k), (state, t) in zip(finish, done):
        explored[i][k] = _restored(stages[i], _start_index(stages[i], explored[i][k]), state,
                                   tiles[i])
        seconds[i] += t
    lap("finish")
    results = _pool_map(lambda i: _result(stages[i], explored[i], cfg, seconds[i], check),
                        list(range(len(stages))), cfg.thread_count())
    lap("results")
    return results


def _cost_rank(group: str) -> tuple:
    """A guess at how long a group's jobs take, to hand out the long ones first (the
    workers then end together; the results do not depend on it): hexagons before
    pentagons before squares before triangles, a stretch lattice (12 rotations) first
    among equals."""
    g = get_group(group)
    return (len(_shape_corners(g.corners)), lattice_kind(g) == "stretch")


def _longest_first(pmap, fn, items: list, ranks: list, wait: bool = True):
    """``pmap.map(fn, items)`` with the items of the highest rank handed out first; the
    results in the order of ``items`` (with ``wait=False``: a function that waits for
    them)."""
    order = sorted(range(len(items)), key=lambda j: ranks[j], reverse=True)
    pending = pmap.start(fn, [items[j] for j in order])

    def results():
        out = [None] * len(items)
        for j, r in zip(order, pending()):
            out[j] = r
        return out

    return results() if wait else results


def _start_index(stage: _Stage, run: _Run) -> int:
    """Which of the stage's starts the run began from."""
    return next(k for k, s in enumerate(stage.starts) if s is run.start)
