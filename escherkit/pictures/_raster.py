"""A numpy twin of the renderer's picture path: a textured 2D triangle mesh to pixels.

The pictures a run writes (``tile.png``, ``tiling.png``) need no gradients, so they are
drawn here with numpy alone (importing torch costs most of a short command). Every
function is a float64, single-image port of one step of :mod:`escherkit.render`, with
the same conventions and the same algorithm, so the two agree to rounding:

- :func:`rasterize_ids` - ``render.raster.rasterize_ids`` (exact scanline spans);
- :func:`boundary_edges`, :func:`coverage` - ``render.silhouette`` (exact box filter);
- :func:`face_uv_maps` - ``render.render.face_uv_maps`` (per-face affine pixel -> uv);
- :func:`mip_pyramid`, :func:`mip_level`, :func:`sample_texture` -
  ``render.texturing`` (trilinear, ``lod`` given);
- :func:`sample_bilinear`, :func:`grid_sample` - ``torch.nn.functional.grid_sample``
  (bilinear, ``align_corners=False``, padding "border" or "zeros");
- :func:`render_mesh` - steps 2-5 of ``render.render_tiles`` on a black background.

Pixel space: x grows to the right (column), y downwards (row); the pixel in row ``r``,
column ``c`` covers ``[c, c+1] x [r, r+1]``, its centre is ``(c + 0.5, r + 0.5)``.
Images are channel-first, (C, H, W). Nothing here imports torch.
"""

from __future__ import annotations

import numpy as np

PADDINGS = ("border", "zeros")
#: Pixels whose colour :func:`render_mesh` looks up at once (bounds its memory).
LOOKUP_CHUNK = 1 << 20


def _verts(verts_px) -> np.ndarray:
    verts = np.asarray(verts_px, dtype=np.float64)
    if verts.ndim != 2 or verts.shape[1] != 2:
        raise ValueError(f"verts_px: expected shape (n, 2), got {verts.shape}")
    if not np.isfinite(verts).all():
        bad = int((~np.isfinite(verts)).any(1).sum())
        raise ValueError(f"verts_px: expected finite positions, got {bad} non-finite vertices")
    return verts


def _faces(faces, num_vertices: int | None = None) -> np.ndarray:
    faces = np.asarray(faces)
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise ValueError(f"faces: expected shape (m, 3), got {faces.shape}")
    if faces.size and not np.issubdtype(faces.dtype, np.integer):
        raise ValueError(f"faces: expected an integer dtype, got {faces.dtype}")
    faces = faces.astype(np.int64, copy=False)
    if num_vertices is not None and faces.size and (
        faces.min() < 0 or faces.max() >= num_vertices
    ):
        raise ValueError(f"faces: expected indices in [0, {num_vertices}), "
                         f"got range [{faces.min()}, {faces.max()}]")
    return faces


