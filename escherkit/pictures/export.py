"""Exports for print and fabrication: PNG, SVG of the tiling, textured OBJ, STL solids.

Every writer is atomic: it writes a temporary file in the target's folder and moves it
onto the target with :func:`os.replace`, so a reader never sees a half-written file and
an error leaves no file behind (an existing target is kept unchanged).

Units: OBJ keeps the tile's own units (the group's frame, z = 0).  STL and SVG are in
millimetres: the tile is scaled uniformly so that the longer side of its bounding box is
``size_mm`` (STL), or the drawing is ``width_mm`` wide (SVG).
"""

from __future__ import annotations

import base64
import io
import math
import os
from pathlib import Path

import numpy as np

from .._optional import require
from ..groups import GroupSpec, get_group
from ..io.atomic import atomic_open, atomic_path
from ..tile.checks import signed_areas, tile_copies
from ..tile.mesh import TileMesh
from .tiling import (
    INK,
    TileImage,
    checked_extent,
    colour_copies,
    copies_meeting,
    copy_colours,
    frame_extent,
    hex_colour,
    orientation_classes,
    shown_maps,
    texture_array,
    vertices_array,
    window_copies,
)


# ------------------------------------------------------------------------------- PNG
def _as_uint8(image) -> np.ndarray:
    """An image as (H, W), (H, W, 3) or (H, W, 4) uint8; floats are taken in [0, 1]."""
    if hasattr(image, "detach"):  # a torch tensor
        image = image.detach().cpu().numpy()
    image = np.asarray(image)
    if image.ndim == 3 and image.shape[0] in (1, 3, 4) and image.shape[2] not in (1, 3, 4):
        image = np.moveaxis(image, 0, -1)  # (C, H, W) -> (H, W, C)
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[..., 0]
    if image.ndim not in (2, 3) or (image.ndim == 3 and image.shape[2] not in (3, 4)):
        raise ValueError(f"image: expected shape (H, W), (H, W, 3), (H, W, 4) or (C, H, W), "
                         f"got {image.shape}")
    if image.dtype == np.uint8:
        return image
    if not np.issubdtype(image.dtype, np.floating):
        raise ValueError(f"image: expected uint8 or floats in [0, 1], got dtype {image.dtype}")
    if not np.all(np.isfinite(image)):
        raise ValueError("image: expected finite values, got NaN or inf")
    return np.round(np.clip(image, 0.0, 1.0) * 255).astype(np.uint8)


def prepare_png() -> None:
    """Import PIL and its format plugins now (0.03 s, once per process), as the first PNG
    would: done before a process forks, its children write PNGs without it."""
    from PIL import Image

    Image.preinit()


def png_bytes(image) -> bytes:
    """PNG file contents of ``image`` (see :func:`save_png`)."""
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(_as_uint8(image)).save(buf, format="PNG")
    return buf.getvalue()


def save_png(path, image) -> Path:
    """Write ``image`` as a PNG.

    Parameters
    ----------
    path : str or Path
    image : array or tensor, (H, W), (H, W, 3), (H, W, 4) or (C, H, W)
        uint8, or floats in [0, 1] (clipped, rounded to 8 bits).  Row 0 is the top.

    Returns
    -------
    Path
    """
    data = png_bytes(image)
    with atomic_open(path, "wb") as f:
        f.write(data)
    return Path(path)


# ------------------------------------------------------------------------------- SVG
def _fmt(x: float) -> str:
    s = f"{x:.3f}".rstrip("0").rstrip(".")
    return "0" if s in ("-0", "") else s


def _path_d(P: np.ndarray) -> str:
    pts = " ".join(f"{_fmt(x)},{_fmt(y)}" for x, y in P)
    return f"M {pts} Z"


