"""How well a tile's mesh and its texture map are shaped, and a clean interior for a tile.

Measures (issue 20; :mod:`escherkit.metrics` re-exports them):

- :func:`sliver_share`: the share of the tile's triangles with an angle under 5 degrees.
- :func:`texture_stretch`: per triangle the ratio ``s1 / s2 >= 1`` of the singular values of
  the linear map from the triangle in texture pixels (``vt`` times the texture's size) to
  the tile triangle; its mean weighted by the tile's area, and the share of the tile's
  area where it exceeds 4.
- :func:`colour_error`: the textured tile against the picture at the aligned points.

The clean interior (:func:`clean_interior`) re-places the interior vertices of a valid tile
with its boundary held: it minimises a distortion energy of the map from the mesh's rest
triangles (its regular triangulation) to the tile's, which is infinite on a degenerate or
folded triangle, by Newton steps (each triangle's Hessian projected onto the positive
semi-definite cone) whose length never lets a triangle reach zero area.  Started from a
valid tile, every iterate is a tile with no folded triangle and the same boundary, hence
valid for the whole tiling, and the theorem's other direction gives its weights
(:func:`escherkit.tile.inverse.tile_parameters`).  The same minimiser, with every vertex
free and the boundary pulled towards given points, maps the tile into a picture
(:func:`fit_map`).  Where no valid start exists in float64 (a Tutte embedding crowds a long
thin spike of the tile exponentially into the side it starts from, until its triangles
fold by round-off), :func:`untangle` finds a fold-free map from a folded start.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from .bounds import as_numpy, signed_areas, triangle_angles
from .mesh import make_mesh

__all__ = ["SLIVER_DEGREES", "clean_interior", "colour_error", "fit_map", "mesh_quality",
           "sample_texture", "sliver_share", "texture_stretch", "untangle"]

#: A triangle with an angle below this many degrees is a sliver.
SLIVER_DEGREES = 5.0
#: Texture stretch above which a triangle's area counts as stretched.
STRETCH_LIMIT = 4.0


# ------------------------------------------------------------------------------ measures
def sliver_share(V, F, degrees: float = SLIVER_DEGREES) -> float:
    """Share of the triangles ``F`` (m, 3) at ``V`` (n, 2) with an angle under ``degrees``
    (a folded or degenerate triangle counts as one)."""
    V, F = as_numpy(V), np.asarray(F)
    ang = triangle_angles(V, F, signed=True)
    bad = (ang.min(axis=1) < math.radians(degrees)) | (signed_areas(V, F) <= 0)
    return float(bad.mean()) if len(F) else 0.0


def _jacobians(src: np.ndarray, dst: np.ndarray, F: np.ndarray) -> np.ndarray:
    """(m, 2, 2) linear parts of the affine maps taking triangle ``src[F]`` to ``dst[F]``."""
    S = np.stack([src[F[:, 1]] - src[F[:, 0]], src[F[:, 2]] - src[F[:, 0]]], axis=2)
    D = np.stack([dst[F[:, 1]] - dst[F[:, 0]], dst[F[:, 2]] - dst[F[:, 0]]], axis=2)
    return D @ np.linalg.inv(S)


def texture_stretch(V, F, uv, texture_shape) -> dict:
    """Stretch of the texture map: ``{"mean", "above_4", "max"}``.

    Parameters
    ----------
    V : (n, 2) tile positions
    F : (m, 3) triangles, counter-clockwise on the tile
    uv : (n, 2) texture coordinates in [0, 1] (OBJ ``vt``: u right, v up)
    texture_shape : (height, width) of the texture in pixels

    Per triangle the ratio ``s1 / s2`` of the singular values of the map from the triangle
    in texture pixels to the tile triangle (1: a similarity; infinite for a triangle that
    is degenerate in either); ``mean`` weighted by the tile's area, ``above_4`` the share of
    the tile's area where it exceeds 4, ``max`` the largest.
    """
    V, F = as_numpy(V), np.asarray(F)
    h, w = texture_shape
    px = as_numpy(uv) * np.array([w, h], dtype=np.float64)
    area = np.abs(signed_areas(V, F))
    ok = (np.abs(signed_areas(px, F)) > 0) & (area > 0)
    ratio = np.full(len(F), np.inf)
    if ok.any():
        s = np.linalg.svd(_jacobians(px, V, F[ok]), compute_uv=False)
        ratio[ok] = s[:, 0] / s[:, 1]
    total = area.sum()
    finite = np.isfinite(ratio)
    mean = float((ratio[finite] * area[finite]).sum() / total) if finite.all() else math.inf
    return {"mean": mean, "above_4": float(area[ratio > STRETCH_LIMIT].sum() / total),
            "max": float(ratio.max())}


def sample_texture(texture, uv) -> np.ndarray:
    """Bilinear texture look-up: (k, C) colours of ``texture`` (C, H, W) in [0, 1] at ``uv``
    (k, 2) (OBJ convention: v up, (0, 0) the bottom-left corner, the border repeated)."""
    tex = np.asarray(texture, dtype=np.float64)
    C, H, W = tex.shape
    uv = np.asarray(uv, dtype=np.float64)
    x = np.clip(uv[:, 0] * W - 0.5, 0.0, W - 1.0)
    y = np.clip((1.0 - uv[:, 1]) * H - 0.5, 0.0, H - 1.0)
    x0, y0 = np.floor(x).astype(np.int64), np.floor(y).astype(np.int64)
    x1, y1 = np.minimum(x0 + 1, W - 1), np.minimum(y0 + 1, H - 1)
    fx, fy = x - x0, y - y0
    out = (tex[:, y0, x0] * (1 - fx) * (1 - fy) + tex[:, y0, x1] * fx * (1 - fy)
           + tex[:, y1, x0] * (1 - fx) * fy + tex[:, y1, x1] * fx * fy)
    return out.T


def _area_samples(V: np.ndarray, F: np.ndarray, per_face: int):
    """Points spread over the triangles: (face index (k,), barycentric (k, 3)), the same
    ``per_face`` points of a regular pattern in every triangle (each point stands for an
    equal share of its triangle's area)."""
    q = max(1, int(math.ceil((math.sqrt(8 * per_face + 1) - 1) / 2)))
    bary = []
    for i in range(q):
        for j in range(q - i):
            bary.append(((i + 1 / 3) / q, (j + 1 / 3) / q))
            if i + j < q - 1:
                bary.append(((i + 2 / 3) / q, (j + 2 / 3) / q))
    b = np.array(bary)
    b = np.c_[1 - b.sum(axis=1), b]
    faces = np.repeat(np.arange(len(F)), len(b))
    return faces, np.tile(b, (len(F), 1))


def colour_error(mesh_faces, V, uv, texture, picture, align, per_face: int = 16,
                 background=1.0) -> float:
    """Colour error of a textured tile against its picture (issue 20), in [0, 1].

    Points spread over the tile's area (``per_face`` per triangle) are looked up in the
    tile's texture and in ``picture`` at the aligned point ``align(p)`` (the similarity
    that puts the tile's outline best onto the picture's outline, into the picture's
    pixel frame: x right, y up, the picture spanning ``[0, W] x [-H, 0]``); the mean
    absolute difference per channel, weighted by area.  ``picture`` (C, H, W) in [0, 1]
    with C = 1, 3 or 4 (the last channel then is the alpha, composited onto
    ``background``); grey is compared with colour channel by channel.  0: the picture
    itself.
    """
    F = np.asarray(mesh_faces)
    V = as_numpy(V)
    faces, bary = _area_samples(V, F, per_face)
    tri = F[faces]
    p = np.einsum("kj,kjd->kd", bary, V[tri])
    t = np.einsum("kj,kjd->kd", bary, as_numpy(uv)[tri])
    weight = np.abs(signed_areas(V, F))[faces]
    tile = sample_texture(texture, t)
    pic = np.asarray(picture, dtype=np.float64)
    H, W = pic.shape[-2:]
    q = np.asarray(align(p), dtype=np.float64)
    seen = sample_texture(pic, np.c_[q[:, 0] / W, 1.0 + q[:, 1] / H])
    if pic.shape[0] in (2, 4):  # alpha: composite the picture onto the background
        a = seen[:, -1:]
        seen = seen[:, :-1] * a + background * (1 - a)
    if tile.shape[1] != seen.shape[1]:
        tile = np.broadcast_to(tile, (len(tile), max(tile.shape[1], seen.shape[1])))
        seen = np.broadcast_to(seen, tile.shape)
    err = np.abs(tile - seen).mean(axis=1)
    return float((err * weight).sum() / weight.sum())


def mesh_quality(mesh, V, uv=None, texture_shape=None) -> dict:
    """``{"slivers", "smallest_angle_degrees"}`` of the tile, and with ``uv`` and
    ``texture_shape`` its ``{"stretch", "stretch_above_4", "stretch_max"}``."""
    V = as_numpy(V)
    ang = triangle_angles(V, mesh.faces, signed=True)
    out = {"slivers": sliver_share(V, mesh.faces),
           "smallest_angle_degrees": float(np.degrees(ang.min()))}
    if uv is not None:
        s = texture_stretch(V, mesh.faces, uv, texture_shape)
        out.update(stretch=s["mean"], stretch_above_4=s["above_4"], stretch_max=s["max"])
    return out


# --------------------------------------------------------------------------- the energy
_K = np.zeros((4, 4))
_K[0, 3] = _K[3, 0] = 1.0
_K[1, 2] = _K[2, 1] = -1.0


def _untangle_terms(j: np.ndarray, eps: float, hessian: bool):
    """Per-triangle energy (m,), gradient (m, 4) and PSD-projected Hessian (m, 4, 4) of
    ``(|J|^2 + det J^2 + 1) / chi(det J)`` with ``chi(D) = (D + sqrt(eps^2 + D^2)) / 2``
    (finite for a folded triangle; :func:`untangle`)."""
    a, b, c, d = j.T
    D = a * d - b * c
    gd = np.stack([d, -c, -b, a], axis=1)
    root = np.sqrt(eps * eps + D * D)
    chi = 0.5 * (D + root)
    neg = D < 0                        # (chi without the cancellation of D + root)
    chi[neg] = 0.5 * eps * eps / (root[neg] - D[neg])
    c1 = 0.5 * (1.0 + D / root)        # chi'
    N = (j * j).sum(axis=1) + D * D + 1.0
    gN = 2 * j + 2 * D[:, None] * gd
    e = N / chi
    g = gN / chi[:, None] - (N * c1 / chi ** 2)[:, None] * gd
    if not hessian:
        return e, g, None
    c2 = 0.5 * eps * eps / root ** 3   # chi''
    outer = gd[:, :, None] * gd[:, None, :]
    cross = gN[:, :, None] * gd[:, None, :]
    cross = cross + cross.transpose(0, 2, 1)
    HN = 2 * np.eye(4)[None] + 2 * outer + 2 * D[:, None, None] * _K
    H = (HN / chi[:, None, None] - (c1 / chi ** 2)[:, None, None] * cross
         + (N * (2 * c1 * c1 / chi ** 3 - c2 / chi ** 2))[:, None, None] * outer
         - (N * c1 / chi ** 2)[:, None, None] * _K)
    w, Q = np.linalg.eigh(H)
    H = (Q * np.maximum(w, 0.0)[:, None, :]) @ Q.transpose(0, 2, 1)
    return e, g, H


def _energy_terms(j: np.ndarray, kind: str, area_weight: float, hessian: bool,
                  power: float = 1.0):
    """Per-triangle energy (m,), gradient (m, 4) and PSD-projected Hessian (m, 4, 4) in the
    entries ``j = (a, b, c, d)`` of J = [[a, b], [c, d]] (infinite when det J <= 0).

    ``"conformal"``: |J|^2 / det J (MIPS: 2 for a similarity) plus ``area_weight`` times
    (det J + 1 / det J) (2 where the area is kept).  ``"isometric"``: the symmetric
    Dirichlet energy |J|^2 + |J^-1|^2 (4 for a rotation)."""
    if kind == "untangle":   # (area_weight: its eps)
        return _untangle_terms(j, area_weight, hessian)
    a, b, c, d = j.T
    det = a * d - b * c
    Fn = (j * j).sum(axis=1)
    gd = np.stack([d, -c, -b, a], axis=1)
    bad = det <= 0
    det = np.where(bad, 1.0, det)
    if kind == "conformal":
        e = Fn / det + area_weight * (det + 1.0 / det)
        g = 2 * j / det[:, None] - (Fn / det ** 2)[:, None] * gd \
            + (area_weight * (1.0 - 1.0 / det ** 2))[:, None] * gd
    else:
        e = Fn + Fn / det ** 2
        g = 2 * j + 2 * j / det[:, None] ** 2 - (2 * Fn / det ** 3)[:, None] * gd
    e = np.where(bad, np.inf, e)
    if not hessian:
        return (e ** power if power != 1 else e), g, None
    I4 = np.eye(4)[None]
    outer_gd = gd[:, :, None] * gd[:, None, :]
    cross = j[:, :, None] * gd[:, None, :]
    cross = cross + cross.transpose(0, 2, 1)
    if kind == "conformal":
        H = (2 * I4 / det[:, None, None] - 2 * cross / det[:, None, None] ** 2
             - (Fn / det ** 2)[:, None, None] * _K + (2 * Fn / det ** 3)[:, None, None]
             * outer_gd)
        H += area_weight * ((1.0 - 1.0 / det ** 2)[:, None, None] * _K
                            + (2.0 / det ** 3)[:, None, None] * outer_gd)
    else:
        H = (2 * I4 + 2 * I4 / det[:, None, None] ** 2 - 4 * cross / det[:, None, None] ** 3
             - (2 * Fn / det ** 3)[:, None, None] * _K + (6 * Fn / det ** 4)[:, None, None]
             * outer_gd)
    if power != 1:  # f^p: the worst triangles weigh most
        fp = power * e ** (power - 1)
        H = fp[:, None, None] * H + (power * (power - 1) * e ** (power - 2))[:, None, None] \
            * g[:, :, None] * g[:, None, :]
        g = fp[:, None] * g
        e = e ** power
    w, Q = np.linalg.eigh(H)
    H = (Q * np.maximum(w, 0.0)[:, None, :]) @ Q.transpose(0, 2, 1)
    return e, g, H


class _Distortion:
    """The energy sum_t A_t f(J_t) of the maps from reference triangles to the mesh's,
    plus ``sum_i p_i |x_i - goal_i|^2`` over pulled vertices, in the free vertices."""

    def __init__(self, F, ref, kind, area_weight=0.0, free=None, pull=None, goal=None,
                 power=1.0):
        self.F = np.asarray(F)
        R = np.stack([ref[self.F[:, 1]] - ref[self.F[:, 0]],
                      ref[self.F[:, 2]] - ref[self.F[:, 0]]], axis=2)
        self.A = 0.5 * np.abs(np.linalg.det(R))
        self.M = np.linalg.inv(R)                        # J = D M
        M = self.M
        # coefficient of the three corners in column k of J: c[t, k, corner]
        self.c = np.stack([np.stack([-(M[:, 0, k] + M[:, 1, k]), M[:, 0, k], M[:, 1, k]],
                                    axis=1) for k in range(2)], axis=1)
        self.kind, self.area_weight, self.power = kind, area_weight, power
        n = int(self.F.max()) + 1 if len(self.F) else 0
        self.n = n
        self.free = np.ones(n, dtype=bool) if free is None else np.asarray(free, bool)
        self.pull = pull
        self.goal = goal
        # index of each triangle's 6 coordinates (x0, y0, x1, y1, x2, y2) in the 2n vector
        self.idx = np.stack([2 * self.F[:, 0], 2 * self.F[:, 0] + 1, 2 * self.F[:, 1],
                             2 * self.F[:, 1] + 1, 2 * self.F[:, 2], 2 * self.F[:, 2] + 1],
                            axis=1)
        keep = np.repeat(self.free, 2)
        self.var = np.nonzero(keep)[0]
        pos = np.full(2 * n, -1)
        pos[self.var] = np.arange(len(self.var))
        # B (m, 4, 6): d j / d (x0, y0, x1, y1, x2, y2), constant
        B = np.zeros((len(self.F), 4, 6))
        B[:, 0, 0::2] = self.c[:, 0]
        B[:, 1, 0::2] = self.c[:, 1]
        B[:, 2, 1::2] = self.c[:, 0]
        B[:, 3, 1::2] = self.c[:, 1]
        self.B = B
        self.Bt = np.ascontiguousarray(B.transpose(0, 2, 1))
        # the Hessian's sparsity pattern over the free coordinates, once: each triangle's
        # 36 entries scatter into the CSR data array
        r = pos[np.repeat(self.idx, 6, axis=1)].ravel()
        c = pos[np.tile(self.idx, (1, 6))].ravel()
        used = (r >= 0) & (c >= 0)
        k = len(self.var)
        diag = np.arange(k)
        rows, cols = np.r_[r[used], diag], np.r_[c[used], diag]
        pattern = sp.csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(k, k))
        pattern.sum_duplicates()
        pattern.sort_indices()
        # position of each (row, col) in the data array (rows, then columns, sorted)
        lin = rows.astype(np.int64) * k + cols
        pat_lin = np.repeat(np.arange(k), np.diff(pattern.indptr)).astype(np.int64) * k \
            + pattern.indices
        where = np.searchsorted(pat_lin, lin)
        self._used = used
        self._scatter = where[:used.sum()]
        self._diag = where[used.sum():]
        self._pattern = pattern
        self._gpos = pos[self.idx.ravel()]

    def jac(self, X):
        x, y = X[self.F, 0], X[self.F, 1]                 # (m, 3)
        return np.stack([(self.c[:, 0] * x).sum(1), (self.c[:, 1] * x).sum(1),
                         (self.c[:, 0] * y).sum(1), (self.c[:, 1] * y).sum(1)], axis=1)

    def energy(self, X) -> float:
        e, _, _ = _energy_terms(self.jac(X), self.kind, self.area_weight, False, self.power)
        total = float((self.A * e).sum())
        if self.pull is not None:
            total += float((self.pull * ((X - self.goal) ** 2).sum(1)).sum())
        return total

    def derivatives(self, X):
        """(energy, gradient (k,), Hessian (k, k) CSR) over the k free coordinates."""
        e, g, H = _energy_terms(self.jac(X), self.kind, self.area_weight, True, self.power)
        gl = self.A[:, None] * (g[:, None, :] @ self.B)[:, 0]
        Hl = (self.A[:, None, None] * self.Bt) @ (H @ self.B)
        k = len(self.var)
        gp = self._gpos
        grad = np.bincount(gp[gp >= 0], weights=gl.ravel()[gp >= 0], minlength=k)
        data = np.bincount(self._scatter, weights=Hl.ravel()[self._used],
                           minlength=len(self._pattern.data))
        if self.pull is not None:
            pg = (2 * self.pull[:, None] * (X - self.goal)).ravel()
            grad += pg[self.var]
            data[self._diag] += np.repeat(2 * self.pull, 2)[self.var]
        Hs = sp.csr_matrix((data, self._pattern.indices, self._pattern.indptr), shape=(k, k))
        return float((self.A * e).sum()), grad, Hs

    def max_step(self, X, D) -> float:
        """Largest step t in (0, 1] along D (n, 2) with every triangle's area above 0, times
        0.9 (the roots of each triangle's area, a quadratic in t)."""
        P = X[self.F]
        Q = D[self.F]
        u, v = P[:, 1] - P[:, 0], P[:, 2] - P[:, 0]
        du, dv = Q[:, 1] - Q[:, 0], Q[:, 2] - Q[:, 0]
        c0 = u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]
        c1 = u[:, 0] * dv[:, 1] + du[:, 0] * v[:, 1] - u[:, 1] * dv[:, 0] - du[:, 1] * v[:, 0]
        c2 = du[:, 0] * dv[:, 1] - du[:, 1] * dv[:, 0]
        t = np.full(len(c0), np.inf)
        lin = np.abs(c2) < 1e-300
        with np.errstate(divide="ignore", invalid="ignore"):
            tl = -c0 / c1
            t = np.where(lin & (tl > 0), tl, t)
            disc = c1 * c1 - 4 * c2 * c0
            sq = np.sqrt(np.maximum(disc, 0.0))
            for r in ((-c1 - sq) / (2 * c2), (-c1 + sq) / (2 * c2)):
                t = np.where(~lin & (disc >= 0) & (r > 0), np.minimum(t, r), t)
        return float(min(1.0, 0.9 * t.min())) if len(t) else 1.0


