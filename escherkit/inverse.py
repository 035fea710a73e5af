"""The other direction of the theorem: Laplacian weights that reproduce a given tile.

For a valid tile every vertex lies strictly inside the fan of its neighbours in the
tiling, so mean-value coordinates (Floater 2003) of the vertex among those neighbours are
positive weights for which the tile solves the harmonic equations (paper, Theorem 1).
"""

from __future__ import annotations

import numpy as np

from .checks import _as_numpy
from .groups import isometry as iso

_EPS = 1e-9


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


def reproducing_weights(system, V) -> tuple[np.ndarray, list[np.ndarray]]:
    """Positive directed-edge weights (E,) for which positions V (n,2) solve ``system``.

    Returns the weights and the groups of edges that share one equation (each group may
    be rescaled by any positive factor without changing the solution).
    """
    V = _as_numpy(V)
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

    for i in roles.interior:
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


def reproducing_theta(system, V, low: float | None = None, high: float | None = None,
                      weight_range=None) -> np.ndarray:
    """Parameters theta (E,) of :class:`~escherkit.OrbifoldTutte` (directed) that give V.

    ``weight_range`` (lo, hi) is the embedding's (default the paper's (0.05, 0.95)).
    Each equation's weights are rescaled into ``[low, high]`` (default: the range shrunk
    by ``lo / 100`` at each end, i.e. [0.0505, 0.9495] for the paper's);
    raises ValueError when their spread is too wide for the range.
    """
    from .embedding import WEIGHT_RANGE, theta_from_weights, weight_range_bounds

    weight_range = WEIGHT_RANGE if weight_range is None else weight_range
    lo, span = weight_range_bounds(weight_range)
    low = lo + 0.01 * lo if low is None else low
    high = lo + span - 0.01 * lo if high is None else high
    w, groups = reproducing_weights(system, V)
    w = w.copy()
    for ids in groups:
        s = high / w[ids].max()
        if w[ids].min() * s < low:
            raise ValueError(f"weight spread {w[ids].max() / w[ids].min():.3g} exceeds "
                             f"{high / low:.3g}; the tile needs weights beyond "
                             f"[{lo:.4g}, {lo + span:.4g}]")
        w[ids] *= s
    return theta_from_weights(w, weight_range)
