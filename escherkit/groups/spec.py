"""Wallpaper groups as declarative data: basic tile, side pairings, mirrors, fixed corners."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from . import isometry as iso

_TOL = 1e-9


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

    def __post_init__(self):
        object.__setattr__(self, "corners", np.asarray(self.corners, dtype=np.float64))
        self._validate()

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
        from .orbifold import corner_classes

        return tuple((cc.members[0], round(2 * np.pi / cc.angle)) for cc in
                     corner_classes(self) if cc.singular and cc.mirror is None)

    @cached_property
    def mirror_corners(self) -> tuple:
        """``(corner, order)`` of each mirror corner (where mirrors meet at pi / order)."""
        from .orbifold import corner_classes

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
            raise ValueError(f"group {self.name}: corners must be counter-clockwise")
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
        """Shift ``g`` by a lattice vector so that ``g(point)`` lies nearest to ``point``."""
        d = iso.apply(g, point) - point
        coeff = np.linalg.solve(lattice.T, d)
        best, best_n = None, np.inf
        base = np.floor(coeff)
        for di in (0, 1):
            for dj in (0, 1):
                n = base + (di, dj)
                r = d - n @ lattice
                if np.linalg.norm(r) < best_n - 1e-12:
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
        return f"GroupSpec({self.name!r}, iuc={self.iuc!r}, sides={self.n_sides})"