def _newton_direction(problem: _Distortion, g: np.ndarray, H, damping: float):
    """``(D (n, 2), slope)``: the Newton step of the free coordinates' gradient ``g`` and
    Hessian ``H`` (damped by ``damping`` times its mean diagonal; the gradient's descent
    where the solve fails or does not descend), laid out per vertex, and ``g . step``."""
    H.data[problem._diag] += damping * max(float(H.diagonal().mean()), 1e-300)
    try:
        step = -spla.spsolve(H.tocsc(), g)
    except RuntimeError:
        step = -g
    if not np.all(np.isfinite(step)) or step @ g >= 0:
        step = -g
    D = np.zeros(2 * problem.n)
    D[problem.var] = step
    return D.reshape(-1, 2), float(g @ step)


def _minimise(problem: _Distortion, X: np.ndarray, iterations: int, tol: float) -> np.ndarray:
    """Projected Newton with a step that keeps every triangle's area positive and an
    Armijo back-tracking; ``X`` (n, 2) must have every triangle counter-clockwise."""
    X = X.copy()
    E = problem.energy(X)
    for _ in range(iterations):
        _, g, H = problem.derivatives(X)
        if not len(g):
            break
        D, slope = _newton_direction(problem, g, H, 1e-8)
        t = problem.max_step(X, D)
        while t > 1e-12:
            Xn = X + t * D
            En = problem.energy(Xn)
            if En <= E + 1e-4 * t * slope:
                break
            t *= 0.5
        else:
            break
        X, E_old, E = Xn, E, En
        if E_old - E <= tol * abs(E_old):
            break
    return X


