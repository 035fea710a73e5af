"""The orbifold Tutte system in numpy and SciPy (paper, Sec. 3.3): the half of the
embedding that needs no torch.

Vertex positions ``V(theta)`` solve one sparse linear system: the boundary conditions of
the group (paper, Eq. 1) and the harmonic equations of a Laplacian whose directed edge
weights are ``w = 0.05 + 0.9 * sigmoid(theta)`` (Eq. 2; the range (0.05, 0.95) is a
parameter, ``weight_range``).  Unknowns are interleaved,
``x = [x_0, y_0, x_1, y_1, ...]``.  The system matrix is ``A(w) = A_0 + sum_e w_e A_e``;
its non-zero pattern is fixed, so assembling it is one sparse mat-vec.  A factorisation of
``A(w)`` (sparse LU, :class:`Factorization`) gives the solve and, from the same factors,
the adjoint ``A^T lambda = dL/dx``: ``dL/dw_e = -lambda^T A_e x``.

:mod:`escherkit.tile.embedding` builds the differentiable :class:`OrbifoldTutte` (torch)
on it and gives every public name of this module too.  The outline fit, the checks, the
inverse and the commands that need only them import this module, without torch (whose
import takes about 2 s).
"""

from __future__ import annotations

import contextlib
import threading
import weakref
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ..groups import GroupSpec, get_group
from ..groups import isometry as iso
from ..groups.orbifold import CornerClass, corner_classes, translation_symmetries
from .mesh import TileMesh

W_MIN, W_SPAN = 0.05, 0.9
#: The paper's weight range (0.05, 0.95): weights of one vertex differ by at most 19x.
WEIGHT_RANGE = (0.05, 0.95)
#: Largest ratio of weight magnitudes that :meth:`TutteSystem.solve` accepts.
MAX_WEIGHT_RATIO = 1e12


def weight_range_bounds(weight_range=WEIGHT_RANGE) -> tuple[float, float]:
    """``(lo, span)`` of a weight range ``(lo, hi)``, ``0 < lo < hi`` (validated).

    The paper's range gives exactly ``(0.05, 0.9)`` (not ``0.95 - 0.05``), so that the
    default weights are bit for bit those of ``0.05 + 0.9 * sigmoid(theta)``.
    """
    try:
        lo, hi = (float(x) for x in weight_range)
    except (TypeError, ValueError):
        raise ValueError(f"weight_range: expected two numbers (lo, hi), got {weight_range!r}"
                         ) from None
    if not (np.isfinite(lo) and np.isfinite(hi) and 0.0 < lo < hi):
        raise ValueError(f"weight_range: expected 0 < lo < hi, got ({lo}, {hi})")
    if (lo, hi) == WEIGHT_RANGE:
        return W_MIN, W_SPAN
    return lo, hi - lo


def theta_from_weights(w, weight_range=WEIGHT_RANGE) -> np.ndarray:
    """Inverse of :func:`weights_from_theta`; ``w`` must lie strictly inside
    ``weight_range``."""
    lo, span = weight_range_bounds(weight_range)
    w = np.asarray(w, dtype=np.float64)
    if not np.all(np.isfinite(w)):
        raise ValueError(f"weights: expected finite numbers in ({lo:.4g}, {lo + span:.4g}), "
                         f"got {int(np.sum(~np.isfinite(w)))} NaN or inf")
    if np.any(w <= lo) or np.any(w >= lo + span):
        raise ValueError(f"weights: expected values in ({lo:.4g}, {lo + span:.4g}), got "
                         f"[{w.min():.4g}, {w.max():.4g}]")
    p = (w - lo) / span
    return np.log(p) - np.log1p(-p)


@dataclass(frozen=True, eq=False)
class VertexRoles:
    """How every vertex is constrained (index arrays into the mesh's vertices)."""

    fixed: np.ndarray          # (f,) vertex ids, positions in ``fixed_pos``
    fixed_pos: np.ndarray      # (f, 2)
    mirror: np.ndarray         # (s,) vertex ids sliding on a line
    mirror_point: np.ndarray   # (s, 2) a point of the line
    mirror_dir: np.ndarray     # (s, 2) unit direction of the line
    pair_a: np.ndarray         # (p,) vertex ids whose twin is ``pair_b``
    pair_b: np.ndarray         # (p,)
    pair_g: np.ndarray         # (p, 2, 3) isometry with v_b = g(v_a)
    interior: np.ndarray       # (i,)
    regular: tuple             # CornerClass of moving corners, with mesh vertex ids
    gauge: np.ndarray          # (d, 2) translation directions pinned at regular[0]


def vertex_roles(mesh: TileMesh, group: GroupSpec) -> VertexRoles:
    """Assign each boundary vertex its boundary condition from the group's sides."""
    V = mesh.vertices
    classes = corner_classes(group)
    fixed = [int(mesh.corners[c]) for cc in classes if cc.singular for c in cc.members]
    regular = tuple(
        CornerClass(tuple(int(mesh.corners[c]) for c in cc.members), cc.isometries,
                    cc.angle, cc.mirror, False)
        for cc in classes if not cc.singular)
    mirror, mpoint, mdir = [], [], []
    pa, pb, pg = [], [], []
    for p in group.pairings:
        a = mesh.sides[p.a][1:-1]
        b = mesh.sides[p.b][1:-1]
        if not p.reverses_orientation:
            b = b[::-1]
        if not np.allclose(iso.apply(p.g, V[a]), V[b], atol=1e-9):
            raise RuntimeError(f"group {group.name}: pairing {p.a}->{p.b} does not match "
                               "the mesh's rest positions")
        pa += list(a)
        pb += list(b)
        pg += [p.g] * len(a)
    for s in group.mirrors:
        p0, p1 = group.side_endpoints(s)
        d = (p1 - p0) / np.linalg.norm(p1 - p0)
        ids = mesh.sides[s][1:-1]
        mirror += list(ids)
        mpoint += [p0] * len(ids)
        mdir += [d] * len(ids)
    interior = np.nonzero(mesh.interior)[0]

    def arr(x, shape):
        return np.asarray(x, dtype=np.float64).reshape(shape)

    return VertexRoles(
        fixed=np.array(fixed, dtype=np.int64), fixed_pos=V[fixed].copy(),
        mirror=np.array(mirror, dtype=np.int64), mirror_point=arr(mpoint, (-1, 2)),
        mirror_dir=arr(mdir, (-1, 2)),
        pair_a=np.array(pa, dtype=np.int64), pair_b=np.array(pb, dtype=np.int64),
        pair_g=arr(pg, (-1, 2, 3)), interior=interior.astype(np.int64),
        regular=regular, gauge=translation_symmetries(group),
    )