def _embedded_png(tile_png, V: np.ndarray, tile_extent):
    """The tile picture that a tiling SVG embeds: (png bytes, (w, h) pixels,
    (xmin, xmax, ymin, ymax) in the tile frame).  It does not render: a TileImage
    (:func:`~escherkit.pictures.tiling.render_tile_image`) knows its own extent, a file or
    an array is taken to span ``tile_extent`` (default: the bounding box of ``V``)."""
    if isinstance(tile_png, TileImage):
        if tile_png.phi != 0.0:
            raise ValueError(f"tile_png: expected a TileImage in the tile's own frame (phi 0), "
                             f"got one turned by {tile_png.phi:g}")
        ext = tile_png.extent if tile_extent is None else tile_extent
        h, w = tile_png.shape
        return png_bytes(tile_png.rgba()), (w, h), tuple(float(e) for e in ext)
    if isinstance(tile_png, (str, os.PathLike)):
        from PIL import Image

        data = Path(tile_png).read_bytes()
        with Image.open(io.BytesIO(data)) as im:
            size = im.size
    else:
        arr = _as_uint8(tile_png)
        data, size = png_bytes(arr), (arr.shape[1], arr.shape[0])
    if tile_extent is None:
        lo, hi = V.min(axis=0), V.max(axis=0)
        tile_extent = (lo[0], hi[0], lo[1], hi[1])
    return data, size, tuple(float(e) for e in tile_extent)