def clean_interior(mesh, V, iterations: int = 40, area_weight: float = 0.1,
                   tol: float = 1e-5) -> np.ndarray:
    """The tile ``V`` (n, 2) with its interior vertices re-placed for well-shaped
    triangles, its boundary vertices where they are.

    Minimises the conformal distortion (|J|^2 / det J) of the map from the mesh's rest
    triangles to the tile's, plus ``area_weight`` times an area term (det J + 1 / det J,
    with J scaled so that the whole tile keeps its area), over the interior vertices;
    started from ``V`` (which must have no folded triangle) no iterate folds a
    triangle.  Returns (n, 2) float64: the same boundary, every triangle
    counter-clockwise.
    """
    V = as_numpy(V).copy()
    F = mesh.faces
    if np.any(signed_areas(V, F) <= 0):
        raise ValueError("V: expected a tile with every triangle counter-clockwise, got "
                         f"{int(np.sum(signed_areas(V, F) <= 0))} folded or degenerate")
    rest = mesh.vertices * math.sqrt(abs(signed_areas(V, F).sum())
                                     / abs(signed_areas(mesh.vertices, F).sum()))
    problem = _Distortion(F, rest, "conformal", area_weight, free=mesh.interior)
    return _minimise(problem, V, iterations, tol)


def fit_map(F, source, start, goal_index, goal, pull: float = 10.0, iterations: int = 40,
            tol: float = 1e-6, scale: float = 1.0) -> np.ndarray:
    """A low-distortion map of the mesh ``source`` (n, 2) whose vertices ``goal_index``
    go to ``goal`` (k, 2): minimises the symmetric Dirichlet energy of the map from
    ``source`` scaled by ``scale`` to the image, plus ``pull`` times the squared distance
    of the pulled vertices to their goals (relative to the mean triangle's size), from
    ``start`` (n, 2, every triangle counter-clockwise), without folding a triangle."""
    source = as_numpy(source) * scale
    n = len(source)
    areas = np.abs(signed_areas(source, F))
    pulls = np.zeros(n)
    goals = np.zeros((n, 2))
    pulls[goal_index] = pull * areas.sum() / (len(goal_index) * areas.mean())
    goals[goal_index] = goal
    problem = _Distortion(F, source, "isometric", pull=pulls, goal=goals)
    return _minimise(problem, as_numpy(start), iterations, tol)