class _Equations:
    """The rows of a :class:`TutteSystem` as they are assembled: constant entries
    ``(row, col, value)`` that do not depend on the weights, and harmonic terms ``(row,
    vertex, coefficients (2,))``, each standing for ``sum_j w_ij (v_j - v_i)`` of that
    vertex dotted with the coefficients; and the right-hand side."""

    def __init__(self, size: int):
        self.rhs = np.zeros(size)
        self.cr, self.cc, self.cv = [], [], []
        self.hr, self.hv, self.hc = [], [], []

    def const(self, rows, cols, vals):
        self.cr.append(np.asarray(rows).ravel())
        self.cc.append(np.asarray(cols).ravel())
        self.cv.append(np.broadcast_to(vals, np.shape(rows)).ravel().astype(np.float64))

    def harmonic(self, rows, verts, coef):
        self.hr.append(np.asarray(rows))
        self.hv.append(np.asarray(verts))
        self.hc.append(np.asarray(coef, dtype=np.float64).reshape(-1, 2))

    def vertex_equations(self, roles: VertexRoles) -> None:
        """Steps 1-4: interior, fixed, mirror and paired vertices."""
        const, harmonic, rhs = self.const, self.harmonic, self.rhs
        ex, ey = np.array([1.0, 0.0]), np.array([0.0, 1.0])
        # 1. interior vertices: sum_j w_ij (v_j - v_i) = 0, per coordinate
        i = roles.interior
        harmonic(2 * i, i, np.tile(ex, (len(i), 1)))
        harmonic(2 * i + 1, i, np.tile(ey, (len(i), 1)))
        # 2. fixed vertices (cone points and corners): v_i = p_i
        f = roles.fixed
        const(np.stack([2 * f, 2 * f + 1]), np.stack([2 * f, 2 * f + 1]), 1.0)
        rhs[2 * f], rhs[2 * f + 1] = roles.fixed_pos[:, 0], roles.fixed_pos[:, 1]
        # 3. mirror vertices: on the line (normal . v = c), harmonic along it
        m = roles.mirror
        if len(m):
            d = roles.mirror_dir
            nrm = np.stack([-d[:, 1], d[:, 0]], axis=1)
            const(np.stack([2 * m, 2 * m]), np.stack([2 * m, 2 * m + 1]), nrm.T)
            rhs[2 * m] = np.sum(nrm * roles.mirror_point, axis=1)
            harmonic(2 * m + 1, m, d)
        # 4. paired vertices v_b = M v_a + t: the twin equation on b's rows, and the
        #    harmonic equation of the glued vertex, L_a + M^T L_b = 0, on a's rows
        a, b, g = roles.pair_a, roles.pair_b, roles.pair_g
        if len(a):
            M, t = g[:, :, :2], g[:, :, 2]
            for c in range(2):
                const(2 * b + c, 2 * b + c, 1.0)
                for dd in range(2):
                    const(2 * b + c, 2 * a + dd, -M[:, c, dd])
                rhs[2 * b + c] = t[:, c]
                harmonic(2 * a + c, a, np.tile(np.eye(2)[c], (len(a), 1)))
                harmonic(2 * a + c, b, M[:, :, c])

    def corner_class_equations(self, mesh: TileMesh, group: GroupSpec,
                               roles: VertexRoles) -> None:
        """Step 5: regular corner classes. Members follow the representative r by their
        isometry; r obeys the glued harmonic equation sum_m M_m^T L_m = 0 (its tangential
        part on a mirror), except along translation symmetries of the group, where the
        first class is pinned (the gauge)."""
        const, harmonic, rhs = self.const, self.harmonic, self.rhs
        for ci, klass in enumerate(roles.regular):
            r = klass.members[0]
            for m, g in zip(klass.members[1:], klass.isometries[1:]):
                for c in range(2):
                    const([2 * m + c], [2 * m + c], 1.0)
                    const([2 * m + c] * 2, [2 * r, 2 * r + 1], -g[c, :2])
                    rhs[2 * m + c] = g[c, 2]
            if klass.mirror is not None:
                p0, p1 = group.side_endpoints(klass.mirror)
                tau = (p1 - p0) / np.linalg.norm(p1 - p0)
                nrm = np.array([-tau[1], tau[0]])
                const([2 * r, 2 * r], [2 * r, 2 * r + 1], nrm)
                rhs[2 * r] = nrm @ p0
                free = [tau]
                row_of = [2 * r + 1]
            else:
                free = [np.array([1.0, 0.0]), np.array([0.0, 1.0])]
                row_of = [2 * r, 2 * r + 1]
                if ci == 0 and len(roles.gauge) == 1:
                    d = roles.gauge[0]
                    free = [d, np.array([-d[1], d[0]])]
            for row, u in zip(row_of, free):
                pinned = ci == 0 and any(abs(abs(u @ d) - 1) < 1e-9 for d in roles.gauge)
                if pinned or (ci == 0 and len(roles.gauge) == 2):
                    const([row, row], [2 * r, 2 * r + 1], u)
                    rhs[row] = u @ mesh.vertices[r]
                else:
                    for m, g in zip(klass.members, klass.isometries):
                        harmonic([row], [m], g[:, :2] @ u)


