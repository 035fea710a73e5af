"""A new triangulation of a valid tile: the same outline, well-shaped triangles.

A tile's connectivity comes from the regular mesh of its basic shape; once the outline has
been fitted to a figure with legs, tails and spikes, no placement of that mesh's interior
vertices avoids slivers (the boundary vertices crowd where the outline is long and the
rest triangles must fan into them).  :func:`remesh_tile` keeps the tile's outline and its
boundary conditions and throws the interior away:

1. the outline is triangulated with no interior vertex (ear clipping), then made
   constrained Delaunay by edge flips (Lawson); an edge that would join two vertices of
   one straight side of the basic shape is never made (it would be degenerate at rest);
   where ear clipping made one, its midpoint becomes an interior vertex;
2. Delaunay refinement (Ruppert): a triangle with an angle under ``min_angle`` or larger
   than the target size gets its circumcentre inserted; a circumcentre that encroaches on
   the outline (lies in the diametral circle of a boundary edge, or behind one) splits
   that edge at its midpoint instead - and, so that the boundary conditions still pair
   vertex with vertex, the edge it is paired with on the twin side at the same time;
3. the rest positions (the mesh in the basic shape, which the embedding's boundary
   conditions and the rest texture use) are the Tutte embedding of the new connectivity
   with mean-value weights of the tile, its boundary on the basic shape's sides (the old
   rest positions, and the midpoints of the split edges).  Any Tutte embedding crowds a
   long thin spike of the tile exponentially into the side it starts from; where that
   folds a triangle in float64, the next, coarser boundary floor is tried, and at the
   last the fold-free map of :func:`~escherkit.tile.quality.untangle` (a regularised
   distortion minimised from the crowded embedding) gives the rest positions instead.

Every step keeps a valid triangulation of the same polygon (a flip only happens on a
convex quadrilateral, an insertion splits the triangle or edge that holds the point), so
the result is a tile with no folded triangle and the same outline; the theorem's other
direction (:func:`escherkit.tile.inverse.tile_parameters`) turns it into weights.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
import shapely

from ..groups import GroupSpec, get_group
from .bounds import as_numpy, signed_areas
from .mesh import TileMesh, mesh_from_arrays, shape_lines
from .quality import untangle

__all__ = ["remesh_outline", "remesh_tile"]

#: A bad triangle whose shortest edge joins two outline vertices that are not neighbours
#: (it spans a sharp corner or a narrow neck) is refined only while its circumradius is
#: above this share of the target edge length: below, refining it never ends.
ACROSS = 0.5
#: A boundary edge shorter than this share of the target edge length is never split,
#: tried in turn: a split is made on the twin side too, and where two thin spikes are
#: paired their triangles can drive each other's splits so far down that the rest
#: positions fold in float64; the next, coarser floor is then tried.
BOUNDARY_FLOORS = (0.002, 0.125)


def _orient(p, q, r) -> float:
    """Twice the signed area of the triangle (p, q, r): positive when counter-clockwise."""
    return (q[0] - p[0]) * (r[1] - p[1]) - (q[1] - p[1]) * (r[0] - p[0])


class _Triangulation:
    """A triangulation being edited: triangles (ccw vertex triples) and a map from each
    directed edge to the triangle that holds it; boundary edges run counter-clockwise."""

    def __init__(self, P: np.ndarray, lines: list, scale: float):
        self.P = [tuple(p) for p in P]
        self.lines = list(lines)                # per vertex: shape lines it lies on
        self.tris: list = []
        self.emap: dict = {}
        self.eps = 1e-12 * scale * scale

    # ---------------------------------------------------------------- predicates
    def orient(self, a, b, c) -> float:
        return _orient(self.P[a], self.P[b], self.P[c])

    def orient_pt(self, a, b, q) -> float:
        return _orient(self.P[a], self.P[b], q)

    def incircle(self, a, b, c, d) -> bool:
        """Whether d lies strictly inside the circumcircle of the ccw triangle (a, b, c)."""
        dx, dy = self.P[d]
        rows = []
        for v in (a, b, c):
            x, y = self.P[v][0] - dx, self.P[v][1] - dy
            rows.append((x, y, x * x + y * y))
        (a1, a2, a3), (b1, b2, b3), (c1, c2, c3) = rows
        det = a1 * (b2 * c3 - b3 * c2) - a2 * (b1 * c3 - b3 * c1) + a3 * (b1 * c2 - b2 * c1)
        size = max(abs(a3), abs(b3), abs(c3))
        return det > 1e-12 * size * size

    def chord(self, a, b) -> bool:
        """An edge a-b would lie along one straight side of the basic shape at rest."""
        return bool(self.lines[a] & self.lines[b])

    # ---------------------------------------------------------------- editing
    def add(self, a, b, c) -> int:
        t = len(self.tris)
        self.tris.append((a, b, c))
        self.emap[a, b] = self.emap[b, c] = self.emap[c, a] = t
        return t

    def remove(self, t):
        a, b, c = self.tris[t]
        for e in ((a, b), (b, c), (c, a)):
            if self.emap.get(e) == t:
                del self.emap[e]
        self.tris[t] = None

    def third(self, a, b):
        t = self.emap.get((a, b))
        if t is None:
            return None, None
        tri = self.tris[t]
        return t, tri[(tri.index(a) + 2) % 3]

    def new_vertex(self, p, lines=frozenset()) -> int:
        self.P.append((float(p[0]), float(p[1])))
        self.lines.append(lines)
        return len(self.P) - 1

    def flip_ok(self, a, b, c, d) -> bool:
        """Edge a-b (triangles (a,b,c), (b,a,d)) may become c-d."""
        return (self.orient(a, d, c) > self.eps and self.orient(d, b, c) > self.eps
                and not self.chord(c, d))

    def legalize(self, stack: list):
        """Lawson flips: every edge on ``stack`` (directed, as in its triangle) and those
        it uncovers made locally Delaunay where the flip is allowed."""
        guard = 0
        while stack:
            guard += 1
            if guard > 200000:
                break
            a, b = stack.pop()
            t1, c = self.third(a, b)
            t2, d = self.third(b, a)
            if t1 is None or t2 is None:
                continue
            if self.incircle(a, b, c, d) and self.flip_ok(a, b, c, d):
                self.remove(t1)
                self.remove(t2)
                self.add(a, d, c)
                self.add(d, b, c)
                stack += [(a, d), (d, b), (b, c), (c, a)]

    def split_triangle(self, t, p) -> int:
        a, b, c = self.tris[t]
        self.remove(t)
        m = self.new_vertex(p)
        self.add(a, b, m)
        self.add(b, c, m)
        self.add(c, a, m)
        self.legalize([(a, b), (b, c), (c, a)])
        return m

    def split_edge(self, a, b, p, lines=frozenset()) -> int:
        """Insert ``p`` on edge a-b (an interior edge: both triangles split; a boundary
        edge a->b: the one triangle holding it)."""
        m = self.new_vertex(p, lines)
        stack = []
        for u, v in ((a, b), (b, a)):
            t, w = self.third(u, v)
            if t is None:
                continue
            self.remove(t)
            self.add(u, m, w)
            self.add(m, v, w)
            stack += [(w, u), (v, w)]
        self.legalize(stack)
        return m

    def locate(self, t, q):
        """Walk from triangle ``t`` towards the point ``q``: ``("in", t)``, ``("edge", (a,
        b))`` for a point on an interior edge, ``("out", (a, b))`` for the boundary edge
        a->b that the walk met, or ``None`` when the walk got lost."""
        tri = self.tris[t]
        g = np.mean([self.P[v] for v in tri], axis=0)
        for _ in range(4 * len(self.tris) + 10):
            a, b, c = tri
            exits, near = [], []
            for u, v in ((a, b), (b, c), (c, a)):
                o = self.orient_pt(u, v, q)
                if o < -self.eps:
                    exits.append((u, v))
                elif o <= self.eps:
                    near.append((u, v))
            if not exits:
                if not near:
                    return "in", t
                if len(near) > 1:
                    return None  # on a vertex
                u, v = near[0]
                return ("edge", (u, v)) if (v, u) in self.emap else ("out", (u, v))
            if len(exits) > 1:  # the one the segment from the start crosses
                cross = [e for e in exits if (self.orient_pt(e[0], e[1], g) > 0) and
                         _segments_cross(self.P[e[0]], self.P[e[1]], g, q)]
                exits = cross or exits
            u, v = exits[0]
            nxt = self.emap.get((v, u))
            if nxt is None:
                return "out", (u, v)
            t, tri = nxt, self.tris[nxt]
        return None


def _segments_cross(p1, p2, q1, q2) -> bool:
    return (_orient(p1, p2, q1) * _orient(p1, p2, q2) <= 0
            and _orient(q1, q2, p1) * _orient(q1, q2, p2) <= 0)


def _ear_clip(T: _Triangulation, loop: list):
    """Triangulate the simple ccw polygon ``loop`` with no new vertex: repeatedly cut off
    the best-shaped ear (a strictly convex corner whose triangle holds no other vertex)."""
    nxt = {v: loop[(k + 1) % len(loop)] for k, v in enumerate(loop)}
    prv = {v: loop[k - 1] for k, v in enumerate(loop)}
    P = np.array(T.P)
    live = set(loop)

    def quality(v):
        u, w = prv[v], nxt[v]
        if T.orient(u, v, w) <= T.eps:
            return -1.0
        others = np.array([x for x in live if x not in (u, v, w)], dtype=np.int64)
        if len(others):
            q = P[others]
            a, b, c = P[u], P[v], P[w]

            def side(p0, p1):
                return (p1[0] - p0[0]) * (q[:, 1] - p0[1]) - (p1[1] - p0[1]) * (q[:, 0] - p0[0])
            inside = (side(a, b) >= -T.eps) & (side(b, c) >= -T.eps) & (side(c, a) >= -T.eps)
            if inside.any():
                return -1.0
        tri = np.array([P[u], P[v], P[w]])
        e = np.linalg.norm(tri - np.roll(tri, 1, axis=0), axis=1)
        area = abs(T.orient(u, v, w)) / 2
        return 4 * math.sqrt(3) * area / float((e * e).sum())  # 1 for equilateral

    score = {v: quality(v) for v in loop}
    while len(live) > 3:
        v = max(live, key=lambda x: score[x])
        if score[v] < 0:
            raise ValueError("V: expected a simple outline (a valid tile), got one with no "
                             "ear left to cut")
        u, w = prv[v], nxt[v]
        T.add(u, v, w)
        live.discard(v)
        nxt[u], prv[w] = w, u
        score[u], score[w] = quality(u), quality(w)
    u = next(iter(live))
    T.add(u, nxt[u], nxt[nxt[u]])


def _circumcentre(P, tri):
    """The triangle's circumcentre; for three points on a line (no circle) the midpoint
    of its longest edge."""
    (ax, ay), (bx, by), (cx, cy) = (P[v] for v in tri)
    d = 2 * (ax * (by - cy) + bx * (cy - ay) + cx * (ay - by))
    if d == 0.0:
        pts = [np.asarray(P[v], dtype=np.float64) for v in tri]
        i = max(range(3), key=lambda k: math.dist(pts[k], pts[(k + 1) % 3]))
        return 0.5 * (pts[i] + pts[(i + 1) % 3])
    a2, b2, c2 = ax * ax + ay * ay, bx * bx + by * by, cx * cx + cy * cy
    ux = (a2 * (by - cy) + b2 * (cy - ay) + c2 * (ay - by)) / d
    uy = (a2 * (cx - bx) + b2 * (ax - cx) + c2 * (bx - ax)) / d
    return np.array([ux, uy])


def _shape_of(P, tri):
    """(circumradius, shortest edge, area) of a triangle."""
    a, b, c = (P[v] for v in tri)
    la, lb, lc = math.dist(b, c), math.dist(c, a), math.dist(a, b)
    area = 0.5 * abs(_orient(a, b, c))
    R = la * lb * lc / (4 * area) if area > 0 else math.inf
    return R, min(la, lb, lc), area


class _Sides:
    """The boundary split by sides: each side's vertex list (counter-clockwise) and which
    side, in which direction, is paired with it."""

    def __init__(self, mesh: TileMesh, group: GroupSpec, new_of_old: dict):
        self.sides = [[new_of_old[int(v)] for v in s] for s in mesh.sides]
        self.twin = {}
        for p in group.pairings:
            self.twin[p.a] = (p.b, p.reverses_orientation)
            self.twin[p.b] = (p.a, p.reverses_orientation)
        self.side_of = {}
        for k, s in enumerate(self.sides):
            for i, j in zip(s[:-1], s[1:]):
                self.side_of[i, j] = k

    def partner(self, i, j):
        """The boundary edge paired with i->j, as (i2, j2) counter-clockwise, or None."""
        s = self.side_of[i, j]
        if s not in self.twin:
            return None
        s2, keep = self.twin[s]
        A, B = self.sides[s], self.sides[s2]
        k = A.index(i)
        n = len(A)
        if keep:  # glide: start to start
            return B[k], B[k + 1]
        return B[n - 2 - k], B[n - 1 - k]

    def insert(self, i, j, m):
        s = self.side_of.pop((i, j))
        lst = self.sides[s]
        k = lst.index(i)
        lst.insert(k + 1, m)
        self.side_of[i, m] = self.side_of[m, j] = s


class _Refinement:
    """Delaunay refinement of a triangulated outline (steps 1 and 2 of the module docs):
    the triangulation ``T``, the boundary by sides, and each vertex's rest position
    (None for interior vertices, placed at the end)."""

    def __init__(self, mesh: TileMesh, P: np.ndarray, group: GroupSpec, min_angle: float,
                 faces: int, floor: float, spike_splits: bool = False):
        """``P`` (b, 2): the outline, the positions of ``mesh.boundary_loop``;
        ``spike_splits``: :meth:`split_longest` where a boundary split is refused."""
        self.floor = floor
        self.spike_splits = spike_splits
        loop = [int(v) for v in mesh.boundary_loop]
        lines = shape_lines(mesh, get_group(mesh.group))
        self.T = T = _Triangulation(P, [lines[v] for v in loop], float(np.ptp(P, axis=0).max()))
        self.rest = [tuple(mesh.vertices[v]) for v in loop]
        self.sides = _Sides(mesh, group, {v: k for k, v in enumerate(loop)})
        area = _polygon_area(P)
        self.h = math.sqrt(4 * area / (math.sqrt(3) * max(faces, 1)))  # equilateral side
        self.big = 1.5 * math.sqrt(3) / 4 * self.h ** 2
        self.B = 1.0 / (2.0 * math.sin(math.radians(min_angle)))
        self.shortest = 1e-3 * self.h
        self.budget = 8 * faces + 4 * len(loop)
        self._edges = None
        _ear_clip(T, list(range(len(loop))))
        T.legalize([e for e in T.emap])
        self._split_chords(len(loop))

    def _split_chords(self, rounds: int):
        """Chords made by ear clipping: their midpoints become interior vertices."""
        T = self.T
        for _ in range(rounds):
            chords = [(a, b) for (a, b) in T.emap if a < b and (b, a) in T.emap
                      and T.chord(a, b)]
            if not chords:
                return
            for a, b in chords:  # (a split's flips may have removed a later one)
                if (a, b) in T.emap and (b, a) in T.emap:
                    T.split_edge(a, b, 0.5 * (np.asarray(T.P[a]) + np.asarray(T.P[b])))
                    self.rest.append(None)

    def split_boundary(self, i, j, local) -> bool:
        """Split the boundary edge i->j and its twin; False when it is no longer than
        twice ``local`` (the bad triangle's shortest edge: splitting it would not make the
        triangles there better, only smaller) or than ``floor`` of the target size."""
        T, rest = self.T, self.rest
        if math.dist(T.P[i], T.P[j]) < max(2 * local, self.floor * self.h):
            return False
        pair = self.sides.partner(i, j)
        for a, b in [(i, j)] + ([pair] if pair is not None and pair != (i, j) else []):
            p = 0.5 * (np.asarray(T.P[a]) + np.asarray(T.P[b]))
            m = T.split_edge(a, b, p, T.lines[a] & T.lines[b])
            rest.append(tuple(0.5 * (np.asarray(rest[a]) + np.asarray(rest[b]))))
            self.sides.insert(a, b, m)
        self._edges = None
        return True

    def split_longest(self, tri) -> bool:
        """Split a bad triangle's longest edge at its midpoint, where two or three of
        its vertices lie on the outline and that edge is an interior one no shorter than
        twice the boundary floor; whether it was.  The fallback where the
        circumcentre lies beyond a boundary that is already split as finely as it helps:
        inside a spike whose two sides lie on one straight side at rest, no edge may join
        them (:meth:`_Triangulation.chord`), and only interior vertices shape its
        triangles."""
        T = self.T
        if not self.spike_splits or sum(bool(T.lines[v]) for v in tri) < 2:
            return False   # (a triangle with two outline vertices or three: a spike's)
        a, b = max(((tri[0], tri[1]), (tri[1], tri[2]), (tri[2], tri[0])),
                   key=lambda e: math.dist(T.P[e[0]], T.P[e[1]]))
        if (b, a) not in T.emap or math.dist(T.P[a], T.P[b]) < 2 * self.floor * self.h:
            return False
        T.split_edge(a, b, 0.5 * (np.asarray(T.P[a]) + np.asarray(T.P[b])))
        self.rest.append(None)
        return True

    def across(self, tri) -> bool:
        """The shortest edge joins two outline vertices that are not neighbours on it."""
        T, side_of = self.T, self.sides.side_of
        a, b, c = tri
        u, v = min(((a, b), (b, c), (c, a)), key=lambda e: math.dist(T.P[e[0]], T.P[e[1]]))
        return bool(T.lines[u]) and bool(T.lines[v]) and (u, v) not in side_of \
            and (v, u) not in side_of

    def encroached(self, c):
        """The boundary edge whose diametral circle holds ``c`` (the longest), or None."""
        if self._edges is None:
            edges = np.array(list(self.sides.side_of), dtype=np.int64)
            P = np.array(self.T.P)
            mid = 0.5 * (P[edges[:, 0]] + P[edges[:, 1]])
            rad = 0.5 * np.linalg.norm(P[edges[:, 0]] - P[edges[:, 1]], axis=1)
            self._edges = (edges, mid, rad)
        edges, mid, rad = self._edges
        hit = np.nonzero(np.linalg.norm(mid - c, axis=1) < rad * (1 - 1e-9))[0]
        return None if not len(hit) else tuple(int(x) for x in edges[hit[np.argmax(rad[hit])]])

    def refine_one(self, t, tri) -> bool | None:
        """Improve one triangle: None when it is good enough (or exempt), else whether a
        vertex went in (its circumcentre, or a boundary midpoint it encroached on)."""
        T = self.T
        R, lmin, area = _shape_of(T.P, tri)
        if not (R > self.B * lmin * (1 + 1e-9) or area > self.big) or R < self.shortest:
            return None
        if R < ACROSS * self.h and self.across(tri):
            return None  # spans a sharp corner or a narrow neck of the outline: as it is
        c = _circumcentre(T.P, tri)
        edge = self.encroached(c)
        if edge is not None:
            return self.split_boundary(*edge, lmin) or self.split_longest(tri)
        where = T.locate(t, c)
        if where is None:
            return False
        if where[0] == "out":
            return self.split_boundary(*where[1], lmin) or self.split_longest(tri)
        if where[0] == "in":
            T.split_triangle(where[1], c)
        else:
            T.split_edge(*where[1], c)
        self.rest.append(None)
        return True

    def run(self, max_vertices: int):
        T, skip = self.T, set()
        queue = list(range(len(T.tris)))
        budget = min(max_vertices, self.budget)
        while queue and len(T.P) < budget:
            t = queue.pop()
            tri = T.tris[t]
            if tri is None or tri in skip:
                continue
            before = len(T.tris)
            done = self.refine_one(t, tri)
            if done is False:
                skip.add(tri)
            elif done:
                queue += range(before, len(T.tris))
                queue.append(t)  # gone if it was split; else looked at again

    def result(self, mesh: TileMesh, rescue: bool = True):
        """``(new mesh, W)``: the triangles kept, the rest positions placed (``rescue``:
        made fold-free by :func:`untangle` where the Tutte embedding folds)."""
        T, rest, sides = self.T, self.rest, self.sides.sides
        F = np.array([tri for tri in T.tris if tri is not None], dtype=np.int64)
        W = np.array(T.P)
        used = np.unique(F)
        if len(used) != len(W):  # compact, keeping the order
            keep = np.zeros(len(W), dtype=bool)
            keep[used] = True
            renum = np.cumsum(keep) - 1
            F, W = renum[F], W[keep]
            rest = [r for r, k in zip(rest, keep) if k]
            sides = [[int(renum[v]) for v in s] for s in sides]
        R = _rest_positions(W, F, rest, rescue)
        new = mesh_from_arrays(mesh.group, R, F, resolution=mesh.resolution,
                               sides=tuple(np.array(s, dtype=np.int64) for s in sides))
        return new, W


def remesh_tile(mesh: TileMesh, V, group: GroupSpec | str | None = None,
                min_angle: float = 28.0, faces: int | None = None,
                max_vertices: int = 20000, floors: tuple = BOUNDARY_FLOORS,
                spike_splits: bool = False):
    """A well-shaped triangulation of the valid tile ``V`` (n, 2) of ``mesh``: returns
    ``(new mesh, W)``, W (n', 2) its tile.

    The outline is kept: every boundary vertex of ``mesh`` stays (vertex ``k`` of the new
    mesh is ``mesh.boundary_loop[k]``, at the same position), boundary edges may be split
    at their midpoints (always with their twin on the paired side, so that the
    boundary conditions still pair vertex with vertex), the interior is new (see the
    module docs).  ``min_angle`` (degrees, at most 30): the Delaunay refinement's
    target smallest angle (the outline's own sharp corners stay as they are).  ``faces``:
    about how many triangles (default that of ``mesh``); at most ``max_vertices``
    vertices.  ``floors``: the boundary floors tried in turn (:data:`BOUNDARY_FLOORS`):
    a boundary edge shorter than that share of the target edge length is never split.
    ``spike_splits``: where a bad triangle's circumcentre lies beyond a boundary split
    as finely as it helps (inside a spike), its longest interior edge is split instead
    (default False: the triangle is left as it is; True finds well-shaped triangles in
    thin spikes, with more vertices, which a Tutte embedding at rest crowds).
    ``group``: the (deformed) group of the tile, by default ``mesh.group``.  ValueError
    for a tile that is not valid, or (float64 round-off) a new mesh that folds at rest.
    """
    group = get_group(mesh.group if group is None else group)
    V = as_numpy(V)
    if V.shape != (mesh.n_vertices, 2):
        raise ValueError(f"V: expected ({mesh.n_vertices}, 2) positions for the mesh, got "
                         f"{V.shape}")
    if np.any(signed_areas(V, mesh.faces) <= 0):
        raise ValueError("V: expected a valid tile (every triangle counter-clockwise), got "
                         f"{int(np.sum(signed_areas(V, mesh.faces) <= 0))} folded")
    return _remesh(mesh, V[mesh.boundary_loop], group, min_angle, faces, max_vertices,
                   floors, spike_splits)


def remesh_outline(mesh: TileMesh, P, group: GroupSpec | str | None = None,
                   min_angle: float = 28.0, faces: int | None = None,
                   max_vertices: int = 20000, floors: tuple = BOUNDARY_FLOORS,
                   spike_splits: bool = False):
    """:func:`remesh_tile` from the outline alone: ``P`` (b, 2) the positions of
    ``mesh.boundary_loop``, a simple counter-clockwise polygon that meets the group's
    boundary conditions (a fitted boundary, :mod:`escherkit.fit.boundary`).  Returns
    ``(new mesh, W)``.  ValueError for an outline that is not simple and counter-clockwise,
    or a new mesh that folds at rest."""
    group = get_group(mesh.group if group is None else group)
    P = as_numpy(P)
    b = len(mesh.boundary_loop)
    if P.shape != (b, 2):
        raise ValueError(f"P: expected ({b}, 2) outline positions for the mesh's boundary "
                         f"loop, got {P.shape}")
    if not np.all(np.isfinite(P)) or _polygon_area(P) <= 0 or not shapely.is_simple(
            shapely.linearrings(P)):
        raise ValueError("P: expected a simple counter-clockwise outline, got one that "
                         "crosses itself, runs clockwise or is not finite")
    return _remesh(mesh, P, group, min_angle, faces, max_vertices, floors, spike_splits)


def _polygon_area(P: np.ndarray) -> float:
    """Signed area of the closed polygon P (b, 2) (positive counter-clockwise)."""
    x, y = P[:, 0], P[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


def _remesh(mesh, P, group, min_angle, faces, max_vertices, floors=BOUNDARY_FLOORS,
            spike_splits=False):
    if not 0 < min_angle <= 30:
        raise ValueError(f"min_angle: expected degrees in (0, 30], got {min_angle!r}")
    floors = tuple(floors)
    if not floors or not all(isinstance(f, (int, float)) and 0 < f < 1 for f in floors):
        raise ValueError(f"floors: expected shares of the target edge length in (0, 1), got "
                         f"{floors!r}")
    for k, floor in enumerate(floors):
        work = _Refinement(mesh, P, group, min_angle,
                           len(mesh.faces) if faces is None else int(faces), floor,
                           spike_splits)
        work.run(max_vertices)
        try:
            return work.result(mesh, rescue=k == len(floors) - 1)
        except ValueError:  # folds at rest in float64: the boundary split less finely
            if k == len(floors) - 1:
                raise


def _rest_positions(W: np.ndarray, F: np.ndarray, rest: list, rescue: bool = True
                    ) -> np.ndarray:
    """Rest positions: the known ones (boundary) held, the others the Tutte embedding with
    the mean-value weights of the tile ``W`` (positive on a valid tile), or with uniform
    weights where those leave a triangle too thin for float64 at rest."""
    R = _tutte(W, F, rest, mean_value=True)
    area = signed_areas(R, F)
    if area.min() <= 1e-9 * area.mean():
        uniform = _tutte(W, F, rest, mean_value=False)
        if signed_areas(uniform, F).min() > area.min():
            R, area = uniform, signed_areas(uniform, F)
    if rescue and area.min() <= 1e-9 * area.mean():   # crowded (or folded): untangled
        other = untangle(F, W, R, np.array([r is None for r in rest]))
        if signed_areas(other, F).min() > 0:
            R, area = other, signed_areas(other, F)
    if area.min() <= 0:  # (the exact embedding never folds: float64 round-off only)
        raise ValueError(f"the new mesh folds at rest ({int(np.sum(area <= 0))} triangles)")
    return R


def _tutte(W: np.ndarray, F: np.ndarray, rest: list, mean_value: bool) -> np.ndarray:
    n = len(W)
    known = np.array([r is not None for r in rest])
    R = np.zeros((n, 2))
    R[known] = np.array([r for r in rest if r is not None])
    free = np.nonzero(~known)[0]
    if not len(free):
        return R
    # mean-value weight of edge i->j: (tan(a/2) + tan(b/2)) / |w_j - w_i|, a and b the
    # angles at i of the two triangles beside the edge
    rows, cols, vals = [], [], []
    for k in range(3):
        i, j, l = F[:, k], F[:, (k + 1) % 3], F[:, (k + 2) % 3]
        u, v = W[j] - W[i], W[l] - W[i]
        ang = np.arctan2(np.abs(u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]), (u * v).sum(1))
        t = np.tan(ang / 2)
        for a, b, d in ((i, j, u), (i, l, v)):
            rows.append(a)
            cols.append(b)
            vals.append(t / np.linalg.norm(d, axis=1) if mean_value else np.ones(len(t)))
    rows, cols, vals = (np.concatenate(x) for x in (rows, cols, vals))
    Wm = sp.csr_matrix((vals, (rows, cols)), shape=(n, n))
    L = sp.diags(np.asarray(Wm.sum(axis=1)).ravel()) - Wm
    pos = np.full(n, -1)
    pos[free] = np.arange(len(free))
    Lff = L[free][:, free].tocsc()
    rhs = -(L[free][:, np.nonzero(known)[0]] @ R[known])
    R[free] = spla.splu(Lff).solve(rhs)
    return R