def save_tiling_svg(path, mesh: TileMesh, V, group: GroupSpec | str, tile_png=None,
                    phi: float = 0.0, rings: int | None = None, colouring: str = "proper",
                    palette=None, seed: int = 0, width_mm: float = 200.0,
                    stroke_mm: float = 0.3, tile_extent=None, margin_mm: float | None = None,
                    height_mm: float | None = None, cells: float | None = None,
                    cell_mm: float | None = None, extent=None) -> Path:
    """Write the tiling as vector outlines, one ``<path>`` per copy (for cutters, prints).

    Two layouts:

    - a **frame** (``rings=None``, the default): a ``width_mm`` x ``height_mm`` page
      covered edge to edge by copies, clipped at its border, the tiling turned by ``phi``
      inside a frame that keeps the page's orientation (as :func:`tiling_image`).  Its
      scale is ``cells`` lattice cells across the shorter side (default 3: a larger page
      shows the same copies larger) or ``cell_mm`` millimetres per cell (a larger page
      shows more copies); or the window ``extent`` of the shown frame;
    - a **patch** (``rings=N``): every copy of ``N`` rings of lattice cells
      (:func:`escherkit.tile_copies`), whole (e.g. pieces to cut), on a page fitted to
      them.

    With ``tile_png`` the tile's picture is embedded once (base64 PNG, alpha kept) and
    shown in every copy through the copy's affine map (``transform="matrix(a b c d e f)"``
    from picture pixels to the page), clipped by that copy's outline (one ``<clipPath>``
    per copy).  Tints then multiply the picture (``mix-blend-mode: multiply``).

    Parameters
    ----------
    path : str or Path
    mesh : TileMesh
    V : (n, 2) array or tensor
        The tile in the group's frame (deformed by ``group.linear`` for a deformed group).
    group : GroupSpec or str
    tile_png : None, str or Path, (h, w, 3 or 4) array, or TileImage
        The tile's picture.  Its edges span ``tile_extent`` ``(xmin, xmax, ymin, ymax)``
        in the tile frame (row 0 at ``ymax``); by default the bounding box of ``V``
        (a :class:`~escherkit.pictures.tiling.TileImage` knows its own extent).
    phi : float
        Global rotation in radians.
    rings : int, optional
        A patch of that many rings of lattice cells instead of a frame.
    colouring : {"proper", "orientation", "random", "none"}
        Fill tints (:func:`escherkit.pictures.tiling.copy_colours`; "proper": neighbouring copies
        differ, :func:`escherkit.pictures.tiling.colour_copies`); "none": no fill.  Each
        ``<path>`` carries the classes ``orientation-<class>`` and ``colour-<index>``.
    palette : sequence of colours, optional
        By default the Escher palette of the colouring (see ``copy_colours``).
    width_mm, height_mm, stroke_mm : float
        Page width and height (a frame's height defaults to its width; a patch's follows
        from its copies) and outline width, in millimetres.
    margin_mm : float, optional
        Empty border: none around a frame, 2 mm around a patch by default.
    cells, cell_mm, extent
        A frame's scale (at most one; see above).

    Returns
    -------
    Path
    """
    group = get_group(group)
    V = vertices_array(mesh, V, group)
    margin_mm = (0.0 if rings is None else 2.0) if margin_mm is None else margin_mm
    if not (width_mm > 0 and stroke_mm >= 0 and margin_mm >= 0
            and (height_mm is None or height_mm > 0)):
        raise ValueError(f"width_mm > 0, height_mm > 0, stroke_mm >= 0, margin_mm >= 0 "
                         f"expected, got {width_mm}, {height_mm}, {stroke_mm}, {margin_mm}")
    if rings is not None and (cells, cell_mm, extent) != (None, None, None):
        raise ValueError("rings: a patch of whole copies has no frame; expected rings=None "
                         f"with cells, cell_mm or extent, got rings={rings!r}")
    framed = rings is None
    # 1. the copies: those meeting the frame, or every copy of the rings
    if framed:
        inner = (width_mm - 2 * margin_mm,
                 (width_mm if height_mm is None else height_mm) - 2 * margin_mm)
        if not (inner[0] > 0 and inner[1] > 0):
            raise ValueError(f"margin_mm: expected less than half the page, got {margin_mm}")
        canonical, extent = _frame_copies(group, V, phi, inner, cells, cell_mm, extent,
                                          np.asarray(mesh.faces))
    else:
        canonical = tile_copies(group, V, rings)
    maps = shown_maps(canonical, phi)
    P = V[mesh.boundary_loop]
    polys = np.einsum("kij,bj->kbi", maps[:, :, :2], P) + maps[:, None, :, 2]
    # 2. the page: the frame's extent fitted into it, or the patch's copies
    if framed:
        page, height_mm = _frame_page(extent, inner, margin_mm)
        what = f"a {_fmt(width_mm)} x {_fmt(height_mm)} mm frame"
    else:
        page, height_mm = _patch_page(polys, width_mm, margin_mm)
        what = f"{rings} rings"
    # 3. the SVG: definitions (frame clip, picture, one clip per copy), pictures, outlines
    out = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        '<svg xmlns="http://www.w3.org/2000/svg" xmlns:xlink="http://www.w3.org/1999/xlink" '
        f'width="{_fmt(width_mm)}mm" height="{_fmt(height_mm)}mm" '
        f'viewBox="0 0 {_fmt(width_mm)} {_fmt(height_mm)}">',
        f"<title>escherkit tiling, group {group.name} ({group.iuc}), {len(maps)} copies, "
        f"{what}</title>",
    ]
    picture = None if tile_png is None else _embedded_png(tile_png, V, tile_extent)
    defs = _svg_defs(len(maps), picture, (margin_mm, *inner) if framed else None)
    if defs:
        out += ["<defs>", *defs, "</defs>"]
    if framed:
        out.append('<g id="frame-content" clip-path="url(#frame)">')
    if picture is not None:
        out += _svg_pictures(maps, page, picture)
    tints = copy_colours(canonical, colouring, palette, seed, group=group)
    classes = (orientation_classes(maps), colour_copies(
        group, V, canonical, colouring if colouring in ("proper", "orientation") else "none"))
    out += _svg_outlines(polys, page, tints, classes, colouring, picture is not None,
                         stroke_mm)
    if framed:
        out.append("</g>")
    out.append("</svg>")
    with atomic_open(path, "w") as f:
        f.write("\n".join(out) + "\n")
    return Path(path)