def refine_tile(mesh, V, factor: int):
    """The tile ``V`` of ``mesh`` carried onto the mesh ``factor`` times finer (every
    side cut into ``factor`` times as many segments): returns ``(fine mesh, W)``.

    The fine mesh's triangles lie inside the coarse ones at rest, so ``W`` - the
    piecewise-affine map of the rest tile onto ``V``, at the fine rest vertices - folds
    no triangle, and its boundary is ``V``'s outline (new vertices on the old edges):
    the same tile, with more vertices to shape.
    """
    V = as_numpy(V)
    if factor == 1:
        return mesh, V.copy()
    fine = make_mesh(mesh.group, factor * (mesh.resolution - 1) + 1)
    R, F = mesh.vertices, mesh.faces
    P = fine.vertices
    a, b, c = R[F[:, 0]], R[F[:, 1]], R[F[:, 2]]
    det = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    W = np.empty_like(P)
    tol = 1e-9
    for start in range(0, len(P), 2048):
        p = P[start:start + 2048, None, :]
        l1 = ((p[..., 0] - a[:, 0]) * (c[:, 1] - a[:, 1])
              - (p[..., 1] - a[:, 1]) * (c[:, 0] - a[:, 0])) / det
        l2 = ((b[:, 0] - a[:, 0]) * (p[..., 1] - a[:, 1])
              - (b[:, 1] - a[:, 1]) * (p[..., 0] - a[:, 0])) / det
        l0 = 1 - l1 - l2
        inside = np.minimum(np.minimum(l0, l1), l2)
        t = np.argmax(inside, axis=1)
        rows = np.arange(len(t))
        if np.any(inside[rows, t] < -tol):
            raise RuntimeError("refine_tile: a fine vertex lies outside the coarse mesh")
        lam = np.stack([l0[rows, t], l1[rows, t], l2[rows, t]], axis=1)
        W[start:start + len(t)] = np.einsum("kj,kjd->kd", lam, V[F[t]])
    return fine, W


