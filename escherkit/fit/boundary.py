"""Refinement of a tileable boundary in its own space, kept simple by a barrier.

Every boundary that meets a group's boundary conditions is ``x = x0 + N z``
(:class:`~escherkit.fit.escherize.BoundarySpace`); under the lattice map ``A(p)`` the tile's
outline is ``P = x A^T``.  This module moves ``z`` and ``p`` to lower the procrustes
distance of ``P`` to the target (:func:`~escherkit.fit.outline.procrustes_value_grad`),
with no linear system to solve: a step costs a resampling of ``b`` points and a few
``b x b`` distance tables, about a millisecond, where a step of the Tutte refinement
costs a sparse factorisation.

A boundary is a tile only while it is simple (and no longer than
:data:`~escherkit.tile.bounds.MAX_EXTENT_RATIO` times its size under its lattice map): any
simple outline that meets the boundary conditions is the outline of a valid tile (of some
mesh: paper, Theorem 1; the saved tile is that mesh,
:func:`~escherkit.tile.remesh.remesh_outline`, and its weights the inverse,
:func:`~escherkit.tile.inverse.tile_parameters`).  So the refinement starts from a simple
outline and never leaves the simple ones: every trial step whose outline crosses itself is
refused (the line search halves it), and a barrier keeps the outline's non-neighbouring
parts apart before they touch,

    E(z, p) = D(P) + mu sum_{i, j} phi(d_ij / h) + nu mean_j (l_j / mean(l) - s_j)^2,

    phi(t) = -(t - 1)^2 log t  (t < 1, else 0),

over the distances ``d_ij`` of each vertex ``i`` to each edge ``j`` not within
:data:`GAP` edges of it (lengths in units of the square root of the tile's area), ``h``
:data:`BARRIER_WIDTH` times the start's mean edge length, ``mu`` :data:`BARRIER_WEIGHT`
(the barrier of incremental potential contact, Li et al. 2020: zero beyond ``h``, smooth,
infinite at contact); the last term (weight ``nu`` :data:`SPACING_WEIGHT`) keeps each
edge's share ``l_j / mean(l)`` of the outline near its share ``s_j`` at rest, where the
distance alone leaves the vertices free to crowd.  The minimiser is L-BFGS with a
backtracking line search; the sub-sample phase of the outline against the target is
found again every :data:`PHASE_EVERY` steps (the memory then starts anew: the objective moved).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import shapely

from ..tile.bounds import MAX_EXTENT_RATIO
from .outline import best_phase, procrustes_value_grad

__all__ = ["BARRIER_WEIGHT", "BARRIER_WIDTH", "SPACING_WEIGHT", "BoundaryFit", "barrier",
           "lattice_gradient", "lattice_map", "refine_boundary", "spacing"]

BARRIER_WIDTH = 0.5
"""Where the barrier begins: this fraction of the start outline's mean edge length."""
BARRIER_WEIGHT = 3e-3
"""Weight of the barrier against the procrustes distance (distances in units of the
square root of the tile's area)."""
GAP = 2
"""A vertex and the edges within this many edges of it along the outline are not
compared (they meet at a corner of any angle)."""
PHASE_EVERY = 10
"""Steps between two searches of the outline's phase against the target."""
MEMORY = 10
"""Curvature pairs L-BFGS keeps."""
SPACING_WEIGHT = 1e-3
"""Weight of the spacing term: the procrustes distance does not see where along the
outline its vertices lie, and left free they crowd together (a saved tile's rest mesh then
stretches by hundreds to one); the term keeps each edge's share of the outline near its
share at rest."""


def lattice_map(kind: str, p) -> np.ndarray:
    """The lattice map ``A`` (2, 2) of parameters ``p`` for a lattice of ``kind``
    (:func:`~escherkit.groups.lattice.lattice_kind`): "similarity" (any shape)
    ``[[e^s, h], [0, e^-s]]``, "stretch" ``diag(e^s, e^-s)``, otherwise the identity."""
    if kind == "similarity":
        return np.array([[math.exp(p[0]), p[1]], [0.0, math.exp(-p[0])]])
    if kind == "stretch":
        return np.diag([math.exp(p[0]), math.exp(-p[0])])
    return np.eye(2)


def lattice_gradient(kind: str, A: np.ndarray, gA: np.ndarray, n: int) -> np.ndarray:
    """The gradient in the ``n`` lattice parameters from the gradient ``gA`` (2, 2) in
    the map ``A = lattice_map(kind, p)``."""
    g = np.zeros(n)
    if n:
        g[0] = gA[0, 0] * A[0, 0] - gA[1, 1] * A[1, 1]
        if n > 1:
            g[1] = gA[0, 1]
    return g


def _is_simple(P: np.ndarray) -> bool:
    """Whether the closed polygon P (b, 2) has no self-intersection (a tile can only
    follow a simple boundary; simplicity is kept by every linear map)."""
    return bool(shapely.is_simple(shapely.linearrings(P)))