def _frame_copies(group: GroupSpec, V: np.ndarray, phi: float, inner, cells, cell_mm,
                  extent, faces=None):
    """The canonical maps of the copies that meet a frame of ``inner`` (width, height) mm
    (window ``extent``, by default from ``cells`` or ``cell_mm``, centred on the area
    centroid of the tile's ``faces``), and that window."""
    if extent is None:
        extent = frame_extent(group, V, phi, inner[::-1], cells=cells, cell_size=cell_mm,
                              faces=faces)
    extent = checked_extent(extent)
    canonical = window_copies(group, V, phi, extent, advice="fewer cells, a larger cell_mm "
                              "or a smaller page")
    return canonical[copies_meeting(group, V, canonical, phi, extent)], extent


def _frame_page(extent, inner, margin_mm: float):
    """(3, 3) map from the shown frame (y up) to the page (mm, y down) that fits the
    window ``extent`` into the ``inner`` (width, height) mm inside the margin; the page
    height in mm."""
    xmin, xmax, ymin, ymax = extent
    k = min(inner[0] / (xmax - xmin), inner[1] / (ymax - ymin))  # square units
    return _page_map(k, np.array([xmin, ymin]), np.array([xmax, ymax]), margin_mm), \
        inner[1] + 2 * margin_mm


def _patch_page(polys: np.ndarray, width_mm: float, margin_mm: float):
    """(3, 3) map from the shown frame to a page ``width_mm`` wide that holds the copies
    ``polys`` (K, b, 2) inside the margin; the page height in mm."""
    lo, hi = polys.reshape(-1, 2).min(axis=0), polys.reshape(-1, 2).max(axis=0)
    k = (width_mm - 2 * margin_mm) / float(hi[0] - lo[0])
    return _page_map(k, lo, hi, margin_mm), k * float(hi[1] - lo[1]) + 2 * margin_mm


def _page_map(k: float, lo, hi, margin_mm: float) -> np.ndarray:
    """Shown frame (y up) -> page (mm, y down): ``k`` mm per unit, the box ``lo``-``hi``
    from the margin's corner."""
    return np.array([[k, 0, margin_mm - k * lo[0]], [0, -k, margin_mm + k * hi[1]],
                     [0, 0, 1]])


def _svg_defs(n_copies: int, picture, frame) -> list[str]:
    """The ``<defs>`` lines: the frame's clip (``frame`` = (margin, width, height) mm, or
    None for a patch), the embedded picture and one clip per copy (with a picture)."""
    defs = []
    if frame is not None:
        m, w, h = frame
        defs.append(f'<clipPath id="frame" clipPathUnits="userSpaceOnUse"><rect '
                    f'x="{_fmt(m)}" y="{_fmt(m)}" width="{_fmt(w)}" '
                    f'height="{_fmt(h)}"/></clipPath>')
    if picture is not None:
        data, (iw, ih), _ = picture
        href = "data:image/png;base64," + base64.b64encode(data).decode("ascii")
        defs.append(f'<image id="tile-picture" width="{iw}" height="{ih}" '
                    f'preserveAspectRatio="none" href="{href}" xlink:href="{href}"/>')
        for i in range(n_copies):
            defs.append(f'<clipPath id="clip-{i}" clipPathUnits="userSpaceOnUse">'
                        f'<use href="#outline-{i}" xlink:href="#outline-{i}"/></clipPath>')
    return defs


def _svg_pictures(maps: np.ndarray, page: np.ndarray, picture) -> list[str]:
    """One ``<use>`` of the embedded picture per copy, through the copy's map from picture
    pixels to the page, clipped by the copy's outline."""
    _, (iw, ih), (ex0, ex1, ey0, ey1) = picture
    # picture pixels (u right, w down) -> tile frame
    pic = np.array([[(ex1 - ex0) / iw, 0, ex0], [0, -(ey1 - ey0) / ih, ey1], [0, 0, 1]])
    out = ['<g id="pictures">']
    for i, g in enumerate(maps):
        M = page @ np.r_[g, [[0, 0, 1]]] @ pic
        mat = " ".join(f"{x + 0.0:.9g}" for x in
                       (M[0, 0], M[1, 0], M[0, 1], M[1, 1], M[0, 2], M[1, 2]))
        out.append(f'<g clip-path="url(#clip-{i})"><use href="#tile-picture" '
                   f'xlink:href="#tile-picture" transform="matrix({mat})"/></g>')
    out.append("</g>")
    return out


