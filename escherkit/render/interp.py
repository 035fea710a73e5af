"""Interpolation of per-vertex attributes over rasterised pixels."""

from __future__ import annotations

import torch
from torch import Tensor

from ._validate import face_indices, tri_id_map


def interpolate(attr: Tensor, tri_id: Tensor, bary: Tensor, faces) -> Tensor:
    """Barycentric interpolation of vertex attributes at each pixel.

    Parameters
    ----------
    attr : Tensor, float, shape (n, C) or (B, n, C)
        Per-vertex attributes (e.g. uv with C = 2); (n, C) is shared by the batch.
    tri_id : Tensor, int64, shape (B, H, W)
        From :func:`rasterize`; -1 marks background.
    bary : Tensor, float, shape (B, H, W, 3)
        Weights w.r.t. the vertices ``faces[tri_id]`` (from :func:`rasterize` or
        :func:`barycentrics`).
    faces : Tensor or array, int, shape (m, 3)

    Returns
    -------
    Tensor, dtype of ``attr`` and ``bary`` promoted, shape (B, H, W, C)
        ``sum_k bary[..., k] * attr[faces[tri_id, k]]``; zeros for background.
        Differentiable w.r.t. ``attr`` and ``bary``.
    """
    if not isinstance(attr, Tensor) or not attr.is_floating_point() or attr.ndim not in (2, 3):
        got = (attr.dtype, tuple(attr.shape)) if isinstance(attr, Tensor) else type(attr)
        raise ValueError(f"attr: expected a float tensor (n, C) or (B, n, C), got {got}")
    tri_id = tri_id_map(tri_id)
    bsz, height, width = tri_id.shape
    if not isinstance(bary, Tensor) or tuple(bary.shape) != (bsz, height, width, 3):
        got = tuple(bary.shape) if isinstance(bary, Tensor) else type(bary)
        raise ValueError(f"bary: expected shape {(bsz, height, width, 3)}, got {got}")
    table = attr if attr.ndim == 3 else attr[None]
    if table.shape[0] not in (1, bsz):
        raise ValueError(f"attr: expected batch 1 or {bsz} (as tri_id), got {table.shape[0]}")
    n, channels = table.shape[1:]
    faces = face_indices(faces, n, attr.device)
    corner = faces[tri_id.clamp(min=0)]  # (B, H, W, 3)
    if table.shape[0] > 1:
        corner = corner + (torch.arange(bsz, device=corner.device) * n).view(bsz, 1, 1, 1)
    values = table.reshape(-1, channels)[corner.reshape(-1)].view(bsz, height, width, 3, channels)
    out = (bary[..., None] * values).sum(dim=-2)
    return torch.where((tri_id >= 0)[..., None], out, torch.zeros_like(out))
