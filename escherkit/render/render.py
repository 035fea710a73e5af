"""One call that renders textured tiles: camera, rasterise, uv, texture, coverage, composite."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from ._validate import MAX_BATCH_PIXELS, batched_vertices, face_indices, image_size
from .camera import Camera
from .raster import BACKENDS, _rasterize_ids_nvdiffrast, pixel_centres, rasterize_ids
from .silhouette import boundary_edges, coverage
from .texturing import mip_level
from .texturing import texture as sample_texture


@dataclass
class RenderOutput:
    """Result of :func:`render_tiles`.

    Attributes
    ----------
    image : Tensor, float, shape (B, C, H, W)
        Textured tile composited over the background, in [0, 1] when texture and
        background are.
    alpha : Tensor, float, shape (B, 1, H, W)
        Antialiased coverage of each pixel by the tile (see :func:`coverage`).
    tri_id : Tensor, int64, shape (B, H, W)
        Face under each pixel centre, -1 for background (see :func:`rasterize`).
    """

    image: Tensor
    alpha: Tensor
    tri_id: Tensor


def _texture_batch(tex, dtype, device) -> Tensor:
    if not isinstance(tex, Tensor) or not tex.is_floating_point() or tex.ndim not in (3, 4):
        got = (tex.dtype, tuple(tex.shape)) if isinstance(tex, Tensor) else type(tex).__name__
        raise ValueError(
            f"texture: expected a float tensor (C, Ht, Wt) or (B, C, Ht, Wt), got {got}"
        )
    tex = tex if tex.ndim == 4 else tex[None]
    return tex.to(dtype=dtype, device=device)


def _background(background, bsz: int, channels: int, height: int, width: int, like: Tensor):
    bg = torch.as_tensor(background, dtype=like.dtype, device=like.device)
    if bg.ndim == 0:
        return bg.expand(1, channels, 1, 1)
    if bg.ndim == 1 and bg.shape[0] == channels:
        return bg.view(1, channels, 1, 1)
    if bg.ndim == 2 and bg.shape[0] in (1, bsz) and bg.shape[1] == channels:
        return bg[:, :, None, None]
    if bg.ndim == 4 and bg.shape[0] in (1, bsz) and tuple(bg.shape[1:]) == (
        channels,
        height,
        width,
    ):
        return bg
    raise ValueError(
        f"background: expected a number, ({channels},), ({bsz}, {channels}) or "
        f"({bsz}, {channels}, {height}, {width}), got shape {tuple(bg.shape)}"
    )


def face_uv_maps(verts_px: Tensor, faces: Tensor, uv: Tensor, tex_size: tuple[int, int]) -> Tensor:
    """Per-face affine maps pixel -> uv, packed as a table of shape (B, m, 9).

    uv is affine on each face, ``uv(p) = uv_0 + J (p - v_0)``, so interpolating it is the
    same as :func:`barycentrics` followed by :func:`interpolate`, with fewer per-pixel
    operations. Channels: ``v_0`` (2, pixels), ``uv_0`` (2), ``J`` row-major
    ``(du/dx, du/dy, dv/dx, dv/dy)`` (4), and the mip level of detail of the face for a
    texture of size ``tex_size = (Ht, Wt)`` (1, no gradient; see :func:`mip_level`).
    Differentiable w.r.t. ``verts_px``; degenerate faces get ``J = 0``.
    """
    p = verts_px[:, faces]  # (B, m, 3, 2)
    t = uv[faces][None]  # (1, m, 3, 2)
    e1, e2 = p[:, :, 1] - p[:, :, 0], p[:, :, 2] - p[:, :, 0]
    d1, d2 = t[:, :, 1] - t[:, :, 0], t[:, :, 2] - t[:, :, 0]
    det = e1[..., 0] * e2[..., 1] - e1[..., 1] * e2[..., 0]
    ok = det != 0
    inv = torch.where(ok, 1.0 / torch.where(ok, det, torch.ones_like(det)), 0.0)
    jac = torch.stack(
        (
            d1[..., 0] * e2[..., 1] - d2[..., 0] * e1[..., 1],
            d2[..., 0] * e1[..., 0] - d1[..., 0] * e2[..., 0],
            d1[..., 1] * e2[..., 1] - d2[..., 1] * e1[..., 1],
            d2[..., 1] * e1[..., 0] - d1[..., 1] * e2[..., 0],
        ),
        dim=-1,
    ) * inv[..., None]
    with torch.no_grad():
        lod = mip_level(jac.detach(), tex_size[0], tex_size[1], 1 << 30)
    origin_uv = t[:, :, 0].expand(p.shape[0], -1, -1)
    return torch.cat((p[:, :, 0], origin_uv, jac, lod[..., None]), dim=-1)


def render_tiles(
    V,
    faces,
    uv,
    texture: Tensor,
    cameras: Camera,
    height: int,
    width: int,
    background=0.0,
    *,
    backend: str = "torch",
    filter_mode: str = "linear-mipmap-linear",
) -> RenderOutput:
    """Render a textured 2D tile mesh through a batch of cameras.

    Numbered steps: (1) world -> pixels with each camera; (2) triangle id per pixel
    centre (:func:`rasterize`); (3) exact antialiased coverage from the boundary edges
    (:func:`coverage`); pixels whose centre is outside the tile but that a boundary edge
    crosses take that edge's face, extrapolated; (4) uv per pixel from each face's affine
    pixel -> uv map (:func:`face_uv_maps`, equal to :func:`barycentrics` then
    :func:`interpolate`) and mip-mapped texture lookup (:func:`texture`, level of detail
    from each face's exact uv Jacobian); (5) ``image = alpha * colour + (1 - alpha) * bg``.

    Parameters
    ----------
    V : Tensor, float32 or float64, shape (n, 2) or (B, n, 2)
        Vertex positions in the world frame (y up); differentiable. Computation runs in
        this dtype.
    faces : Tensor or array, int, shape (m, 3)
        Triangles, counter-clockwise in the world frame, of an overlap-free tile.
    uv : Tensor or array, float, shape (n, 2)
        Texture coordinates in [0, 1] (fixed), convention of :mod:`escherkit.render.texturing`.
    texture : Tensor, float, shape (C, Ht, Wt) shared or (B, C, Ht, Wt)
        Values in [0, 1]; C = 1 (greyscale, the paper's default) or 3. Differentiable.
        A (C, 1, 1) texture renders a flat colour (the untextured silhouette).
    cameras : Camera
        Batch 1 or B; a batch-1 camera and (n, 2) vertices give B = 1.
    height, width : int
        Output size H, W: at most 8192 x 8192 pixels an image and 2 ** 27 pixels in the
        whole batch (ValueError beyond).
    background : float or Tensor, shape (C,), (B, C), or (B, C, H, W)
        Colour or image behind the tile (default black).
    backend : {"torch", "nvdiffrast"}
        Rasteriser of the triangle-id map (see :func:`rasterize`).
    filter_mode : {"linear-mipmap-linear", "linear"}
        Texture filter (see :func:`texture`).

    Returns
    -------
    RenderOutput
        ``image`` (B, C, H, W) and ``alpha`` (B, 1, H, W) in the dtype of ``V``, and
        ``tri_id`` (B, H, W) int64.
    """
    V, faces, uv, tex, height, width, bsz = _checked_inputs(V, faces, uv, texture, cameras,
                                                            height, width, backend)
    n = V.shape[1]
    verts_px = cameras.to_pixels(V, height, width).expand(bsz, n, 2)  # step 1
    if backend == "torch":  # step 2
        tri_id = rasterize_ids(verts_px, faces, height, width)
    else:
        tri_id = _rasterize_ids_nvdiffrast(verts_px, faces, height, width)
    alpha, fringe = coverage(verts_px, faces, height, width, edges=boundary_edges(faces))
    filled = torch.where(tri_id >= 0, tri_id, fringe)  # step 3
    uv_px, lod = _pixel_uv(verts_px, faces, uv, tuple(tex.shape[-2:]), filled)  # step 4
    colour = sample_texture(tex, uv_px, lod=lod, filter_mode=filter_mode)
    bg = _background(background, bsz, tex.shape[1], height, width, colour)  # step 5
    image = alpha * colour + (1.0 - alpha) * bg
    return RenderOutput(image=image, alpha=alpha, tri_id=tri_id)


def _checked_inputs(V, faces, uv, texture, cameras, height, width, backend):
    """render_tiles' arguments as tensors of one dtype and device, with the batch size B;
    ValueError naming the argument for anything else."""
    if not isinstance(V, Tensor):
        V = torch.as_tensor(V)
    V = batched_vertices(V, "V")
    height, width = image_size(height, width)
    if not isinstance(cameras, Camera):
        raise ValueError(f"cameras: expected a Camera, got {type(cameras).__name__}")
    if backend not in BACKENDS:
        raise ValueError(f"backend: expected one of {BACKENDS}, got {backend!r}")
    n = V.shape[1]
    faces = face_indices(faces, n, V.device)
    uv = torch.as_tensor(uv, dtype=V.dtype, device=V.device)
    if tuple(uv.shape) != (n, 2):
        raise ValueError(f"uv: expected shape ({n}, 2), got {tuple(uv.shape)}")
    tex = _texture_batch(texture, V.dtype, V.device)
    bsz = max(V.shape[0], cameras.batch_size, tex.shape[0])
    for name, b in (("V", V.shape[0]), ("cameras", cameras.batch_size), ("texture", tex.shape[0])):
        if b not in (1, bsz):
            raise ValueError(f"{name}: expected batch 1 or {bsz}, got {b}")
    if bsz * height * width > MAX_BATCH_PIXELS:
        raise ValueError(f"batch x height x width: expected at most {MAX_BATCH_PIXELS} pixels "
                         f"in all, got {bsz} x {height} x {width}")
    return V, faces, uv, tex, height, width, bsz


def _pixel_uv(verts_px, faces, uv, tex_size, filled):
    """(B, H, W, 2) texture coordinates and (B, H, W) level of detail at every pixel centre,
    from the affine pixel -> uv map of the face each pixel takes (``filled``)."""
    bsz, height, width = filled.shape
    table = face_uv_maps(verts_px, faces, uv, tex_size)
    index = filled.clamp(min=0) + (torch.arange(bsz, device=filled.device)
                                   * faces.shape[0]).view(bsz, 1, 1)
    per_pixel = table.reshape(-1, 9).index_select(0, index.reshape(-1))
    ox, oy, u0, v0, j00, j01, j10, j11, lod = per_pixel.unbind(1)  # one backward, not nine
    centre = pixel_centres(height, width, verts_px.dtype, verts_px.device).expand(
        bsz, height, width, 2)
    dx = centre[..., 0].reshape(-1) - ox
    dy = centre[..., 1].reshape(-1) - oy
    u = u0 + j00 * dx + j01 * dy
    v = v0 + j10 * dx + j11 * dy
    return torch.stack((u, v), dim=-1).view(bsz, height, width, 2), lod.view(bsz, height, width)