def _svg_outlines(polys: np.ndarray, page: np.ndarray, tints, classes, colouring: str,
                  with_picture: bool, stroke_mm: float) -> list[str]:
    """One ``<path>`` per copy: its outline on the page, its tint (multiplying the picture
    when there is one) and its classes (``classes`` = (orientation, colour) per copy)."""
    labels, colours = classes
    out = [f'<g id="outlines" stroke="{INK}" stroke-width="{_fmt(stroke_mm)}" '
           'stroke-linejoin="round">']
    for i, Q in enumerate(polys):
        Qp = Q @ page[:2, :2].T + page[:2, 2]
        if colouring == "none":
            fill = 'fill="none"'
        elif with_picture:
            fill = f'fill="{hex_colour(tints[i])}" style="mix-blend-mode:multiply"'
        else:
            fill = f'fill="{hex_colour(tints[i])}"'
        out.append(f'<path id="outline-{i}" class="copy orientation-{labels[i]} '
                   f'colour-{colours[i]}" {fill} '
                   f'd="{_path_d(Qp)}"/>')
    out.append("</g>")
    return out


# ------------------------------------------------------------------------------- OBJ
def save_obj(path, mesh: TileMesh, V, texture=None) -> Path:
    """Write the tile as a textured OBJ (z = 0), with an .mtl and PNG beside it.

    Vertex ``i`` has position ``v``, texture coordinate ``vt`` and normal ``vn`` (+z) of
    the same index ``i``, so every reader (meshio, trimesh, Blender) gets one point each.

    Parameters
    ----------
    path : str or Path
        The ``.obj`` file; ``<stem>.mtl`` and ``<stem>.png`` go into the same folder
        when ``texture`` is given.
    mesh : TileMesh
        Faces (counter-clockwise, normal +z) and uv (``vt``, v up as OBJ expects).
    V : (n, 2) array or tensor
    texture : (C, Ht, Wt) array or tensor in [0, 1], C = 1 or 3, optional

    Returns
    -------
    Path
    """
    V = vertices_array(mesh, V)
    path = Path(path)
    lines = ["# escherkit tile", f"# {mesh.n_vertices} vertices, {len(mesh.faces)} faces"]
    if texture is not None:
        tex = texture_array(texture)
        save_png(path.with_suffix(".png"), np.moveaxis(tex, 0, -1))
        with atomic_open(path.with_suffix(".mtl"), "w") as f:
            f.write("newmtl tile\nKa 1 1 1\nKd 1 1 1\nKs 0 0 0\nd 1\nillum 1\n"
                    f"map_Kd {path.stem}.png\n")
        lines += [f"mtllib {path.stem}.mtl", "usemtl tile"]
    lines += [f"v {x:.17g} {y:.17g} 0" for x, y in V]
    lines += [f"vt {u:.9g} {v:.9g}" for u, v in mesh.uv]
    # one normal per vertex (readers such as meshio take normals as point data)
    lines += ["vn 0 0 1"] * mesh.n_vertices
    lines += [f"f {a}/{a}/{a} {b}/{b}/{b} {c}/{c}/{c}" for a, b, c in mesh.faces + 1]
    with atomic_open(path, "w") as f:
        f.write("\n".join(lines) + "\n")
    return path


