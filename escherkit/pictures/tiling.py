"""Pictures of the tiling: copies of the textured tile, coloured as in Escher's prints.

Frames: the tile ``V`` lives in the group's frame (y up): the canonical one, or for a
deformed group (:meth:`GroupSpec.deformed`, e.g. ``ek.load_run(d).group``) the canonical
frame mapped by ``group.linear``.  The optimisation's
global rotation ``phi`` is applied to the whole tiling, so copy ``k`` as shown is
``R(phi) (A_k v + t_k)`` with ``[A_k | t_k]`` from :func:`escherkit.tile_copies`.
Images are (H, W, 3) arrays, row 0 on top.

:func:`tiling_image` renders the tile once (texture sampled at the tile's footprint in the
output) and places every copy by an inverse affine warp of that tile image (bilinear)
over the copy's bounding box.  Colours are the coverage-weighted mean of the
premultiplied copies, and the picture's coverage is the exact box-filtered area of the
union of the copies (one pass of the coverage in which the shared sides cancel), so
neighbouring copies leave no seam and the paper shows only where no copy reaches.

The pictures are numpy (:mod:`escherkit.pictures._raster`, the same rasterisation, exact
coverage and mip-mapped lookup as the differentiable renderer of :mod:`escherkit.render`,
in float64, without gradients): no torch is imported to draw or to save them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..groups import GroupSpec, get_group
from ..tile.bounds import signed_areas
from ..tile.checks import tile_copies
from ..tile.mesh import TileMesh
from ._raster import boundary_edges, coverage, render_mesh, sample_bilinear

#: Muted pastels in the spirit of Escher's coloured tessellations (sRGB hex).
PALETTE = (
    "#e9a98b",  # terracotta
    "#8fb8d6",  # slate blue
    "#b9d39a",  # sage
    "#f2cf86",  # ochre
    "#c3acd8",  # lavender
    "#8ccbbd",  # teal
    "#f0a8b8",  # rose
    "#d6c2a0",  # sand
    "#a3c4a8",  # moss
    "#e6b89a",  # peach
    "#9fb0d8",  # periwinkle
    "#d9d98f",  # olive
)

#: Ink of the outlines and of the plots.
INK = "#26242b"
#: Paper behind the tiling where no copy covers the picture.
PAPER = "#f7f4ee"

COLOURINGS = ("proper", "orientation", "random", "none")

#: Largest picture (and largest tile image) drawn, in pixels: 8192 x 8192.
MAX_PIXELS = 1 << 26
#: Most copies of the tile that one tiling picture places.
MAX_COPIES = 20000


# ----------------------------------------------------------------------------- inputs
def vertices_array(mesh: TileMesh, V, group: GroupSpec | None = None) -> np.ndarray:
    """``V`` as an (n, 2) float64 ndarray of ``mesh``'s size.

    Left out (None): the rest positions, mapped by ``group.linear`` for a deformed group
    (the rest tile of that group).
    """
    if V is None:
        V = np.asarray(mesh.vertices, dtype=np.float64)
        return V if group is None or not group.is_deformed else V @ group.linear.T
    if hasattr(V, "detach"):
        V = V.detach().cpu().numpy()
    V = np.asarray(V, dtype=np.float64)
    if V.shape != (mesh.n_vertices, 2):
        raise ValueError(f"V: expected shape ({mesh.n_vertices}, 2) for this mesh, "
                         f"got {V.shape}")
    if not np.all(np.isfinite(V)):
        raise ValueError("V: expected finite positions, got NaN or inf entries")
    return V


def texture_array(texture) -> np.ndarray:
    """``texture`` (an array, or a tensor on any device) as a (C, Ht, Wt) float32 array,
    C = 1 or 3, values clamped to [0, 1]."""
    if hasattr(texture, "detach"):   # a torch tensor (the caller has torch; we need not)
        if not texture.is_floating_point():
            raise ValueError(f"texture: expected floats in [0, 1], got dtype {texture.dtype}")
        texture = texture.detach().cpu().float().numpy()
    texture = np.asarray(texture)
    if texture.ndim != 3 or texture.shape[0] not in (1, 3) or min(texture.shape[1:]) < 1:
        raise ValueError(f"texture: expected shape (C, Ht, Wt) with C = 1 or 3, "
                         f"got {tuple(texture.shape)}")
    if not np.issubdtype(texture.dtype, np.floating):
        raise ValueError(f"texture: expected floats in [0, 1], got dtype {texture.dtype}")
    texture = texture.astype(np.float32)
    if not np.all(np.isfinite(texture)):
        raise ValueError("texture: expected finite values, got NaN or inf")
    return np.clip(texture, 0.0, 1.0)



def _rgb(colour) -> np.ndarray:
    """A colour (hex string, name, or RGB triple in [0, 1]) as a (3,) float array.
    Hex strings are read here, names by matplotlib (imported only for them: it takes a
    quarter of a second, which a saved run's pictures need not wait for)."""
    if isinstance(colour, str) and colour.startswith("#") and len(colour) in (4, 7) and all(
            c in "0123456789abcdefABCDEF" for c in colour[1:]):
        digits = colour[1:] if len(colour) == 7 else "".join(c + c for c in colour[1:])
        return np.array([int(digits[i:i + 2], 16) / 255.0 for i in (0, 2, 4)])
    from matplotlib.colors import to_rgb

    return np.asarray(to_rgb(colour), dtype=np.float64)


def hex_colour(rgb) -> str:
    """An RGB triple in [0, 1] as ``#rrggbb`` (as matplotlib's ``to_hex``)."""
    return "#" + "".join(format(round(float(v) * 255), "02x") for v in np.clip(rgb, 0, 1))


def rotation(phi: float) -> np.ndarray:
    """(2, 2) counter-clockwise rotation ``R(phi)``, ``phi`` in radians."""
    c, s = math.cos(phi), math.sin(phi)
    return np.array([[c, -s], [s, c]])


def shown_maps(maps, phi: float = 0.0) -> np.ndarray:
    """(K, 2, 3) maps of the copies as shown: ``R(phi) [A_k | t_k]``."""
    maps = np.asarray(maps.detach().cpu() if hasattr(maps, "detach") else maps, np.float64)
    if maps.ndim != 3 or maps.shape[1:] != (2, 3):
        raise ValueError(f"maps: expected shape (K, 2, 3), got {maps.shape}")
    return np.einsum("ij,kjl->kil", rotation(float(phi)), maps)


# ---------------------------------------------------------------------------- colours
def orientation_classes(maps, decimals: int = 6) -> np.ndarray:
    """Label copies so that copies related by a pure translation share a label.

    Parameters
    ----------
    maps : (K, 2, 3) array or tensor
        ``[A_k | t_k]`` of the copies (:func:`escherkit.tile_copies`).
    decimals : int
        Linear parts equal after rounding to this many decimals are the same.

    Returns
    -------
    (K,) int64 ndarray
        Labels ``0 .. c-1`` numbered by first appearance (the tile itself, first in
        ``maps``, gets 0); ``c`` is the number of distinct linear parts ``A_k``.
    """
    maps = shown_maps(maps)
    keys = [tuple(np.round(A.ravel(), decimals) + 0.0) for A in maps[:, :, :2]]
    seen: dict = {}
    return np.array([seen.setdefault(k, len(seen)) for k in keys], dtype=np.int64)


def copy_colours(maps, colouring: str = "orientation", palette=None, seed: int = 0,
                 group: GroupSpec | str | None = None) -> np.ndarray:
    """(K, 3) float64 RGB tint per copy.

    ``"proper"``: neighbouring copies (sharing a side) get different palette colours, the
    fewest a periodic colouring needs (:func:`colour_copies`; needs ``group``, and
    ``maps`` in the canonical frame); ``"orientation"``: palette colour of the copy's
    orientation class; ``"random"``: a palette colour drawn per copy (``numpy``
    generator seeded with ``seed``), never the colour of the previous copy; ``"none"``:
    white.  ``palette=None``: :data:`ESCHER_PALETTES` for the proper colouring's number of
    colours (up to 4), :data:`PALETTE` otherwise.
    """
    if colouring not in COLOURINGS:
        raise ValueError(f"colouring: expected one of {COLOURINGS}, got {colouring!r}")
    K = len(maps)
    if colouring == "none":
        return np.ones((K, 3))
    if colouring == "proper":
        if group is None:
            raise ValueError("group: expected the wallpaper group for colouring='proper', "
                             "got None")
        idx = colour_copies(group, None, maps, "proper")
        if palette is None:
            palette = ESCHER_PALETTES.get(int(idx.max()) + 1 if K else 1, PALETTE)
    colours = list(PALETTE if palette is None else palette)
    if not colours:
        raise ValueError("palette: expected at least one colour, got none")
    pal = np.stack([_rgb(c) for c in colours])
    if colouring == "proper":
        if len(pal) <= int(idx.max(initial=0)):
            raise ValueError(f"palette: expected at least {int(idx.max()) + 1} colours for "
                             f"the proper colouring of group {get_group(group).name}, got "
                             f"{len(pal)}")
        return pal[idx]
    if colouring == "orientation":
        return pal[orientation_classes(maps) % len(pal)]
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(pal), size=K)
    if len(pal) > 1:  # avoid runs of one colour
        for k in range(1, K):
            if idx[k] == idx[k - 1]:
                idx[k] = (idx[k] + 1 + rng.integers(0, len(pal) - 1)) % len(pal)
    return pal[idx]