def untangle(F, reference, start, free, target: float = 1e-12, rounds: int = 60,
             iterations: int = 5, stall: int = 5, budget: int = 150) -> np.ndarray:
    """A map of the mesh ``F`` with no folded triangle, from a ``start`` (n, 2) that may
    have some: the vertices not ``free`` (n,) bool held, the others moved.

    Minimises the regularised distortion of the map from the ``reference`` triangles (n, 2,
    every one counter-clockwise; scaled to the start's total area) to the image, per
    triangle ``(|J|^2 + det J^2 + 1) / chi(det J, eps)`` weighted by its reference area,
    with ``chi(D, eps) = (D + sqrt(eps^2 + D^2)) / 2``: finite and smooth for a folded
    triangle, the barrier ``1 / det J`` as ``eps`` goes to 0 (the foldover-free maps of
    Garanzha, Kaporin, Kudryavtseva, Protais, Ray and Sokolov, 2021).  Each round makes
    up to ``iterations`` Newton steps at a fixed ``eps`` (each triangle's Hessian projected
    onto the positive semi-definite cone, Armijo back-tracking); ``eps`` then shrinks
    with the progress made, as in that paper, until every triangle's ``det J`` exceeds
    ``target`` times their mean, or ``rounds`` run out, or ``stall`` rounds in a row leave
    no fewer folded triangles than before, or ``budget`` Newton steps have been made in
    all (a bound on the time: about 0.1 s a step at 2,500 triangles).  Returns (n, 2)
    float64; where a triangle still folds, the caller decides.
    """
    F = np.asarray(F)
    X = as_numpy(start).copy()
    reference = as_numpy(reference)
    free = np.asarray(free, dtype=bool)
    if X.shape != reference.shape or X.ndim != 2 or X.shape[1:] != (2,) or \
            free.shape != (len(X),):
        raise ValueError(f"untangle: expected start and reference (n, 2) and free (n,), got "
                         f"{X.shape}, {reference.shape} and {free.shape}")
    ref_area = signed_areas(reference, F)
    if not np.all(np.isfinite(X)) or np.any(ref_area <= 0):
        raise ValueError("untangle: expected a finite start and every reference triangle "
                         f"counter-clockwise, got {int(np.sum(ref_area <= 0))} that are not")
    reference = reference * math.sqrt(abs(signed_areas(X, F).sum()) / ref_area.sum())
    if not free.any():
        return X
    problem = _Distortion(F, reference, "untangle", free=free)

    def chi(D, eps):
        root = math.sqrt(eps * eps + D * D)
        return 0.5 * (D + root) if D >= 0 else 0.5 * eps * eps / (root - D)

    det = signed_areas(X, F) / problem.A
    eps = max(1e-6, 0.1 * float(np.abs(det).mean()), 2.0 * abs(min(float(det.min()), 0.0)))
    previous = None
    best = (len(F) + 1, 0)   # (fewest folds so far, rounds since)
    for _ in range(rounds):
        problem.area_weight = eps
        E = problem.energy(X)
        for _ in range(min(iterations, budget)):
            budget -= 1
            E0, g, H = problem.derivatives(X)
            D, slope = _newton_direction(problem, g, H, 1e-12)
            t = 1.0
            while t > 1e-12:
                En = problem.energy(X + t * D)
                if En <= E + 1e-4 * t * slope:
                    break
                t *= 0.5
            else:
                break
            X, E = X + t * D, En
            if E0 - E <= 1e-9 * abs(E0):
                break
        det = signed_areas(X, F) / problem.A
        dmin = float(det.min())
        if dmin > target * float(np.abs(det).mean()) or budget <= 0:
            break
        folds = int(np.sum(det <= 0))
        if folds < best[0]:
            best = (folds, 0)
        elif best[1] + 1 >= stall:   # no fewer folds for ``stall`` rounds: give up
            break
        else:
            best = (best[0], best[1] + 1)
        sigma = 0.1 if previous is None else max(1.0 - E / previous, 0.1)
        mu = (1.0 - sigma) * chi(dmin, eps)
        eps = 2.0 * math.sqrt(mu * (mu - dmin)) if dmin < mu else 1e-10
        previous = E
    return X
