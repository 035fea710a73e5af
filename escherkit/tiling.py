"""Pictures of the tiling: copies of the textured tile, coloured by orientation as in Escher.

Frames: the tile ``V`` lives in the group's frame (y up): the canonical one, or for a
deformed group (:meth:`GroupSpec.deformed`, e.g. ``ek.load_run(d).group``) the canonical
frame mapped by ``group.linear``.  The optimisation's
global rotation ``phi`` is applied to the whole tiling, so copy ``k`` as shown is
``R(phi) (A_k v + t_k)`` with ``[A_k | t_k]`` from :func:`escherkit.tile_copies`.
Images are (H, W, 3) arrays, row 0 on top.

:func:`tiling_image` renders the tile once (with the differentiable renderer, texture
sampled at the tile's footprint in the output) and places every copy by an inverse
affine warp of that tile image (``torch.nn.functional.grid_sample``) over the copy's
bounding box.  Colours are the coverage-weighted mean of the premultiplied copies, and
the picture's coverage is the exact box-filtered area of the union of the copies (one
pass of :func:`escherkit.render.coverage` in which the shared sides cancel), so
neighbouring copies leave no seam and the paper shows only where no copy reaches.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from .checks import tile_copies
from .groups import GroupSpec, get_group
from .mesh import TileMesh
from .render import Camera, boundary_edges, coverage, render_tiles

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

COLOURINGS = ("orientation", "random", "none")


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


def texture_tensor(texture) -> torch.Tensor:
    """``texture`` as a (C, Ht, Wt) float32 tensor, C = 1 or 3, values in [0, 1]."""
    if not isinstance(texture, torch.Tensor):
        texture = torch.as_tensor(np.asarray(texture))
    if texture.ndim != 3 or texture.shape[0] not in (1, 3) or min(texture.shape[1:]) < 1:
        raise ValueError(f"texture: expected shape (C, Ht, Wt) with C = 1 or 3, "
                         f"got {tuple(texture.shape)}")
    if not texture.is_floating_point():
        raise ValueError(f"texture: expected floats in [0, 1], got dtype {texture.dtype}")
    texture = texture.detach().to(torch.float32).cpu()
    if not bool(torch.isfinite(texture).all()):
        raise ValueError("texture: expected finite values, got NaN or inf")
    return texture.clamp(0.0, 1.0)


def _rgb(colour) -> np.ndarray:
    """A colour (hex string, name, or RGB triple in [0, 1]) as a (3,) float array."""
    from matplotlib.colors import to_rgb

    return np.asarray(to_rgb(colour), dtype=np.float64)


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


def copy_colours(maps, colouring: str = "orientation", palette=PALETTE,
                 seed: int = 0) -> np.ndarray:
    """(K, 3) float64 RGB tint per copy.

    ``"orientation"``: palette colour of the copy's orientation class; ``"random"``: a
    palette colour drawn per copy (``numpy`` generator seeded with ``seed``), never the
    colour of the previous copy; ``"none"``: white.
    """
    if colouring not in COLOURINGS:
        raise ValueError(f"colouring: expected one of {COLOURINGS}, got {colouring!r}")
    K = len(maps)
    if colouring == "none":
        return np.ones((K, 3))
    pal = np.stack([_rgb(c) for c in palette])
    if len(pal) == 0:
        raise ValueError("palette: expected at least one colour, got none")
    if colouring == "orientation":
        return pal[orientation_classes(maps) % len(pal)]
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(pal), size=K)
    if len(pal) > 1:  # avoid runs of one colour
        for k in range(1, K):
            if idx[k] == idx[k - 1]:
                idx[k] = (idx[k] + 1 + rng.integers(0, len(pal) - 1)) % len(pal)
    return pal[idx]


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


def rings_to_cover(group: GroupSpec, V: np.ndarray, extent, phi: float = 0.0) -> int:
    """Rings of lattice cells whose copies cover the window ``extent`` (shown frame)."""
    xmin, xmax, ymin, ymax = extent
    centre = rotation(phi) @ V.mean(axis=0)
    corners = np.array([[xmin, ymin], [xmax, ymin], [xmax, ymax], [xmin, ymax]])
    radius = float(np.max(np.linalg.norm(V - V.mean(axis=0), axis=1)))
    reach = float(np.max(np.linalg.norm(corners - centre, axis=1))) + 2.0 * radius
    L = group.lattice
    det = abs(np.linalg.det(L))
    height = det / float(np.max(np.linalg.norm(L, axis=1)))  # the narrower cell height
    return int(math.ceil(reach / height)) + 1


# ------------------------------------------------------------------------- tile image
@dataclass
class TileImage:
    """The textured tile rendered once in its own frame (y up), row 0 on top.

    Attributes
    ----------
    colour : (C, h, w) float32 tensor
        Colour premultiplied by ``alpha`` (C = channels of the texture).
    alpha : (1, h, w) float32 tensor
        Antialiased coverage of each pixel by the tile.
    distance : (1, h, w) float32 tensor
        Distance in pixels from each pixel centre to the tile's outline, exact within
        ``band`` pixels of it and ``band`` or more elsewhere.
    origin : (2,) float64 ndarray
        Tile-frame point ``(x, y)`` at the image's top-left corner.
    pixels_per_unit : float
        Image pixels per tile-frame unit (the same in both directions).
    """

    colour: torch.Tensor
    alpha: torch.Tensor
    distance: torch.Tensor
    origin: np.ndarray
    pixels_per_unit: float

    @property
    def shape(self) -> tuple[int, int]:
        return tuple(self.alpha.shape[1:])

    def rgba(self) -> np.ndarray:
        """(h, w, 4) float32 RGBA, straight (not premultiplied) colour."""
        a = self.alpha[0]
        c = self.colour / a.clamp(min=1e-6)
        c = c.expand(3, -1, -1) if c.shape[0] == 1 else c
        return torch.cat([c.clamp(0, 1), self.alpha]).permute(1, 2, 0).numpy()


def render_tile_image(mesh: TileMesh, V, texture, pixels_per_unit: float, pad: int = 4,
                      band: float = 8.0) -> TileImage:
    """Render the textured tile once at ``pixels_per_unit`` with a ``pad``-pixel border.

    Parameters
    ----------
    mesh : TileMesh
    V : (n, 2) array or tensor
        Tile in its own frame.
    texture : (C, Ht, Wt) array or tensor, values in [0, 1], C = 1 or 3
    pixels_per_unit : float
        Scale; choose the output's so that the texture is filtered at its footprint.
    pad : int
        Empty pixels around the tile's bounding box.
    band : float
        Width in pixels of the band around the outline where ``distance`` is exact.
    """
    V = vertices_array(mesh, V)
    tex = texture_tensor(texture)
    ppu = float(pixels_per_unit)
    if not ppu > 0:
        raise ValueError(f"pixels_per_unit: expected a positive number, got {pixels_per_unit}")
    lo, hi = V.min(axis=0), V.max(axis=0)
    w = int(math.ceil((hi[0] - lo[0]) * ppu)) + 2 * pad
    h = int(math.ceil((hi[1] - lo[1]) * ppu)) + 2 * pad
    origin = np.array([lo[0] - pad / ppu, hi[1] + pad / ppu])
    # camera: x_px = (x - x0) ppu, y_px = (y0 - y) ppu (see escherkit.render.camera)
    half = 0.5 * min(h, w)
    f32 = torch.float32
    cam = Camera(phi=torch.zeros(1, dtype=f32), scale=torch.tensor([ppu / half], dtype=f32),
                 translation=torch.tensor([[-(0.5 * w + ppu * origin[0]) / half,
                                            (0.5 * h - ppu * origin[1]) / half]], dtype=f32))
    with torch.no_grad():
        out = render_tiles(torch.as_tensor(V, dtype=f32), mesh.faces, mesh.uv, tex, cam, h, w,
                           background=0.0)
    P = (V[mesh.boundary_loop] - origin) * np.array([ppu, -ppu])
    dist = _outline_distance(P, h, w, band)
    return TileImage(out.image[0].float(), out.alpha[0].float(), dist, origin, ppu)


def _union_coverage(mesh: TileMesh, placed, H: int, W: int) -> torch.Tensor:
    """(1, H, W) exact box-filtered coverage of the union of copies.

    ``placed`` lists ``(copy_px (n, 2), reflected)`` in output pixels.  All copies are
    oriented alike (reflected ones have their boundary reversed), so a side shared by two
    copies is traversed both ways and cancels in :func:`escherkit.render.coverage`.
    """
    if not placed:
        return torch.zeros(1, H, W)
    edges, edge_face = boundary_edges(torch.as_tensor(mesh.faces))
    n, m = mesh.n_vertices, len(mesh.faces)
    faces = torch.as_tensor(mesh.faces)
    all_e, all_f, all_faces = [], [], []
    for k, (_, reflected) in enumerate(placed):
        all_e.append((edges.flip(1) if reflected else edges) + k * n)
        all_f.append(edge_face + k * m)
        all_faces.append((faces[:, [0, 2, 1]] if reflected else faces) + k * n)
    verts = torch.as_tensor(np.concatenate([p for p, _ in placed]), dtype=torch.float32)
    alpha, _ = coverage(verts, torch.cat(all_faces), H, W,
                        edges=(torch.cat(all_e), torch.cat(all_f)))
    return alpha[0]


def _outline_distance(P: np.ndarray, h: int, w: int, band: float) -> torch.Tensor:
    """(1, h, w) distance of pixel centres to the closed polyline ``P`` (b, 2) in pixels.

    Exact for pixels within ``band`` of the polyline (found by marking the pixels the
    segments pass through and dilating), ``band + 1`` elsewhere.
    """
    P = torch.as_tensor(P, dtype=torch.float32)
    A, B = P, P.roll(-1, 0)
    seg = (B - A).norm(dim=1)
    steps = int(max(2, math.ceil(float(seg.max()) * 2)))
    s = torch.linspace(0, 1, steps)
    pts = (A[:, None] + s[None, :, None] * (B - A)[:, None]).reshape(-1, 2)
    mask = torch.zeros(1, 1, h, w)
    ij = pts.floor().long()
    ok = (ij[:, 0] >= 0) & (ij[:, 0] < w) & (ij[:, 1] >= 0) & (ij[:, 1] < h)
    mask[0, 0, ij[ok, 1], ij[ok, 0]] = 1.0
    r = int(math.ceil(band)) + 1
    mask = F.max_pool2d(mask, 2 * r + 1, stride=1, padding=r)[0, 0] > 0
    rows, cols = torch.nonzero(mask, as_tuple=True)
    q = torch.stack([cols, rows], 1).float() + 0.5
    dist = torch.full((h, w), band + 1.0)
    D = B - A
    DD = (D * D).sum(1).clamp(min=1e-12)
    chunk = max(1, (1 << 22) // len(A))
    for i in range(0, len(q), chunk):
        qi = q[i:i + chunk, None, :]
        t = (((qi - A) * D).sum(-1) / DD).clamp(0, 1)
        d = (qi - (A + t[..., None] * D)).norm(dim=-1).amin(1)
        dist[rows[i:i + chunk], cols[i:i + chunk]] = d
    return dist[None]


# ------------------------------------------------------------------------ tiling image
def tiling_image(mesh: TileMesh, V, texture, group: GroupSpec | str, phi: float = 0.0,
                 size=2048, rings: int | None = None, colouring: str = "orientation",
                 outline: bool = True, palette=PALETTE, seed: int = 0, extent=None,
                 outline_width: float | None = None, outline_colour=INK,
                 background=PAPER, dtype: str = "float32") -> np.ndarray:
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
        Output size in pixels.
    rings : int, optional
        Rings of lattice cells of copies (see :func:`escherkit.tile_copies`); by default
        just enough to cover the window.
    colouring : {"orientation", "random", "none"}
        Tint per copy: by orientation class (:func:`orientation_classes`), a random
        palette colour, or none (the texture as it is).  A tint multiplies the texture's
        luminance, so the drawing stays visible and white becomes the tint.
    outline : bool
        Draw the copies' outlines (antialiased, ``outline_width`` pixels wide, default
        ``max(1.5, min(H, W) / 500)``).
    palette : sequence of colours
        Matplotlib colours (hex strings, names or RGB triples in [0, 1]).
    seed : int
        For ``colouring="random"``.
    extent : (xmin, xmax, ymin, ymax), optional
        Window in the shown frame (after the rotation ``phi``); by default about three
        lattice cells high, centred on the tile, with the aspect of ``size``.  Pixels are
        square: the window is fitted into the image, anchored at its top-left corner.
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
    tex = texture_tensor(texture)
    H, W = (size, size) if np.ndim(size) == 0 else tuple(size)
    if not all(isinstance(s, (int, np.integer)) and s > 0 for s in (H, W)):
        raise ValueError(f"size: expected a positive int or (H, W), got {size!r}")
    if dtype not in ("float32", "uint8"):
        raise ValueError(f"dtype: expected 'float32' or 'uint8', got {dtype!r}")
    phi = float(phi)
    # 1. window and copies
    extent = default_extent(group, V, phi, W / H) if extent is None else extent
    xmin, xmax, ymin, ymax = (float(e) for e in extent)
    if not (xmax > xmin and ymax > ymin):
        raise ValueError(f"extent: expected xmin < xmax and ymin < ymax, got {extent}")
    ppu = min(W / (xmax - xmin), H / (ymax - ymin))
    if rings is None:
        rings = rings_to_cover(group, V, (xmin, xmax, ymin, ymax), phi)
    maps = shown_maps(tile_copies(group, V, rings), phi)
    tints = copy_colours(maps, colouring, palette, seed)
    # 2. the tile once
    width = max(1.5, min(H, W) / 500) if outline_width is None else float(outline_width)
    tile = render_tile_image(mesh, V, tex, ppu, pad=int(math.ceil(width)) + 3,
                             band=width + 2.0)
    h, w = tile.shape
    # premultiplied channels in the tile frame: drawing (outline cut out), alpha, outline
    stroke = (0.5 * width + 0.5 - tile.distance).clamp(0, 1) if outline else None
    drawing = tile.colour
    if colouring != "none" and drawing.shape[0] == 3:
        drawing = (torch.tensor([0.299, 0.587, 0.114])[:, None, None] * drawing).sum(
            0, keepdim=True)
    if outline:
        drawing = drawing * (1 - stroke)
    channels = [drawing, tile.alpha] + ([stroke * tile.alpha] if outline else [])
    stack = torch.cat(channels)[None]
    nd = drawing.shape[0]
    num = torch.zeros(3, H, W)
    weight = torch.zeros(1, H, W)
    ink_acc = torch.zeros(1, H, W) if outline else None
    # output pixel (px, py) -> shown point -> tile frame -> tile pixel -> grid_sample coords
    to_shown = np.array([[1 / ppu, 0, xmin], [0, -1 / ppu, ymax], [0, 0, 1]])
    to_tile_px = np.array([[ppu, 0, -ppu * tile.origin[0]], [0, -ppu, ppu * tile.origin[1]],
                           [0, 0, 1]])
    to_grid = np.array([[2 / w, 0, -1], [0, 2 / h, -1], [0, 0, 1]])
    to_out = np.linalg.inv(to_shown)
    Vh = np.c_[V, np.ones(len(V))]
    xs = torch.arange(W, dtype=torch.float32) + 0.5
    ys = torch.arange(H, dtype=torch.float32) + 0.5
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
        # 3. resample the premultiplied channels over the copy's box
        inv = np.eye(3)
        inv[:2, :2] = g[:, :2].T
        inv[:2, 2] = -g[:, :2].T @ g[:, 2]
        M = torch.as_tensor((to_grid @ to_tile_px @ inv @ to_shown)[:2].T, dtype=torch.float32)
        grid = (xs[c0:c1, None] * M[0]) + (ys[r0:r1, None, None] * M[1] + M[2])
        s = F.grid_sample(stack, grid[None], mode="bilinear", padding_mode="zeros",
                          align_corners=False)[0]
        if colouring == "none":
            num[:, r0:r1, c0:c1] += s[:3] if nd == 3 else s[:1]
        else:
            tint = torch.as_tensor(tints[k], dtype=torch.float32)[:, None, None]
            num[:, r0:r1, c0:c1].addcmul_(tint, s[:1])
        weight[:, r0:r1, c0:c1] += s[nd:nd + 1]
        if outline:
            ink_acc[:, r0:r1, c0:c1] += s[nd + 1:nd + 2]
    if outline:
        ink = torch.as_tensor(_rgb(outline_colour), dtype=torch.float32)[:, None, None]
        num.addcmul_(ink, ink_acc)
    # 4. exact coverage of the union of the copies (their shared sides cancel), paper
    #    where no copy reaches; inside, colours are the resampled copies' weighted mean
    cov = _union_coverage(mesh, placed, H, W)
    paper = torch.as_tensor(_rgb(background), dtype=torch.float32)[:, None, None]
    mean = torch.where(weight > 1e-4, num / weight.clamp(min=1e-4), paper)
    image = cov * mean + (1 - cov) * paper
    image = image.clamp(0, 1).permute(1, 2, 0).contiguous().numpy()
    if dtype == "uint8":
        return np.round(image * 255).astype(np.uint8)
    return image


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
                colouring: str = "orientation", phi: float = 0.0, palette=PALETTE,
                seed: int = 0, linewidth: float = 0.6):
    """Draw the outlines of the tiling's copies, filled by orientation (vector graphics).

    Parameters
    ----------
    ax : matplotlib Axes
    mesh : TileMesh
    group : GroupSpec or str
    V : (n, 2) array or tensor, optional
        The tile; the mesh's rest positions when left out.
    rings : int
        Rings of lattice cells (:func:`escherkit.tile_copies`).
    colouring : {"orientation", "random", "none"}
        Fill colours (see :func:`copy_colours`); "none" leaves the copies white.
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
    maps = shown_maps(tile_copies(group, V, rings), phi)
    P = V[mesh.boundary_loop]
    polys = np.einsum("kij,bj->kbi", maps[:, :, :2], P) + maps[:, None, :, 2]
    fills = copy_colours(maps, colouring, palette, seed)
    widths = np.full(len(polys), linewidth)
    widths[0] = 2 * linewidth
    coll = PolyCollection(polys, facecolors=fills, edgecolors=INK, linewidths=widths)
    ax.add_collection(coll)
    ax.autoscale_view()
    ax.set_aspect("equal")
    ax.set_axis_off()
    return coll
