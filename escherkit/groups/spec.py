"""Wallpaper groups as declarative data: basic tile, side pairings, mirrors, fixed corners."""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from . import isometry as iso
from .orbifold import corner_classes

_TOL = 1e-9


def _lagrange_reduced(B: np.ndarray) -> np.ndarray:
    """A reduced basis (rows: the shortest lattice vector, then the shortest independent
    one, positively oriented) of the lattice with basis rows ``B`` (Lagrange-Gauss)."""
    b1, b2 = np.array(B[0], dtype=np.float64), np.array(B[1], dtype=np.float64)
    if b1 @ b1 > b2 @ b2:
        b1, b2 = b2, b1
    for _ in range(200):
        mu = round(float(b1 @ b2) / float(b1 @ b1))
        b2 = b2 - mu * b1
        if b2 @ b2 >= b1 @ b1 * (1 - 1e-12):
            break
        b1, b2 = b2, b1
    if b1[0] * b2[1] - b1[1] * b2[0] < 0:
        b2 = -b2
    return np.stack([b1, b2])


@dataclass(frozen=True)
class SidePairing:
    """Side ``a`` of the basic tile is mapped onto side ``b`` by the isometry ``g`` (2,3).

    Sides are numbered by the polygon: side ``k`` runs from corner ``k`` to corner ``k+1``
    (counter-clockwise).  For an orientation-preserving ``g`` the start of side ``a`` lands
    on the end of side ``b``; for an orientation-reversing one (a glide) on its start.
    """

    a: int
    b: int
    g: np.ndarray

    @property
    def reverses_orientation(self) -> bool:
        return bool(np.linalg.det(self.g[:, :2]) < 0)