def _weighted_terms(hr, hv, hc, out_ptr, src, dst):
    """The harmonic terms expanded over the outgoing edges of their vertex: entries
    ``(row, col, edge, coef)`` of ``A(w)``, each ``coef * w[edge]``."""
    hr, hv, hc = np.concatenate(hr), np.concatenate(hv), np.concatenate(hc)
    deg = out_ptr[hv + 1] - out_ptr[hv]
    term = np.repeat(np.arange(len(hv)), deg)
    start = np.repeat(out_ptr[hv], deg)
    e = start + (np.arange(len(term)) - np.repeat(np.cumsum(deg) - deg, deg))
    wr, wc, we, wv = [], [], [], []
    for dcomp in range(2):
        coef = hc[term, dcomp]
        keep = coef != 0
        r, ee, cf = hr[term][keep], e[keep], coef[keep]
        wr += [r, r]
        wc += [2 * dst[ee] + dcomp, 2 * src[ee] + dcomp]
        we += [ee, ee]
        wv += [cf, -cf]
    return tuple(map(np.concatenate, (wr, wc, we, wv)))


class TutteSystem:
    """The sparse system ``A(w) x = b`` of one mesh and group (assembled once).

    Attributes
    ----------
    n : int
        Number of vertices (the system has ``2n`` unknowns and rows).
    n_edges : int
        Number of directed edges, i.e. of weights.
    constraint_rows : (r,) int64 ndarray
        Rows that hold boundary conditions (they do not depend on ``w``).

    ``ordering`` picks the fill-reducing ordering of the sparse LU: ``"mmd"`` (SuperLU's
    minimum degree on ``A + A^T``), ``"metis"`` (METIS nested dissection, needs pymetis)
    or ``"auto"`` (default): nested dissection where it saves at least 20 % of the LU's
    multiply-adds at the reference weights 0.5, else minimum degree
    (:meth:`fill_ordering`).
    """

    def __init__(self, mesh: TileMesh, group: GroupSpec | str, ordering: str = "auto"):
        group = get_group(group)
        if group.is_deformed:
            raise ValueError(f"TutteSystem needs the canonical group, got a deformed "
                             f"{group.name}: use group.base and map positions by group.linear")
        if ordering not in ORDERINGS:
            raise ValueError(f"ordering: expected one of {', '.join(map(repr, ORDERINGS))}, "
                             f"got {ordering!r}")
        self.ordering = ordering
        self.mesh, self.group = mesh, group
        self.roles = roles = vertex_roles(mesh, group)
        n, E = mesh.n_vertices, mesh.n_edges
        self.n, self.n_edges = n, E
        src, dst = mesh.edges[:, 0], mesh.edges[:, 1]
        self._out_ptr = np.searchsorted(src, np.arange(n + 1))
        eq = _Equations(2 * n)
        eq.vertex_equations(roles)  # steps 1-4
        eq.corner_class_equations(mesh, group, roles)  # step 5
        cr, hr, hv, hc, rhs = eq.cr, eq.hr, eq.hv, eq.hc, eq.rhs
        key = src * n + dst
        self.reverse = np.searchsorted(key, dst * n + src).astype(np.int64)
        self.constraint_rows = np.unique(np.concatenate(cr)) if cr else np.zeros(0, np.int64)

        wr, wc, we, wv = _weighted_terms(hr, hv, hc, self._out_ptr, src, dst)
        cr, cc, cv = np.concatenate(eq.cr), np.concatenate(eq.cc), np.concatenate(eq.cv)

        # order each vertex's two equations so that its 2x2 diagonal block has a non-zero
        # diagonal (mirror and gauge rows may not); the factorisation then needs no
        # pivoting across vertices and can keep a symmetric fill-reducing ordering
        rows = np.concatenate([cr, wr])
        cols = np.concatenate([cc, wc])
        vals = np.concatenate([cv, 0.5 * wv])
        same = (rows // 2) == (cols // 2)
        blk = np.zeros((n, 2, 2))
        np.add.at(blk, (rows[same] // 2, rows[same] % 2, cols[same] % 2), vals[same])
        swap = np.abs(blk[:, 0, 0] * blk[:, 1, 1]) < np.abs(blk[:, 0, 1] * blk[:, 1, 0])
        new_row = np.arange(2 * n)
        new_row[0::2][swap] += 1
        new_row[1::2][swap] -= 1
        cr, wr = new_row[cr], new_row[wr]
        self.rhs = rhs = rhs[np.argsort(new_row)]
        self.constraint_rows = np.sort(new_row[self.constraint_rows])

        # fixed sparsity pattern, in CSC order (column-major)
        rows = np.concatenate([cr, wr])
        cols = np.concatenate([cc, wc])
        key = cols * (2 * n) + rows
        uniq, slot = np.unique(key, return_inverse=True)
        slot = slot.ravel()
        self.rows, self.cols = (uniq % (2 * n)).astype(np.int64), (uniq // (2 * n)).astype(
            np.int64)
        nnz = len(uniq)
        self.indptr = np.searchsorted(self.cols, np.arange(2 * n + 1)).astype(np.int64)
        self.const = np.bincount(slot[: len(cr)], weights=cv, minlength=nnz)
        self.coef = sp.csr_matrix((wv, (slot[len(cr):], we)), shape=(nnz, E))
        self.coef_t = self.coef.T.tocsr()
        self.complex = self._complex_form()
        self._ordering = None  # fill-reducing ordering, set by the first factorisation
        self.ordering_used = None  # which ordering was chosen ("mmd" or "metis")
        self.ordering_costs = {}  # LU multiply-adds of each candidate ("auto" only)

    def _complex_form(self):
        """The system as n complex equations in z = x + iy, when it is C-linear.

        With only rotations and translations (no mirror, no glide) every 2x2 block of A is
        ``[[a, -b], [b, a]]``, i.e. multiplication by ``a + ib``: the complex system has
        half the unknowns and factorises about twice as fast.  ``None`` otherwise.
        """
        n = self.n
        bi, bj = self.rows // 2, self.cols // 2
        blocks, slot = np.unique(bj * n + bi, return_inverse=True)
        slot = slot.ravel()
        # the test at two random weights, on the 2x2 blocks of the pattern (an entry
        # outside the pattern is 0): every block [[a, -b], [b, a]], exactly
        rng = np.random.default_rng(0)
        blk = np.zeros((len(blocks), 2, 2))
        for _ in range(2):
            blk[slot, self.rows % 2, self.cols % 2] = self.const + self.coef @ rng.uniform(
                0.05, 0.95, self.n_edges)
            if np.any(blk[:, 0, 1] + blk[:, 1, 0] != 0) or np.any(blk[:, 1, 1] != blk[:, 0, 0]):
                return None
        re = (self.rows % 2 == 0) & (self.cols % 2 == 0)
        im = (self.rows % 2 == 1) & (self.cols % 2 == 0)
        nb = len(blocks)
        pick = sp.csr_matrix((np.where(re, 1.0, 0.0) + np.where(im, 1j, 0.0),
                              (slot, np.arange(len(slot)))), shape=(nb, len(slot)))
        rows, cols = blocks % n, blocks // n
        return {"rows": rows, "cols": cols, "indptr": np.searchsorted(cols, np.arange(n + 1)),
                "const": pick @ self.const, "coef": (pick @ self.coef).tocsr(),
                "coef_h": (pick @ self.coef).T.conj().tocsr(),
                "rhs": self.rhs[0::2] + 1j * self.rhs[1::2]}

    # ------------------------------------------------------------------ solving
    def matrix(self, w: np.ndarray) -> sp.csc_matrix:
        """The system matrix ``A(w)`` (2n, 2n), CSC."""
        data = self.const + self.coef @ np.asarray(w, dtype=np.float64)
        return sp.csc_matrix((data, self.rows, self.indptr), shape=(2 * self.n, 2 * self.n))

    def check_weights(self, w) -> np.ndarray:
        """``w`` as an (E,) float64 array, or a ValueError: real, finite, non-zero, and
        ``max|w| / min|w| <= MAX_WEIGHT_RATIO`` (1e12; beyond it the factorisation needs
        pivoting that takes seconds and the solution loses all accuracy)."""
        arr = np.asarray(w)
        if arr.dtype == np.float64 and arr.shape == (self.n_edges,):
            # the common case, in two reductions: positive, finite, within the ratio (a NaN
            # fails the comparisons and goes on to the checks that name it)
            lo, hi = float(arr.min()), float(arr.max())
            if 0.0 < lo and hi < np.inf and hi / lo <= MAX_WEIGHT_RATIO:
                return arr
        if arr.dtype == bool or np.iscomplexobj(arr) or not (
                np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)):
            raise ValueError(f"w: expected real weights, got dtype {arr.dtype}")
        arr = arr.astype(np.float64)
        if arr.shape != (self.n_edges,):
            raise ValueError(f"w: expected shape ({self.n_edges},), got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"w: expected finite weights, got {int(np.sum(~np.isfinite(arr)))} "
                             "NaN or inf")
        mag = np.abs(arr)
        lo, hi = float(mag.min()), float(mag.max())
        if lo == 0.0:
            raise ValueError(f"w: expected non-zero weights, got {int(np.sum(mag == 0))} zeros")
        if hi / lo > MAX_WEIGHT_RATIO:
            raise ValueError(f"w: expected max|w| / min|w| <= {MAX_WEIGHT_RATIO:.0e}, got "
                             f"{hi / lo:.3g} (|w| in [{lo:.3g}, {hi:.3g}])")
        return arr

    def _pattern(self):
        """(rows, indptr, size) of the matrix that is factorised (complex form if any)."""
        c = self.complex
        if c is None:
            return self.rows, self.indptr, 2 * self.n
        return c["rows"], c["indptr"], self.n

    def _data(self, w: np.ndarray) -> np.ndarray:
        c = self.complex
        if c is None:
            return self.const + self.coef @ w
        return c["const"] + c["coef"] @ w

    def fill_ordering(self):
        """The fill-reducing ordering of the system, computed once from its pattern.

        Returns ``(perm, gather, rows_p, indptr_p)``: ``P A P^T`` in CSC is
        ``(data[gather], rows_p, indptr_p)`` for the non-zeros ``data`` of ``A``.
        The candidates - SuperLU's minimum degree on ``A + A^T`` and, where pymetis is
        installed, METIS nested dissection - are factorised once at the fixed reference
        weights 0.5; nested dissection is taken when its LU needs at most
        ``METIS_GAIN`` (80 %) of the multiply-adds of minimum degree.  On small meshes the
        two cost about the same and SuperLU runs the minimum-degree factors as fast or
        faster; on large ones (mesh resolution 160: 27 % fewer multiply-adds for the
        complex form, 49 % for the real form) nested dissection wins.  The choice depends
        on the pattern only, never on what was solved first; ``ordering_costs`` keeps the
        multiply-adds of each candidate.
        """
        if self._ordering is not None:
            return self._ordering
        with _ORDERING_LOCK:   # (threads may factorise one system at once: made once)
            if self._ordering is None:
                self._choose_ordering()
        return self._ordering

    def set_ordering(self, name: str, perm: np.ndarray, costs: dict | None = None):
        """Take the fill-reducing ordering ``perm`` (chosen as ``name``, "mmd" or
        "metis") that :meth:`fill_ordering` chose for this pattern before (a cache on
        disk keeps it): the same factors as choosing it again.  ValueError for a
        ``perm`` that is not a permutation of the factorised matrix's rows."""
        rows, indptr, size = self._pattern()
        perm = np.asarray(perm)
        if name not in ("mmd", "metis") or perm.shape != (size,) or \
                perm.dtype.kind not in "iu" or \
                not np.array_equal(np.sort(perm), np.arange(size)):
            raise ValueError(f"ordering: expected a permutation of {size} rows named 'mmd' "
                             f"or 'metis', got {name!r} of shape {perm.shape}")
        with _ORDERING_LOCK:
            self.ordering_costs = dict(costs or {})
            self.ordering_used = name
            self._ordering = _gather_permuted(rows, indptr, size, perm.astype(np.int64))

    def _choose_ordering(self):
        rows, indptr, size = self._pattern()
        data = self._data(np.full(self.n_edges, 0.5))
        A = sp.csc_matrix((data, rows, indptr), shape=(size, size))
        cands = {}
        if self.ordering in ("auto", "mmd"):
            cands["mmd"] = np.argsort(_splu(A).perm_c)
        if self.ordering in ("auto", "metis"):
            perm = _metis_ordering(rows, indptr, size)
            if perm is None and self.ordering == "metis":
                raise ImportError("ordering='metis' needs pymetis (pip install pymetis)")
            if perm is not None:
                cands["metis"] = perm
        orders, self.ordering_costs = {}, {}
        for name, perm in cands.items():
            orders[name] = order = _gather_permuted(rows, indptr, size, perm)
            if len(cands) > 1:
                lu = _lu_ordered(data[order[1]], order[2], order[3], size)
                self.ordering_costs[name] = _lu_multiply_adds(lu)
        name = next(iter(cands))
        if len(cands) > 1:
            cost = self.ordering_costs
            name = "metis" if cost["metis"] <= METIS_GAIN * cost["mmd"] else "mmd"
        self.ordering_used, self._ordering = name, orders[name]

    def factorize(self, w: np.ndarray) -> Factorization:
        """Sparse LU factors of ``A(w)`` (or of its complex form), ready to solve.

        ``w`` is checked by :meth:`check_weights`; a singular ``A(w)`` is a ValueError."""
        w = self.check_weights(w)
        try:
            return Factorization(self, w)
        except RuntimeError as exc:  # SuperLU: "Factor is exactly singular"
            raise ValueError(f"the Tutte system is singular for these weights ({exc}); "
                             "weights of one sign (all > 0) give a unique solution") from None

    def solve(self, w: np.ndarray) -> np.ndarray:
        """Vertex positions (n, 2) for weights ``w`` (E,) of any sign (no validity check
        of the tile).  ``w`` must be finite and non-zero with ``max|w| / min|w| <= 1e12``
        (:meth:`check_weights`); ValueError otherwise or when ``A(w)`` is singular."""
        return self.factorize(w).solve().reshape(self.n, 2)

    # ---------------------------------------------------------------- residuals
    def boundary_residual(self, V: np.ndarray) -> float:
        """Largest violation of the boundary conditions (Eq. 1) by positions V (n,2)."""
        x = np.asarray(V, dtype=np.float64).reshape(-1)
        A0 = sp.csc_matrix((self.const, self.rows, self.indptr), shape=(2 * self.n,) * 2)
        r = (A0 @ x - self.rhs)[self.constraint_rows]
        return float(np.max(np.abs(r))) if len(r) else 0.0

    def harmonic_residual(self, V: np.ndarray, w: np.ndarray) -> float:
        """Largest violation of the harmonic equations (Eq. 2) for weights ``w``."""
        x = np.asarray(V, dtype=np.float64).reshape(-1)
        r = self.matrix(w) @ x - self.rhs
        mask = np.ones(2 * self.n, dtype=bool)
        mask[self.constraint_rows] = False
        return float(np.max(np.abs(r[mask]))) if mask.any() else 0.0


_ORDERING_LOCK = threading.Lock()
ORDERINGS = ("auto", "mmd", "metis")  # fill-reducing orderings, see TutteSystem
METIS_GAIN = 0.8  # "auto" takes nested dissection when it needs <= 80 % of the work
SERIAL_BLAS_MIN = 2000  # unknowns from which SuperLU's BLAS calls run on one thread


def _splu(A):
    # minimum degree on A + A^T and a preference for diagonal pivots: the equations of
    # each vertex sit on the diagonal (see TutteSystem), the pattern is nearly symmetric
    with _serial_blas(A.shape[0]):
        return spla.splu(A, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.1,
                         options={"SymmetricMode": True})


_BLAS = None  # threadpoolctl controllers of the loaded BLAS libraries (() if none)


@contextlib.contextmanager
def _one_thread(libs):
    saved = [lib.get_num_threads() for lib in libs]
    for lib in libs:
        lib.set_num_threads(1)
    try:
        yield
    finally:
        for lib, n in zip(libs, saved):
            lib.set_num_threads(n)


def _serial_blas(size: int):
    """Context in which the BLAS that SuperLU calls runs on one thread (systems of at
    least ``SERIAL_BLAS_MIN`` unknowns; a no-op below or without threadpoolctl).

    SuperLU's supernodal updates call BLAS on small panels; a multithreaded OpenBLAS
    gains nothing there, and on a busy machine its waiting threads spin: on the shared
    2-core machine the complex factorisation took 1.5 s instead of 73 ms at mesh
    resolution 60 and 10 s instead of 0.85 s at 160 (one thread: about the time it takes
    unloaded).  One thread also keeps the numbers independent of the BLAS's threads.
    """
    return one_blas_thread() if size >= SERIAL_BLAS_MIN else contextlib.nullcontext()


def one_blas_thread():
    """Context in which the loaded BLAS libraries run on one thread (their thread counts
    restored after; a no-op without threadpoolctl).  Shared with the editor's fit
    (:func:`escherkit.studio.shaping.serial`)."""
    global _BLAS
    if _BLAS is None:
        try:
            from threadpoolctl import ThreadpoolController
        except ImportError:
            _BLAS = ()
        else:
            _BLAS = tuple(ThreadpoolController().select(user_api="blas").lib_controllers)
    return _one_thread(_BLAS) if _BLAS else contextlib.nullcontext()


try:   # SciPy's SuperLU entry point, which splu calls after its checks of the matrix
    from scipy.sparse.linalg._dsolve import _superlu
except ImportError:   # (a SciPy that moved it: splu itself)
    _superlu = None


def _lu_ordered(data: np.ndarray, rows32: np.ndarray, indptr32: np.ndarray, size: int):
    """LU factors of the CSC matrix ``(data, rows32, indptr32)``, already in its
    fill-reducing order (:func:`_gather_permuted`: sorted, no duplicates, int32 indices):
    SuperLU keeps the order (only its postorder of the elimination tree) and pivots on the
    diagonal where it is large enough.  SuperLU is called as splu calls it, without
    splu's checks and sparse matrix object (met once per system: 0.05-0.15 ms of a
    0.3-2 ms factorisation, thousands of times per fit); the same factors."""
    with _serial_blas(size):
        if _superlu is None:
            return spla.splu(sp.csc_matrix((data, rows32, indptr32), shape=(size, size)),
                             permc_spec="NATURAL", diag_pivot_thresh=0.1,
                             options={"SymmetricMode": True})
        return _superlu.gstrf(size, len(data), data, rows32, indptr32,
                              csc_construct_func=sp.csc_array, ilu=False,
                              options={"DiagPivotThresh": 0.1, "ColPerm": "NATURAL",
                                       "PanelSize": None, "Relax": None,
                                       "SymmetricMode": True})


def _metis_ordering(rows, indptr, size):
    """METIS nested dissection of the pattern of ``A + A^T`` (fixed seed), or None
    without pymetis."""
    try:
        import pymetis
    except ImportError:
        return None
    cols = np.repeat(np.arange(size), np.diff(indptr))
    off = rows != cols
    G = sp.csr_matrix((np.ones(2 * int(off.sum())),
                       (np.concatenate([rows[off], cols[off]]),
                        np.concatenate([cols[off], rows[off]]))), shape=(size, size))
    G.sum_duplicates()
    xadj, adjncy = G.indptr.astype(np.int64), G.indices.astype(np.int64)
    opts = pymetis.Options(seed=0)
    if hasattr(pymetis, "CSRAdjacency"):
        perm, _ = pymetis.nested_dissection(pymetis.CSRAdjacency(xadj, adjncy), options=opts)
    else:  # older pymetis
        perm, _ = pymetis.nested_dissection(xadj=xadj, adjncy=adjncy, options=opts)
    perm = np.asarray(perm, dtype=np.int64)
    if not np.array_equal(np.sort(perm), np.arange(size)):
        raise RuntimeError("pymetis returned an invalid permutation")
    return perm


def _gather_permuted(rows, indptr, size, perm):
    """``(perm, gather, rows_p, indptr_p)`` with ``P A P^T = (data[gather], rows_p,
    indptr_p)`` in CSC, ``P`` taking row/column ``perm[k]`` of ``A`` to ``k``."""
    tag = sp.csc_matrix((np.arange(1.0, len(rows) + 1), rows, indptr),
                        shape=(size, size))[perm][:, perm].tocsc()
    tag.sort_indices()  # (else SuperLU sorts the shared index arrays in place)
    # (the pattern has no duplicates, nor has its permutation: SuperLU may take it as is)
    return (perm, tag.data.astype(np.int64) - 1, tag.indices.astype(np.intc),
            tag.indptr.astype(np.intc))


def _lu_multiply_adds(lu) -> int:
    """Multiply-adds of the right-looking LU with the factors' pattern."""
    L, U = lu.L.tocsc(), lu.U.tocsr()
    return int(np.dot(np.diff(L.indptr) - 1, np.diff(U.indptr) - 1))


class Factorization:
    """LU factors of ``A(w)``: the solution and, from the same factors, the adjoint.

    ``solve()`` -> x (2n,) interleaved; ``gradient(x, g)`` -> dL/dw (E,) given
    g = dL/dx (2n,): one adjoint solve ``A^T lambda = g``, then
    ``dL/dw_e = -lambda^T (dA/dw_e) x`` (for the complex form ``A^H`` and the real part).
    ``g`` (2n, k) gives k such gradients (E, k) from one solve with k right-hand sides:
    with unit vectors, rows of the Jacobian ``dx/dw`` (the editor's handle fit).
    The fill-reducing ordering P depends only on the sparsity pattern: it is computed once
    per system (:meth:`TutteSystem.fill_ordering`); every factorisation assembles
    ``P A P^T`` directly (one gather of the non-zeros) and factorises it as it is, so
    every solve takes the same numerical path.
    """

    def __init__(self, system: TutteSystem, w: np.ndarray):
        self.system = s = system
        data = s._data(w)
        self.perm, gather, rows_p, indptr_p = s.fill_ordering()
        self.lu = _lu_ordered(data[gather], rows_p, indptr_p, len(self.perm))

    def _solve(self, b, trans="N"):
        with _serial_blas(len(b)):
            y = self.lu.solve(b[self.perm], trans=trans)
        out = np.empty_like(y)
        out[self.perm] = y
        return out

    def solve(self) -> np.ndarray:
        s = self.system
        if s.complex is None:
            return self._solve(s.rhs)
        z = self._solve(s.complex["rhs"])
        return np.stack([z.real, z.imag], axis=1).ravel()

    def gradient(self, x: np.ndarray, g: np.ndarray) -> np.ndarray:
        """dL/dw (E,) for g = dL/dx (2n,), or (E, k) for k cotangents g (2n, k)."""
        s = self.system
        cols = (slice(None),) if g.ndim == 1 else (slice(None), None)
        if s.complex is None:
            lam = self._solve(g, trans="T")
            return -(s.coef_t @ (lam[s.rows] * x[s.cols][cols]))
        c = s.complex
        lam = self._solve(g[0::2] + 1j * g[1::2], trans="H")
        z = x[0::2] + 1j * x[1::2]
        # dL = Re(conj(g) dz), dz = -A^-1 dA z  =>  dL/dw_e = -Re(lambda^H A_e z)
        return -(c["coef_h"] @ (lam[c["rows"]] * np.conj(z[c["cols"]])[cols])).real


_SYSTEMS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
_CIRCULATIONS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def tutte_system(mesh: TileMesh, group: GroupSpec | str) -> TutteSystem:
    """The system of ``mesh`` and ``group``, assembled once and shared (by
    :class:`OrbifoldTutte` and :func:`~escherkit.check_tile`) while the mesh lives.
    A deformed group gets the system of its canonical base group."""
    group = get_group(group).base
    per_mesh = _SYSTEMS.setdefault(mesh, {})
    if group.name not in per_mesh:
        per_mesh[group.name] = TutteSystem(mesh, group)
    return per_mesh[group.name]


def circulation_matrix(mesh: TileMesh, group: GroupSpec | str) -> sp.csr_matrix:
    """(E, F) sparse ``C``: ``c = C @ phi`` is the co-boundary of a potential ``phi`` on the
    faces, as the system's directed edges see it (``c_ij = -c_ji``).

    ``c_ij = phi(face left of i->j) - phi(face right of it)``.  Across a mirror the face
    outside counts 0 (its mirror image carries ``-phi``: the potential is twisted, its sign
    follows the orientation of the copy, so that ``c`` is the same on every copy); across
    side ``a`` of a pairing ``g`` the face outside is the face inside at the twin edge on
    side ``b``, with the sign ``det g``, and the twin edge itself gets no circulation (a
    glued edge is one edge of the orbifold, its circulation goes on one copy).
    In every vertex's (glued) equation ``c`` sums to zero, and over a closed loop of faces
    it has no flux: weights ``S + |c| + c`` (``S`` symmetric) are balanced and drift-free.
    """
    group = get_group(group)
    n, E, F = mesh.n_vertices, mesh.n_edges, len(mesh.faces)
    src, dst = mesh.edges[:, 0], mesh.edges[:, 1]
    key = src * n + dst

    def edge(u, v):
        return np.searchsorted(key, np.asarray(u) * n + np.asarray(v))

    left, right = np.full(E, -1), np.full(E, -1)
    for k in range(3):
        e = edge(mesh.faces[:, k], mesh.faces[:, (k + 1) % 3])
        left[e] = np.arange(F)
        right[edge(dst[e], src[e])] = np.arange(F)
    rows = [np.arange(E)[left >= 0], np.arange(E)[right >= 0]]
    cols = [left[left >= 0], right[right >= 0]]
    vals = [np.ones((left >= 0).sum()), -np.ones((right >= 0).sum())]
    zero = np.zeros(E, dtype=bool)
    for p in group.pairings:
        A = mesh.sides[p.a]
        B = mesh.sides[p.b] if p.reverses_orientation else mesh.sides[p.b][::-1]
        sign = float(np.sign(np.linalg.det(p.g[:, :2])))
        for u, v, bu, bv in zip(A[:-1], A[1:], B[:-1], B[1:]):
            eb = edge([bu, bv], [bv, bu])
            zero[eb] = True
            fb = max(left[eb[0]], right[eb[0]])  # the face inside at the twin edge
            for e in edge([u, v], [v, u]):
                rows.append([e])
                cols.append([fb])
                vals.append([sign if left[e] < 0 else -sign])
    rows, cols, vals = map(np.concatenate, (rows, cols, vals))
    keep = ~zero[rows]
    return sp.csr_matrix((vals[keep], (rows[keep], cols[keep])), shape=(E, F))


SMOOTH_ABS = 0.2 * W_MIN
"""``|c|`` is smoothed to ``sqrt(c^2 + d^2) - d`` (``d = SMOOTH_ABS`` for the paper's weight
range, ``0.2 lo`` for a range ``(lo, hi)``: :func:`smooth_abs_width`): even (so ``w - w_rev =
2c`` stays exact), zero at ``c = 0`` (no potential: the symmetric weights), and ``w > S - d
>= 0.8 lo > 0`` since ``sqrt(c^2 + d^2) + c > 0``."""


def shared_circulation(mesh: TileMesh, group: GroupSpec | str) -> sp.csr_matrix:
    """:func:`circulation_matrix` of ``mesh`` (made for ``group``), made once while the
    mesh lives and shared (read only) by its tile maps and the outline fit."""
    if mesh not in _CIRCULATIONS:
        _CIRCULATIONS[mesh] = circulation_matrix(mesh, group).tocsr()
    return _CIRCULATIONS[mesh]


def smooth_abs_width(weight_range=WEIGHT_RANGE) -> float:
    """The width ``d`` of the smoothed ``|c|`` of the balanced Laplacian: ``0.2 lo`` (so
    that every weight stays above ``0.8 lo``; :data:`SMOOTH_ABS` for the paper's range)."""
    return 0.2 * weight_range_bounds(weight_range)[0]


LAPLACIANS = ("auto", "directed", "symmetric", "balanced")
"""The Laplacians of an embedding (see :class:`~escherkit.tile.embedding.OrbifoldTutte`)."""


def embedding_args(mesh: TileMesh, group: GroupSpec | str, laplacian: str, weight_range,
                   what: str) -> tuple:
    """``(mesh, group, system, laplacian, weight_range)`` of an embedding of ``mesh`` (the
    arguments of :class:`TutteMap` and :class:`~escherkit.tile.embedding.OrbifoldTutte`,
    ``what``) checked: ValueError for anything but a TileMesh of the canonical ``group``, a
    valid weight range and a Laplacian of :data:`LAPLACIANS` ("auto" resolved: balanced for
    the translation groups, else directed)."""
    if not isinstance(mesh, TileMesh):
        raise ValueError(f"mesh: expected a TileMesh (escherkit.make_mesh), got "
                         f"{type(mesh).__name__}")
    group = get_group(group)
    if group.is_deformed:
        raise ValueError(f"{what} needs the canonical group, got a deformed "
                         f"{group.name}: solve with group.base and map the tile by "
                         "group.linear (V @ A.T; the embedding is affine-covariant)")
    weight_range_bounds(weight_range)  # validates
    if laplacian not in LAPLACIANS:
        raise ValueError("laplacian: expected 'auto', 'directed', 'symmetric' or "
                         f"'balanced', got {laplacian!r}")
    if mesh.group != group.name:
        raise ValueError(f"mesh was made for group {mesh.group!r}, got group "
                         f"{group.name!r}")
    system = tutte_system(mesh, group)
    if laplacian == "auto":
        laplacian = "balanced" if len(system.roles.gauge) else "directed"
    return mesh, group, system, laplacian, tuple(float(x) for x in weight_range)


class TutteMap:
    """The tile of ``mesh`` as a numpy function of its parameters: what
    :class:`~escherkit.tile.embedding.OrbifoldTutte` computes, without torch or autograd
    (the saved tile of the outline fit, the inverse's check of it).

    ``laplacian`` and ``weight_range`` as OrbifoldTutte's ("auto": balanced for the
    translation groups, else directed).  ``tile_map(theta, potential=None)`` -> (n, 2)
    float64 positions in the group's canonical frame; ``potential`` (F,) the balanced
    Laplacian's face potential (None: zero).  It has the attributes of an embedding that
    :func:`~escherkit.tile.inverse.tile_parameters` reads (``mesh``, ``group``,
    ``system``, ``laplacian``, ``weight_range``).
    """

    def __init__(self, mesh: TileMesh, group: GroupSpec | str, laplacian: str = "auto",
                 weight_range=WEIGHT_RANGE):
        self.mesh, self.group, self.system, self.laplacian, self.weight_range = \
            embedding_args(mesh, group, laplacian, weight_range, "TutteMap")
        self.lo, self.span = weight_range_bounds(self.weight_range)
        self.smooth = smooth_abs_width(self.weight_range)
        self.circulation = (shared_circulation(mesh, self.group)
                            if self.laplacian == "balanced" else None)

    def weights(self, theta, potential=None) -> np.ndarray:
        """The Laplacian's weights (E,) for ``theta`` (E,) (and the potential)."""
        theta = np.asarray(theta, dtype=np.float64)
        if theta.shape != (self.mesh.n_edges,) or not np.all(np.isfinite(theta)):
            raise ValueError(f"theta: expected {self.mesh.n_edges} finite numbers, got shape "
                             f"{theta.shape}")
        potential = None if potential is None else np.asarray(potential, dtype=np.float64)
        return self.weights_and_partials(theta, potential)[0]

    def weights_and_partials(self, theta: np.ndarray, potential: np.ndarray | None):
        """``(w, partials)``: the weights of float64 ``theta`` (unchecked: the outline
        fit's step) and what their vector-Jacobian product needs, ``partials["dsig"]``
        (dw/dtheta before the symmetrisation) and, with a potential, ``partials["dc"]``
        (dw/dc of the smoothed ``|c| + c``)."""
        sig = 1.0 / (1.0 + np.exp(-theta))
        w = self.lo + self.span * sig
        partials = {"dsig": self.span * sig * (1.0 - sig)}
        if self.laplacian in ("symmetric", "balanced"):
            w = 0.5 * (w + w[self.system.reverse])
        if self.circulation is not None and potential is not None:
            c = self.circulation @ potential
            root = np.sqrt(c * c + self.smooth ** 2)
            w = w + (root - self.smooth) + c
            partials["dc"] = c / root + 1.0
        return w, partials

    def __call__(self, theta, potential=None) -> np.ndarray:
        return self.system.solve(self.weights(theta, potential))