# ------------------------------------------------------------------------------- STL
def _extrude(points: np.ndarray, faces: np.ndarray, ring: np.ndarray, thickness: float):
    """A closed triangle surface: ``faces`` (CCW) at z = thickness and reversed at z = 0,
    joined by walls along the counter-clockwise boundary ``ring`` (indices into points).

    Returns (vertices (2n, 3), triangles (t, 3)), outward normals.
    """
    n = len(points)
    verts = np.r_[np.c_[points, np.zeros(n)], np.c_[points, np.full(n, thickness)]]
    top = faces + n
    bottom = faces[:, ::-1]
    a, b = ring, np.roll(ring, -1)
    walls = np.r_[np.c_[a, b, b + n], np.c_[a, b + n, a + n]]
    return verts, np.r_[top, bottom, walls].astype(np.int64)


def _triangulate(poly):
    """(points (p, 2), faces (t, 3) CCW, ring (p,)) of a shapely polygon without holes."""
    import shapely
    from shapely.geometry.polygon import orient

    poly = orient(poly, 1.0)
    ring = np.asarray(poly.exterior.coords)[:-1]
    index = {tuple(p): i for i, p in enumerate(ring)}
    tris = shapely.constrained_delaunay_triangles(poly)
    faces = []
    for t in tris.geoms:
        c = np.asarray(t.exterior.coords)[:3]
        try:
            f = [index[tuple(p)] for p in c]
        except KeyError as e:  # a point that is not a polygon vertex
            raise RuntimeError("triangulation of the inset outline added a vertex") from e
        A = (c[1, 0] - c[0, 0]) * (c[2, 1] - c[0, 1]) - (c[1, 1] - c[0, 1]) * (c[2, 0] - c[0, 0])
        if A != 0:
            faces.append(f if A > 0 else f[::-1])
    return ring, np.array(faces, dtype=np.int64), np.arange(len(ring))


def mm_frame(V, size_mm: float = 50.0) -> tuple[float, np.ndarray]:
    """``(scale, origin)``: a tile point ``v`` is at ``scale * (v - origin)`` mm, so the
    tile's bounding box starts at 0 and its longer side is ``size_mm``."""
    V = np.asarray(V.detach().cpu() if hasattr(V, "detach") else V, dtype=np.float64)
    lo, hi = V.min(axis=0), V.max(axis=0)
    return float(size_mm) / float(np.max(hi - lo)), lo


def _inset(outline, d: float):
    """Bodies (shapely polygons of positive area) of ``outline`` offset inward by ``d``."""
    from shapely.geometry import MultiPolygon

    inset = outline.buffer(-d, join_style="mitre", mitre_limit=4.0)
    polys = list(inset.geoms) if isinstance(inset, MultiPolygon) else [inset]
    return [p for p in polys if not p.is_empty and p.area > 0]


def largest_whole_clearance(outline, clearance_mm: float, tol_mm: float = 1e-4):
    """The largest inset of ``outline`` (a shapely polygon, mm) up to ``clearance_mm``
    that keeps it in one piece.

    Returns ``(d, near)``: every inset by at most ``d`` mm is one body, and a little more
    (``tol_mm``) cuts the tile apart at its narrowest neck, ``2 d`` mm wide, near the
    point ``near`` (x, y) mm.  ``(clearance_mm, None)`` when no inset up to
    ``clearance_mm`` splits it (past the tile's inradius the inset is empty).  The first
    split is looked for on a grid of 64 insets (so a split followed by the loss of the
    small body is not missed) and pinned down by bisection.
    """
    clearance_mm = float(clearance_mm)
    lo = 0.0
    for hi in np.linspace(0.0, clearance_mm, 65)[1:]:
        if len(_inset(outline, hi)) > 1:
            break
        lo = hi
    else:
        return clearance_mm, None
    while hi - lo > tol_mm:
        mid = 0.5 * (lo + hi)
        if len(_inset(outline, mid)) > 1:
            hi = mid
        else:
            lo = mid
    import shapely
    from shapely.ops import nearest_points

    bodies = sorted(_inset(outline, hi), key=lambda p: -p.area)
    a, b = nearest_points(bodies[0], shapely.union_all(bodies[1:]))
    return lo, ((a.x + b.x) / 2, (a.y + b.y) / 2)