# ------------------------------------------------------------------ proper colourings
#: Escher-like palettes for proper colourings, by number of colours (sRGB hex): light,
#: warm against cool, so that the tile's drawing stays readable under the tint.
ESCHER_PALETTES = {
    1: ("#e9a98b",),
    2: ("#e9a98b", "#8fb8d6"),                        # terracotta, slate blue
    3: ("#e9a98b", "#8fb8d6", "#f2cf86"),             # + ochre
    4: ("#e9a98b", "#8fb8d6", "#f2cf86", "#b9d39a"),  # + sage
}

SCHEMES = ("proper", "orientation", "none")


@dataclass(frozen=True)
class PeriodicColouring:
    """A proper colouring of a group's tiling that repeats under a sublattice.

    Copy ``T(n @ lattice) o c_i`` (``c_i = group.cell_isometries[i]``, ``n`` integer) has
    colour ``table[i, r]`` where ``r`` is the class of ``n`` modulo the sublattice
    spanned by the rows of ``basis`` (integer coordinates in ``group.lattice``).

    Attributes
    ----------
    n_colours : int
        The fewest colours of a proper colouring periodic under any sublattice of index
        up to ``max_index`` (at least 2: every copy has neighbours).
    basis : (2, 2) int ndarray
        Rows: the sublattice in lattice coordinates, lower triangular (Hermite normal
        form ``[[a, 0], [b, d]]``, ``0 <= b < a``); its index is ``a * d``.
    periods : (2, 2) float64 ndarray
        Rows: the same sublattice as translation vectors, ``basis @ group.lattice``.
    table : (c, a * d) int ndarray
        Colour of each copy of the quotient (``c = copies_per_cell``); copy 0 residue 0
        (the tile itself) has colour 0.
    max_index : int
        Largest sublattice index searched.
    """

    n_colours: int
    basis: np.ndarray
    periods: np.ndarray
    table: np.ndarray
    max_index: int

    @property
    def index(self) -> int:
        return int(self.basis[0, 0] * self.basis[1, 1])

    def residue(self, n) -> np.ndarray:
        """(..., ) column of ``table`` of integer lattice coordinates ``n`` (..., 2)."""
        n = np.asarray(n, dtype=np.int64)
        (a, _), (b, d) = self.basis
        k = np.floor_divide(n[..., 1], d)
        n1, n2 = np.mod(n[..., 0] - k * b, a), n[..., 1] - k * d
        return n2 * a + n1


