"""2D similarity cameras: world (y up) -> normalised device coordinates -> pixels (row 0 on top).

A camera holds, per batch item, a rotation angle ``phi`` (the paper's global rotation
``V R_phi^T``, Sec. 3.3), a scale and a translation:

    ndc = scale * V @ R(phi).T + translation,       R(phi) = [[cos, -sin], [sin, cos]]

Normalised device coordinates (NDC) are y up, centred on the image, and one NDC unit is
half the image's shorter side, so the map to pixels stays a similarity for any aspect:

    x_px = W / 2 + ndc_x * min(H, W) / 2,           y_px = H / 2 - ndc_y * min(H, W) / 2

(pixel centres at ``i + 0.5``; see :mod:`escherkit.render.raster`). A camera is
resolution independent: the same camera frames the tile the same way at 64 or 512 pixels.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor


def rotation_matrix(phi: Tensor) -> Tensor:
    """Rotation matrices, shape (B, 2, 2), for angles ``phi`` (B,) in radians (CCW)."""
    c, s = torch.cos(phi), torch.sin(phi)
    return torch.stack((torch.stack((c, -s), -1), torch.stack((s, c), -1)), -2)


@dataclass
class Camera:
    """A batch of 2D similarity cameras.

    Attributes
    ----------
    phi : Tensor, float, shape (B,)
        Rotation angle in radians, counter-clockwise in the world frame. May require
        grad (the paper optimises it).
    scale : Tensor, float, shape (B,)
        NDC units per world unit (> 0).
    translation : Tensor, float, shape (B, 2)
        NDC position of the world origin after rotation and scaling.
    """

    phi: Tensor
    scale: Tensor
    translation: Tensor

    def __post_init__(self):
        shapes = (tuple(self.phi.shape), tuple(self.scale.shape), tuple(self.translation.shape))
        b = shapes[0][0] if len(shapes[0]) == 1 else -1
        if b < 1 or shapes[1] != (b,) or shapes[2] != (b, 2):
            raise ValueError(
                f"Camera: expected phi (B,), scale (B,), translation (B, 2), got {shapes}"
            )

    @property
    def batch_size(self) -> int:
        """Number of cameras B."""
        return self.phi.shape[0]

    def rotation(self) -> Tensor:
        """Rotation matrices R(phi), shape (B, 2, 2)."""
        return rotation_matrix(self.phi)

    def to_ndc(self, V: Tensor) -> Tensor:
        """World positions to NDC.

        Parameters
        ----------
        V : Tensor, float, shape (n, 2) or (B, n, 2) (or (1, n, 2), broadcast to B)

        Returns
        -------
        Tensor, shape (B, n, 2), dtype of ``V``
        """
        R = self.rotation().to(V.dtype)
        rotated = torch.matmul(V, R.transpose(-1, -2))
        return self.scale.to(V.dtype)[:, None, None] * rotated + self.translation.to(V.dtype)[
            :, None, :
        ]

    def to_pixels(self, V: Tensor, height: int, width: int) -> Tensor:
        """World positions to pixel space of an H x W image, shape (B, n, 2)."""
        ndc = self.to_ndc(V)
        half = 0.5 * min(height, width)
        x = 0.5 * width + half * ndc[..., 0]
        y = 0.5 * height - half * ndc[..., 1]
        return torch.stack((x, y), dim=-1)

    def pixels_per_unit(self, height: int, width: int) -> Tensor:
        """Pixels per world unit, shape (B,); a pixel's world area is its inverse squared."""
        return self.scale * (0.5 * min(height, width))


def _angles(phi, batch: int, dtype, device) -> Tensor:
    if phi is None:
        return torch.zeros(batch, dtype=dtype, device=device)
    phi = torch.as_tensor(phi, dtype=dtype, device=device)
    if phi.ndim == 0:
        phi = phi.expand(batch)
    if phi.ndim != 1 or phi.shape[0] not in (1, batch):
        raise ValueError(f"phi: expected a scalar or shape ({batch},), got {tuple(phi.shape)}")
    return phi.expand(batch)