def _size(height, width) -> tuple[int, int]:
    for name, value in (("height", height), ("width", width)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value <= 0:
            raise ValueError(f"{name}: expected a positive int, got {value!r}")
    return int(height), int(width)


def _texture(tex) -> np.ndarray:
    """(C, Ht, Wt) float: float32 kept (the pictures' channels, half the memory traffic of
    the lookups), anything else as float64."""
    tex = np.asarray(tex)
    if tex.dtype != np.float32:
        tex = tex.astype(np.float64)
    if tex.ndim != 3 or min(tex.shape) < 1:
        raise ValueError(f"texture: expected shape (C, Ht, Wt), got {tex.shape}")
    return tex


def _ramp(counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For counts (k,): the owner of each of the ``counts.sum()`` items and its position
    0 .. counts[owner] - 1 within its owner."""
    owner = np.repeat(np.arange(counts.shape[0]), counts)
    start = np.cumsum(counts) - counts
    return owner, np.arange(owner.shape[0]) - start[owner]


# ---------------------------------------------------------------- triangle ids


def rasterize_ids(verts_px, faces, height: int, width: int, *,
                  chunk_size: int = 1 << 20) -> np.ndarray:
    """Triangle id per pixel centre by exact scanline spans (``render.raster.rasterize_ids``).

    1. edge functions ``E(p) = cross(a, b) + p_x (a_y - b_y) + p_y (b_x - a_x)`` of the
       edges ``a -> b`` of every triangle, signed so the interior is positive (exactly
       antisymmetric under ``a <-> b``, so triangles sharing an edge agree bit for bit);
    2. per (triangle, pixel row) the span of centres inside, from the three edge
       functions on the row's centre line: edges with ``a_y > b_y`` bound it on the left
       (inclusive), ``a_y < b_y`` on the right (exclusive), horizontal edges take or
       reject the whole row (the top-left tie rule);
    3. spans written with a difference array and a cumulative sum along rows; where
       spans overlap (a folded mesh) they are expanded to pixels, ``chunk_size`` at a
       time, and the largest face index wins.

    Parameters
    ----------
    verts_px : array, float, shape (n, 2)
        Vertex positions in pixels (module docstring).
    faces : array, int, shape (m, 3)
        Triangles, either orientation; degenerate ones cover nothing.
    height, width : int

    Returns
    -------
    ndarray, int64, shape (H, W): face index per pixel centre, -1 for background.
    """
    verts = _verts(verts_px)
    faces = _faces(faces, verts.shape[0])
    height, width = _size(height, width)
    out = np.full((height, width), -1, dtype=np.int64)
    if faces.shape[0] == 0:
        return out
    tri = verts[faces]  # (m, 3, 2), step 1
    a, b = tri, np.roll(tri, -1, axis=1)
    c0 = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    cx = a[..., 1] - b[..., 1]
    cy = b[..., 0] - a[..., 0]
    area2 = c0.sum(-1)
    sign = np.sign(area2)[:, None]
    c0, cx, cy = c0 * sign, cx * sign, cy * sign

    r0 = np.clip(np.ceil(tri[..., 1].min(1) - 0.5), 0.0, float(height)).astype(np.int64)  # step 2
    r1 = np.clip(np.floor(tri[..., 1].max(1) - 0.5), -1.0, height - 1.0).astype(np.int64)
    rows = np.maximum(r1 - r0 + 1, 0) * (area2 != 0)
    pair, offset = _ramp(rows)
    if pair.shape[0] == 0:
        return out
    row = r0[pair] + offset
    ex, ey = cx[pair], cy[pair]
    e0 = c0[pair] + ey * (row[:, None] + 0.5)
    cross = -e0 / np.where(ex == 0, 1.0, ex)
    x_lo = np.where(ex > 0, cross, -np.inf).max(1)
    x_hi = np.where(ex < 0, cross, np.inf).min(1)
    flat_ok = np.where(ex == 0, (e0 > 0) | ((e0 == 0) & (ey > 0)), True).all(1)
    c_lo = np.clip(np.ceil(x_lo - 0.5), 0.0, float(width)).astype(np.int64)
    c_hi = np.clip(np.ceil(x_hi - 0.5) - 1.0, -1.0, width - 1.0).astype(np.int64)
    length = np.maximum(c_hi - c_lo + 1, 0) * flat_ok
    keep = length > 0
    face, row, c_lo, length = pair[keep], row[keep], c_lo[keep], length[keep]

    line = row * (width + 1)  # step 3
    size = height * (width + 1)
    starts, stops = line + c_lo, line + c_lo + length
    cover = (np.bincount(starts, minlength=size)
             - np.bincount(stops, minlength=size)).reshape(height, width + 1).cumsum(1)
    if cover.max() <= 1:
        diff = np.zeros(size, dtype=np.int64)
        np.add.at(diff, starts, face + 1)
        np.add.at(diff, stops, -(face + 1))
        return diff.reshape(height, width + 1).cumsum(1)[:, :width] - 1
    flat = out.reshape(-1)
    ends = np.cumsum(length)
    chunk_of = (ends - 1) // max(int(chunk_size), 1)
    bounds = np.searchsorted(chunk_of, np.unique(chunk_of), side="right")
    start = 0
    for stop in bounds:  # chunks of spans (memory bound), not triangles
        span, offset = _ramp(length[start:stop])
        span = span + start
        np.maximum.at(flat, row[span] * width + c_lo[span] + offset, face[span])
        start = stop
    return out


# ---------------------------------------------------------------- coverage


def boundary_edges(faces) -> tuple[np.ndarray, np.ndarray]:
    """Directed boundary edges of a triangle mesh (``render.silhouette.boundary_edges``).

    Returns
    -------
    edges : ndarray, int64, shape (k, 2)
        The edges ``(a, b)`` of the faces ``(v0, v1, v2) -> v0 v1, v1 v2, v2 v0`` whose
        reverse ``(b, a)`` belongs to no face, in face order; they keep the faces'
        orientation.
    face : ndarray, int64, shape (k,)
        The face each edge belongs to.
    """
    faces = _faces(faces)
    directed = np.stack((faces, np.roll(faces, -1, axis=1)), axis=-1).reshape(-1, 2)
    n = int(faces.max()) + 1 if faces.size else 1
    key = directed[:, 0] * n + directed[:, 1]
    rev = directed[:, 1] * n + directed[:, 0]
    boundary = ~np.isin(key, rev)
    face = np.repeat(np.arange(faces.shape[0], dtype=np.int64), 3)
    return directed[boundary], face[boundary]


def coverage(verts_px, faces, height: int, width: int,
             edges=None) -> tuple[np.ndarray, np.ndarray]:
    """Exact box-filtered coverage of each pixel by the mesh (``render.silhouette.coverage``).

    1. every boundary edge is cut at the grid lines ``x = 0..W``, ``y = 0..H`` into
       pieces that each lie in one pixel column and row;
    2. a piece of signed height ``dy`` and mean x ``x_m`` in cell ``(r, c)`` adds
       ``dy (c + 1 - x_m)`` to the cell and ``dy`` to every cell right of it (written as
       ``dy (x_m - c)`` into cell ``c + 1``, then a cumulative sum along the row); pieces
       left of the image are clamped onto ``x = 0``, pieces right of it or outside the
       rows add nothing;
    3. the sign is fixed by the faces' orientation, the result clamped to [0, 1].

    Parameters
    ----------
    verts_px : array, float, shape (n, 2)
    faces : array, int, shape (m, 3)
        Consistently oriented triangles (either orientation) of an overlap-free mesh.
    height, width : int
    edges : tuple (edges (k, 2), face (k,)), optional
        :func:`boundary_edges` of ``faces``; computed when left out.

    Returns
    -------
    alpha : ndarray, float64, shape (H, W)
        Fraction of each pixel square covered, in [0, 1].
    fringe : ndarray, int64, shape (H, W)
        For pixels crossed by a boundary edge, the face owning it (the largest index when
        several cross); -1 elsewhere.
    """
    verts = _verts(verts_px)
    faces = _faces(faces, verts.shape[0])
    height, width = _size(height, width)
    edge, edge_face = boundary_edges(faces) if edges is None else edges
    edge = np.asarray(edge, dtype=np.int64).reshape(-1, 2)
    edge_face = np.asarray(edge_face, dtype=np.int64).reshape(-1)
    alpha = np.zeros((height, width))
    fringe = np.full(height * width, -1, dtype=np.int64)
    if edge.shape[0] == 0:
        return alpha, fringe.reshape(height, width)

    pa, pb, piece_edge = _edge_pieces(verts[edge[:, 0]], verts[edge[:, 1]], height, width)
    mid = 0.5 * (pa + pb)  # step 2
    row = np.floor(mid[:, 1]).astype(np.int64)
    col = np.floor(mid[:, 0]).astype(np.int64)
    keep = (row >= 0) & (row < height)
    pa, pb, piece_edge, row, col = pa[keep], pb[keep], piece_edge[keep], row[keep], col[keep]
    signed = _accumulate_rows(pa, pb, row, col, height, width)

    tri = verts[faces]  # step 3
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    area = (e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]).sum()
    orient = 1.0 if area < 0 else -1.0
    inside = (col >= 0) & (col < width)
    np.maximum.at(fringe, (row * width + col)[inside], edge_face[piece_edge[inside]])
    alpha = np.clip(signed * orient, 0.0, 1.0)
    return alpha, fringe.reshape(height, width)


def _edge_pieces(p0: np.ndarray, p1: np.ndarray, height: int, width: int):
    """Step 1 of :func:`coverage`: the edges p0 -> p1 (E, 2) cut at every grid line into
    pieces (pa, pb) (P, 2), each in one pixel column and row, and the edge of each (P,)."""
    count_e = p0.shape[0]
    delta = p1 - p0
    cuts_e = [np.arange(count_e)] * 2  # the end points t = 0 and t = 1
    cuts_t = [np.zeros(count_e), np.ones(count_e)]
    for axis, size in ((0, width), (1, height)):
        lo = np.minimum(p0[:, axis], p1[:, axis])
        hi = np.maximum(p0[:, axis], p1[:, axis])
        first = np.clip(np.floor(lo) + 1.0, 0.0, size + 1.0).astype(np.int64)
        last = np.clip(np.ceil(hi) - 1.0, -1.0, float(size)).astype(np.int64)
        owner, offset = _ramp(np.maximum(last - first + 1, 0))
        line = first[owner] + offset
        cuts_e.append(owner)
        cuts_t.append((line - p0[owner, axis]) / delta[owner, axis])
    owner = np.concatenate(cuts_e)
    t = np.clip(np.concatenate(cuts_t), 0.0, 1.0)
    order = np.argsort(owner * 2.0 + t, kind="stable")
    owner, t = owner[order], t[order]
    points = p0[owner] + t[:, None] * delta[owner]
    same = owner[1:] == owner[:-1]
    return points[:-1][same], points[1:][same], owner[:-1][same]


def _accumulate_rows(pa, pb, row, col, height: int, width: int) -> np.ndarray:
    """Step 2 of :func:`coverage`: the signed area (H, W) that the pieces (pa, pb) in
    cells (row, col) enclose with the right side of the image."""
    cell = np.clip(col, 0, width - 1)
    xa = np.clip(pa[:, 0], 0.0, float(width))
    xb = np.clip(pb[:, 0], 0.0, float(width))
    dy = pb[:, 1] - pa[:, 1]
    local = 0.5 * (xa + xb) - cell
    base = row * (width + 1) + cell
    size = height * (width + 1)
    acc = (np.bincount(base, dy * (1.0 - local), minlength=size)
           + np.bincount(base + 1, dy * local, minlength=size))
    return acc.reshape(height, width + 1).cumsum(1)[:, :width]


# ---------------------------------------------------------------- texture


def mip_pyramid(tex) -> list[np.ndarray]:
    """Box-filtered pyramid (``render.texturing.mip_pyramid``): level 0 is ``tex``
    (C, Ht, Wt), level k+1 averages 2x2 texels of level k (odd sizes round down, as
    ``avg_pool2d(2)``), down to a level 1 texel high or wide."""
    levels = [_texture(tex)]
    while min(levels[-1].shape[1:]) >= 2:
        t = levels[-1]
        h, w = t.shape[1] // 2 * 2, t.shape[2] // 2 * 2
        t = t[:, :h, :w]
        levels.append((t[:, 0::2, 0::2] + t[:, 0::2, 1::2] + t[:, 1::2, 0::2]
                       + t[:, 1::2, 1::2]) / 4.0)
    return levels


def mip_level(uv_da, tex_height: int, tex_width: int, num_levels: int) -> np.ndarray:
    """Continuous mip level (``render.texturing.mip_level``) from ``uv_da`` (..., 4) =
    ``(du/dx, du/dy, dv/dx, dv/dy)``: ``log2`` of the longer pixel-axis footprint in
    texels, clamped to [0, num_levels - 1]. Shape (...)."""
    da = np.asarray(uv_da, dtype=np.float64)
    du_dx, du_dy, dv_dx, dv_dy = np.moveaxis(da, -1, 0)
    fx = np.hypot(du_dx * tex_width, dv_dx * tex_height)
    fy = np.hypot(du_dy * tex_width, dv_dy * tex_height)
    rho = np.maximum(np.maximum(fx, fy), 1e-12)
    return np.clip(np.log2(rho), 0.0, float(num_levels - 1))


def _bilinear(img: np.ndarray, ix: np.ndarray, iy: np.ndarray, padding: str) -> np.ndarray:
    """Bilinear lookup at source-texel coordinates (texel i's centre at i), as
    grid_sample's kernel after unnormalising; (C, *ix.shape), in ``img``'s dtype.

    "zeros" is "border" on the image with a border of zero texels around it: outside the
    image every texel is 0, so clamping into the grown image changes no value."""
    if padding not in PADDINGS:
        raise ValueError(f"padding: expected one of {PADDINGS}, got {padding!r}")
    ix, iy = np.broadcast_arrays(np.asarray(ix, dtype=np.float64),
                                 np.asarray(iy, dtype=np.float64))
    shape = ix.shape
    ix, iy = ix.reshape(-1), iy.reshape(-1)
    if not (np.isfinite(ix).all() and np.isfinite(iy).all()):
        raise ValueError("coordinates: expected finite values, got NaN or infinity")
    if padding == "zeros":
        img = np.pad(img, ((0, 0), (1, 1), (1, 1)))
        ix, iy = ix + 1.0, iy + 1.0
    channels, h, w = img.shape
    ix = np.clip(ix, 0.0, w - 1.0)
    iy = np.clip(iy, 0.0, h - 1.0)
    x0, y0 = np.floor(ix), np.floor(iy)
    fx = (ix - x0).astype(img.dtype)
    fy = (iy - y0).astype(img.dtype)
    # the upper corner clamped into the image: it has weight 0 there (ix = w - 1 exactly)
    c0 = x0.astype(np.int64)
    r0 = y0.astype(np.int64)
    dc = (c0 < w - 1).astype(np.int64)
    dr = (r0 < h - 1).astype(np.int64) * w
    i00 = r0 * w + c0
    flat = img.reshape(channels, h * w)
    top = np.take(flat, i00, axis=1)
    top += (np.take(flat, i00 + dc, axis=1) - top) * fx
    bottom = np.take(flat, i00 + dr, axis=1)
    bottom += (np.take(flat, i00 + dr + dc, axis=1) - bottom) * fx
    top += (bottom - top) * fy
    return top.reshape(channels, *shape)


def sample_bilinear(img, x, y, padding: str = "border") -> np.ndarray:
    """Bilinear lookup of ``img`` (C, h, w) at continuous texel coordinates ``x``, ``y``
    (same shape S, any): ``x`` in [0, w] spans the image edge to edge, texel ``(i, j)``
    (row i, column j) has its centre at ``(x, y) = (j + 0.5, i + 0.5)``. Equals
    ``F.grid_sample(img, g, "bilinear", padding, align_corners=False)`` for
    ``g = (2 x / w - 1, 2 y / h - 1)``. ``padding="border"`` clamps to the edge texels,
    ``"zeros"`` takes texels outside the image as 0. Returns (C, *S)."""
    img = _texture(img)
    return _bilinear(img, np.asarray(x, dtype=np.float64) - 0.5,
                     np.asarray(y, dtype=np.float64) - 0.5, padding)


def grid_sample(img, gx, gy, padding: str = "border") -> np.ndarray:
    """``F.grid_sample(img[None], stack((gx, gy), -1)[None], "bilinear", padding,
    align_corners=False)[0]`` for one image (C, h, w) and a normalised grid (``gx = -1``
    is the left edge of the image, ``+1`` the right; ``gy`` likewise top to bottom) of
    any shape S; returns (C, *S)."""
    img = _texture(img)
    h, w = img.shape[1:]
    ix = ((np.asarray(gx, dtype=np.float64) + 1.0) * w - 1.0) / 2.0
    iy = ((np.asarray(gy, dtype=np.float64) + 1.0) * h - 1.0) / 2.0
    return _bilinear(img, ix, iy, padding)


def sample_texture(tex, uv, lod, levels: list[np.ndarray] | None = None) -> np.ndarray:
    """Trilinear mip-mapped lookup (``render.texturing.texture`` with ``lod`` given and
    the default filter "linear-mipmap-linear").

    Parameters
    ----------
    tex : array, float, shape (C, Ht, Wt)
        ``tex[:, 0, 0]`` is the top-left texel; ``uv = (0, 0)`` the bottom-left corner,
        ``(1, 1)`` the top-right (v up); outside [0, 1] the border texels repeat.
    uv : array, float, shape (..., 2)
    lod : array, float, shape (...)
        Mip level per pixel (0 = full resolution), clamped to the pyramid.
    levels : list of arrays, optional
        :func:`mip_pyramid` of ``tex``, when already at hand.

    Returns
    -------
    ndarray, float64, shape (C, ...)

    A flat texture (every texel of each channel the same: an outline tile's grey) gives
    its colour everywhere without the lookups (the lookups give it too, but for a
    blend's rounding in the last bit).
    """
    levels = mip_pyramid(tex) if levels is None else levels
    uv = np.asarray(uv, dtype=np.float64)
    lod = np.asarray(lod, dtype=np.float64)
    if uv.shape[-1:] != (2,) or lod.shape != uv.shape[:-1]:
        raise ValueError(f"uv, lod: expected shapes (..., 2) and (...), "
                         f"got {uv.shape} and {lod.shape}")
    shape = lod.shape
    colour = _flat_colour(levels[0])
    if colour is not None:
        return np.repeat(colour[:, None], lod.size, axis=1).reshape(len(colour), *shape)
    gx = (2.0 * uv[..., 0] - 1.0).reshape(-1)
    gy = (1.0 - 2.0 * uv[..., 1]).reshape(-1)
    lam = np.clip(lod.reshape(-1), 0.0, float(len(levels) - 1))
    out = np.zeros((levels[0].shape[0], lam.shape[0]))
    if lam.size == 0:
        return out.reshape(out.shape[0], *shape)
    for k in range(int(np.floor(lam.min())), int(np.ceil(lam.max())) + 1):
        level = levels[k]
        weight = np.maximum(1.0 - np.abs(lam - k), 0.0)
        at = np.flatnonzero(weight > 0)
        if at.size == lam.size:  # every pixel reads this level
            out += weight * grid_sample(level, gx, gy, "border")
        elif at.size:
            out[:, at] += np.take(weight, at) * grid_sample(level, np.take(gx, at),
                                                            np.take(gy, at), "border")
    return out.reshape(out.shape[0], *shape)


def _flat_colour(img: np.ndarray) -> np.ndarray | None:
    """(C,) float64: the colour of a texture (C, H, W) whose texels of each channel are
    all the same, else None (a few texels compared first: a picture is told in
    microseconds)."""
    if img.size == 0:
        return None
    first = img[:, :1, :1]
    if not (np.array_equal(img[:, -1:, -1:], first)
            and np.array_equal(img[:, img.shape[1] // 2:img.shape[1] // 2 + 1, :1], first)):
        return None
    if not np.all(img == first):
        return None
    return img[:, 0, 0].astype(np.float64)


# ---------------------------------------------------------------- the mesh


def face_uv_maps(verts_px, faces, uv, tex_size: tuple[int, int]) -> np.ndarray:
    """Per-face affine maps pixel -> uv, a table (m, 9) (``render.render.face_uv_maps``).

    ``uv(p) = uv_0 + J (p - v_0)`` on each face. Columns: ``v_0`` (2, pixels), ``uv_0``
    (2), ``J`` row-major ``(du/dx, du/dy, dv/dx, dv/dy)`` (4), and the face's mip level of
    detail for a texture of size ``tex_size = (Ht, Wt)`` (1, :func:`mip_level`, not
    clamped above). Degenerate faces get ``J = 0``.
    """
    verts = _verts(verts_px)
    faces = _faces(faces, verts.shape[0])
    uv = np.asarray(uv, dtype=np.float64)
    if uv.shape != verts.shape:
        raise ValueError(f"uv: expected shape {verts.shape}, got {uv.shape}")
    p, t = verts[faces], uv[faces]  # (m, 3, 2)
    e1, e2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    d1, d2 = t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]
    det = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    ok = det != 0
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    jac = np.stack((d1[:, 0] * e2[:, 1] - d2[:, 0] * e1[:, 1],
                    d2[:, 0] * e1[:, 0] - d1[:, 0] * e2[:, 0],
                    d1[:, 1] * e2[:, 1] - d2[:, 1] * e1[:, 1],
                    d2[:, 1] * e1[:, 0] - d1[:, 1] * e2[:, 0]), axis=-1) * inv[:, None]
    lod = mip_level(jac, tex_size[0], tex_size[1], 1 << 30)
    return np.concatenate((p[:, 0], t[:, 0], jac, lod[:, None]), axis=-1)


def render_mesh(verts_px, faces, uv, texture, height: int,
                width: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Render a textured mesh whose vertices are in pixels (``render_tiles`` steps 2-5,
    black background).

    Triangle id per pixel centre (:func:`rasterize_ids`); coverage and fringe
    (:func:`coverage`), pixels outside the mesh that a boundary edge crosses taking that
    edge's face, extrapolated; uv at each pixel centre from its face's affine map
    (:func:`face_uv_maps`) and the trilinear lookup with the face's level of detail
    (:func:`sample_texture`); ``image = alpha * colour``. Colours are looked up only where
    ``alpha > 0`` (elsewhere the image is 0, as ``0 * colour`` is in ``render_tiles``).

    Parameters
    ----------
    verts_px : array, float, shape (n, 2)
    faces : array, int, shape (m, 3)
        Consistently oriented triangles of an overlap-free mesh.
    uv : array, float, shape (n, 2)
        Texture coordinates (convention of :func:`sample_texture`).
    texture : array, float, shape (C, Ht, Wt)
        A (C, 1, 1) texture gives a flat colour.
    height, width : int

    Returns
    -------
    image : ndarray, float64, shape (C, H, W)
    alpha : ndarray, float64, shape (H, W)
    tri_id : ndarray, int64, shape (H, W)
    """
    verts = _verts(verts_px)
    faces = _faces(faces, verts.shape[0])
    height, width = _size(height, width)
    levels = mip_pyramid(texture)
    tri_id = rasterize_ids(verts, faces, height, width)
    alpha, fringe = coverage(verts, faces, height, width, edges=boundary_edges(faces))
    filled = np.where(tri_id >= 0, tri_id, fringe).reshape(-1)
    table = face_uv_maps(verts, faces, uv, levels[0].shape[1:])
    image = np.zeros((levels[0].shape[0], height * width))
    covered = np.flatnonzero(alpha.reshape(-1) > 0)
    if not faces.shape[0]:
        covered = covered[:0]
    # the lookups a chunk of pixels at a time: their temporaries (a dozen float64 arrays
    # a pixel) stay bounded however large the image
    for start in range(0, covered.size, LOOKUP_CHUNK):
        at = covered[start:start + LOOKUP_CHUNK]
        ox, oy, u0, v0, j00, j01, j10, j11, lod = np.take(
            table, np.maximum(np.take(filled, at), 0), axis=0).T
        dx = (at % width + 0.5) - ox
        dy = (at // width + 0.5) - oy
        uv_px = np.stack((u0 + j00 * dx + j01 * dy, v0 + j10 * dx + j11 * dy), axis=-1)
        colour = sample_texture(levels[0], uv_px, lod, levels=levels)
        image[:, at] = np.take(alpha, at) * colour
    return image.reshape(-1, height, width), alpha, tri_id
