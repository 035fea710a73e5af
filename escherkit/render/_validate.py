"""Boundary checks for the render primitives: each raises ValueError naming expected vs got."""

from __future__ import annotations

import torch
from torch import Tensor


def batched_vertices(verts: Tensor, name: str = "verts") -> Tensor:
    """Return ``verts`` as a (B, n, 2) floating tensor; (n, 2) gets a batch axis of 1."""
    if not isinstance(verts, Tensor):
        raise ValueError(f"{name}: expected a torch.Tensor, got {type(verts).__name__}")
    if not verts.is_floating_point():
        raise ValueError(f"{name}: expected a floating dtype, got {verts.dtype}")
    if verts.ndim == 2:
        verts = verts.unsqueeze(0)
    if verts.ndim != 3 or verts.shape[-1] != 2:
        raise ValueError(f"{name}: expected shape (n, 2) or (B, n, 2), got {tuple(verts.shape)}")
    if not bool(torch.isfinite(verts.detach()).all()):
        bad = int((~torch.isfinite(verts.detach())).any(-1).sum())
        raise ValueError(f"{name}: expected finite positions, got {bad} non-finite vertices")
    return verts


def face_indices(faces, num_vertices: int, device: torch.device) -> Tensor:
    """Return ``faces`` as a (m, 3) int64 tensor on ``device`` with indices in [0, num_vertices)."""
    faces = torch.as_tensor(faces, device=device)
    if faces.dtype.is_floating_point or faces.dtype == torch.bool or faces.is_complex():
        raise ValueError(f"faces: expected an integer dtype, got {faces.dtype}")
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise ValueError(f"faces: expected shape (m, 3), got {tuple(faces.shape)}")
    faces = faces.long()
    if faces.numel() and (int(faces.min()) < 0 or int(faces.max()) >= num_vertices):
        raise ValueError(
            f"faces: expected indices in [0, {num_vertices}), "
            f"got range [{int(faces.min())}, {int(faces.max())}]"
        )
    return faces


#: Most pixels of one rendered image (8192 x 8192); a batch may hold 2 ** 27 in all.
MAX_IMAGE_PIXELS = 1 << 26
MAX_BATCH_PIXELS = 1 << 27


def image_size(height, width) -> tuple[int, int]:
    """Return (height, width) as positive Python ints, at most ``MAX_IMAGE_PIXELS`` in all."""
    for name, value in (("height", height), ("width", width)):
        if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
            raise ValueError(f"{name}: expected a positive int, got {value!r}")
    if height * width > MAX_IMAGE_PIXELS:
        raise ValueError(f"height x width: expected at most {MAX_IMAGE_PIXELS} pixels "
                         f"(8192 x 8192), got {height} x {width}")
    return height, width


def tri_id_map(tri_id: Tensor) -> Tensor:
    """Check a (B, H, W) int64 triangle-id map."""
    if not isinstance(tri_id, Tensor) or tri_id.dtype != torch.int64 or tri_id.ndim != 3:
        got = (tri_id.dtype, tuple(tri_id.shape)) if isinstance(tri_id, Tensor) else type(tri_id)
        raise ValueError(f"tri_id: expected an int64 tensor of shape (B, H, W), got {got}")
    return tri_id