def tile_solid(mesh: TileMesh, V, thickness_mm: float = 3.0, size_mm: float = 50.0,
               clearance_mm: float = 0.0, on_split: str = "error"):
    """The tile extruded to a closed solid, in millimetres (see :func:`save_stl`).

    Returns
    -------
    pyvista.PolyData
        One body: triangles with outward normals; ``field_data["scale"]`` and
        ``field_data["origin"]`` give the mm frame (:func:`mm_frame`).
    """
    pv = require("pyvista", extra="print", purpose="STL export")
    from shapely.geometry import Polygon

    V = vertices_array(mesh, V)
    for name, val, lowest in (("thickness_mm", thickness_mm, "positive"),
                              ("size_mm", size_mm, "positive"),
                              ("clearance_mm", clearance_mm, "non-negative")):
        ok = val > 0 if lowest == "positive" else val >= 0
        if not (ok and math.isfinite(val)):
            raise ValueError(f"{name}: expected a {lowest} finite number, got {val}")
    if on_split not in ("error", "largest"):
        raise ValueError(f"on_split: expected 'error' or 'largest', got {on_split!r}")
    if np.any(signed_areas(V, mesh.faces) <= 0):
        raise ValueError("V: expected a valid tile (all triangles counter-clockwise), got "
                         f"{int(np.sum(signed_areas(V, mesh.faces) <= 0))} folded triangles")
    scale, origin = mm_frame(V, size_mm)
    X = scale * (V - origin)
    if clearance_mm == 0:
        parts = [_extrude(X, mesh.faces, mesh.boundary_loop, thickness_mm)]
    else:
        outline = Polygon(X[mesh.boundary_loop])
        polys = sorted(_inset(outline, clearance_mm), key=lambda p: -p.area)
        if not polys:
            raise ValueError(f"clearance_mm: expected an inset that leaves material, got "
                             f"{clearance_mm} mm for a tile {size_mm} mm wide")
        if len(polys) > 1 and on_split == "error":
            d, near = largest_whole_clearance(outline, clearance_mm)
            lost = sum(p.area for p in polys[1:]) * thickness_mm
            where = "" if near is None else f" near ({near[0]:.1f}, {near[1]:.1f}) mm"
            keep = math.floor(d * 1000) / 1000
            raise ValueError(
                f"clearance_mm: expected an inset that keeps the tile in one piece, got "
                f"{clearance_mm} mm, which splits it into {len(polys)} bodies (the smaller "
                f"ones {lost:.2f} mm^3): the tile's narrowest neck is {2 * d:.3f} mm wide"
                f"{where}, and the largest clearance that keeps it whole is {keep:.3f} mm. "
                f"Pass clearance_mm <= {keep:.3f}, a larger size_mm, or "
                "on_split='largest' to print the largest body only")
        parts = [_extrude(*_triangulate(polys[0]), thickness_mm)]
    verts, tris, offset = [], [], 0
    for v, t in parts:
        verts.append(v)
        tris.append(t + offset)
        offset += len(v)
    T = np.concatenate(tris)
    cells = np.c_[np.full(len(T), 3), T].ravel()
    solid = pv.PolyData(np.concatenate(verts), cells)
    solid.field_data["scale"] = np.array([scale])
    solid.field_data["origin"] = origin
    return solid