def _identify(group: GroupSpec, maps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Copies ``maps`` (K, 2, 3) as group elements ``T(n @ lattice) o c_i``: (i (K,), n (K, 2)).

    The linear part picks ``i`` (one cell isometry per point-group element); the rest of
    the translation must be an integer combination of the lattice rows.
    """
    cells = np.asarray(group.cell_isometries, dtype=np.float64)
    L = np.asarray(group.lattice, dtype=np.float64)
    scale = max(1.0, float(np.abs(L).max()))
    diff = np.abs(maps[:, None, :, :2] - cells[None, :, :, :2]).max(axis=(2, 3))
    i = diff.argmin(axis=1)
    if len(maps) and diff[np.arange(len(maps)), i].max() > 1e-6:
        k = int(np.argmax(diff[np.arange(len(maps)), i]))
        raise ValueError(f"maps: expected copies of group {group.name} in its canonical frame "
                         f"(escherkit.tile_copies, before any rotation phi), got copy {k} "
                         f"whose linear part {maps[k, :, :2].round(4).tolist()} is no "
                         "element of the group's point group")
    t = maps[:, :, 2] - cells[i, :, 2]
    coeff = np.linalg.solve(L.T, t.T).T
    n = np.round(coeff)
    if len(maps) and np.abs(coeff - n).max() > 1e-6 * scale:
        k = int(np.argmax(np.abs(coeff - n).max(axis=1)))
        raise ValueError(f"maps: expected copies of group {group.name} (escherkit.tile_copies,"
                         f" before any rotation phi), got copy {k} whose translation is "
                         f"{coeff[k].round(4).tolist()} lattice vectors, not an integer number")
    return i, n.astype(np.int64)


def _cell_moves(group: GroupSpec) -> list[list[tuple[int, np.ndarray]]]:
    """``moves[i]``: for each generator ``h`` (a side pairing, its inverse, a mirror), the
    neighbour ``c_i o h = T(m @ lattice) o c_j`` of copy ``c_i`` as ``(j, m)``."""
    cells = np.asarray(group.cell_isometries, dtype=np.float64)
    gens = [np.asarray(h, dtype=np.float64) for h in group.generators()]
    out = []
    for c in cells:
        prods = np.stack([np.c_[c[:, :2] @ h[:, :2], c[:, :2] @ h[:, 2] + c[:, 2]]
                          for h in gens])
        js, ms = _identify(group, prods)
        out.append(list(zip(js.tolist(), ms)))
    return out


def _hnf_sublattices(index: int):
    """Every sublattice of Z^2 of ``index`` once, as its basis ``[[a, 0], [b, d]]``."""
    for a in range(1, index + 1):
        if index % a == 0:
            d = index // a
            for b in range(a):
                yield np.array([[a, 0], [b, d]], dtype=np.int64)


def _k_colouring(adj: list[list[int]], k: int) -> list[int] | None:
    """A proper colouring with colours ``0..k-1`` of the graph ``adj`` (node 0 gets 0), or
    None if there is none: backtracking in DSatur order (the most constrained node first,
    ties by lowest index), a new colour only one above those used (no symmetric repeats).
    Deterministic."""
    n = len(adj)
    colour = [-1] * n
    seen = [[0] * k for _ in range(n)]  # seen[v][c]: neighbours of v coloured c

    def assign(v, c, sign):
        for u in adj[v]:
            seen[u][c] += sign

    def pick():
        best, key = -1, None
        for v in range(n):
            if colour[v] < 0:
                sat = sum(1 for c in range(k) if seen[v][c])
                kv = (sat, len(adj[v]), -v)
                if key is None or kv > key:
                    best, key = v, kv
        return best

    def solve(done, used):
        if done == n:
            return True
        v = 0 if done == 0 else pick()
        for c in range(min(k, used + 1)):
            if not seen[v][c]:
                colour[v] = c
                assign(v, c, 1)
                if solve(done + 1, max(used, c + 1)):
                    return True
                assign(v, c, -1)
                colour[v] = -1
        return False

    return colour if solve(0, 0) else None


_PROPER_CACHE: dict = {}


def proper_colouring(group: GroupSpec | str, max_index: int = 6) -> PeriodicColouring:
    """The periodic proper colouring of ``group``'s tiling with the fewest colours.

    Copies are neighbours when they share a side: copy ``g`` and ``g o h`` for every
    generator ``h`` of :meth:`GroupSpec.generators` (a side pairing maps a side of the
    tile onto its twin, a mirror reflects the tile across a side), so the adjacency is
    exact and holds for every tile of the group, whatever its shape.  A colouring that
    repeats under a sublattice ``S`` of the translations is a colouring of the finite
    quotient graph (copies modulo ``S``); for every sublattice of index 1 .. ``max_index``
    (Hermite normal forms) the least number of colours of that graph is found by exact
    backtracking.  The fewest colours win, then the smaller index, then the first basis.

    Returns
    -------
    PeriodicColouring
    """
    group = get_group(group)
    if not isinstance(max_index, (int, np.integer)) or max_index < 1:
        raise ValueError(f"max_index: expected a positive int, got {max_index!r}")
    key = (group.name, int(max_index), np.round(group.lattice, 9).tobytes(),
           np.round(group.cell_isometries, 9).tobytes(),
           np.round(np.stack(group.generators()), 9).tobytes())
    if key in _PROPER_CACHE:
        return _PROPER_CACHE[key]
    moves = _cell_moves(group)
    c = len(moves)
    best = None  # (n_colours, basis, table)
    lower = 2  # every copy has a neighbour
    for index in range(1, max_index + 1):
        if best is not None and best[0] <= lower:
            break
        for basis in _hnf_sublattices(index):
            res = PeriodicColouring(0, basis, basis @ group.lattice, np.zeros((c, index)),
                                    max_index)
            adj = [set() for _ in range(c * index)]
            loop = False
            for i in range(c):
                for r in range(index):
                    a = basis[0, 0]
                    n = np.array([r % a, r // a])
                    u = i * index + r
                    for j, m in moves[i]:
                        v = j * index + int(res.residue(n + m))
                        if u == v:
                            loop = True
                        adj[u].add(v)
                        adj[v].add(u)
            if loop:
                continue
            adj = [sorted(s) for s in adj]
            top = c * index if best is None else best[0] - 1
            for k in range(2, top + 1):
                col = _k_colouring(adj, k)
                if col is not None:
                    best = (k, basis, np.array(col, dtype=np.int64).reshape(c, index))
                    break
            if best is not None and best[0] <= lower:
                break
        # a proper 2-colouring exists iff the tiling's graph is bipartite, and then the
        # parity of the word length is one, periodic under a sublattice of index <= 2:
        # from index 2 on, 3 colours cannot be beaten
        if index >= 2:
            lower = 3
    if best is None:
        raise ValueError(f"group {group.name}: no proper colouring periodic under a "
                         f"sublattice of index <= {max_index}; expected a larger max_index")
    k, basis, table = best
    out = PeriodicColouring(k, basis, (basis @ group.lattice).astype(np.float64), table,
                            int(max_index))
    _PROPER_CACHE[key] = out
    return out


def colour_copies(group: GroupSpec | str, V, maps, scheme: str = "proper",
                  max_index: int = 6) -> np.ndarray:
    """One colour index per copy of the tile.

    Parameters
    ----------
    group : GroupSpec or str
    V : (n, 2) array or tensor, or None
        The tile.  The schemes depend only on which group element each copy is (the
        adjacency of copies comes from the side pairings, exact for every tile of the
        group), so ``V`` is only checked; pass the tile ``maps`` were made for.
    maps : (K, 2, 3) array or tensor
        The copies ``[A_k | t_k]`` in the group's canonical frame, from
        :func:`escherkit.tile_copies` (before the rotation ``phi``).
    scheme : {"proper", "orientation", "none"}
        ``"proper"``: no two copies that share a side (a boundary segment of positive
        length) get the same colour, with the fewest colours of a colouring that repeats
        under a sublattice of translations (:func:`proper_colouring`), like Escher's;
        ``"orientation"``: copies a pure translation apart share a colour
        (:func:`orientation_classes`); ``"none"``: all 0.
    max_index : int
        For ``"proper"``: largest sublattice index searched.

    Returns
    -------
    (K,) int64 ndarray
        Colours ``0 .. c-1``; the tile itself (the identity, first in ``maps``) gets 0.
    """
    group = get_group(group)
    if scheme not in SCHEMES:
        raise ValueError(f"scheme: expected one of {SCHEMES}, got {scheme!r}")
    if V is not None:
        V = np.asarray(V.detach().cpu() if hasattr(V, "detach") else V, dtype=np.float64)
        if V.ndim != 2 or V.shape[1] != 2 or not np.all(np.isfinite(V)):
            raise ValueError(f"V: expected a finite (n, 2) array, got shape {V.shape}")
    maps = np.asarray(maps.detach().cpu() if hasattr(maps, "detach") else maps, np.float64)
    if maps.ndim != 3 or maps.shape[1:] != (2, 3):
        raise ValueError(f"maps: expected shape (K, 2, 3), got {maps.shape}")
    if scheme == "none":
        return np.zeros(len(maps), dtype=np.int64)
    if scheme == "orientation":
        return orientation_classes(maps)
    pc = proper_colouring(group, max_index)
    i, n = _identify(group, maps)
    return pc.table[i, pc.residue(n)].astype(np.int64)


# ----------------------------------------------------------------------------- window
def default_extent(group: GroupSpec, V: np.ndarray, phi: float = 0.0, aspect: float = 1.0,
                   cells: float = 3.0) -> tuple[float, float, float, float]:
    """A window ``(xmin, xmax, ymin, ymax)`` in the shown frame, centred on the tile.

    Its height spans ``cells`` times the side of a square of one lattice cell's area
    (about ``cells`` cells); ``aspect`` is width / height.
    """
    side = cells * math.sqrt(abs(np.linalg.det(group.lattice)))
    cx, cy = rotation(phi) @ V.mean(axis=0)
    hw, hh = 0.5 * side * aspect, 0.5 * side
    return (cx - hw, cx + hw, cy - hh, cy + hh)


def frame_extent(group: GroupSpec, V: np.ndarray, phi: float = 0.0, size=(1.0, 1.0),
                 cells: float | None = None, cell_size: float | None = None,
                 faces: np.ndarray | None = None) -> tuple[float, float, float, float]:
    """The window ``(xmin, xmax, ymin, ymax)`` (shown frame) of a frame of ``size``
    ``(H, W)``, centred on the tile, with the frame's aspect: what a tiling picture of
    that size covers, edge to edge.  The centre is the tile's area centroid when its
    ``faces`` are given (the same for any triangulation of the same outline), else the
    mean of its vertices ``V``.

    The scale is set by one of (the cell is a square of one lattice cell's area):

    - ``cells``: cells across the frame's shorter side (default 3): a larger frame shows
      the same copies at a finer scale (more detail);
    - ``cell_size``: the cell's side in the frame's units (pixels for a PNG, mm for an
      SVG): a larger frame shows more copies at the same scale.
    """
    H, W = (float(size), float(size)) if np.ndim(size) == 0 else (float(x) for x in size)
    if not (H > 0 and W > 0 and math.isfinite(H * W)):
        raise ValueError(f"size: expected a positive (H, W), got {size!r}")
    if cells is not None and cell_size is not None:
        raise ValueError(f"cells, cell_size: expected one of them, got {cells!r} and "
                         f"{cell_size!r}")
    side = math.sqrt(abs(np.linalg.det(group.lattice)))
    if cell_size is not None:
        if not (isinstance(cell_size, (int, float)) and math.isfinite(cell_size)
                and cell_size > 0):
            raise ValueError(f"cell_size: expected a positive number, got {cell_size!r}")
        per_unit = float(cell_size) / side
    else:
        cells = 3.0 if cells is None else cells
        if not (isinstance(cells, (int, float)) and math.isfinite(cells) and cells > 0):
            raise ValueError(f"cells: expected a positive number, got {cells!r}")
        per_unit = min(H, W) / (float(cells) * side)
    cx, cy = rotation(phi) @ (V.mean(axis=0) if faces is None else area_centroid(V, faces))
    hw, hh = 0.5 * W / per_unit, 0.5 * H / per_unit
    return (cx - hw, cx + hw, cy - hh, cy + hh)


def area_centroid(V: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """The centroid (2,) of the area of the triangles ``faces`` of ``V`` (the vertex mean
    where they have no area)."""
    area = np.abs(signed_areas(V, faces))
    total = float(area.sum())
    if not total > 0:
        return V.mean(axis=0)
    corners = V[faces[:, 0]] + V[faces[:, 1]] + V[faces[:, 2]]
    return (area[:, None] * corners).sum(0) / (3.0 * total)


def copies_meeting(group: GroupSpec, V: np.ndarray, canonical: np.ndarray, phi: float,
                   extent) -> np.ndarray:
    """Indices of the copies (``canonical`` maps, before ``phi``) whose bounding box
    meets the window ``extent`` of the shown frame."""
    xmin, xmax, ymin, ymax = extent
    maps = shown_maps(canonical, phi)
    # the copies share a few linear parts (the group's turns and mirrors): the tile's box
    # under each once, then moved (rounding is monotonic: the same box as each copy's
    # own points give)
    lin, which = np.unique(maps[:, :, :2].reshape(len(maps), 4), axis=0, return_inverse=True)
    P = np.einsum("kij,nj->kni", lin.reshape(-1, 2, 2), V)
    which = which.ravel()
    lo = P.min(axis=1)[which] + maps[:, :, 2]
    hi = P.max(axis=1)[which] + maps[:, :, 2]
    keep = (hi[:, 0] >= xmin) & (lo[:, 0] <= xmax) & (hi[:, 1] >= ymin) & (lo[:, 1] <= ymax)
    return np.flatnonzero(keep)


def _reach(V: np.ndarray, extent, phi: float) -> float:
    """How far from the tile's centre a copy that meets the window ``extent`` can be."""
    xmin, xmax, ymin, ymax = extent
    centre = rotation(phi) @ V.mean(axis=0)
    corners = np.array([[xmin, ymin], [xmax, ymin], [xmax, ymax], [xmin, ymax]])
    radius = float(np.max(np.linalg.norm(V - V.mean(axis=0), axis=1)))
    return float(np.max(np.linalg.norm(corners - centre, axis=1))) + 2.0 * radius


def rings_to_cover(group: GroupSpec, V: np.ndarray, extent, phi: float = 0.0) -> int:
    """Rings of lattice cells whose copies cover the window ``extent`` (shown frame)."""
    L = group.lattice
    det = abs(np.linalg.det(L))
    height = det / float(np.max(np.linalg.norm(L, axis=1)))  # the narrower cell height
    return int(math.ceil(_reach(V, extent, phi) / height)) + 1


def cells_to_cover(group: GroupSpec, V: np.ndarray, extent, phi: float = 0.0
                   ) -> tuple[int, int]:
    """Cells ``(ri, rj)`` each way along the two lattice vectors whose copies cover the
    window ``extent`` (shown frame), counted in lattice coordinates: the window's span
    there, widened by every copy's own span (each isometry of a cell applied to the tile)
    and two cells for where a cell's copies sit (or :func:`rings_to_cover`'s rings where
    those are fewer).  The same copies meet the window as with that square of cells, but
    an elongated tile needs far fewer (a 200:1 rectangle: 49 x 7 cells, not 465 x 465)."""
    L = group.lattice
    Linv = np.linalg.inv(L)                     # p = (a, b) @ L  ->  (a, b) = p @ Linv
    V = np.asarray(V, dtype=np.float64)
    c = V.mean(axis=0)
    xmin, xmax, ymin, ymax = extent
    shown = np.array([[xmin, ymin], [xmax, ymin], [xmax, ymax], [xmin, ymax]])
    window = (shown @ rotation(phi) - c) @ Linv   # shown = R p: p = R^T shown
    spans = np.concatenate([((V - c) @ g[:, :2].T) @ Linv for g in group.cell_isometries])
    lo = window.min(axis=0) - spans.max(axis=0) - 2.0
    hi = window.max(axis=0) - spans.min(axis=0) + 2.0
    need = np.ceil(np.maximum(np.abs(lo), np.abs(hi)))
    square = rings_to_cover(group, V, extent, phi)   # also enough: the lesser of the two
    return min(int(need[0]), square), min(int(need[1]), square)


# ------------------------------------------------------------------------- tile image
@dataclass
class TileImage:
    """The textured tile rendered once, turned by ``phi``, row 0 on top.

    Pixel ``(row, col)`` (corner) shows the tile-frame point ``R(phi).T @ p`` with
    ``p = origin + (col, -row) / pixels_per_unit``: the image is the tile's own frame
    (y up) when ``phi`` is 0, as the tiling pictures and the SVG's embedded picture need.

    Attributes
    ----------
    colour : (C, h, w) float32 ndarray
        Colour premultiplied by ``alpha`` (C = channels of the texture).
    alpha : (1, h, w) float32 ndarray
        Antialiased coverage of each pixel by the tile (exact box-filtered area).
    distance : (1, h, w) float32 ndarray or None
        Distance in pixels from each pixel centre to the tile's outline, exact within
        ``band`` pixels of it and ``band`` or more elsewhere (None: not computed).
    origin : (2,) float64 ndarray
        Point ``(x, y)`` of the turned frame at the image's top-left corner.
    pixels_per_unit : float
        Image pixels per tile-frame unit (the same in both directions).
    phi : float
        Rotation of the tile in the image, radians counter-clockwise.
    """

    colour: np.ndarray
    alpha: np.ndarray
    distance: np.ndarray | None
    origin: np.ndarray
    pixels_per_unit: float
    phi: float = 0.0

    @property
    def shape(self) -> tuple[int, int]:
        return tuple(self.alpha.shape[1:])

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """``(xmin, xmax, ymin, ymax)`` of the image in the turned frame."""
        h, w = self.shape
        x0, y1 = (float(c) for c in self.origin)
        return (x0, x0 + w / self.pixels_per_unit, y1 - h / self.pixels_per_unit, y1)

    def straight(self) -> np.ndarray:
        """(C, h, w) float32 straight (not premultiplied) colour in [0, 1]."""
        return np.clip(self.colour / np.maximum(self.alpha, 1e-6), 0, 1).astype(np.float32)

    def rgba(self) -> np.ndarray:
        """(h, w, 4) float32 RGBA, straight (not premultiplied) colour."""
        c = self.straight()
        c = np.broadcast_to(c, (3, *c.shape[1:])) if c.shape[0] == 1 else c
        return np.moveaxis(np.concatenate([c, self.alpha]), 0, -1)


def _scale_frame(V: np.ndarray, pixels_per_unit, pad: int):
    """(h, w, origin, ppu) of the bounding box of ``V`` at a scale, ``pad`` pixels of
    border (pixel ``x = (p_x - origin_x) ppu``, ``y = (origin_y - p_y) ppu``)."""
    ppu = float(pixels_per_unit)
    if not ppu > 0:
        raise ValueError(f"pixels_per_unit: expected a positive number, got {pixels_per_unit}")
    if not math.isfinite(ppu):
        raise ValueError(f"pixels_per_unit: expected a finite number, got {pixels_per_unit}")
    lo, hi = V.min(axis=0), V.max(axis=0)
    fw, fh = (hi[0] - lo[0]) * ppu + 2 * pad, (hi[1] - lo[1]) * ppu + 2 * pad
    if fw * fh > MAX_PIXELS:
        raise ValueError(f"pixels_per_unit: the tile would be rendered at {fw:.0f} x {fh:.0f} "
                         f"pixels (at most {MAX_PIXELS}); got {pixels_per_unit} pixels per "
                         "unit (in tiling_image: the extent is too small for the size)")
    w = int(math.ceil((hi[0] - lo[0]) * ppu)) + 2 * pad
    h = int(math.ceil((hi[1] - lo[1]) * ppu)) + 2 * pad
    origin = np.array([lo[0] - pad / ppu, hi[1] + pad / ppu])
    return h, w, origin, ppu


def _square_frame(V: np.ndarray, size, margin: float):
    """(h, w, origin, ppu) of ``V`` fitted in a ``size`` square, centred, ``margin`` (a
    fraction of ``size``) on each side (as :func:`escherkit.render.frame_tile`)."""
    if isinstance(size, bool) or not isinstance(size, (int, np.integer)) or size < 1:
        raise ValueError(f"size: expected a positive int, got {size!r}")
    size = int(size)
    if size * size > MAX_PIXELS:
        raise ValueError(f"size: expected at most {math.isqrt(MAX_PIXELS)} pixels, got {size}")
    if not 0.0 <= margin < 0.5:
        raise ValueError(f"margin: expected a fraction in [0, 0.5), got {margin}")
    lo, hi = V.min(axis=0), V.max(axis=0)
    box = np.maximum(hi - lo, np.finfo(np.float64).tiny)
    ppu = float(np.min((1.0 - 2.0 * margin) * size / box))
    origin = 0.5 * (lo + hi) + np.array([-0.5, 0.5]) * size / ppu
    return size, size, origin, ppu


def render_tile_image(mesh: TileMesh, V, texture, pixels_per_unit: float | None = None,
                      pad: int = 4, band: float | None = 8.0, *, size: int | None = None,
                      margin: float = 0.04, phi: float = 0.0) -> TileImage:
    """The one picture of a tile: the textured tile rendered once, turned by ``phi``.

    Every picture of a single tile (the tiling pictures' stamp, the SVG's embedded
    picture, a run's ``tile.png`` and live view, the metrics' render) is this function.
    Two framings, give one:

    - at a scale, ``pixels_per_unit``: the tile's (turned) bounding box with a
      ``pad``-pixel border, so that the texture is filtered at the footprint it has in a
      tiling picture of that scale;
    - in a square, ``size``: a ``size`` x ``size`` image with the (turned) bounding box
      fitted inside a border of ``margin`` (a fraction of ``size``) on each side.

    Parameters
    ----------
    mesh : TileMesh
    V : (n, 2) array or tensor
        Tile in its own frame.
    texture : (C, Ht, Wt) array or tensor, values in [0, 1], C = 1 or 3
    pixels_per_unit : float, optional
        Scale (first framing).
    pad : int
        Empty pixels around the tile's bounding box (first framing).
    band : float or None
        Width in pixels of the band around the outline where ``distance`` is exact;
        None: no distance (the tiling pictures need it, a single picture does not).
    size : int, optional
        Side of the square (second framing).
    margin : float
        Border of the square, in [0, 0.5).
    phi : float
        Rotation of the tile in the picture (the run's global rotation), radians.

    Returns
    -------
    TileImage
        Premultiplied colour, alpha, and the frame (``origin``, ``pixels_per_unit``,
        ``phi``) that maps its pixels back to the tile.
    """
    if (pixels_per_unit is None) == (size is None):
        given = "both" if size is not None else "neither"
        raise ValueError(f"render_tile_image: expected pixels_per_unit or size, got {given}")
    V = vertices_array(mesh, V)
    tex = texture_array(texture)
    phi = float(phi)
    if not math.isfinite(phi):
        raise ValueError(f"phi: expected a finite angle, got {phi}")
    Vr = V if phi == 0.0 else V @ rotation(phi).T
    h, w, origin, ppu = (_scale_frame(Vr, pixels_per_unit, pad) if size is None
                         else _square_frame(Vr, size, margin))
    px = (Vr - origin) * np.array([ppu, -ppu])
    image, alpha, _ = render_mesh(px, mesh.faces, mesh.uv, tex, h, w)
    dist = None
    if band is not None:
        dist = _outline_distance(px[mesh.boundary_loop], h, w, band)
    return TileImage(image.astype(np.float32), alpha[None].astype(np.float32), dist, origin,
                     ppu, phi)


def _union_coverage(mesh: TileMesh, placed, H: int, W: int) -> np.ndarray:
    """(1, H, W) exact box-filtered coverage of the union of copies.

    ``placed`` lists ``(copy_px (n, 2), reflected)`` in output pixels.  All copies are
    oriented alike (reflected ones have their boundary reversed), so a side shared by two
    copies is traversed both ways and cancels in the coverage.
    """
    if not placed:
        return np.zeros((1, H, W))
    faces = np.asarray(mesh.faces, dtype=np.int64)
    edges, edge_face = boundary_edges(faces)
    n, m = mesh.n_vertices, len(faces)
    all_e, all_f, all_faces = [], [], []
    for k, (_, reflected) in enumerate(placed):
        all_e.append((edges[:, ::-1] if reflected else edges) + k * n)
        all_f.append(edge_face + k * m)
        all_faces.append((faces[:, [0, 2, 1]] if reflected else faces) + k * n)
    verts = np.concatenate([p for p, _ in placed])
    alpha, _ = coverage(verts, np.concatenate(all_faces), H, W,
                        edges=(np.concatenate(all_e), np.concatenate(all_f)))
    return alpha[None]


def _dilate(mask: np.ndarray, r: int) -> np.ndarray:
    """``mask`` (h, w) bool grown by a (2r + 1)-pixel square (a running window sum along
    each axis)."""
    out = mask
    for axis in (0, 1):
        pad = [(0, 0), (0, 0)]
        pad[axis] = (r + 1, r)
        c = np.cumsum(np.pad(out, pad).astype(np.int32), axis=axis)
        k = 2 * r + 1
        hi = np.take(c, np.arange(k, c.shape[axis]), axis=axis)
        lo = np.take(c, np.arange(0, c.shape[axis] - k), axis=axis)
        out = (hi - lo) > 0
    return out


def _outline_distance(P: np.ndarray, h: int, w: int, band: float) -> np.ndarray:
    """(1, h, w) float32 distance of pixel centres to the closed polyline ``P`` (b, 2) in
    pixels.

    Exact for pixels within ``band`` of the polyline (found by marking the pixels the
    segments pass through and dilating), ``band + 1`` elsewhere.
    """
    P = np.asarray(P, dtype=np.float64)
    A, B = P, np.roll(P, -1, axis=0)
    seg = np.linalg.norm(B - A, axis=1)
    steps = int(max(2, math.ceil(float(seg.max()) * 2)))
    s = np.linspace(0.0, 1.0, steps)
    pts = (A[:, None] + s[None, :, None] * (B - A)[:, None]).reshape(-1, 2)
    mask = np.zeros((h, w), dtype=bool)
    ij = np.floor(pts).astype(np.int64)
    ok = (ij[:, 0] >= 0) & (ij[:, 0] < w) & (ij[:, 1] >= 0) & (ij[:, 1] < h)
    mask[ij[ok, 1], ij[ok, 0]] = True
    r = int(math.ceil(band)) + 1
    rows, cols = np.nonzero(_dilate(mask, r))
    dist = np.full((h, w), band + 1.0, dtype=np.float32)
    D = B - A
    DD = np.maximum((D * D).sum(1), 1e-12)
    # A band pixel's centre is within r sqrt(2) + 1/sqrt(2) of a sample of some segment
    # (a marked pixel holds the sample, the dilation reaches r pixels), so its nearest
    # segment is among those whose bounding box, grown by R, meets the pixel's bin: each
    # bin of _BIN x _BIN pixels measures only those (the same minimum, a fraction of the
    # pairs: 4x faster on a long outline).
    R = r * math.sqrt(2.0) + 1.0
    lo, hi = np.minimum(A, B) - R, np.maximum(A, B) + R
    nbx = -(-w // _BIN)
    key = (rows // _BIN) * nbx + cols // _BIN
    order = np.argsort(key, kind="stable")
    rows, cols, key = rows[order], cols[order], key[order]
    bins, starts, counts = np.unique(key, return_index=True, return_counts=True)
    for b, start, n in zip(bins.tolist(), starts.tolist(), counts.tolist()):
        by, bx = divmod(b, nbx)
        x0, y0 = bx * _BIN, by * _BIN
        near = np.nonzero((lo[:, 0] <= x0 + _BIN) & (hi[:, 0] >= x0)
                          & (lo[:, 1] <= y0 + _BIN) & (hi[:, 1] >= y0))[0]
        rb, cb = rows[start:start + n], cols[start:start + n]
        As, Ds, DDs = A[near], D[near], DD[near]
        chunk = max(1, (1 << 22) // max(1, len(near)))
        for i in range(0, n, chunk):
            qi = np.stack([cb[i:i + chunk], rb[i:i + chunk]], 1)[:, None, :] + 0.5
            t = np.clip(((qi - As) * Ds).sum(-1) / DDs, 0.0, 1.0)
            d = np.linalg.norm(qi - (As + t[..., None] * Ds), axis=-1).min(1)
            dist[rb[i:i + chunk], cb[i:i + chunk]] = d
    return dist[None]


_BIN = 64
"""Side in pixels of the bins of :func:`_outline_distance`."""


# ------------------------------------------------------------------------ tiling image
def tiling_image(mesh: TileMesh, V, texture, group: GroupSpec | str, phi: float = 0.0,
                 size=2048, rings: int | None = None, colouring: str = "proper",
                 outline: bool = True, palette=None, seed: int = 0, extent=None,
                 outline_width: float | None = None, outline_colour=INK,
                 background=PAPER, dtype: str = "float32", cells: float | None = None,
                 cell_size: float | None = None) -> np.ndarray:
    """A picture of many copies of the textured tile, as in Escher's prints.

    Numbered steps: (1) the window ``extent`` and the copies that reach it; (2) the tile
    is rendered once at the output's scale (:func:`render_tile_image`); (3) every copy
    ``k`` is placed by the inverse of its shown map ``R(phi) [A_k | t_k]`` (bilinear
    resampling of the tile image over the copy's bounding box), tinted and outlined;
    (4) the colour is the coverage-weighted mean of the premultiplied copies, laid over
    the paper with the exact coverage of the union of the copies (no seams).

    Parameters
    ----------
    mesh : TileMesh
    V : (n, 2) array or tensor
        The tile in the group's frame (e.g. ``OrbifoldTutte(mesh, group)()``, or a
        deformed group's tile ``OrbifoldTutte(mesh, group.base)() @ group.linear.T``).
    texture : (C, Ht, Wt) array or tensor
        Values in [0, 1], C = 1 (greyscale, the paper's default) or 3.
    group : GroupSpec or str
    phi : float
        Global rotation of the tiling in radians (the optimisation's ``phi``).
    size : int or (H, W)
        Output size in pixels, at most 8192 x 8192 (``MAX_PIXELS``) in all.
    rings : int, optional
        Rings of lattice cells of copies (see :func:`escherkit.tile_copies`); by default
        just enough to cover the window.  At most ``MAX_COPIES`` (20000) copies are
        placed: a huge extent or a very elongated size (aspect beyond about 10) is refused.
    colouring : {"proper", "orientation", "random", "none"}
        Tint per copy: neighbours in different colours, as few as the tiling allows, the
        pattern repeating (:func:`colour_copies`); by orientation class
        (:func:`orientation_classes`); a random palette colour; or none (the texture as
        it is).  A tint multiplies the texture's
        luminance, so the drawing stays visible and white becomes the tint.
    outline : bool
        Draw the copies' outlines (antialiased, ``outline_width`` pixels wide, default
        ``max(1.5, min(H, W) / 500)``).
    palette : sequence of colours, optional
        Matplotlib colours (hex strings, names or RGB triples in [0, 1]); by default
        :data:`ESCHER_PALETTES` for ``"proper"``, :data:`PALETTE` otherwise.
    seed : int
        For ``colouring="random"``.
    extent : (xmin, xmax, ymin, ymax), optional
        Window in the shown frame (after the rotation ``phi``); by default the frame of
        ``size`` centred on the tile (:func:`frame_extent`), covered edge to edge by
        copies.  Pixels are square: an extent of another aspect is fitted into the image,
        anchored at its top-left corner.
    cells, cell_size : float, optional
        The default window's scale, at most one of them (:func:`frame_extent`): lattice
        cells across the shorter side (default 3; a larger ``size`` gives more detail:
        the tile is rendered, and its texture sampled, at the output's scale), or the
        cell's side in pixels (a larger ``size`` gives more copies).
    outline_colour, background : colour
        Ink of the outlines; paper where no copy reaches.
    dtype : {"float32", "uint8"}
        Of the result.

    Returns
    -------
    (H, W, 3) ndarray
        RGB, float32 in [0, 1] or uint8.
    """
    group = get_group(group)
    V = vertices_array(mesh, V, group)
    tex = texture_array(texture)
    H, W = _image_size(size)
    if dtype not in ("float32", "uint8"):
        raise ValueError(f"dtype: expected 'float32' or 'uint8', got {dtype!r}")
    phi = float(phi)
    # 1. window and copies
    if extent is None:
        extent = frame_extent(group, V, phi, (H, W), cells=cells, cell_size=cell_size,
                              faces=np.asarray(mesh.faces))
    extent = checked_extent(extent)
    canonical = window_copies(group, V, phi, extent, rings)
    maps = shown_maps(canonical, phi)
    tints = copy_colours(canonical, colouring, palette, seed, group=group)
    # 2. the tile once, at the output's scale
    xmin, xmax, ymin, ymax = extent
    ppu = min(W / (xmax - xmin), H / (ymax - ymin))
    width = max(1.5, min(H, W) / 500) if outline_width is None else float(outline_width)
    tile = render_tile_image(mesh, V, tex, ppu, pad=int(math.ceil(width)) + 3,
                             band=width + 2.0)
    stack, nd = _tile_channels(tile, width, outline, colouring != "none")
    # 3. every copy placed, tinted and outlined
    num, weight, ink_acc, placed = _place_copies(stack, nd, tile, V, maps, tints, extent,
                                                 (H, W), width, colouring == "none")
    if outline:
        num += _rgb(outline_colour).astype(np.float32)[:, None, None] * ink_acc
    # 4. exact coverage of the union of the copies (their shared sides cancel), paper
    #    where no copy reaches; inside, colours are the resampled copies' weighted mean
    #    (in float32, in place: at 8192 x 8192 each float64 colour array is 1.6 GB)
    cov = _union_coverage(mesh, placed, H, W).astype(np.float32)
    paper = _rgb(background).astype(np.float32)[:, None, None]
    np.maximum(weight, 1e-4, out=weight)
    image = np.where(weight > 1e-4, num / weight, paper)
    del num
    image -= paper
    image *= cov
    image += paper
    np.clip(image, 0, 1, out=image)
    image = np.ascontiguousarray(np.moveaxis(image, 0, -1))
    if dtype == "uint8":
        return np.round(image * 255).astype(np.uint8)
    return image


def _image_size(size) -> tuple[int, int]:
    """``size`` (an int or (H, W)) as (H, W), at most ``MAX_PIXELS`` pixels."""
    H, W = (size, size) if np.ndim(size) == 0 else tuple(size)
    if not all(isinstance(s, (int, np.integer)) and not isinstance(s, bool) and s > 0
               for s in (H, W)):
        raise ValueError(f"size: expected a positive int or (H, W), got {size!r}")
    if H * W > MAX_PIXELS:
        raise ValueError(f"size: expected at most {MAX_PIXELS} pixels (8192 x 8192), got "
                         f"{H} x {W}")
    return H, W


def checked_extent(extent) -> tuple[float, float, float, float]:
    """``extent`` as four finite floats with ``xmin < xmax`` and ``ymin < ymax``."""
    xmin, xmax, ymin, ymax = (float(e) for e in extent)
    if not (xmax > xmin and ymax > ymin) or not all(
            math.isfinite(e) for e in (xmin, xmax, ymin, ymax)):
        raise ValueError(f"extent: expected xmin < xmax and ymin < ymax, all finite, got "
                         f"{extent}")
    return xmin, xmax, ymin, ymax


def window_copies(group: GroupSpec, V: np.ndarray, phi: float, extent, rings=None,
                  advice: str = "a smaller extent, fewer rings or a less elongated size"
                  ) -> np.ndarray:
    """The canonical maps (K, 2, 3) of ``rings`` rings of copies (default: enough to cover
    the window ``extent`` of the shown frame), at most ``MAX_COPIES`` (else a ValueError
    that suggests ``advice``)."""
    if rings is None:
        ri, rj = cells_to_cover(group, V, extent, phi)
    elif isinstance(rings, bool) or not isinstance(rings, (int, np.integer)) or rings < 0:
        raise ValueError(f"rings: expected an int >= 0, got {rings!r}")
    else:
        ri = rj = int(rings)
    copies = group.copies_per_cell * (2 * ri + 1) * (2 * rj + 1)
    if copies > MAX_COPIES:
        raise ValueError(f"the window needs {2 * ri + 1} x {2 * rj + 1} lattice cells, "
                         f"{copies} copies of the tile (at most {MAX_COPIES}): choose "
                         f"{advice}")
    return tile_copies(group, V, (ri, rj))


def _tile_channels(tile: TileImage, width: float, outline: bool, tinted: bool):
    """(c, h, w) premultiplied channels of the tile image to resample per copy - the
    drawing (luminance when ``tinted``; the outline cut out), alpha, and the outline's
    ink when ``outline`` - and the drawing's channel count."""
    stroke = np.clip(0.5 * width + 0.5 - tile.distance, 0, 1) if outline else None
    drawing = tile.colour
    if tinted and drawing.shape[0] == 3:
        drawing = (np.array([0.299, 0.587, 0.114], dtype=np.float32)[:, None, None]
                   * drawing).sum(0, keepdims=True)
    if outline:
        drawing = drawing * (1 - stroke)
    channels = [drawing, tile.alpha] + ([stroke * tile.alpha] if outline else [])
    return np.concatenate(channels), drawing.shape[0]


def _place_copies(stack, nd: int, tile: TileImage, V: np.ndarray, maps, tints, extent, hw,
                  width: float, untinted: bool):
    """Resample the tile's channels ``stack`` onto every copy's box in the output.

    Each copy ``k`` is placed by the inverse of its shown map ``maps[k]`` (bilinear, over
    the copy's bounding box grown by ``width`` pixels) and tinted by ``tints[k]`` (or
    keeps the drawing's colour when ``untinted``).  Returns the sums over the copies of
    the tinted premultiplied colour (3, H, W), of the coverage (1, H, W) and of the
    outline ink (1, H, W) (None without an outline channel), and the placed copies
    ``(copy_px, reflected)`` for :func:`_union_coverage`.
    """
    H, W = hw
    xmin, xmax, ymin, ymax = extent
    ppu = min(W / (xmax - xmin), H / (ymax - ymin))
    outline = stack.shape[0] > nd + 1
    num = np.zeros((3, H, W), dtype=np.float32)
    weight = np.zeros((1, H, W), dtype=np.float32)
    ink_acc = np.zeros((1, H, W), dtype=np.float32) if outline else None
    # zero texels around the tile image: "border" lookups in it are the "zeros" lookups
    # of the image (one pad for all the copies), tile pixel x at x + 1
    padded = np.pad(stack, ((0, 0), (1, 1), (1, 1)))
    # output pixel (px, py) -> shown point -> tile frame -> tile pixel
    to_shown = np.array([[1 / ppu, 0, xmin], [0, -1 / ppu, ymax], [0, 0, 1]])
    to_tile_px = np.array([[ppu, 0, -ppu * tile.origin[0]], [0, -ppu, ppu * tile.origin[1]],
                           [0, 0, 1]])
    to_out = np.linalg.inv(to_shown)
    Vh = np.c_[V, np.ones(len(V))]
    xs = np.arange(W) + 0.5
    ys = np.arange(H) + 0.5
    placed = []
    for k, g in enumerate(maps):
        copy_px = (to_out[:2] @ np.r_[g, [[0, 0, 1]]] @ Vh.T).T  # (n, 2) output pixels
        c0 = max(int(math.floor(copy_px[:, 0].min() - width)), 0)
        c1 = min(int(math.ceil(copy_px[:, 0].max() + width)), W)
        r0 = max(int(math.floor(copy_px[:, 1].min() - width)), 0)
        r1 = min(int(math.ceil(copy_px[:, 1].max() + width)), H)
        if c1 <= c0 or r1 <= r0:
            continue
        placed.append((copy_px, np.linalg.det(g[:, :2]) < 0))
        inv = np.eye(3)
        inv[:2, :2] = g[:, :2].T
        inv[:2, 2] = -g[:, :2].T @ g[:, 2]
        M = (to_tile_px @ inv @ to_shown)[:2]
        x = xs[None, c0:c1] * M[0, 0] + ys[r0:r1, None] * M[0, 1] + (M[0, 2] + 1.0)
        y = xs[None, c0:c1] * M[1, 0] + ys[r0:r1, None] * M[1, 1] + (M[1, 2] + 1.0)
        s = sample_bilinear(padded, x, y, padding="border")
        if untinted:
            num[:, r0:r1, c0:c1] += s[:3] if nd == 3 else s[:1]
        else:
            num[:, r0:r1, c0:c1] += np.asarray(tints[k], dtype=np.float32)[:, None, None] * s[:1]
        weight[:, r0:r1, c0:c1] += s[nd:nd + 1]
        if outline:
            ink_acc[:, r0:r1, c0:c1] += s[nd + 1:nd + 2]
    return num, weight, ink_acc, placed


# ------------------------------------------------------------------------- matplotlib
def plot_tile(ax, mesh: TileMesh, group: GroupSpec | str, V=None, show_mesh: bool = True):
    """Draw the tile with its boundary conditions.

    Paired sides share a colour and carry arrows that the pairing maps onto each other;
    mirror sides are dashed; cone points (circles) and mirror corners (diamonds) are
    marked with their order.

    Parameters
    ----------
    ax : matplotlib Axes
    mesh : TileMesh
    group : GroupSpec or str
    V : (n, 2) array or tensor, optional
        Positions; the mesh's rest positions when left out.
    show_mesh : bool
        Draw the triangles in thin grey.

    Returns
    -------
    ax
    """
    import matplotlib.pyplot as plt

    group = get_group(group)
    V = vertices_array(mesh, V, group)
    P = V[mesh.boundary_loop]
    ax.fill(P[:, 0], P[:, 1], color=PALETTE[7], alpha=0.35, lw=0, zorder=0)
    if show_mesh:
        ax.triplot(V[:, 0], V[:, 1], mesh.faces, color="0.75", lw=0.3, zorder=1)
    colours = plt.get_cmap("tab10").colors
    for i, p in enumerate(group.pairings):
        c = colours[i % len(colours)]
        for side, forward in ((p.a, True), (p.b, p.reverses_orientation)):
            Q = V[mesh.sides[side]]
            ax.plot(Q[:, 0], Q[:, 1], color=c, lw=2.5, solid_capstyle="round", zorder=3)
            _side_arrow(ax, Q if forward else Q[::-1], c)
    for side in group.mirrors:
        Q = V[mesh.sides[side]]
        ax.plot(Q[:, 0], Q[:, 1], color=INK, lw=2.0, ls=(0, (4, 3)), zorder=3)
    for marker, points in (("o", group.cones), ("D", group.mirror_corners)):
        for corner, order in points:
            x, y = V[mesh.corners[corner]]
            ax.scatter([x], [y], s=110 if marker == "o" else 95, marker=marker, color="white",
                       edgecolor=INK, lw=1.2, zorder=5)
            ax.text(x, y, str(order), ha="center", va="center", fontsize=7, color=INK,
                    zorder=6)
    ax.set_aspect("equal")
    ax.margins(0.08)  # room for the corner markers
    ax.set_axis_off()
    return ax


def _side_arrow(ax, Q: np.ndarray, colour):
    """A small arrowhead at the middle of polyline ``Q`` pointing along it."""
    length = np.r_[0, np.cumsum(np.linalg.norm(np.diff(Q, axis=0), axis=1))]
    if length[-1] <= 0:
        return
    m = 0.5 * length[-1]
    x = np.interp(m, length, Q[:, 0]), np.interp(m, length, Q[:, 1])
    d = 0.04 * length[-1]
    x0 = np.interp(m - d, length, Q[:, 0]), np.interp(m - d, length, Q[:, 1])
    ax.annotate("", xy=x, xytext=x0, zorder=4,
                arrowprops=dict(arrowstyle="-|>", color=colour, lw=0, mutation_scale=18))


def plot_tiling(ax, mesh: TileMesh, group: GroupSpec | str, V=None, rings: int = 2,
                colouring: str = "proper", phi: float = 0.0, palette=None,
                seed: int = 0, linewidth: float = 0.6):
    """Draw the outlines of the tiling's copies, filled in colours (vector graphics).

    Parameters
    ----------
    ax, mesh, group, V
        As in :func:`plot_tile`.
    rings : int
        Rings of lattice cells (:func:`escherkit.tile_copies`).
    colouring : {"proper", "orientation", "random", "none"}
        Fill colours (see :func:`copy_colours`; "proper": neighbours differ); "none"
        leaves the copies white.
    phi : float
        Global rotation in radians.
    linewidth : float
        Of the outlines; the tile itself is drawn twice as thick.

    Returns
    -------
    matplotlib.collections.PolyCollection
    """
    from matplotlib.collections import PolyCollection

    group = get_group(group)
    V = vertices_array(mesh, V, group)
    canonical = tile_copies(group, V, rings)
    maps = shown_maps(canonical, phi)
    P = V[mesh.boundary_loop]
    polys = np.einsum("kij,bj->kbi", maps[:, :, :2], P) + maps[:, None, :, 2]
    fills = copy_colours(canonical, colouring, palette, seed, group=group)
    widths = np.full(len(polys), linewidth)
    widths[0] = 2 * linewidth
    coll = PolyCollection(polys, facecolors=fills, edgecolors=INK, linewidths=widths)
    ax.add_collection(coll)
    ax.autoscale_view()
    ax.set_aspect("equal")
    ax.set_axis_off()
    return coll
