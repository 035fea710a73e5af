"""Analytic, antialiased silhouette coverage of a triangle mesh (the ``antialias`` step).

Instead of post-filtering colours as nvdiffrast's ``antialias`` does, the alpha of each
pixel is the exact area of the pixel square covered by the mesh (a box filter), computed
from the mesh's boundary edges only. Summed over the image it equals the mesh's area in
pixels, and its gradient w.r.t. a boundary vertex is the exact derivative of that
box-filtered area; interior vertices do not enter at all.
"""

from __future__ import annotations

import torch
from torch import Tensor

from ._validate import batched_vertices, face_indices, image_size


def boundary_edges(faces) -> tuple[Tensor, Tensor]:
    """Directed boundary edges of a triangle mesh.

    Parameters
    ----------
    faces : Tensor or array, int, shape (m, 3)

    Returns
    -------
    edges : Tensor, int64, shape (k, 2)
        Edges ``(a, b)`` taken from the faces ``(v0, v1, v2) -> v0 v1, v1 v2, v2 v0`` whose
        reverse ``(b, a)`` belongs to no face. They keep the faces' orientation: for CCW
        faces the interior lies on the left of each edge.
    face : Tensor, int64, shape (k,)
        The face each edge belongs to.
    """
    faces = torch.as_tensor(faces)
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise ValueError(f"faces: expected shape (m, 3), got {tuple(faces.shape)}")
    faces = faces.long()
    directed = torch.stack((faces, faces.roll(-1, dims=1)), dim=-1).reshape(-1, 2)
    n = int(faces.max()) + 1 if faces.numel() else 1
    key = directed[:, 0] * n + directed[:, 1]
    rev = directed[:, 1] * n + directed[:, 0]
    boundary = ~torch.isin(key, rev)
    face = torch.arange(faces.shape[0], device=faces.device).repeat_interleave(3)
    return directed[boundary], face[boundary]


def coverage(
    verts_px: Tensor, faces, height: int, width: int, *, edges=None
) -> tuple[Tensor, Tensor]:
    """Exact box-filtered coverage (alpha) of each pixel by the mesh.

    Numbered steps (the scanline "signed area accumulation" of font rasterisers, written
    with differentiable torch ops):

    1. every boundary edge is cut at the pixel-grid lines ``x = 0..W`` and ``y = 0..H``
       into pieces that each lie in one pixel column and row (the cut points are
       functions of the vertices, so they carry gradients);
    2. a piece with height ``dy`` (signed) and mean x ``x_m`` in cell ``(r, c)`` adds
       ``dy (c + 1 - x_m)`` (the area between it and the cell's right side) to cell
       ``(r, c)`` and ``dy`` to every cell right of it; the latter is written as
       ``dy (x_m - c)`` into cell ``c + 1`` followed by a cumulative sum along the row.
       Pieces left of the image are clamped onto ``x = 0`` (exact); pieces right of it
       or outside the rows contribute nothing;
    3. the sign is fixed per batch item by the orientation of the faces in pixel space,
       and the result is clamped to [0, 1].

    Parameters
    ----------
    verts_px : Tensor, float32 or float64, shape (n, 2) or (B, n, 2)
        Vertex positions in pixel space (see :mod:`escherkit.render.raster`).
    faces : Tensor or array, int, shape (m, 3)
        Consistently oriented triangles (either orientation) of an overlap-free mesh.
    height, width : int
        Image size H, W.
    edges : tuple (edges (k, 2), face (k,)), optional
        The output of :func:`boundary_edges` for ``faces``; computed when left out.

    Returns
    -------
    alpha : Tensor, dtype of ``verts_px``, shape (B, 1, H, W)
        Fraction of each pixel square covered by the mesh, in [0, 1]. Differentiable
        w.r.t. the boundary vertices; interior vertices get exactly zero gradient.
    fringe_id : Tensor, int64, shape (B, H, W)
        For pixels crossed by a boundary edge, the face owning that edge (the largest
        index when several cross); -1 elsewhere. Lets a renderer colour pixels whose
        centre is outside the mesh but whose alpha is positive.
    """
    verts_px = batched_vertices(verts_px, "verts_px")
    faces = face_indices(faces, verts_px.shape[1], verts_px.device)
    height, width = image_size(height, width)
    bsz, dtype, device = verts_px.shape[0], verts_px.dtype, verts_px.device
    edge, edge_face = boundary_edges(faces) if edges is None else edges
    edge, edge_face = edge.to(device), edge_face.to(device)
    k = edge.shape[0]
    alpha = torch.zeros(bsz, 1, height, width, dtype=dtype, device=device)
    fringe = torch.full((bsz * height * width,), -1, dtype=torch.int64, device=device)
    if k == 0:
        return alpha, fringe.view(bsz, height, width)

    p0 = verts_px[:, edge[:, 0]].reshape(bsz * k, 2)  # step 1
    p1 = verts_px[:, edge[:, 1]].reshape(bsz * k, 2)
    pa, pb, piece_edge = _edge_pieces(p0, p1, height, width)
    with torch.no_grad():  # step 2
        mid = 0.5 * (pa + pb).detach()
        row = torch.floor(mid[:, 1]).long()
        col = torch.floor(mid[:, 0]).long()
        keep = (row >= 0) & (row < height)
    pa, pb, piece_edge, row, col = pa[keep], pb[keep], piece_edge[keep], row[keep], col[keep]
    batch = torch.div(piece_edge, k, rounding_mode="floor")
    signed = _accumulate_rows(pa, pb, batch, row, col, bsz, height, width)

    with torch.no_grad():  # step 3
        tri = verts_px.detach()[:, faces]
        e1, e2 = tri[:, :, 1] - tri[:, :, 0], tri[:, :, 2] - tri[:, :, 0]
        area = (e1[..., 0] * e2[..., 1] - e1[..., 1] * e2[..., 0]).sum(1)
        orient = torch.where(area < 0, 1.0, -1.0).to(dtype).view(bsz, 1, 1)
        inside = (col >= 0) & (col < width)
        at = ((batch * height + row) * width + col)[inside]
        fringe.scatter_reduce_(0, at, edge_face[piece_edge[inside] % k], reduce="amax")
    alpha = (signed * orient).clamp(0.0, 1.0).unsqueeze(1)
    return alpha, fringe.view(bsz, height, width)


