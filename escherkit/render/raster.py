"""Rasterisation of a 2D triangle mesh: triangle-id map plus differentiable barycentrics.

Pixel-space convention used by every primitive of :mod:`escherkit.render`: x grows to the
right (column), y grows downwards (row); the pixel in row ``r``, column ``c`` covers the
square ``[c, c+1] x [r, r+1]`` and its centre is ``(c + 0.5, r + 0.5)``.
"""

from __future__ import annotations

import torch
from torch import Tensor

from ._validate import batched_vertices, face_indices, image_size, tri_id_map

BACKENDS = ("torch", "nvdiffrast")


def rasterize(
    verts_px: Tensor,
    faces,
    height: int,
    width: int,
    *,
    backend: str = "torch",
    chunk_size: int = 1 << 20,
) -> tuple[Tensor, Tensor]:
    """Rasterise triangles at pixel centres.

    Parameters
    ----------
    verts_px : Tensor, float32 or float64, shape (n, 2) or (B, n, 2)
        Vertex positions in pixel space (see the module docstring).
    faces : Tensor or array, int, shape (m, 3)
        Vertex indices of each triangle. Either orientation is accepted; degenerate
        (zero-area) triangles cover nothing.
    height, width : int
        Image size H, W in pixels.
    backend : {"torch", "nvdiffrast"}
        ``"torch"`` (default) runs anywhere. ``"nvdiffrast"`` computes the id map with
        ``nvdiffrast.torch`` (CUDA tensors only, raises ValueError otherwise); barycentrics
        are recomputed in torch either way, so gradients are identical.
    chunk_size : int
        Bound on the pixels expanded at once when triangles overlap (memory bound).

    Returns
    -------
    tri_id : Tensor, int64, shape (B, H, W)
        Index into ``faces`` of the triangle containing each pixel centre; -1 for
        background. Shared edges follow a top-left tie rule, so a centre on an edge
        shared by two triangles belongs to exactly one of them. Where triangles overlap
        (invalid tiles) the largest index wins.
    bary : Tensor, dtype of ``verts_px``, shape (B, H, W, 3)
        Barycentric weights of the pixel centre w.r.t. the vertices ``faces[tri_id]``
        (they sum to 1), zeros for background. Differentiable w.r.t. ``verts_px``.
    """
    verts_px = batched_vertices(verts_px, "verts_px")
    faces = face_indices(faces, verts_px.shape[1], verts_px.device)
    height, width = image_size(height, width)
    if backend == "torch":
        tri_id = rasterize_ids(verts_px, faces, height, width, chunk_size=chunk_size)
    elif backend == "nvdiffrast":
        tri_id = _rasterize_ids_nvdiffrast(verts_px, faces, height, width)
    else:
        raise ValueError(f"backend: expected one of {BACKENDS}, got {backend!r}")
    return tri_id, barycentrics(verts_px, faces, tri_id)


def pixel_centres(height: int, width: int, dtype, device) -> Tensor:
    """Pixel centres, shape (H, W, 2), ``[..., 0] = column + 0.5``, ``[..., 1] = row + 0.5``."""
    y = torch.arange(height, dtype=dtype, device=device) + 0.5
    x = torch.arange(width, dtype=dtype, device=device) + 0.5
    gy, gx = torch.meshgrid(y, x, indexing="ij")
    return torch.stack((gx, gy), dim=-1)