def save_stl(path, mesh: TileMesh, V, thickness_mm: float = 3.0, size_mm: float = 50.0,
             clearance_mm: float = 0.0, on_split: str = "error"):
    """Write the tile as a printable solid (binary STL, millimetres).

    The outline is extruded ``thickness_mm`` high: the mesh's own triangles make the top
    and bottom, quads along the boundary loop the walls.  With ``clearance_mm > 0`` the
    outline is first offset inward by that much (shapely ``buffer(-c)``, mitred corners)
    and the inset polygon triangulated (constrained Delaunay), so printed pieces fit
    together with a gap of ``2 * clearance_mm`` (paper, Fig. Fabrication).

    The solid is always one body.  An inset can cut a thin tile apart (where the tile
    is narrower than ``2 * clearance_mm``); then, by default, nothing is written and a
    ``ValueError`` names the tile's narrowest neck (its width in mm and where it is) and
    the largest clearance that keeps the tile whole (:func:`largest_whole_clearance`).

    Parameters
    ----------
    path : str or Path
    mesh : TileMesh
    V : (n, 2) array or tensor
        A valid tile (no folded triangles).
    thickness_mm : float
    size_mm : float
        Longer side of the tile's bounding box (before the inset).
    clearance_mm : float
    on_split : {"error", "largest"}
        When the inset splits the tile: raise (default), or keep the largest body only.

    Returns
    -------
    pyvista.PolyData
        The solid written (:func:`tile_solid`).
    """
    solid = tile_solid(mesh, V, thickness_mm, size_mm, clearance_mm, on_split)
    with atomic_path(path) as tmp:
        solid.save(str(tmp), binary=True)
    return solid


def tiling_pieces(mesh: TileMesh, V, group: GroupSpec | str, n_pieces: int = 6,
                  thickness_mm: float = 3.0, size_mm: float = 50.0,
                  clearance_mm: float = 0.0, phi: float = 0.0,
                  on_split: str = "error") -> list:
    """The first ``n_pieces`` copies of the printed tile, laid out as in the tiling (mm).

    Copies are taken nearest to the tile first (:func:`escherkit.tile_copies`), each the
    solid of :func:`tile_solid` moved by its copy's isometry (a reflected copy is the
    mirrored piece, i.e. the print flipped over).

    Returns
    -------
    list of pyvista.PolyData
        ``field_data["orientation"]`` holds each piece's orientation class
        (:func:`escherkit.pictures.tiling.orientation_classes`), ``field_data["colour"]`` its
        colour in the proper colouring (:func:`escherkit.colour_copies`: pieces that touch
        along a side differ), ``field_data["copy"]`` its (2, 3)
        map as shown, ``R(phi) [A | t]``, in the tile's units.
    """
    group = get_group(group)
    V = vertices_array(mesh, V, group)
    if not isinstance(n_pieces, (int, np.integer)) or n_pieces < 1:
        raise ValueError(f"n_pieces: expected a positive int, got {n_pieces!r}")
    solid = tile_solid(mesh, V, thickness_mm, size_mm, clearance_mm, on_split)
    scale, origin = mm_frame(V, size_mm)
    c = V.mean(axis=0)
    rings = 1
    while True:
        maps = shown_maps(tile_copies(group, V, rings), phi)
        if len(maps) >= 4 * n_pieces:
            break
        rings += 1
    dist = np.linalg.norm(maps[:, :, :2] @ c + maps[:, :, 2] - c, axis=1)
    order = np.argsort(dist, kind="stable")[:n_pieces]
    labels = orientation_classes(maps)[order]
    colours = colour_copies(group, V, tile_copies(group, V, rings), "proper")[order]
    pieces = []
    for g, label, colour in zip(maps[order], labels, colours):
        A, t = g[:, :2], g[:, 2]
        # x_mm = s (v - o)  ->  s (A v + t - o) = A x_mm + s (A o + t - o)
        shift = scale * (A @ origin + t - origin)
        T = np.eye(4)
        T[:2, :2], T[:2, 3] = A, shift
        piece = solid.transform(T, inplace=False)
        if np.linalg.det(A) < 0:  # a reflection turns the surface inside out
            piece = piece.flip_faces()
        piece.field_data["orientation"] = np.array([label])
        piece.field_data["colour"] = np.array([colour])
        piece.field_data["copy"] = g
        pieces.append(piece)
    return pieces
