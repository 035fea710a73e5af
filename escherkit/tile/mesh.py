"""Regular triangulations of a group's basic tile, with the boundary cut into sides."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..groups import GroupSpec, get_group

MIN_RESOLUTION = 3
#: Largest ``resolution`` make_mesh accepts (hexagonal tiles then have about 200k faces
#: and a solve takes seconds; the paper uses 40).
MAX_RESOLUTION = 256


@dataclass(frozen=True, eq=False)
class TileMesh:
    """A disk-topology triangle mesh of a basic tile.

    Attributes
    ----------
    vertices : (n, 2) float64 ndarray
        Rest positions in the group's canonical frame (the basic tile).
    faces : (m, 3) int64 ndarray
        Triangles, counter-clockwise (positive signed area at rest).
    uv : (n, 2) float64 ndarray
        Texture coordinates: rest positions scaled uniformly into [0, 1]^2 (u right, v up).
    sides : tuple of (k_s,) int64 ndarrays
        For each side of the group's polygon, the vertices along it in counter-clockwise
        order, both end corners included.
    corners : (c,) int64 ndarray
        Vertex index of each polygon corner.
    edges : (E, 2) int64 ndarray
        Directed edges ``(i, j)``, both directions of every mesh edge, sorted by ``i``.
    group : str
        Name of the group the mesh was made for.
    resolution : int
        Vertices per side of the basic shape actually used.
    remeshed : bool
        False for :func:`make_mesh`'s regular triangulation (rebuilt from ``group`` and
        ``resolution``), True for any other connectivity (:func:`mesh_from_arrays`, e.g.
        a tile re-triangulated by :func:`escherkit.tile.remesh.remesh_tile`): run
        folders then carry its faces and rest positions (:func:`mesh_arrays`).
    """

    vertices: np.ndarray
    faces: np.ndarray
    uv: np.ndarray
    sides: tuple
    corners: np.ndarray
    edges: np.ndarray
    group: str
    resolution: int
    remeshed: bool = False

    def __post_init__(self):
        V, F = self.vertices, self.faces
        if not isinstance(V, np.ndarray) or V.ndim != 2 or V.shape[1:] != (2,) or \
                not np.issubdtype(V.dtype, np.floating):
            raise ValueError(f"vertices: expected an (n, 2) float ndarray, got "
                             f"{getattr(V, 'shape', type(V).__name__)}")
        if not np.all(np.isfinite(V)):
            raise ValueError("vertices: expected finite positions, got NaN or inf")
        if not isinstance(F, np.ndarray) or F.ndim != 2 or F.shape[1:] != (3,) or \
                not np.issubdtype(F.dtype, np.integer):
            raise ValueError(f"faces: expected an (m, 3) integer ndarray, got "
                             f"{getattr(F, 'shape', type(F).__name__)}")
        if len(F) and (F.min() < 0 or F.max() >= len(V)):
            raise ValueError(f"faces: expected indices in [0, {len(V)}), got "
                             f"[{F.min()}, {F.max()}]")
        a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
        area = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (
            c[:, 0] - a[:, 0])
        bad = int(np.sum(area <= 0))
        if bad:
            raise ValueError(f"faces: expected counter-clockwise triangles (positive area "
                             f"at the rest positions), got {bad} of {len(F)} clockwise or "
                             "degenerate")

    @property
    def n_vertices(self) -> int:
        return len(self.vertices)

    @property
    def n_edges(self) -> int:
        """Number of directed edges (the number of Laplacian parameters)."""
        return len(self.edges)

    @property
    def boundary_loop(self) -> np.ndarray:
        """(b,) the boundary vertices, counter-clockwise, starting at corner 0."""
        return np.concatenate([s[:-1] for s in self.sides])

    @property
    def interior(self) -> np.ndarray:
        """(n,) bool: True for vertices off the boundary."""
        mask = np.ones(self.n_vertices, dtype=bool)
        mask[self.boundary_loop] = False
        return mask


def _shape_corners(poly: np.ndarray) -> np.ndarray:
    """Corners of ``poly`` that are not straight angles (side midpoints are dropped)."""
    keep = []
    for k in range(len(poly)):
        a, b, c = poly[k - 1], poly[k], poly[(k + 1) % len(poly)]
        u, v = b - a, c - b
        if abs(u[0] * v[1] - u[1] * v[0]) > 1e-9 * np.linalg.norm(u) * np.linalg.norm(v):
            keep.append(k)
    return poly[keep]


def _triangle_grid(a, b, c, k):
    """Points and faces of triangle (a,b,c) cut into k^2 similar triangles."""
    idx = {}
    pts = []
    for i in range(k + 1):
        for j in range(k + 1 - i):
            idx[i, j] = len(pts)
            pts.append(a + (b - a) * (i / k) + (c - a) * (j / k))
    faces = []
    for i in range(k):
        for j in range(k - i):
            faces.append((idx[i, j], idx[i + 1, j], idx[i, j + 1]))
            if i + j < k - 1:
                faces.append((idx[i + 1, j], idx[i + 1, j + 1], idx[i, j + 1]))
    return np.array(pts), np.array(faces)


def _parallelogram_grid(p0, p1, p3, k, pattern):
    """Points and faces of the parallelogram p0, p1, p1+p3-p0, p3, cut into k x k cells.

    pattern "x": diagonals point at the centre (each corner's cell is split through the
    corner); "short": every diagonal along the shorter diagonal of the parallelogram.
    """
    u, v = (p1 - p0) / k, (p3 - p0) / k
    ii, jj = np.meshgrid(np.arange(k + 1), np.arange(k + 1), indexing="ij")
    pts = p0 + ii.reshape(-1, 1) * u + jj.reshape(-1, 1) * v

    def vid(i, j):
        return i * (k + 1) + j

    slash_short = np.linalg.norm(u + v) <= np.linalg.norm(u - v)
    faces = []
    for i in range(k):
        for j in range(k):
            if pattern == "x":
                slash = (i < k / 2) == (j < k / 2)
            else:
                slash = slash_short
            a, b, c, d = vid(i, j), vid(i + 1, j), vid(i + 1, j + 1), vid(i, j + 1)
            faces += [(a, b, c), (a, c, d)] if slash else [(a, b, d), (b, c, d)]
    return pts, np.array(faces)


def _pieces(shape: np.ndarray, k: int):
    if len(shape) == 3:
        return [_triangle_grid(*shape, k)]
    if len(shape) == 4:
        p0, p1, _, p3 = shape
        square = abs(np.dot(p1 - p0, p3 - p0)) < 1e-9
        return [_parallelogram_grid(p0, p1, p3, k, "x" if square else "short")]
    centre = shape.mean(axis=0)
    return [_triangle_grid(centre, shape[i], shape[(i + 1) % len(shape)], k)
            for i in range(len(shape))]


def _merge(pieces):
    pts = np.concatenate([p for p, _ in pieces])
    offs = np.cumsum([0] + [len(p) for p, _ in pieces])
    faces = np.concatenate([f + o for (_, f), o in zip(pieces, offs)])
    keys = np.round(pts * 1e8).astype(np.int64)
    _, first, inverse = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    order = np.sort(first)
    # unique() sorts lexicographically; number vertices in order of first occurrence
    new_of_old = np.searchsorted(order, first)[inverse.ravel()]
    verts = pts[order]
    return verts, new_of_old[faces]


def _orient_ccw(V, F):
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    area = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    F = F.copy()
    F[area < 0] = F[area < 0][:, [0, 2, 1]]
    return F


def _directed_edges(F: np.ndarray) -> np.ndarray:
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    e = np.concatenate([e, e[:, ::-1]])
    e = np.unique(e, axis=0)
    return e[np.lexsort((e[:, 1], e[:, 0]))]


def _side_vertices(V, p0, p1):
    d = p1 - p0
    L2 = float(d @ d)
    s = (V - p0) @ d / L2
    off = np.abs((V[:, 0] - p0[0]) * d[1] - (V[:, 1] - p0[1]) * d[0]) / np.sqrt(L2)
    on = np.nonzero((off < 1e-7) & (s > -1e-9) & (s < 1 + 1e-9))[0]
    return on[np.argsort(s[on])].astype(np.int64)


def segments_for(group: GroupSpec | str, resolution: int) -> int:
    """Number of segments per side of the basic shape that ``make_mesh`` will use."""
    group = get_group(group)
    if not isinstance(resolution, (int, np.integer)) or isinstance(resolution, bool):
        raise ValueError(f"resolution: expected an int, got {type(resolution).__name__}")
    if resolution < MIN_RESOLUTION:
        raise ValueError(f"resolution: expected at least {MIN_RESOLUTION} vertices per side "
                         f"for group {group.name}, got {resolution}")
    if resolution > MAX_RESOLUTION:
        raise ValueError(f"resolution: expected at most {MAX_RESOLUTION} vertices per side "
                         f"for group {group.name}, got {resolution}")
    k = int(resolution) - 1
    if len(_shape_corners(group.corners)) != len(group.corners) and k % 2:
        k += 1  # a side whose halves are paired needs a vertex at its midpoint
    return k


def shape_lines(mesh: TileMesh, group: GroupSpec | str) -> list:
    """Per vertex of ``mesh``, the straight sides of the basic shape (numbered) it lies on
    at rest: ``frozenset()`` inside, two at a corner of the shape.  Two vertices on one
    such side must not share an interior edge: it would be degenerate at rest."""
    shape = _shape_corners(get_group(group).base.corners)
    out = [set() for _ in range(mesh.n_vertices)]
    for k in range(len(shape)):
        for v in _side_vertices(mesh.vertices, shape[k], shape[(k + 1) % len(shape)]):
            out[int(v)].add(k)
    return [frozenset(s) for s in out]


def _boundary_cycle(F: np.ndarray) -> np.ndarray | None:
    """The vertices of the one boundary loop of the triangles ``F`` in order (the edges
    that only one triangle holds, following each triangle's orientation), or None when
    the boundary is not one simple loop."""
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    key = e[:, 0].astype(np.int64) * (int(F.max()) + 1) + e[:, 1]
    rev = e[:, 1].astype(np.int64) * (int(F.max()) + 1) + e[:, 0]
    if len(np.unique(key)) != len(key):
        return None  # a directed edge twice: not an oriented manifold
    outer = e[~np.isin(key, rev)]
    nxt = dict(zip(outer[:, 0].tolist(), outer[:, 1].tolist()))
    if len(nxt) != len(outer):
        return None
    start = int(outer[0, 0])
    loop, v = [start], nxt[start]
    while v != start and len(loop) <= len(outer):
        loop.append(v)
        v = nxt.get(v, start)
    return np.array(loop) if len(loop) == len(outer) else None


def mesh_from_arrays(group: GroupSpec | str, vertices, faces, resolution: int | None = None,
                     sides: tuple | None = None) -> TileMesh:
    """A :class:`TileMesh` of ``group``'s basic tile with any connectivity: ``vertices``
    (n, 2) rest positions in the canonical frame (the boundary on the basic tile's sides),
    ``faces`` (m, 3) counter-clockwise at rest, forming a disk.  ``sides`` (the vertices
    along each side of the group's polygon) are, unless given, the faces' boundary loop
    cut at the corners (each side's vertices then checked to lie on it at rest).  The
    rest texture coordinates are made as :func:`make_mesh` makes them.

    Raises ValueError naming what does not fit: faces that are not a disk, a boundary that
    is not the basic tile's outline, paired sides with different vertex counts.
    """
    base = get_group(group).base
    V = np.asarray(vertices, dtype=np.float64)
    F = np.asarray(faces)
    if F.ndim != 2 or F.shape[1:] != (3,) or not np.issubdtype(F.dtype, np.integer) \
            or not len(F):
        raise ValueError(f"faces: expected an (m, 3) integer array, got "
                         f"{getattr(F, 'dtype', '')} {getattr(F, 'shape', ())}")
    F = F.astype(np.int64)
    if V.ndim != 2 or V.shape[1:] != (2,) or len(V) < 3:
        raise ValueError(f"vertices: expected (n, 2) rest positions, got {V.shape}")
    if F.min() < 0 or F.max() >= len(V) or len(np.unique(F)) != len(V):
        raise ValueError(f"faces: expected every index of [0, {len(V)}) used, got indices "
                         f"in [{F.min()}, {F.max()}], {len(np.unique(F))} distinct")
    cycle = _boundary_cycle(F)
    if cycle is None:
        raise ValueError("faces: expected a triangulated disk, got a boundary that is not "
                         "one simple loop")
    # the corners among the boundary vertices; the sides are the boundary between them
    # (found from the faces, not from the rest positions: an interior vertex may lie
    # within round-off of a side at rest)
    corners = np.array([int(cycle[np.argmin(np.linalg.norm(V[cycle] - c, axis=1))])
                        for c in base.corners])
    if not np.allclose(V[corners], base.corners, atol=1e-9):
        raise ValueError(f"vertices: expected a boundary vertex at every corner of the "
                         f"basic tile of {base.name}, got none within 1e-9 of some")
    if sides is None:
        pos = {int(v): k for k, v in enumerate(cycle)}
        n = len(cycle)
        sides = []
        for k in range(base.n_sides):
            a, b = pos[int(corners[k])], pos[int(corners[(k + 1) % len(corners)])]
            sides.append(cycle[np.arange(a, a + (b - a) % n + 1) % n])
    sides = tuple(np.asarray(s, dtype=np.int64) for s in sides)
    loop = np.concatenate([s[:-1] for s in sides])
    if len(cycle) != len(loop) or len(np.unique(loop)) != len(loop) or \
            not np.array_equal(np.roll(cycle, -int(np.nonzero(cycle == loop[0])[0][0]))
                               if loop[0] in cycle else cycle, loop):
        raise ValueError(f"faces: expected the boundary to run along the {base.n_sides} "
                         f"sides of the basic tile ({len(loop)} vertices on them), got a "
                         f"boundary of {len(cycle)} vertices that does not")
    for k, side in enumerate(sides):
        p0, p1 = base.side_endpoints(k)
        d = p1 - p0
        off = np.abs((V[side, 0] - p0[0]) * d[1] - (V[side, 1] - p0[1]) * d[0]) \
            / np.linalg.norm(d)
        if off.max() > 1e-7 * (1.0 + np.linalg.norm(d)):
            raise ValueError(f"vertices: expected side {k}'s boundary vertices on side {k} "
                             f"of the basic tile at rest, got one {off.max():.3g} off it")
    for p in base.pairings:
        if len(sides[p.a]) != len(sides[p.b]):
            raise ValueError(f"vertices: expected paired sides {p.a}, {p.b} with equal "
                             f"vertex counts, got {len(sides[p.a])} and {len(sides[p.b])}")
    lo, hi = V.min(axis=0), V.max(axis=0)
    uv = (V - (lo + hi) / 2) / float(np.max(hi - lo)) + 0.5
    res = int(resolution) if resolution is not None else max(len(s) for s in sides)
    return TileMesh(vertices=V, faces=F, uv=uv, sides=sides, corners=corners,
                    edges=_directed_edges(F), group=base.name, resolution=res, remeshed=True)


#: Keys under which run folders (params.pt, checkpoint.pt) carry a re-triangulated mesh.
MESH_KEYS = ("mesh_faces", "mesh_rest")


def mesh_arrays(mesh: TileMesh) -> dict:
    """``{"mesh_faces": (m, 3) int64, "mesh_rest": (n, 2) float64}`` for a mesh that
    :func:`make_mesh` does not rebuild (``mesh.remeshed``), else ``{}``."""
    if not mesh.remeshed:
        return {}
    return {"mesh_faces": mesh.faces.copy(), "mesh_rest": mesh.vertices.copy()}


def make_mesh(group: GroupSpec | str, resolution: int = 40) -> TileMesh:
    """A regular triangulation of ``group``'s basic tile.

    Parameters
    ----------
    group : GroupSpec or str
        The wallpaper group (orbifold or IUC name).  A deformed group
        (:meth:`GroupSpec.deformed`) gets the mesh of its canonical base group: meshes
        always live in the canonical frame.
    resolution : int
        Vertices per side of the basic shape (the paper uses a 40 x 40 grid).  Groups
        that pair the two halves of a side need an odd count; an even request is rounded
        up by one.  At least 3, at most 256 (``MAX_RESOLUTION``).

    Returns
    -------
    TileMesh
        Square tiles use a grid whose cell diagonals point at the centre, rhombi are cut
        into equilateral triangles, triangles into similar triangles, hexagons into six
        triangular grids.
    """
    group = get_group(group).base
    k = segments_for(group, resolution)
    V, F = _merge(_pieces(_shape_corners(group.corners), k))
    F = _orient_ccw(V, F).astype(np.int64)
    corners = np.array([int(np.argmin(np.linalg.norm(V - c, axis=1))) for c in group.corners])
    if not np.allclose(V[corners], group.corners, atol=1e-9):
        raise RuntimeError(f"mesh of {group.name} misses a corner of the basic tile")
    sides = tuple(_side_vertices(V, *group.side_endpoints(s)) for s in range(group.n_sides))
    for p in group.pairings:
        if len(sides[p.a]) != len(sides[p.b]):
            raise RuntimeError(f"mesh of {group.name}: paired sides {p.a},{p.b} have "
                               f"{len(sides[p.a])} and {len(sides[p.b])} vertices")
    lo, hi = V.min(axis=0), V.max(axis=0)
    ext = float(np.max(hi - lo))
    uv = (V - (lo + hi) / 2) / ext + 0.5
    return TileMesh(vertices=V, faces=F, uv=uv, sides=sides, corners=corners,
                    edges=_directed_edges(F), group=group.name, resolution=k + 1)


def mesh_from_saved(saved: dict, group: GroupSpec | str, resolution: int,
                    source: str = "the run") -> TileMesh:
    """The mesh of a saved run: its own faces and rest positions when ``saved`` (a
    params.pt or checkpoint dict) carries them (:data:`MESH_KEYS`), else
    :func:`make_mesh` of ``group`` at ``resolution``.  A mesh that does not fit is a
    ValueError naming ``source``."""
    if not any(k in saved for k in MESH_KEYS):
        return make_mesh(group, resolution)
    missing = [k for k in MESH_KEYS if k not in saved]
    if missing:
        raise ValueError(f"{source}: expected both {MESH_KEYS}, got only "
                         f"{[k for k in MESH_KEYS if k in saved]}")
    F, R = (np.asarray(saved[k]) for k in MESH_KEYS)
    if F.ndim != 2 or F.shape[1:] != (3,) or not np.issubdtype(F.dtype, np.integer):
        raise ValueError(f"{source}: expected mesh_faces (m, 3) integers, got {F.dtype} "
                         f"{F.shape}")
    if R.ndim != 2 or R.shape[1:] != (2,) or not np.issubdtype(R.dtype, np.floating) \
            or not np.all(np.isfinite(R)):
        raise ValueError(f"{source}: expected mesh_rest (n, 2) finite reals, got {R.dtype} "
                         f"{R.shape}")
    try:
        return mesh_from_arrays(group, R.astype(np.float64), F.astype(np.int64),
                                resolution=resolution)
    except ValueError as err:
        raise ValueError(f"{source}: its mesh is not a tile of {get_group(group).name} "
                         f"({err})") from None