def frame_tile(V, height: int, width: int, margin: float = 0.05, phi=None) -> Camera:
    """Camera that fits the tile's (rotated) bounding box in the image, centred.

    Parameters
    ----------
    V : Tensor or array, float, shape (n, 2) or (B, n, 2)
        Tile vertices in the world frame. Only their values are used (no gradient flows
        into the framing: a loss cannot shrink or move the tile by moving the camera).
    height, width : int
        Image size; only the aspect ratio matters (cameras work in NDC).
    margin : float
        Empty border on each side as a fraction of the image size, in [0, 0.5).
    phi : float or Tensor (B,), optional
        Rotation to apply; defaults to 0. A tensor that requires grad is stored as is,
        so gradients reach it through the rotation (the framing uses its value only).

    Returns
    -------
    Camera
        Batch B (1 for (n, 2) input unless ``phi`` has more entries). The bounding box
        of ``V @ R(phi).T`` maps to the image box shrunk by ``margin``.
    """
    V = torch.as_tensor(V)
    if not V.is_floating_point() or V.ndim not in (2, 3) or V.shape[-1] != 2:
        raise ValueError(
            f"V: expected a float tensor (n, 2) or (B, n, 2), got {V.dtype} {tuple(V.shape)}"
        )
    if not 0.0 <= margin < 0.5:
        raise ValueError(f"margin: expected a fraction in [0, 0.5), got {margin}")
    V = V.detach()
    Vb = V if V.ndim == 3 else V[None]
    batch = Vb.shape[0]
    if phi is not None and torch.as_tensor(phi).ndim == 1:
        batch = max(batch, torch.as_tensor(phi).shape[0])
    phi = _angles(phi, batch, V.dtype, V.device)
    rotated = torch.matmul(Vb, rotation_matrix(phi.detach()).transpose(-1, -2))
    lo, hi = rotated.amin(dim=1), rotated.amax(dim=1)
    size = (hi - lo).clamp(min=torch.finfo(V.dtype).tiny)
    short = min(height, width)
    extent = torch.tensor([width / short, height / short], dtype=V.dtype, device=V.device)
    scale = (2.0 * extent * (1.0 - 2.0 * margin) / size).amin(dim=1)
    translation = -scale[:, None] * 0.5 * (lo + hi)
    return Camera(phi=phi, scale=scale, translation=translation)


def random_similarity(
    camera: Camera,
    generator: torch.Generator,
    *,
    max_rotation: float = math.pi,
    scale_range: tuple[float, float] = (0.8, 1.2),
    max_translation: float = 0.1,
) -> Camera:
    """Random similarity augmentation about the image centre, applied after ``camera``.

    ``ndc' = k R(a) ndc + d`` with ``a ~ U(-max_rotation, max_rotation)``,
    ``log k ~ U(log scale_range)``, ``d ~ U(-max_translation, max_translation)^2`` (NDC
    units, i.e. fractions of half the shorter image side), drawn per batch item on the CPU
    from ``generator`` (reproducible across devices).

    Returns
    -------
    Camera
        Same batch size; ``phi' = phi + a`` keeps ``phi``'s gradient.
    """
    if not isinstance(generator, torch.Generator):
        raise ValueError(f"generator: expected a torch.Generator, got {type(generator).__name__}")
    lo, hi = scale_range
    if not 0.0 < lo <= hi:
        raise ValueError(f"scale_range: expected 0 < low <= high, got {scale_range}")
    b, dtype, device = camera.batch_size, camera.scale.dtype, camera.scale.device
    u = torch.rand(b, 4, generator=generator, dtype=torch.float64)
    angle = (2.0 * u[:, 0] - 1.0) * max_rotation
    k = torch.exp(math.log(lo) + u[:, 1] * (math.log(hi) - math.log(lo)))
    shift = (2.0 * u[:, 2:] - 1.0) * max_translation
    angle, k, shift = (x.to(dtype=dtype, device=device) for x in (angle, k, shift))
    moved = torch.matmul(rotation_matrix(angle), camera.translation[:, :, None])[..., 0]
    return Camera(
        phi=camera.phi + angle.to(camera.phi.dtype),
        scale=camera.scale * k,
        translation=k[:, None] * moved + shift,
    )