_MASKS: dict = {}


def _pairs(b: int) -> np.ndarray:
    """(b, b) bool: vertex i against edge j (from vertex j to j + 1), the pairs that the
    barrier compares (not within :data:`GAP` edges of each other)."""
    if b not in _MASKS:
        i = np.arange(b)[:, None]
        j = np.arange(b)[None, :]
        diff = (j - i) % b
        _MASKS[b] = (diff > GAP) & (diff < b - GAP - 1)
    return _MASKS[b]


def barrier(P: np.ndarray, h: float) -> tuple[float, np.ndarray | None]:
    """``(value, gradient (b, 2))`` of the barrier ``sum phi(d_ij / h)`` of the closed
    outline P (b, 2) (see the module docs); ``(inf, None)`` where a vertex touches an
    edge it is compared with.

    Only the pairs that may be nearer than ``h`` are measured: vertex ``i`` is farther
    than ``h`` from edge ``j`` when it is farther than ``h + |edge j|`` from the edge's
    first end (one ``b x b`` table of vertex distances, by a matrix product)."""
    b = len(P)
    S = np.roll(P, -1, axis=0) - P                        # edge j: P_j -> P_j+1
    lens = np.sqrt((S ** 2).sum(1))
    sq = (P ** 2).sum(1)
    lim = (h + lens) * (1.0 + 1e-6) + 1e-12 * (1.0 + math.sqrt(float(sq.max())))
    close = (sq[:, None] + sq[None, :] - 2.0 * (P @ P.T)) < (lim ** 2)[None, :]
    ii, jj = np.nonzero(_pairs(b) & close)
    if not len(ii):
        return 0.0, np.zeros_like(P)
    D = P[ii] - P[jj]                                     # vertex i - start of edge j
    Sj = S[jj]
    t = np.clip((D * Sj).sum(1) / np.maximum(lens[jj] ** 2, 1e-300), 0.0, 1.0)
    R = D - t[:, None] * Sj                               # vertex i - its nearest point
    d = np.sqrt((R ** 2).sum(1))
    near = d < h
    if not near.any():
        return 0.0, np.zeros_like(P)
    ii, jj, t, R, d = ii[near], jj[near], t[near], R[near], d[near]
    dn = d / h
    if dn.min() <= 0.0:
        return math.inf, None
    value = float(np.sum(-(dn - 1.0) ** 2 * np.log(dn)))
    dphi = (-2.0 * (dn - 1.0) * np.log(dn) - (dn - 1.0) ** 2 / dn) / h   # d phi / d d
    u = R / d[:, None] * dphi[:, None]                                # d phi / d vertex
    g = np.zeros_like(P)
    for c in range(2):   # the nearest point moves with its edge's two ends
        g[:, c] += np.bincount(ii, u[:, c], minlength=b)
        g[:, c] -= np.bincount(jj, (1.0 - t) * u[:, c], minlength=b)
        g[:, c] -= np.bincount((jj + 1) % b, t * u[:, c], minlength=b)
    return value, g


def spacing(P: np.ndarray, share: np.ndarray) -> tuple[float, np.ndarray]:
    """``(value, gradient (b, 2))`` of ``mean_j (l_j / mean(l) - share_j)^2`` over the
    edges ``l_j`` of the closed outline P (b, 2): how far the edges' shares of the
    outline are from ``share`` (b,) (mean 1)."""
    b = len(P)
    S = np.roll(P, -1, axis=0) - P
    ln = np.maximum(np.sqrt((S ** 2).sum(1)), 1e-300)
    mean = ln.mean()
    u = ln / mean - share
    value = float(np.mean(u ** 2))
    gl = (2.0 / b) * (u / mean - float(np.dot(u, ln)) / (mean * mean * b))   # d / d l_k
    gS = (gl / ln)[:, None] * S
    return value, np.roll(gS, 1, axis=0) - gS


@dataclass
class BoundaryFit:
    """A refined boundary: ``x`` (b, 2) in the group's canonical frame, the lattice
    parameters ``lattice``, the tile's outline ``outline = x @ A^T`` and its procrustes
    distance to the target (against the samples the fit used), after ``steps`` steps."""

    x: np.ndarray
    lattice: np.ndarray
    outline: np.ndarray
    distance: float
    steps: int