def barycentrics(verts_px: Tensor, faces, tri_id: Tensor) -> Tensor:
    """Differentiable barycentric coordinates of pixel centres in given triangles.

    Per triangle, ``b_1 = g_1 . (p - v_0)``, ``b_2 = g_2 . (p - v_0)``, ``b_0 = 1 - b_1 - b_2``
    with ``g_1, g_2`` the rows of the inverse of ``[v_1 - v_0, v_2 - v_0]``; the six numbers
    ``(v_0, g_1, g_2)`` are computed per triangle with torch ops and gathered per pixel, so
    autograd reaches ``verts_px`` through them.

    Parameters
    ----------
    verts_px : Tensor, float, shape (n, 2) or (B, n, 2)
        Vertex positions in pixel space.
    faces : Tensor or array, int, shape (m, 3)
    tri_id : Tensor, int64, shape (B, H, W)
        Triangle per pixel, -1 for none. The pixel centre need not lie inside its
        triangle: outside, the weights extrapolate the triangle's affine coordinates
        (some are negative), as used for the antialiased fringe.

    Returns
    -------
    Tensor, dtype of ``verts_px``, shape (B, H, W, 3)
        Weights summing to 1 where ``tri_id >= 0``; zeros elsewhere (and for
        degenerate triangles).
    """
    verts_px = batched_vertices(verts_px, "verts_px")
    faces = face_indices(faces, verts_px.shape[1], verts_px.device)
    tri_id = tri_id_map(tri_id)
    bsz, height, width = tri_id.shape
    if verts_px.shape[0] not in (1, bsz):
        raise ValueError(
            f"verts_px: expected batch 1 or {bsz} (as tri_id), got {verts_px.shape[0]}"
        )
    tri = verts_px[:, faces]  # (B or 1, m, 3, 2)
    e1, e2 = tri[:, :, 1] - tri[:, :, 0], tri[:, :, 2] - tri[:, :, 0]
    area2 = e1[..., 0] * e2[..., 1] - e1[..., 1] * e2[..., 0]
    ok = area2 != 0
    inv = torch.where(ok, 1.0 / torch.where(ok, area2, torch.ones_like(area2)), 0.0)
    g1 = torch.stack((e2[..., 1], -e2[..., 0]), -1) * inv[..., None]
    g2 = torch.stack((-e1[..., 1], e1[..., 0]), -1) * inv[..., None]
    table = torch.cat((tri[:, :, 0], g1, g2), dim=-1)  # (B or 1, m, 6)
    m = faces.shape[0]
    mask = tri_id >= 0
    index = tri_id.clamp(min=0)
    if table.shape[0] > 1:
        index = index + (torch.arange(bsz, device=index.device) * m).view(bsz, 1, 1)
    per_pixel = table.reshape(-1, 6).index_select(0, index.reshape(-1))
    ox, oy, g1x, g1y, g2x, g2y = per_pixel.view(bsz, height, width, 6).unbind(-1)
    p = pixel_centres(height, width, verts_px.dtype, verts_px.device)
    dx, dy = p[..., 0] - ox, p[..., 1] - oy
    b1 = g1x * dx + g1y * dy
    b2 = g2x * dx + g2y * dy
    bary = torch.stack((1.0 - b1 - b2, b1, b2), dim=-1)
    valid = mask & ok.reshape(-1)[index.reshape(-1)].view(bsz, height, width)
    return torch.where(valid[..., None], bary, torch.zeros_like(bary))


def rasterize_ids(
    verts_px: Tensor, faces: Tensor, height: int, width: int, *, chunk_size: int = 1 << 20
) -> Tensor:
    """Triangle-id map by exact scanline spans (no gradients).

    Numbered steps:

    1. edge functions ``E_k(p) = cross(a, b) + p_x (a_y - b_y) + p_y (b_x - a_x)`` for the
       edges ``a -> b`` of every triangle, in float64, signed so the interior is positive.
       Written this way E is exactly antisymmetric under ``a <-> b`` (floating-point
       negation is exact), so two triangles sharing an edge compute bit-identical crossing
       points and the top-left tie rule gives each centre on the edge to exactly one;
    2. for every (triangle, pixel row) pair the span of pixel centres inside the triangle
       is solved from the three edge functions at the row's centre line: edges with
       ``a_y > b_y`` bound it on the left (inclusive, top-left), edges with ``a_y < b_y``
       on the right (exclusive), horizontal edges accept or reject the whole row;
    3. spans are written with a difference array and a cumulative sum along rows. If spans
       overlap (an invalid, folded tile) the spans are expanded to pixels in chunks of
       ``chunk_size`` and written with a max-scatter instead.

    Parameters and return value as :func:`rasterize` (``tri_id`` only); ``verts_px`` must
    be (B, n, 2) and ``faces`` an int64 tensor (m, 3).
    """
    bsz = verts_px.shape[0]
    m = faces.shape[0]
    device = verts_px.device
    empty = torch.full((bsz, height, width), -1, dtype=torch.int64, device=device)
    if m == 0:
        return empty
    with torch.no_grad():
        tri = verts_px.detach().double()[:, faces].reshape(bsz * m, 3, 2)  # step 1
        a, b = tri, tri.roll(-1, dims=1)
        c0 = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
        cx = a[..., 1] - b[..., 1]
        cy = b[..., 0] - a[..., 0]
        area2 = c0.sum(-1)
        sign = torch.sign(area2)[:, None]
        c0, cx, cy = c0 * sign, cx * sign, cy * sign

        r0 = torch.ceil(tri[..., 1].amin(1) - 0.5).clamp(0, height).long()  # step 2
        r1 = torch.floor(tri[..., 1].amax(1) - 0.5).clamp(-1, height - 1).long()
        rows = (r1 - r0 + 1).clamp(min=0) * (area2 != 0)
        pair_tri = torch.repeat_interleave(torch.arange(bsz * m, device=device), rows)
        if pair_tri.numel() == 0:
            return empty
        first = torch.cumsum(rows, 0) - rows
        row = r0[pair_tri] + torch.arange(pair_tri.numel(), device=device) - first[pair_tri]
        ex, ey = cx[pair_tri], cy[pair_tri]
        e0 = c0[pair_tri] + ey * (row[:, None] + 0.5)
        cross = -e0 / torch.where(ex == 0, torch.ones_like(ex), ex)
        inf = torch.full_like(cross, float("inf"))
        x_lo = torch.where(ex > 0, cross, -inf).amax(1)
        x_hi = torch.where(ex < 0, cross, inf).amin(1)
        flat_ok = torch.where(ex == 0, (e0 > 0) | ((e0 == 0) & (ey > 0)), True).all(1)
        c_lo = torch.ceil(x_lo - 0.5).clamp(0, width).long()
        c_hi = (torch.ceil(x_hi - 0.5) - 1).clamp(-1, width - 1).long()
        length = (c_hi - c_lo + 1).clamp(min=0) * flat_ok
        keep = length > 0
        pair_tri, row, c_lo, length = pair_tri[keep], row[keep], c_lo[keep], length[keep]
        batch = torch.div(pair_tri, m, rounding_mode="floor")
        face = pair_tri - batch * m
        line = (batch * height + row) * (width + 1)

        diff = torch.zeros(bsz * height * (width + 1), dtype=torch.int64, device=device)
        cover = torch.zeros_like(diff)  # step 3
        ones = torch.ones_like(face)
        for sgn, at in ((1, line + c_lo), (-1, line + c_lo + length)):
            diff.index_add_(0, at, sgn * (face + 1))
            cover.index_add_(0, at, sgn * ones)
        cover = cover.view(bsz, height, width + 1).cumsum(-1)[..., :width]
        if int(cover.max()) <= 1:
            return diff.view(bsz, height, width + 1).cumsum(-1)[..., :width] - 1
        return _expand_spans(empty, batch, row, c_lo, length, face, chunk_size)


