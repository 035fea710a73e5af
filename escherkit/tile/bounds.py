"""Float64 bounds of a valid tile and the small measures they are stated in.

A tile of the exact theorem is valid for any positive weights; a stored tile is valid
only while float64 can still hold it: no triangle too thin to know its sign
(:data:`MIN_AREA_RATIO`), no tile stretched into a thread (:data:`MAX_EXTENT_RATIO`).
The embedding's step guard and :func:`escherkit.check_tile` both judge by these.
"""

from __future__ import annotations

import numpy as np

from ..groups import GroupSpec, get_group
from .mesh import TileMesh


def as_numpy(V) -> np.ndarray:
    """``V`` as an (n, 2) finite float64 array (from a tensor or anything array-like)."""
    if hasattr(V, "detach"):
        V = V.detach().cpu().numpy()
    if np.iscomplexobj(V):  # float64 would keep the real part only, silently
        raise ValueError(f"V: expected real positions, got a complex array "
                         f"({np.asarray(V).dtype})")
    try:
        V = np.asarray(V, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"V: expected an (n, 2) array of numbers, got "
                         f"{type(V).__name__}") from None
    if V.ndim != 2 or V.shape[1] != 2:
        raise ValueError(f"V: expected shape (n, 2), got {V.shape}")
    if not np.all(np.isfinite(V)):
        raise ValueError("V: expected finite values, got NaN or inf entries")
    return V


def signed_areas(V, F) -> np.ndarray:
    """(m,) signed areas of triangles F (m,3) at positions V (n,2); positive = CCW."""
    V = as_numpy(V)
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    return 0.5 * ((b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1])
                  - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0]))


def triangle_angles(V, F, signed: bool = False) -> np.ndarray:
    """(m, 3) interior angles in radians of triangles ``F`` (m, 3) at ``V`` (n, 2), at their
    three corners; ``signed``: negative on a clockwise (folded) triangle."""
    V = as_numpy(V)
    F = np.asarray(F)
    out = np.empty((len(F), 3))
    for k in range(3):
        a, b, c = V[F[:, k]], V[F[:, (k + 1) % 3]], V[F[:, (k + 2) % 3]]
        u, w = b - a, c - a
        cross = u[:, 0] * w[:, 1] - u[:, 1] * w[:, 0]
        out[:, k] = np.arctan2(cross if signed else np.abs(cross), (u * w).sum(axis=1))
    return out


MIN_AREA_RATIO = 1e-9
"""Smallest triangle a valid tile may have, relative to the mean triangle ``area / #faces``.

Why this figure: the solve's positions are accurate to about ``delta = 1e-13`` of the
tile's size ``s`` (measured residuals and one step of refinement in extended precision
give 1e-15 to 1e-13), so a triangle's area is known to about ``delta * s * h`` with ``h
<= s / resolution`` its longest edge; against a mean triangle ``s^2 / (2 resolution^2)``
that is a relative error of ``2 delta resolution``, 6e-12 at resolution 30 and 2e-11 at
100.  Below 1e-9 the sign of a triangle is no longer certain in float64 (in the exact
theorem every such tile is valid; the stored tile may not be).  A tile whose smallest
triangle is below it is invalid (:attr:`TileReport.min_area_ratio`).
"""


MAX_EXTENT_RATIO = 1000.0
"""Largest tile a valid tile may be, as its bounding-box diagonal over the square root of
its area: positions are accurate relative to the tile's size, so a tile stretched into a
thread (saturated weights can make a 22x/hexagon tile 10^5 long and 10^-5 thick) loses
its thickness to round-off, and no picture or check can cover its lattice cell (beyond
1000 a cell needs tens of thousands of copies)."""


def extent_ratio(group: GroupSpec | str, V) -> float:
    """The tile's bounding-box diagonal over ``sqrt(area)`` of ``group``'s tile (1.4 for a
    square; at most :data:`MAX_EXTENT_RATIO` for a valid tile)."""
    V = as_numpy(V)
    return float(np.linalg.norm(np.ptp(V, axis=0)) / np.sqrt(abs(get_group(group).area)))


def representable_margin(mesh: TileMesh, V) -> float:
    """:func:`min_area_ratio`, or 0 for a tile beyond :data:`MAX_EXTENT_RATIO`: the
    tile's margin in float64 (representable when at least :data:`MIN_AREA_RATIO`)."""
    if extent_ratio(mesh.group, V) > MAX_EXTENT_RATIO:
        return 0.0
    return min_area_ratio(mesh, V)


def min_area_ratio(mesh: TileMesh, V) -> float:
    """Smallest signed triangle area of V over the mean triangle area (tile area / #faces).

    At least :data:`MIN_AREA_RATIO` for a tile that float64 represents faithfully.
    """
    areas = signed_areas(V, mesh.faces)
    return float(areas.min() / (get_group(mesh.group).area / len(areas)))
