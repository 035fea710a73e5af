"""The other direction of the theorem: Laplacian weights that reproduce a given tile.

For a valid tile every vertex lies strictly inside the fan of its neighbours in the
tiling, so mean-value coordinates (Floater 2003) of the vertex among those neighbours are
positive weights for which the tile solves the harmonic equations (paper, Theorem 1).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from ..groups import isometry as iso
from .bounds import as_numpy
from .tutte import (
    WEIGHT_RANGE,
    circulation_matrix,
    smooth_abs_width,
    theta_from_weights,
    weight_range_bounds,
)

_EPS = 1e-9


def solve_lp(cost, A_eq, lower, upper, solver: str = "choose", options: dict | None = None
             ) -> tuple[np.ndarray | None, str]:
    """``min cost @ x`` subject to ``A_eq @ x = 0`` and ``lower <= x <= upper`` (arrays;
    +-inf where unbounded), by HiGHS: ``(x, message)``, ``x`` None where the program has no
    optimum (infeasible).  ``solver``: HiGHS's "choose" (the default) or "ipm" (the
    interior point method, with crossover to a vertex); ``options``: other HiGHS options
    (tolerances).

    Through ``highspy`` (HiGHS's own bindings, imported in 0.01 s) where it is installed,
    else ``scipy.optimize.linprog``, which bundles the same solver but takes 0.2 s to
    import (scipy.optimize brings scipy.fft, scipy.special and scipy.spatial): most tiles
    need no linear program, and the saved tile of a translation group needs one."""
    cost = np.asarray(cost, dtype=np.float64)
    A = sp.csc_matrix(A_eq, dtype=np.float64)
    lower, upper = (np.broadcast_to(np.asarray(v, dtype=np.float64), cost.shape)
                    for v in (lower, upper))
    try:
        import highspy
    except ImportError:
        highspy = None
    if highspy is not None:
        try:
            return _highspy_lp(highspy, cost, A, lower, upper, solver, options or {})
        except (AttributeError, TypeError):   # bindings of another shape: SciPy's
            pass
    from scipy.optimize import linprog

    method = {"choose": "highs", "ipm": "highs-ipm"}[solver]
    bounds = [(None if not np.isfinite(lo) else lo, None if not np.isfinite(hi) else hi)
              for lo, hi in zip(lower, upper)]
    res = linprog(cost, A_eq=A, b_eq=np.zeros(A.shape[0]), bounds=bounds, method=method,
                  options=options or None)
    return (res.x if res.status == 0 else None), str(res.message)


def _highspy_lp(highspy, cost, A, lower, upper, solver, options):
    inf = highspy.kHighsInf
    h = highspy.Highs()
    h.setOptionValue("output_flag", False)
    h.setOptionValue("solver", solver)
    for key, value in options.items():
        h.setOptionValue(key, value)
    lp = highspy.HighsLp()
    lp.num_col_, lp.num_row_ = A.shape[1], A.shape[0]
    lp.col_cost_ = cost
    lp.col_lower_ = np.where(np.isfinite(lower), lower, -inf)
    lp.col_upper_ = np.where(np.isfinite(upper), upper, inf)
    lp.row_lower_ = lp.row_upper_ = np.zeros(A.shape[0])
    lp.a_matrix_.format_ = highspy.MatrixFormat.kColwise
    lp.a_matrix_.start_ = A.indptr.astype(np.int32)
    lp.a_matrix_.index_ = A.indices.astype(np.int32)
    lp.a_matrix_.value_ = A.data
    h.passModel(lp)
    h.run()
    status = h.getModelStatus()
    if status != highspy.HighsModelStatus.kOptimal:
        return None, h.modelStatusToString(status)
    return np.array(h.getSolution().col_value, dtype=np.float64), "optimal"


def _mvc(center: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Mean-value weights of ``center`` w.r.t. the star ``pts`` (k,2), any order."""
    d = pts - center
    r = np.linalg.norm(d, axis=1)
    ang = np.arctan2(d[:, 1], d[:, 0])
    order = np.argsort(ang)
    a = ang[order]
    gaps = np.diff(np.concatenate([a, a[:1] + 2 * np.pi]))
    if np.any(gaps >= np.pi - 1e-12):
        raise ValueError("vertex is not strictly inside its neighbours: the tile is not valid")
    t = np.tan(gaps / 2)
    w = np.empty(len(pts))
    w[order] = (t + np.roll(t, 1)) / r[order]
    return w


def _interior_mvc(V: np.ndarray, edges: np.ndarray, ptr: np.ndarray, interior: np.ndarray):
    """:func:`_mvc` of every interior vertex among its neighbours at once: returns
    ``(w, done)``, ``w`` (E,) holding the weights of the out-edges of the vertices
    ``done`` (bool per entry of ``interior``: False where two neighbours coincide within
    rounding, left to the ring-by-ring solve).  The same arithmetic as :func:`_mvc`, per
    ring, so the same weights."""
    counts = ptr[interior + 1] - ptr[interior]
    e = np.concatenate([np.arange(ptr[i], ptr[i + 1]) for i in interior]) if len(interior) \
        else np.zeros(0, dtype=np.int64)
    ring = np.repeat(np.arange(len(interior)), counts)
    d = V[edges[e, 1]] - V[edges[e, 0]]
    r = np.linalg.norm(d, axis=1)
    ang = np.arctan2(d[:, 1], d[:, 0])
    order = np.lexsort((ang, ring))                         # each ring by angle
    a, first = ang[order], np.concatenate([[0], np.cumsum(counts)[:-1]])
    last = first + counts - 1
    nxt = np.arange(len(a)) + 1
    nxt[last] = first
    gaps = a[nxt] - a
    gaps[last] = (a[first] + 2 * np.pi) - a[last]
    prev = np.arange(len(a)) - 1
    prev[first] = last
    q = V[edges[e, 1]][order]
    keys = np.round(q / _EPS).astype(np.int64)
    same = np.all(keys == keys[nxt], axis=1)                 # a neighbour met twice
    done = ~np.logical_or.reduceat(same, first) if len(a) else np.zeros(0, dtype=bool)
    bad = (gaps >= np.pi - 1e-12) & np.repeat(done, counts)
    if bad.any():
        raise ValueError("vertex is not strictly inside its neighbours: the tile is not valid")
    t = np.tan(gaps / 2)
    w = np.zeros(len(edges))
    w[e[order]] = (t + t[prev]) / r[order]
    return w, done


def reproducing_weights(system, V) -> tuple[np.ndarray, list[np.ndarray]]:
    """Positive directed-edge weights (E,) for which positions V (n,2) solve ``system``.

    Returns the weights and the groups of edges that share one equation (each group may
    be rescaled by any positive factor without changing the solution).
    """
    V = as_numpy(V)
    mesh, roles = system.mesh, system.roles
    dst = mesh.edges[:, 1]
    ptr = system._out_ptr
    w = np.full(mesh.n_edges, 0.5)
    groups = []

    def out(i):
        return np.arange(ptr[i], ptr[i + 1])

    def solve_ring(center, entries, reflect=None):
        e = np.concatenate([x for x, _ in entries])
        q = np.concatenate([p for _, p in entries])
        if reflect is not None:
            e, q = np.concatenate([e, e]), np.concatenate([q, iso.apply(reflect, q)])
        keys = np.round(q / _EPS).astype(np.int64)
        uniq, inv, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
        inv = inv.ravel()
        first = np.zeros(len(uniq), dtype=np.int64)
        first[inv[::-1]] = np.arange(len(q))[::-1]
        wp = _mvc(center, q[first])
        share = wp[inv] / counts[inv]
        acc = np.zeros(mesh.n_edges)
        np.add.at(acc, e, share)
        ids = np.unique(e)
        w[ids] = acc[ids]
        groups.append(ids)

    wi, done = _interior_mvc(V, mesh.edges, ptr, roles.interior)
    for i, ok in zip(roles.interior, done):
        if ok:
            ids = out(i)
            w[ids] = wi[ids]
            groups.append(ids)
        else:
            solve_ring(V[i], [(out(i), V[dst[out(i)]])])
    for a, b, g in zip(roles.pair_a, roles.pair_b, roles.pair_g):
        gi = iso.inverse(g)
        solve_ring(V[a], [(out(a), V[dst[out(a)]]), (out(b), iso.apply(gi, V[dst[out(b)]]))])
    for i, p0, d in zip(roles.mirror, roles.mirror_point, roles.mirror_dir):
        solve_ring(V[i], [(out(i), V[dst[out(i)]])], reflect=iso.reflection(p0, p0 + d))
    for klass in roles.regular:
        r = klass.members[0]
        entries = [(out(m), iso.apply(iso.inverse(g), V[dst[out(m)]]))
                   for m, g in zip(klass.members, klass.isometries)]
        refl = None
        if klass.mirror is not None:
            refl = iso.reflection(*system.group.side_endpoints(klass.mirror))
        solve_ring(V[r], entries, reflect=refl)
    return w, groups


def harmonic_matrix(system, V) -> sp.csr_matrix:
    """(R, E) ``M`` with ``M @ w = 0`` iff positions V (n,2) solve the harmonic equations of
    ``system`` for weights ``w`` (one row per harmonic equation; ``V`` must satisfy the
    boundary conditions, and then ``system.solve(w) == V`` for any such ``w``)."""
    x = as_numpy(V).reshape(-1)
    nnz = len(system.rows)
    G = sp.csr_matrix((x[system.cols], (system.rows, np.arange(nnz))), shape=(2 * system.n, nnz))
    keep = np.ones(2 * system.n, dtype=bool)
    keep[system.constraint_rows] = False
    return (G @ system.coef).tocsr()[np.nonzero(keep)[0]]


def _feasible(A_eq, n_var, low, high):
    """Weights in ``[low, high]`` (n_var,) that ``A_eq`` takes to 0, or None."""
    # the solver meets the equations to its feasibility tolerance (1e-7 by default, which
    # moves a nearly degenerate vertex by as much): ask for round-off
    x, _ = solve_lp(np.zeros(n_var), A_eq, low, high,
                    options={"primal_feasibility_tolerance": 1e-10,
                             "dual_feasibility_tolerance": 1e-10})
    return x


def reproducing_theta(system, V, low: float | None = None, high: float | None = None,
                      weight_range=None) -> np.ndarray:
    """Parameters theta (E,) of :class:`~escherkit.OrbifoldTutte` (directed) that give V.

    ``weight_range`` (lo, hi) is the embedding's (default the paper's (0.05, 0.95)).
    Each equation's mean-value weights are rescaled into ``[low, high]`` (default: the
    range shrunk by ``lo / 100`` at each end, i.e. [0.0505, 0.9495] for the paper's; at a
    vertex where no weights fit that, by ``lo * 1e-4``, then ``lo * 1e-7``: a tile made by
    weights at the very ends of the range).
    Where their spread is too wide for that (mean-value weights are one choice among
    many), a small linear program per vertex equation looks for other positive weights in
    ``[low, high]`` that the vertex's equation accepts; ValueError ("needs weights beyond
    the range") only when that program is infeasible.
    """

    weight_range = WEIGHT_RANGE if weight_range is None else weight_range
    lo, span = weight_range_bounds(weight_range)
    # the range shrunk by a margin (finite theta); a tile made by weights at the very ends
    # of the range may need a thinner margin at a few vertices
    bounds = [(lo + m * lo if low is None else low, lo + span - m * lo if high is None
               else high) for m in ((0.01, 1e-4, 1e-7) if low is None or high is None
                                    else (0.0,))]
    w, groups = reproducing_weights(system, V)
    w = w.copy()
    M = None
    for ids in groups:
        low0, high0 = bounds[0]
        s = high0 / w[ids].max()
        if w[ids].min() * s >= low0:
            w[ids] *= s
            continue
        if M is None:
            M = harmonic_matrix(system, V).tocsc()
        sub = M[:, ids]
        sub = sub[np.unique(sub.nonzero()[0])]
        for low_, high_ in bounds:
            x = _feasible(sub, len(ids), low_, high_)
            if x is not None:
                break
        if x is None:
            raise ValueError(f"the tile needs weights beyond the range [{low_:.4g}, "
                             f"{high_:.4g}] at "
                             f"one vertex (mean-value spread {w[ids].max() / w[ids].min():.3g}"
                             f"; a linear program found no weights in the range)")
        w[ids] = np.clip(x, low_, high_)
    return theta_from_weights(w, weight_range)


def symmetric_weights(system, V):
    """Positive symmetric weights (``w_ij = w_ji``, each at least 1) for which V solves
    ``system``, from a linear program; ``None`` when there are none."""
    M = harmonic_matrix(system, V)
    rev = system.reverse
    pair = np.minimum(np.arange(len(rev)), rev)
    uniq, idx = np.unique(pair, return_inverse=True)
    T = sp.csr_matrix((np.ones(len(rev)), (np.arange(len(rev)), idx.ravel())),
                      shape=(len(rev), len(uniq)))
    u = _feasible((M @ T).tocsr(), len(uniq), 1.0, np.inf)
    return None if u is None else T @ u


def balanced_weights(system, V, circulation):
    """Balanced drift-free weights for V: ``w >= 1`` with ``w - w_reverse = 2 C phi``
    (``C`` = ``circulation``, see :func:`escherkit.tile.embedding.circulation_matrix``), from a
    linear program.  Returns ``(w, phi)`` or ``None`` when there are none."""
    x, _ = _balanced_program(system, V, circulation)
    E = circulation.shape[0]
    return None if x is None else (x[:E], x[E:])


def _balanced_program(system, V, circulation):
    """The linear program of :func:`balanced_weights`, the smallest such weights:
    ``(x, message)``, ``x`` = (w, phi) or None.  The variables are the directed weights
    (each >= 1: a bound) and phi; the balance is one equation per undirected edge,
    ``w_ij - w_ji = 2 (C phi)_ij`` (``C`` is antisymmetric: the reverse edge's equation is
    the same).  As bounds, HiGHS solves it 2.4x faster than with the 2E rows
    ``a +- c >= 1`` of the symmetric part ``a`` (0.23 s against 0.57 s for a saved tile of
    3,420 edges)."""
    M = harmonic_matrix(system, V)
    E, F = circulation.shape
    rev = system.reverse
    und = np.nonzero(np.arange(E) < rev)[0]
    U = len(und)
    pairs = sp.csr_matrix((np.r_[np.ones(U), -np.ones(U)], (np.r_[np.arange(U), np.arange(U)],
                                                             np.r_[und, rev[und]])), shape=(U, E))
    A = sp.vstack([sp.hstack([M, sp.csr_matrix((M.shape[0], F))]),
                   sp.hstack([pairs, -2.0 * sp.csr_matrix(circulation)[und]])]).tocsr()
    return solve_lp(np.r_[np.ones(E), np.zeros(F)], A, np.r_[np.ones(E), np.full(F, -np.inf)],
                    np.inf, solver="ipm")


def balanced_theta(system, V, circulation, weight_range=None, margin: float = 0.01):
    """The inverse into the balanced form: ``(theta, potential)`` for which
    :class:`~escherkit.OrbifoldTutte` with ``laplacian="balanced"`` (the default of the
    translation groups) gives the tile V.

    The balanced weights are ``w = S + g(c) + c`` with ``S`` the symmetric weights of
    theta, ``c = C @ potential`` and ``g(c) = sqrt(c^2 + d^2) - d`` even, so
    ``(w + w_rev) / 2 = S + g(c)`` and ``(w - w_rev) / 2 = c``.  The linear program of
    :func:`balanced_weights` finds balanced drift-free weights ``w`` that V solves,
    ``w - w_rev = 2 C phi``, with ``min(w_ij, w_ji) >= 1`` and the smallest sum;
    one factor ``s`` then puts every ``S = s (w + w_rev) / 2 - g(s c)`` inside the
    range (the equations are homogeneous in w: ``s w`` gives the same tile).  ValueError
    when the tile needs a wider spread of weights than ``weight_range`` holds.
    """
    weight_range = WEIGHT_RANGE if weight_range is None else weight_range
    lo, span = weight_range_bounds(weight_range)
    hi = lo + span
    E = circulation.shape[0]
    rev = system.reverse
    x, message = _balanced_program(system, V, circulation)
    if x is None:
        raise ValueError("V: expected a valid tile of the group, got one that no balanced "
                         f"drift-free weights reproduce (linear program: {message})")
    w, phi = x[:E], x[E:]
    c = circulation @ phi   # (exactly antisymmetric; w - w_rev meets it to round-off)
    a = 0.5 * (w + w[rev])
    w = a + c        # w_ij = a + c_ij, w_ji = a - c_ij
    # S(s) = s a - g(s c) lies in [s (a - |c|), s a] = [s min(w, w_rev), s a]
    low, high = lo * (1 + margin), hi * (1 - margin)
    s = low / max(float(np.minimum(w, w[rev]).min()), 1e-300)
    if s * float(a.max()) > high:
        raise ValueError(f"the tile needs balanced weights spread {a.max():.3g}:1 beyond "
                         f"the range [{lo:.4g}, {hi:.4g}] ({hi / lo:.3g}:1)")
    sc = s * c
    d = smooth_abs_width(weight_range)
    S = s * a - (np.sqrt(sc * sc + d * d) - d)
    S = np.clip(S, low, high)
    return theta_from_weights(S, weight_range), s * phi


def tile_parameters(embedding, V):
    """Parameters of ``embedding`` (an :class:`~escherkit.OrbifoldTutte`) that give the
    valid tile V (n, 2, in its canonical frame): ``(theta, potential)``, the potential
    ``None`` unless the embedding is balanced.  The one place where a tile is turned back
    into parameters: directed embeddings get :func:`reproducing_theta`, balanced ones
    :func:`balanced_theta`; a symmetric one the balanced inverse's weights when they are
    symmetric (else ValueError)."""
    system, wr = embedding.system, embedding.weight_range
    if embedding.laplacian == "directed":
        return reproducing_theta(system, V, weight_range=wr), None
    if embedding.laplacian == "balanced":
        return balanced_theta(system, V, circulation_matrix(embedding.mesh, embedding.group),
                              wr)
    lo, span = weight_range_bounds(wr)
    u = symmetric_weights(system, V)
    if u is None:
        raise ValueError("V: no symmetric weights reproduce this tile (use laplacian="
                         "'directed' or 'balanced')")
    s = lo * 1.01 / u.min()
    if s * u.max() >= lo + span:
        raise ValueError(f"the tile needs symmetric weights spread {u.max() / u.min():.3g}:1, "
                         f"beyond the range {tuple(wr)}")
    return theta_from_weights(s * u, wr), None