def _expand_spans(tri_id, batch, row, c_lo, length, face, chunk_size) -> Tensor:
    """Write spans pixel by pixel with a max-scatter (overlapping triangles; step 3)."""
    height, width = tri_id.shape[1:]
    out = tri_id.reshape(-1).clone()
    ends = torch.cumsum(length, 0)
    chunk_of = torch.div(ends - 1, max(int(chunk_size), 1), rounding_mode="floor")
    bounds = torch.searchsorted(chunk_of, torch.unique(chunk_of), right=True).tolist()
    start = 0
    for stop in bounds:
        cnt = length[start:stop]
        span = torch.repeat_interleave(torch.arange(cnt.numel(), device=cnt.device), cnt)
        offset = torch.arange(span.numel(), device=cnt.device) - (torch.cumsum(cnt, 0) - cnt)[span]
        span = span + start
        flat = (batch[span] * height + row[span]) * width + c_lo[span] + offset
        out.scatter_reduce_(0, flat, face[span], reduce="amax")
        start = stop
    return out.view_as(tri_id)


_NVDR_CONTEXTS: dict = {}


def nvdiffrast_available() -> bool:
    """True when ``import nvdiffrast.torch`` works and CUDA is available."""
    try:
        import nvdiffrast.torch  # noqa: F401
    except ImportError:
        return False
    return torch.cuda.is_available()


def _rasterize_ids_nvdiffrast(verts_px: Tensor, faces: Tensor, height: int, width: int) -> Tensor:
    """Triangle-id map from ``nvdiffrast.torch.rasterize`` (CUDA only, no gradients).

    Pixel space maps to clip space as ``x_c = 2 x / W - 1``, ``y_c = 2 y / H - 1`` so that
    nvdiffrast's output row 0 (clip y = -1) is our row 0; z = 0, w = 1.
    """
    if not nvdiffrast_available():
        raise ValueError("backend='nvdiffrast': expected nvdiffrast.torch and CUDA, got neither")
    if verts_px.device.type != "cuda":
        raise ValueError(f"backend='nvdiffrast': expected CUDA tensors, got {verts_px.device}")
    import nvdiffrast.torch as dr

    key = verts_px.device.index
    if key not in _NVDR_CONTEXTS:
        _NVDR_CONTEXTS[key] = dr.RasterizeCudaContext(device=verts_px.device)
    p = verts_px.detach().float()
    clip = torch.stack(
        (
            2.0 * p[..., 0] / width - 1.0,
            2.0 * p[..., 1] / height - 1.0,
            torch.zeros_like(p[..., 0]),
            torch.ones_like(p[..., 0]),
        ),
        dim=-1,
    ).contiguous()
    with torch.no_grad():
        rast, _ = dr.rasterize(
            _NVDR_CONTEXTS[key], clip, faces.int().contiguous(), resolution=[height, width]
        )
    return rast[..., 3].long() - 1
