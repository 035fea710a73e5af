"""Escherization by outline fitting: the tileable shape closest to a target outline.

For one group the search runs in two stages (issue 8, items 3-6):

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
2. **Refinement in the always-valid space.**  The start may self-overlap; it is never
   used as a tile.  Edge parameters theta (weights in a wide range) are fitted so that the
   embedding's boundary follows the start (a vertex-wise loss, well conditioned), then
   theta and the lattice parameters minimise the differentiable procrustes distance to
   the target (:func:`escherkit.fit.outline.procrustes_loss`): every iterate is a valid tile
   (paper, Theorem 1), and a step costs one sparse factorisation and one adjoint solve.

Several starts are refined (the better half of them simple boundaries: the closest
placements often self-intersect, and no tile can follow such a start) and the best by
procrustes distance is kept; every result is checked with :func:`escherkit.check_tile`.
:func:`escherize_groups` gives every group its global start and refines only the groups
whose starts come closest to the target (``FitConfig.refine_groups``).
"""

from __future__ import annotations

import contextlib
import math
import time
from dataclasses import asdict, dataclass, field

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
import torch

from ..groups import get_group, group_names
from ..groups.lattice import lattice_kind, lattice_matrix, n_lattice_params
from ..tile.checks import check_tile
from ..tile.embedding import OrbifoldTutte, tutte_system, weight_range_bounds
from ..tile.mesh import _shape_corners, make_mesh
from .outline import (
    _shift_scores,
    as_outline,
    procrustes_align,
    procrustes_distance,
    procrustes_loss,
    resample_closed,
)
from .saving import is_picture, save_fit

__all__ = ["FitConfig", "FitResult", "boundary_space", "escherize_groups", "fit_group",
           "global_starts", "is_picture", "save_fit", "shape_groups"]


def shape_groups() -> list[str]:
    """Every group whose tile can change shape (all but the four mirror-only ones)."""
    return [g for g in group_names() if not get_group(g).is_rigid]