class _Objective:
    """E(z, p) of the module docs and its gradient, for one boundary space and target."""

    def __init__(self, space, kind: str, n_lat: int, samples: np.ndarray, scale: float,
                 h: float):
        self.space, self.kind, self.n_lat = space, kind, n_lat
        rest = np.diff(np.append(space.rest_param, 1.0))   # each edge's share at rest
        self.rest_share = rest / rest.mean()
        self.W, self.n = samples, len(samples)
        self.scale, self.h = scale, h
        self.shift = 0.0

    def split(self, v):
        d = len(v) - self.n_lat
        return v[:d], v[d:]

    def outline(self, v):
        z, p = self.split(v)
        x = (self.space.x0 + self.space.N @ z).reshape(-1, 2)
        A = lattice_map(self.kind, p)
        return x, A, x @ A.T

    def __call__(self, v):
        if not np.all(np.isfinite(v)) or (self.n_lat and abs(v[-self.n_lat]) > 30.0):
            return math.inf, None
        x, A, P = self.outline(v)
        # simple, and no longer than a valid tile may be (escherkit.tile.bounds)
        if (float(np.linalg.norm(P.max(0) - P.min(0))) > MAX_EXTENT_RATIO * self.scale
                or not _is_simple(P)):
            return math.inf, None
        bv, bg = barrier(P / self.scale, self.h)
        if not math.isfinite(bv):
            return math.inf, None
        d, gP = procrustes_value_grad(P, self.W, self.n, self.shift)
        sv, sg = spacing(P, self.rest_share)
        gP = gP + (BARRIER_WEIGHT / self.scale) * bg + SPACING_WEIGHT * sg
        gz = self.space.N.T @ (gP @ A).ravel()
        gp = lattice_gradient(self.kind, A, gP.T @ x, self.n_lat)
        return d + BARRIER_WEIGHT * bv + SPACING_WEIGHT * sv, np.concatenate([gz, gp])


def refine_boundary(space, kind: str, x: np.ndarray, lattice: np.ndarray,
                    samples: np.ndarray, steps: int, area: float) -> BoundaryFit | None:
    """The boundary ``x`` (b, 2, canonical frame; on ``space``) and lattice parameters
    ``lattice`` refined ``steps`` L-BFGS steps on the procrustes distance to the target
    ``samples`` (n, 2, centred), kept simple (see the module docs).  ``kind``: the
    lattice's kind; ``area``: the tile's area (the unit of the barrier's lengths).  None
    when the start's outline is not simple."""
    lattice = np.asarray(lattice, dtype=np.float64)
    z = space.N.T @ (np.asarray(x, dtype=np.float64).ravel() - space.x0)
    v = np.concatenate([z, lattice])
    scale = math.sqrt(abs(area))
    P0 = (space.x0 + space.N @ z).reshape(-1, 2) @ lattice_map(kind, lattice).T
    if not _is_simple(P0):
        return None
    h = BARRIER_WIDTH * float(np.linalg.norm(np.roll(P0, -1, 0) - P0, axis=1).mean()) / scale
    f = _Objective(space, kind, len(lattice), samples, scale, h)
    f.shift = best_phase(P0, samples)[1]
    fv, g = f(v)
    if g is None:
        return None
    S, Y = [], []
    done, first = 0, 1.0
    for k in range(steps):
        if k and k % PHASE_EVERY == 0:
            f.shift = best_phase(f.outline(v)[2], samples)[1]
            fv, g = f(v)
            S, Y = [], []
        step = _direction(g, S, Y)
        t, moved = first, None   # (where the last step was cut, the next begins)
        slope = float(step @ g)
        for _ in range(30):
            trial = v + t * step
            ft, gt = f(trial)
            if gt is not None and ft <= fv + 1e-4 * t * slope:
                moved = (trial, ft, gt)
                break
            t *= 0.5
        if moved is None:
            break
        first = min(1.0, 2.0 * t)
        s, y = moved[0] - v, moved[2] - g
        if float(s @ y) > 1e-12 * float(s @ s):
            S.append(s)
            Y.append(y)
            if len(S) > MEMORY:
                S.pop(0)
                Y.pop(0)
        v, fv, g = moved
        done = k + 1
    x, _, P = f.outline(v)
    return BoundaryFit(x, f.split(v)[1].copy(), P, best_phase(P, samples)[0], done)


def _direction(g: np.ndarray, S: list, Y: list) -> np.ndarray:
    """The L-BFGS direction (two-loop recursion); without curvature pairs a short step
    down the gradient (its largest entry 1e-2: lengths of about a tile)."""
    q = g.copy()
    alphas = []
    for s, y in zip(reversed(S), reversed(Y)):
        a = float(s @ q) / float(y @ s)
        alphas.append(a)
        q -= a * y
    if S:
        q *= float(S[-1] @ Y[-1]) / float(Y[-1] @ Y[-1])
    else:
        q *= 1e-2 / max(float(np.abs(g).max()), 1e-300)
    for (s, y), a in zip(zip(S, Y), reversed(alphas)):
        q += (a - float(y @ q) / float(y @ s)) * s
    d = -q
    if float(d @ g) >= 0.0:   # not a descent direction: the gradient's, short
        d = -g * (1e-2 / max(float(np.abs(g).max()), 1e-300))
    return d