def _edge_pieces(p0: Tensor, p1: Tensor, height: int, width: int):
    """Step 1 of :func:`coverage`: the edges p0 -> p1 (E, 2) cut at every pixel-grid line
    into pieces (pa, pb) (P, 2) that each lie in one pixel column and row, with the edge
    each piece came from (P,). The cut points carry gradients to p0 and p1."""
    dtype, device, count_e = p0.dtype, p0.device, p0.shape[0]
    delta = p1 - p0
    cuts_e = [torch.arange(count_e, device=device)] * 2  # the end points t = 0 and t = 1
    cuts_t = [torch.zeros(count_e, dtype=dtype, device=device),
              torch.ones(count_e, dtype=dtype, device=device)]
    for axis, size in ((0, width), (1, height)):
        with torch.no_grad():
            lo = torch.minimum(p0[:, axis], p1[:, axis]).detach()
            hi = torch.maximum(p0[:, axis], p1[:, axis]).detach()
            first = (torch.floor(lo) + 1).clamp(0, size + 1).long()
            last = (torch.ceil(hi) - 1).clamp(-1, size).long()
            count = (last - first + 1).clamp(min=0)
            owner = torch.repeat_interleave(torch.arange(count_e, device=device), count)
            start = torch.cumsum(count, 0) - count
            line = first[owner] + torch.arange(owner.numel(), device=device) - start[owner]
        cuts_e.append(owner)
        cuts_t.append((line.to(dtype) - p0[owner, axis]) / delta[owner, axis])
    owner = torch.cat(cuts_e)
    t = torch.cat(cuts_t).clamp(0.0, 1.0)
    order = torch.argsort(owner.to(torch.float64) * 2.0 + t.detach().to(torch.float64))
    owner, t = owner[order], t[order]
    points = p0[owner] + t[:, None] * delta[owner]
    same = owner[1:] == owner[:-1]
    return points[:-1][same], points[1:][same], owner[:-1][same]


def _accumulate_rows(pa, pb, batch, row, col, bsz: int, height: int, width: int) -> Tensor:
    """Step 2 of :func:`coverage`: the signed area (B, H, W) that the pieces (pa, pb) in
    cells (row, col) of image ``batch`` enclose with the right side of the image."""
    dtype = pa.dtype
    cell = col.clamp(0, width - 1)
    xa = pa[:, 0].clamp(0.0, float(width))
    xb = pb[:, 0].clamp(0.0, float(width))
    dy = pb[:, 1] - pa[:, 1]
    local = 0.5 * (xa + xb) - cell.to(dtype)
    base = (batch * height + row) * (width + 1) + cell
    acc = torch.zeros(bsz * height * (width + 1), dtype=dtype, device=pa.device)
    acc = acc.index_add(0, base, dy * (1.0 - local)).index_add(0, base + 1, dy * local)
    return acc.view(bsz, height, width + 1).cumsum(-1)[..., :width]