@dataclass(frozen=True, eq=False)
class GroupSpec:
    """One wallpaper group with one choice of basic tile and boundary conditions.

    Attributes
    ----------
    name : str
        Orbifold (Conway) notation, e.g. ``"632"``; variants carry a suffix
        (``"333/hexagon"``).
    iuc : str
        International (IUC) short name, e.g. ``"p6"``.
    corners : (k, 2) float64 ndarray
        Corners of the basic tile, counter-clockwise, in the canonical frame.  Midpoints
        of sides whose halves are paired are corners too (with a straight angle).
    pairings : tuple of SidePairing
        Sides matched to each other by an isometry of the group (paper, Eq. 1).
    mirrors : tuple of int
        Sides that lie on mirror lines: their vertices slide along the line.
    copies_per_cell : int
        How many copies of the tile make up one primitive lattice cell.
    description : str
        One line for people.
    linear : (2, 2) float64 ndarray
        The linear map ``A`` this group was deformed by from its canonical form
        (:meth:`deformed`); the identity for the canonical groups.
    base : GroupSpec
        The canonical group (``self`` for the canonical groups).

    Which corners are cone points or mirror corners is derived from the corner angles
    (:attr:`cones`, :attr:`mirror_corners`, :func:`~escherkit.groups.orbifold.corner_classes`):
    those are fixed points of the embedding; the other corners move like any boundary
    vertex, paired with a twin or sliding on a mirror.
    """

    name: str
    iuc: str
    corners: np.ndarray
    pairings: tuple
    mirrors: tuple = ()
    copies_per_cell: int = 1
    description: str = ""
    linear: np.ndarray = None
    _base: GroupSpec | None = field(default=None, repr=False)

    def __post_init__(self):
        object.__setattr__(self, "corners", np.asarray(self.corners, dtype=np.float64))
        A = np.eye(2) if self.linear is None else np.array(self.linear, dtype=np.float64)
        A.setflags(write=False)
        object.__setattr__(self, "linear", A)
        self._validate()

    @property
    def base(self) -> GroupSpec:
        """The canonical group this one was deformed from (itself if not deformed)."""
        return self if self._base is None else self._base

    @property
    def is_deformed(self) -> bool:
        return self._base is not None

    def deformed(self, A) -> GroupSpec:
        """The same wallpaper group conjugated by the linear map ``A`` (2,2).

        Corners become ``A c``, every pairing ``g`` becomes ``A g A^-1`` and mirrors stay
        on the same sides; the lattice becomes ``L A^T`` (rows ``A l``).  ``A`` must keep
        the group: every conjugated generator must again be an isometry (true for any
        ``A`` up to similarity for o and 2222, for a stretch along the mirror and glide
        axes of the rectangular and rhombic groups, and only for similarities otherwise;
        see :mod:`escherkit.groups.lattice`).  Deforming a deformed group composes the maps:
        the result has ``linear = A @ self.linear`` and the same :attr:`base`.

        Raises
        ------
        ValueError
            For an ``A`` that is not a finite (2,2) matrix of positive determinant, or
            one that does not keep the group (the message names the generator).
        """
        A = np.asarray(A.detach().cpu().numpy() if hasattr(A, "detach") else A,
                       dtype=np.float64)
        if A.shape != (2, 2) or not np.all(np.isfinite(A)):
            raise ValueError(f"A: expected a finite (2, 2) matrix, got shape {A.shape}"
                             + ("" if A.shape != (2, 2) else " with NaN or inf entries"))
        det = float(np.linalg.det(A))
        if det <= 1e-12:
            raise ValueError(f"A: expected a positive determinant (keep orientation), "
                             f"got det {det:.4g}")
        Ai = np.linalg.inv(A)

        def conj(g):
            M = A @ g[:, :2] @ Ai
            return np.concatenate([M, (A @ g[:, 2])[:, None]], axis=1)

        def check(g, what):
            M = g[:, :2]
            err = float(np.max(np.abs(M.T @ M - np.eye(2))))
            if err > 1e-9:
                raise ValueError(
                    f"A = {np.round(A, 6).tolist()} does not keep group {self.name}: "
                    f"{what} becomes {np.round(M, 6).tolist()}, which is not an isometry "
                    f"(|M^T M - I| = {err:.2e}); allowed maps: escherkit.groups.lattice")

        pairings = []
        for p in self.pairings:
            g = conj(p.g)
            check(g, f"pairing {p.a}->{p.b}")
            pairings.append(SidePairing(p.a, p.b, g))
        for k, r in zip(self.mirrors, self.mirror_reflections()):
            check(conj(r), f"the mirror of side {k}")
        out = GroupSpec(self.name, self.iuc, self.corners @ A.T, tuple(pairings),
                        self.mirrors, self.copies_per_cell, self.description,
                        linear=A @ self.linear, _base=self.base)
        # the lattice and the cell's copies carried over by A (exact), instead of the
        # closure search, whose ball of group elements grows with the stretch squared
        lattice, cells = self._structure
        lattice = _lagrange_reduced(lattice @ A.T)
        ref = out.reference_point
        cells = [out._reduce(conj(g), lattice, ref) for g in cells]
        # (as in the search: the identity first, ref being moved by every other element)
        cells.sort(key=lambda g: (np.linalg.norm(iso.apply(g, ref) - ref), g[0, 0], g[1, 0]))
        out.__dict__["_structure"] = (lattice, np.stack(cells))
        return out

    # ------------------------------------------------------------------ basics
    @property
    def n_sides(self) -> int:
        return len(self.corners)

    def side_endpoints(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        return self.corners[k], self.corners[(k + 1) % self.n_sides]

    @property
    def orbifold(self) -> str:
        return self.name.split("/")[0]

    @cached_property
    def cones(self) -> tuple:
        """``(corner, order)`` of each rotation centre of the orbifold (2 pi / order = the
        total angle of its corner class), one corner per centre."""

        return tuple((cc.members[0], round(2 * np.pi / cc.angle)) for cc in
                     corner_classes(self) if cc.singular and cc.mirror is None)

    @cached_property
    def mirror_corners(self) -> tuple:
        """``(corner, order)`` of each mirror corner (where mirrors meet at pi / order)."""

        return tuple((cc.members[0], round(np.pi / cc.angle)) for cc in
                     corner_classes(self) if cc.singular and cc.mirror is not None)

    @property
    def is_rigid(self) -> bool:
        """True for the four mirror-only groups, whose boundary cannot move."""
        return not self.pairings

    @cached_property
    def area(self) -> float:
        x, y = self.corners[:, 0], self.corners[:, 1]
        return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))

    def _validate(self):
        if self.area <= 0:
            raise ValueError(f"group {self.name}: corners: expected counter-clockwise order, "
                             f"got signed area {self.area:.4g}")
        used = set(self.mirrors)
        for p in self.pairings:
            for s in (p.a, p.b):
                if s in used:
                    raise ValueError(f"group {self.name}: side {s} has two conditions")
                used.add(s)
            a0, a1 = self.side_endpoints(p.a)
            b0, b1 = self.side_endpoints(p.b)
            img = iso.apply(p.g, np.stack([a0, a1]))
            want = np.stack([b0, b1]) if p.reverses_orientation else np.stack([b1, b0])
            if not np.allclose(img, want, atol=1e-9):
                raise ValueError(
                    f"group {self.name}: pairing {p.a}->{p.b} maps {img.tolist()} "
                    f"instead of {want.tolist()}"
                )
        if used != set(range(self.n_sides)):
            raise ValueError(f"group {self.name}: sides {set(range(self.n_sides)) - used} "
                             "have no boundary condition")

    # --------------------------------------------------------------- the group
    def mirror_reflections(self) -> list[np.ndarray]:
        return [iso.reflection(*self.side_endpoints(k)) for k in self.mirrors]

    def generators(self) -> list[np.ndarray]:
        """Isometries that move the tile onto its neighbours (they generate the group)."""
        gens = [p.g for p in self.pairings] + [iso.inverse(p.g) for p in self.pairings]
        return gens + self.mirror_reflections()

    @cached_property
    def _structure(self):
        """Lattice basis (2,2) (rows) and one isometry per copy in a lattice cell."""
        ref = self.reference_point
        diam = float(np.max(np.linalg.norm(self.corners - ref, axis=1)))
        radius = 8.0 * diam
        elements = {self._key(iso.IDENTITY): iso.IDENTITY}
        frontier = [iso.IDENTITY]
        gens = self.generators()
        while frontier:
            nxt = []
            for g in frontier:
                for h in gens:
                    gh = iso.compose(g, h)
                    if np.linalg.norm(iso.apply(gh, ref) - ref) > radius:
                        continue
                    k = self._key(gh)
                    if k not in elements:
                        elements[k] = gh
                        nxt.append(gh)
            frontier = nxt
        trans = np.array([g[:, 2] for g in elements.values()
                          if np.allclose(g[:, :2], np.eye(2), atol=1e-9)
                          and np.linalg.norm(g[:, 2]) > 1e-9])
        order = np.argsort(np.linalg.norm(trans, axis=1))
        t1 = trans[order[0]]
        t2 = next(t for t in trans[order] if abs(t1[0] * t[1] - t1[1] * t[0]) > 1e-9)
        if t1[0] * t2[1] - t1[1] * t2[0] < 0:
            t2 = -t2
        lattice = np.stack([t1, t2])
        cells = {}
        for g in elements.values():
            g = self._reduce(g, lattice, ref)
            cells.setdefault(self._key(g), g)
        cell_list = sorted(cells.values(), key=lambda g: (np.linalg.norm(
            iso.apply(g, ref) - ref), g[0, 0], g[1, 0]))
        return lattice, np.stack(cell_list)

    @staticmethod
    def _key(g: np.ndarray) -> tuple:
        return tuple(np.round(g.ravel(), 6) + 0.0)

    @staticmethod
    def _reduce(g: np.ndarray, lattice: np.ndarray, point: np.ndarray) -> np.ndarray:
        """Shift ``g`` by a lattice vector so that ``g(point)`` lies nearest to ``point``.

        Ties (a glide moves every point by half a lattice vector along its axis) go to the
        first candidate; "equal" allows for rounding relative to the lattice's size, so
        that elements one lattice vector apart reduce to the same one.
        """
        d = iso.apply(g, point) - point
        coeff = np.linalg.solve(lattice.T, d)
        tol = 1e-9 * float(np.max(np.linalg.norm(lattice, axis=1)))
        best, best_n = None, np.inf
        base = np.floor(coeff)
        for di in (0, 1):
            for dj in (0, 1):
                n = base + (di, dj)
                r = d - n @ lattice
                if np.linalg.norm(r) < best_n - tol:
                    best, best_n = n, np.linalg.norm(r)
        out = g.copy()
        out[:, 2] -= best @ lattice
        return out

    @property
    def reference_point(self) -> np.ndarray:
        """A generic interior point of the basic tile (not fixed by any group element)."""
        c = self.corners.mean(axis=0)
        return c + 1e-3 * np.array([0.31830988, 0.27182818]) * np.ptp(self.corners, axis=0)

    @property
    def lattice(self) -> np.ndarray:
        """(2,2) rows: a reduced basis of the group's translation lattice."""
        return self._structure[0]

    @property
    def cell_isometries(self) -> np.ndarray:
        """(c,2,3): one isometry per copy of the tile in a lattice cell (identity first)."""
        return self._structure[1]

    def __repr__(self) -> str:
        extra = f", linear={np.round(self.linear, 6).tolist()}" if self.is_deformed else ""
        return f"GroupSpec({self.name!r}, iuc={self.iuc!r}, sides={self.n_sides}{extra})"
