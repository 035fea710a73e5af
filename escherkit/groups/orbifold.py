"""The orbifold points of a basic tile: which corners are one point, and which are
singular (cone points, mirror corners) or regular."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import isometry as iso


@dataclass(frozen=True, eq=False)
class CornerClass:
    """Corners of the basic tile that are one point of the orbifold.

    ``members[k]`` sits at ``isometries[k](v_rep)`` with ``rep = members[0]``.  A class is
    *singular* (a cone point or a mirror corner, total angle below 2 pi, or below pi on a
    mirror): it is fixed.  A *regular* class (total angle 2 pi, or pi on a mirror) moves:
    it obeys the glued harmonic equation like any other vertex.
    """

    members: tuple
    isometries: np.ndarray    # (c, 2, 3)
    angle: float              # total interior angle, radians
    mirror: int | None        # a mirror side through the representative, if any
    singular: bool


def corner_classes(group) -> list[CornerClass]:
    """Group the corners of ``group``'s basic tile into points of the orbifold."""
    k = group.n_sides
    links = {c: [] for c in range(k)}
    for p in group.pairings:
        a0, a1, b0, b1 = p.a, (p.a + 1) % k, p.b, (p.b + 1) % k
        for u, v in ((a0, b0), (a1, b1)) if p.reverses_orientation else ((a0, b1), (a1, b0)):
            links[u].append((v, p.g))
            links[v].append((u, iso.inverse(p.g)))
    mirror_sides = set(group.mirrors)
    C = group.corners
    seen, out = set(), []
    for c0 in range(k):
        if c0 in seen:
            continue
        G = {c0: iso.IDENTITY}
        stack = [c0]
        while stack:
            u = stack.pop()
            for v, g in links[u]:
                if v not in G:
                    G[v] = iso.compose(g, G[u])
                    stack.append(v)
        seen |= set(G)
        on_mirror = [c for c in G if (c in mirror_sides or (c - 1) % k in mirror_sides)]
        mirror_corner = any(c in mirror_sides and (c - 1) % k in mirror_sides for c in G)
        total = float(sum(_interior_angle(C, c) for c in G))
        full = np.pi if on_mirror else 2 * np.pi
        singular = mirror_corner or total < full - 1e-6
        rep = on_mirror[0] if on_mirror else c0
        # re-base the isometries on the representative
        base = iso.inverse(G[rep])
        members = [rep] + sorted(c for c in G if c != rep)
        isos = np.stack([iso.compose(G[c], base) for c in members])
        mside = None
        if on_mirror:
            mside = rep if rep in mirror_sides else (rep - 1) % k
        out.append(CornerClass(tuple(members), isos, total, mside, bool(singular)))
    return out


def _interior_angle(C: np.ndarray, c: int) -> float:
    k = len(C)
    u, w = C[(c + 1) % k] - C[c], C[c - 1] - C[c]
    ang = np.arctan2(u[0] * w[1] - u[1] * w[0], u @ w)
    return float(ang if ang > 0 else ang + 2 * np.pi)


def translation_symmetries(group) -> np.ndarray:
    """(d, 2) orthonormal directions along which translating the whole tile keeps every
    boundary condition (d = 0, 1 or 2).  Such a group needs a gauge: one point pinned."""
    if any(cc.singular for cc in corner_classes(group)):
        return np.zeros((0, 2))
    mats = [p.g[:, :2] - np.eye(2) for p in group.pairings]
    mats += [r[:, :2] - np.eye(2) for r in group.mirror_reflections()]
    if not mats:
        return np.eye(2)
    _, sv, vt = np.linalg.svd(np.concatenate(mats))
    rank = int(np.sum(sv > 1e-9))
    return vt[rank:]