@dataclass
class FitConfig:
    """Settings of :func:`fit_group` (JSON-serialisable).

    ``weight_range``: Laplacian weights ``lo + (hi - lo) sigmoid(theta)``; wider than the
    paper's (0.05, 0.95) so that thin features (ears, tails) are reachable; every tile is
    still valid (positive weights).
    ``starts``: global starts refined per group, the better half of them simple boundaries
    when ``simple_starts`` (see :func:`global_starts`).
    ``refine_groups``: :func:`escherize_groups` refines only this many groups, those whose
    global starts are closest to the target (0: every group).
    """

    boundary_vertices: int = 64
    mesh_resolution: int | None = None
    n_samples: int = 120
    offsets: int = 32
    rotations: int = 12
    refine_corners: int = 6
    match_vertices: int = 0
    simple_starts: bool = True
    refine_groups: int = 6
    starts: int = 4
    fit_steps: int = 60
    steps: int = 150
    explore_steps: int = 40
    lr: float = 0.15
    lr_lattice: float = 0.02
    lr_end: float = 1.0
    weight_range: tuple = (0.005, 0.995)
    lattice: bool = True
    seed: int = 0

    def __post_init__(self):
        for name in ("boundary_vertices", "n_samples", "offsets", "rotations", "starts"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ValueError(f"{name} must be a positive int, got {v!r}")
        if self.mesh_resolution is not None and (not isinstance(self.mesh_resolution, int)
                                                 or self.mesh_resolution < 3):
            raise ValueError(f"mesh_resolution must be None (from boundary_vertices) or an "
                             f"int >= 3, got {self.mesh_resolution!r}")
        for name in ("fit_steps", "steps", "explore_steps", "refine_corners",
                     "match_vertices", "refine_groups"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 0:
                raise ValueError(f"{name} must be a non-negative int, got {v!r}")
        weight_range_bounds(self.weight_range)  # raises unless 0 < lo < hi, finite
        self.weight_range = tuple(float(x) for x in self.weight_range)

    def resolution_for(self, group) -> int:
        """Mesh resolution: ``mesh_resolution``, or the one whose boundary loop has about
        ``boundary_vertices`` vertices (so that triangles, squares and hexagons cost
        alike)."""
        if self.mesh_resolution is not None:
            return self.mesh_resolution

        k = len(_shape_corners(get_group(group).corners))
        return max(3, round(self.boundary_vertices / k) + 1)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["weight_range"] = list(self.weight_range)
        return d


@dataclass
class FitResult:
    """The best tile of one group for a target.

    ``V`` (n,2) is in the group's canonical frame; the tile is ``V @ A.T`` for the lattice
    map ``A = lattice_matrix(group, lattice_params)``, a valid tile of
    ``get_group(group).deformed(A)``.  ``phi`` turns that tile to the target's orientation.
    """

    group: str
    mesh: object
    theta: np.ndarray
    lattice_params: np.ndarray
    V: np.ndarray
    phi: float
    distance: float
    start_distance: float
    valid: bool
    seconds: float
    config: FitConfig
    history: list = field(default_factory=list)

    @property
    def A(self) -> np.ndarray:
        return lattice_matrix(self.group, torch.as_tensor(self.lattice_params)).numpy()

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

    def project_out(self, v: np.ndarray) -> np.ndarray:
        """Component of v (2b, ...) orthogonal to the free directions N."""
        return v - self.N @ (self.N.T @ v)


def boundary_space(mesh, group) -> BoundarySpace:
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


def _target_at(Wd: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Points of the densely resampled closed outline Wd (M,2) at parameters t in R."""
    M = len(Wd)
    u = np.mod(t, 1.0) * M
    i = np.floor(u).astype(np.int64) % M
    f = (u - np.floor(u))[:, None]
    return (1 - f) * Wd[i] + f * Wd[(i + 1) % M]


def _params_from_corners(space: BoundarySpace, tau: np.ndarray) -> np.ndarray:
    """Loop vertex parameters: corners at ``tau`` (increasing, span < 1), the vertices
    between two corners spread by their rest arc length."""
    b = len(space.loop)
    cp = space.corner_pos
    rp = space.rest_param
    t = np.empty(b)
    c = len(cp)
    for k in range(c):
        i0, i1 = cp[k], cp[(k + 1) % c]
        idx = np.arange(i0, i1 if i1 > i0 else b)
        r0 = rp[i0]
        r1 = rp[i1] if i1 > i0 else 1.0
        t0, t1 = tau[k], tau[k + 1] if k + 1 < c else tau[0] + 1.0
        t[idx] = t0 + (t1 - t0) * (rp[idx] - r0) / (r1 - r0)
    return t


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


def _lattice_np(kind: str, p: np.ndarray) -> np.ndarray:
    if kind == "similarity":
        return np.array([[math.exp(p[0]), p[1]], [0.0, math.exp(-p[0])]])
    if kind == "stretch":
        return np.diag([math.exp(p[0]), math.exp(-p[0])])
    return np.eye(2)


def _start_distance(kind: str, x: np.ndarray, L: np.ndarray, tw: np.ndarray) -> float:
    """Procrustes distance of the start x (b,2), deformed by its lattice map, to the
    target ``tw`` (n,2) (resampled, centred)."""

    A = _lattice_np(kind, _lattice_params_from(kind, L))
    u = resample_closed(x @ A.T, len(tw))
    return float(_shift_scores(u - u.mean(0), tw).min())


def _is_simple(x: np.ndarray) -> bool:
    """Whether the closed polygon x (b,2) has no self-intersection (a tile can only
    follow a simple boundary; simplicity is kept by every linear map)."""
    from shapely.geometry import LinearRing

    return bool(LinearRing(x).is_simple)


def _solve_start(space: BoundarySpace, kind: str, w: np.ndarray, R, tw=None,
                 simple: bool = False):
    """Best tileable boundary for target points w (b,2) matched to the loop vertices:
    returns (score, x (b,2), linear part of Q, q).  The score is the procrustes distance
    of the deformed start to the target ``tw`` when given (scale-free: a start blown up
    along a free direction of the boundary scores badly), else the relative residual.
    ``simple``: a self-intersecting boundary scores infinity (no tile can follow it)."""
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


@dataclass
class Start:
    score: float
    x: np.ndarray        # (b,2) tileable boundary, canonical frame (may self-overlap)
    L: np.ndarray        # linear part of the target -> canonical map
    tau: np.ndarray      # corner parameters along the target
    rotation: float


def global_starts(space: BoundarySpace, kind: str, target: np.ndarray, offsets: int = 32,
                  rotations: int = 12, refine: int = 6, keep: int = 3,
                  match: int = 0, simple: bool = True) -> list[Start]:
    """Corner placements along the target, each solved in closed form; the ``keep`` best
    (refined by coordinate descent on the corners), best first.

    ``simple``: the better half of the starts are boundaries without self-intersection
    (their corner steps may not make one), the rest the closest of any kind: a tile
    follows a simple start closely, while a self-intersecting one, however close to the
    target, often ends far from it."""
    Wd = resample_closed(target, 1024)
    tw = resample_closed(target, 120)
    tw = tw - tw.mean(0)
    cp = space.corner_pos
    base_tau = space.rest_param[cp]
    angles = np.linspace(0, 2 * np.pi, rotations, endpoint=False) if kind == "stretch" \
        else np.zeros(1)
    cands = []
    for ang in angles:
        R = np.array([[math.cos(ang), -math.sin(ang)], [math.sin(ang), math.cos(ang)]])
        for off in np.arange(offsets) / offsets:
            tau = base_tau + off
            w = _target_at(Wd, _params_from_corners(space, tau))
            score, x, L, _ = _solve_start(space, kind, w, R, tw)
            if x is not None:
                cands.append(Start(score, x, L, tau, float(ang)))
    cands.sort(key=lambda s: s.score)

    def distinct(pool, count, chosen=()):
        """The best of ``pool`` that are not near-duplicates (same rotation, neighbouring
        offset) of each other or of ``chosen``."""
        out = list(chosen)
        for s in pool:
            if len(out) == len(chosen) + count:
                break
            if all(abs(s.rotation - c.rotation) > 1e-9 or
                   abs(((s.tau[0] - c.tau[0] + 0.5) % 1.0) - 0.5) > 1.5 / offsets
                   for c in out):
                out.append(s)
        return out[len(chosen):]

    def refined(chosen, simple_only):
        out = [_refine_corners(space, kind, Wd, s, refine, 0.5 / offsets, match,
                               math.pi / len(angles) if kind == "stretch" else 0.0, tw,
                               simple_only) for s in chosen]
        return sorted(out, key=lambda s: s.score)

    if not simple:
        return refined(distinct(cands, 2 * keep), False)[:keep]
    # the better half of the starts simple, the rest the best of any kind
    n_simple = (keep + 1) // 2
    simple_pool = (s for s in cands if _is_simple(s.x))  # tested only until enough
    first = refined(distinct(simple_pool, 2 * n_simple), True)[:n_simple]
    rest = refined(distinct(cands, 2 * (keep - len(first)), first), False)
    return sorted(first + rest[:keep - len(first)], key=lambda s: s.score)


def _refine_corners(space, kind, Wd, s: Start, rounds: int, step: float,
                    match: int = 0, angle_step: float = 0.0, tw=None,
                    simple: bool = False) -> Start:
    """Coordinate descent on the corner parameters (and, for the stretch lattices, the
    rotation before the stretch), halving the steps when nothing improves."""
    def rot(a):
        return np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])

    best = s
    c = len(best.tau)
    for _ in range(rounds):
        improved = False
        for k in range(c + (1 if angle_step > 0 else 0)):
            for d in (-1.0, 1.0, -2.0, 2.0):
                tau, ang = best.tau.copy(), best.rotation
                if k < c:
                    tau[k] += d * step
                else:
                    ang += d * angle_step
                ext = np.concatenate([tau, [tau[0] + 1.0]])
                if np.any(np.diff(ext) <= 1e-3):
                    continue
                w = _target_at(Wd, _params_from_corners(space, tau))
                score, x, L, _ = _solve_start(space, kind, w, rot(ang), tw, simple)
                if score < best.score:
                    best = Start(score, x, L, tau, ang)
                    improved = True
        if not improved:
            step *= 0.5
            angle_step *= 0.5
    return _match_vertices(space, kind, Wd, best, rot(best.rotation), match, tw)


def _match_vertices(space, kind, Wd, s: Start, R, iters: int, tw=None) -> Start:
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
    """Run torch on one thread inside: the tensors here are small (thousands of entries)
    and intra-op threads only add synchronisation, which costs milliseconds per op (10x
    the work) on a busy machine."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(threads)


def fit_group(target, group: str, config: FitConfig | None = None) -> FitResult:
    """The best tile of ``group`` for the target outline (m,2) (see the module docs)."""
    with single_thread():
        cfg = config or FitConfig()
        return _refine_fit(_global_stage(as_outline(target, "target"), group, cfg), cfg)


@dataclass
class _Stage:
    """A group's global start, before the refinement."""

    group: object
    target: np.ndarray
    mesh: object
    space: BoundarySpace
    kind: str
    starts: list
    seconds: float

    @property
    def score(self) -> float:
        return min((s.score for s in self.starts), default=np.inf)

    @property
    def score_or_none(self) -> float | None:
        """:attr:`score` for a table (JSON has no infinity: None when no start)."""
        return float(self.score) if np.isfinite(self.score) else None


def _global_stage(target: np.ndarray, group: str, cfg: FitConfig) -> _Stage:
    t0 = time.perf_counter()
    g = get_group(group)
    if g.is_rigid:
        raise ValueError(f"group {g.name} has only mirrors: its tile cannot change shape; "
                         f"expected one of {', '.join(shape_groups())}")
    mesh = make_mesh(g, cfg.resolution_for(g))
    kind = lattice_kind(g) if cfg.lattice else "none"
    space = boundary_space(mesh, g)
    starts = global_starts(space, kind, target, cfg.offsets, cfg.rotations,
                           cfg.refine_corners, cfg.starts, cfg.match_vertices,
                           cfg.simple_starts)
    return _Stage(g, target, mesh, space, kind, starts, time.perf_counter() - t0)


def _refine_fit(stage: _Stage, cfg: FitConfig) -> FitResult:

    t0 = time.perf_counter() - stage.seconds
    g, target, mesh, space, kind, starts = (stage.group, stage.target, stage.mesh,
                                            stage.space, stage.kind, stage.starts)
    # the embedding's own weights in the fit's range (for translation groups the balanced
    # Laplacian, whose face potential stays zero here: the symmetric weights)
    emb = OrbifoldTutte(mesh, g, weight_range=cfg.weight_range)
    emb.requires_grad_(False)
    loop = torch.from_numpy(space.loop)
    W = torch.from_numpy(resample_closed(target, cfg.n_samples))
    W = W - W.mean(0)
    n_lat = n_lattice_params(g)
    def solve(theta):
        return emb(theta)

    runs = []
    for s in starts:
        theta = torch.zeros(mesh.n_edges, dtype=torch.float64, requires_grad=True)
        lat0 = _lattice_params_from(kind, s.L) if (cfg.lattice and n_lat) else np.zeros(n_lat)
        lat = torch.tensor(lat0, dtype=torch.float64, requires_grad=bool(n_lat))
        xs = torch.from_numpy(s.x)
        scale2 = float(((xs - xs.mean(0)) ** 2).sum(1).mean())
        opt = torch.optim.Adam([theta], lr=cfg.lr)
        for k in range(cfg.fit_steps):  # follow the start's boundary, vertex by vertex
            opt.param_groups[0]["lr"] = cfg.lr * (1.0 - (1.0 - cfg.lr_end) * k / max(
                cfg.fit_steps, 1))
            opt.zero_grad()
            loss = ((solve(theta)[loop] - xs) ** 2).sum(1).mean() / scale2
            loss.backward()
            opt.step()
        params = [{"params": [theta], "lr": cfg.lr}]
        if n_lat and cfg.lattice:
            params.append({"params": [lat], "lr": cfg.lr_lattice})
        runs.append({"start": s, "theta": theta, "lat": lat, "opt": torch.optim.Adam(params),
                     "rates": [p["lr"] for p in params],
                     "shift": None, "loss": np.inf, "steps": 0})

    def refine(run, steps):
        loss = torch.tensor(run["loss"])
        for _ in range(steps):
            # Adam's steps do not shrink with the gradient: the rates may decay linearly
            # to ``lr_end`` of their start over the run
            decay = 1.0 - (1.0 - cfg.lr_end) * run["steps"] / max(cfg.steps, 1)
            for group_, base in zip(run["opt"].param_groups, run["rates"]):
                group_["lr"] = base * decay
            run["opt"].zero_grad()
            P = solve(run["theta"])[loop] @ lattice_matrix(g, run["lat"]).T
            recompute = run["steps"] % 5 == 0 or run["shift"] is None
            loss, run["shift"] = procrustes_loss(P, W, cfg.n_samples,
                                                 shift=None if recompute else run["shift"])
            loss.backward()
            run["opt"].step()
            run["steps"] += 1
        run["loss"] = float(loss.detach())

    # every start a little, then the most promising one to the end
    explore = min(cfg.explore_steps, cfg.steps)
    for run in runs:
        refine(run, explore)
    runs.sort(key=lambda r: r["loss"])
    refine(runs[0], cfg.steps - explore)
    history = []
    best = None
    for si, run in enumerate(runs):
        with torch.no_grad():
            V = solve(run["theta"])
            A = lattice_matrix(g, run["lat"])
            tile = (V @ A.T).numpy()
        dist = procrustes_distance(tile[space.loop], target, cfg.n_samples)
        start_dist = procrustes_distance(run["start"].x @ A.numpy().T, target, cfg.n_samples)
        history.append({"start": si, "start_score": run["start"].score,
                        "start_distance": start_dist, "distance": dist, "steps": run["steps"]})
        if best is None or dist < best[0]:
            best = (dist, run["theta"].detach().clone(), run["lat"].detach().clone(),
                    V.numpy().copy(), start_dist)
    dist, theta, lat, V, start_dist = best
    report = check_tile(mesh, g, V)

    A = lattice_matrix(g, lat).numpy()
    phi = procrustes_align((V @ A.T)[space.loop], target, cfg.n_samples)["rotation"]
    return FitResult(g.name, mesh, theta.numpy(), lat.numpy(), V, phi, dist, start_dist,
                     report.ok, time.perf_counter() - t0, cfg, history)


def escherize_groups(target, groups=None, config: FitConfig | None = None,
                     progress=None) -> tuple[FitResult, list[dict]]:
    """Fit every group of ``groups`` (default :func:`shape_groups`); the best valid one by
    procrustes distance and a table row per group (group, distance, valid, seconds).

    Every group gets its global start; only the ``config.refine_groups`` groups whose
    starts are closest to the target (``start_score``, the ranking) are refined (the
    winner's start ranks among the first few), the others keep ``distance`` None and
    ``refined`` False in the table.  If none of those gives a valid tile, the next ones
    are refined.
    """
    cfg = config or FitConfig()
    groups = shape_groups() if groups in (None, "auto") else list(groups)
    if not groups:
        raise ValueError("groups: expected at least one group name, got none")
    target = as_outline(target, "target")
    with single_thread():
        stages = [_global_stage(target, name, cfg) for name in groups]
        order = sorted(range(len(stages)), key=lambda i: stages[i].score)
        quota = cfg.refine_groups or len(stages)
        rows: dict[int, dict] = {}
        best = None
        for rank, i in enumerate(order):
            if rank >= quota and best is not None:
                break
            r = _refine_fit(stages[i], cfg)
            rows[i] = {"group": r.group, "distance": r.distance, "valid": r.valid,
                       "start_score": stages[i].score_or_none,
                       "start_distance": r.start_distance,
                       "seconds": r.seconds, "refined": True}
            if progress is not None:
                progress(rows[i])
            if r.valid and (best is None or r.distance < best.distance):
                best = r
    for i, st in enumerate(stages):
        if i not in rows:
            rows[i] = {"group": st.group.name, "distance": None, "valid": None,
                       "start_score": st.score_or_none, "start_distance": st.score_or_none,
                       "seconds": st.seconds, "refined": False}
            if progress is not None:
                progress(rows[i])
    table = [rows[i] for i in range(len(stages))]
    if best is None:
        raise RuntimeError("no group gave a valid tile for this target: "
                           + ", ".join(f"{row['group']}" for row in table))
    return best, table
