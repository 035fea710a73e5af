"""Texture sampling with trilinear mip-mapping (bilinear within, linear across levels).

Texture convention: ``tex[..., 0, 0]`` is the top-left texel as an image is displayed;
``uv = (0, 0)`` is the texture's bottom-left corner and ``uv = (1, 1)`` its top-right
corner (u to the right, v up, uv in [0, 1] spans the full texture edge to edge). A tile
whose uv is its rest position normalised to its bounding box (``uv = (0, 0)`` at the
bottom-left of the box in world coordinates, y up) therefore shows the texture upright
when rendered without rotation. Outside [0, 1] the border texels repeat (clamp).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor

FILTER_MODES = ("linear", "linear-mipmap-linear")


def mip_pyramid(tex: Tensor, max_mip_level: int | None = None) -> list[Tensor]:
    """Box-filtered pyramid: level 0 is ``tex``, level k+1 averages 2x2 texels of level k.

    Parameters
    ----------
    tex : Tensor, float, shape (B, C, Ht, Wt)
    max_mip_level : int, optional
        Deepest level; by default down to a 1-texel-wide level (odd sizes round down).

    Returns
    -------
    list of Tensor, level k of shape (B, C, Ht >> k, Wt >> k); differentiable.
    """
    levels = [tex]
    limit = math.inf if max_mip_level is None else max_mip_level
    while len(levels) - 1 < limit and min(levels[-1].shape[-2:]) >= 2:
        levels.append(F.avg_pool2d(levels[-1], 2))
    return levels


def _finite_difference_da(uv: Tensor) -> Tensor:
    """Estimate uv_da (B, H, W, 4) from neighbouring pixels, the smaller of both sides."""

    def one_axis(dim: int) -> tuple[Tensor, Tensor]:
        d = uv.diff(dim=dim)
        pad_lo = [0, 0] * (3 - dim) + [1, 0]
        pad_hi = [0, 0] * (3 - dim) + [0, 1]
        fwd = F.pad(d, pad_hi, mode="constant", value=math.inf)
        bwd = F.pad(d, pad_lo, mode="constant", value=math.inf)
        pick = fwd.norm(dim=-1, keepdim=True) <= bwd.norm(dim=-1, keepdim=True)
        best = torch.where(pick, fwd, bwd)
        best = torch.where(torch.isfinite(best), best, torch.zeros_like(best))
        return best[..., 0], best[..., 1]

    du_dx, dv_dx = one_axis(2)
    du_dy, dv_dy = one_axis(1)
    return torch.stack((du_dx, du_dy, dv_dx, dv_dy), dim=-1)


def mip_level(uv_da: Tensor, tex_height: int, tex_width: int, num_levels: int) -> Tensor:
    """Continuous mip level per pixel, shape (B, H, W), in [0, num_levels - 1].

    ``log2`` of the longer of the two pixel-axis footprints in texels:
    ``max(|(du/dx Wt, dv/dx Ht)|, |(du/dy Wt, dv/dy Ht)|)``.
    """
    du_dx, du_dy, dv_dx, dv_dy = uv_da.unbind(-1)
    fx = torch.hypot(du_dx * tex_width, dv_dx * tex_height)
    fy = torch.hypot(du_dy * tex_width, dv_dy * tex_height)
    rho = torch.maximum(fx, fy).clamp(min=1e-12)
    return torch.log2(rho).clamp(0.0, float(num_levels - 1))


def texture(
    tex: Tensor,
    uv: Tensor,
    uv_da: Tensor | None = None,
    *,
    lod: Tensor | None = None,
    filter_mode: str = "linear-mipmap-linear",
    max_mip_level: int | None = None,
) -> Tensor:
    """Sample a texture at per-pixel uv, mip-mapped where minified.

    Parameters
    ----------
    tex : Tensor, float, shape (B, C, Ht, Wt) or (1, C, Ht, Wt)
        Texture; batch 1 is shared by every uv map. Convention in the module docstring.
    uv : Tensor, float, shape (B, H, W, 2)
        Texture coordinates per pixel, ``[..., 0] = u``, ``[..., 1] = v``.
    uv_da : Tensor, float, shape (B, H, W, 4), optional
        Screen-space derivatives ``(du/dx, du/dy, dv/dx, dv/dy)`` per pixel (x = column,
        y = row). Used only to pick the mip level, without gradient. When left out they
        are estimated by finite differences with the neighbouring pixel on the side where
        uv changes least (robust at silhouettes).
    lod : Tensor, float, shape (B, H, W), optional
        Mip level of detail per pixel (0 = full resolution), used instead of ``uv_da``
        when given (a renderer that knows each face's uv Jacobian computes it per face).
    filter_mode : {"linear-mipmap-linear", "linear"}
        Trilinear (default; a 1024 texture on a 256 render does not alias) or plain
        bilinear from level 0.
    max_mip_level : int, optional
        Deepest pyramid level used; by default the full pyramid.

    Returns
    -------
    Tensor, dtype of ``tex``, shape (B, C, H, W)
        Sampled colours, channel-first like ``tex`` and like images elsewhere in
        escherkit. Differentiable w.r.t. ``tex`` and ``uv``.
    """
    if not isinstance(tex, Tensor) or tex.ndim != 4 or not tex.is_floating_point():
        got = (tex.dtype, tuple(tex.shape)) if isinstance(tex, Tensor) else type(tex)
        raise ValueError(f"tex: expected a float tensor of shape (B, C, Ht, Wt), got {got}")
    if not isinstance(uv, Tensor) or uv.ndim != 4 or uv.shape[-1] != 2:
        got = tuple(uv.shape) if isinstance(uv, Tensor) else type(uv)
        raise ValueError(f"uv: expected shape (B, H, W, 2), got {got}")
    bsz = uv.shape[0]
    if tex.shape[0] not in (1, bsz):
        raise ValueError(f"tex: expected batch 1 or {bsz} (as uv), got {tex.shape[0]}")
    if filter_mode not in FILTER_MODES:
        raise ValueError(f"filter_mode: expected one of {FILTER_MODES}, got {filter_mode!r}")
    if uv_da is not None and tuple(uv_da.shape) != (*uv.shape[:3], 4):
        raise ValueError(f"uv_da: expected shape {(*uv.shape[:3], 4)}, got {tuple(uv_da.shape)}")
    grid = torch.stack((2.0 * uv[..., 0] - 1.0, 1.0 - 2.0 * uv[..., 1]), dim=-1).to(tex.dtype)

    def sample(level: Tensor) -> Tensor:
        level = level.expand(bsz, *level.shape[1:])
        return F.grid_sample(
            level, grid, mode="bilinear", padding_mode="border", align_corners=False
        )

    if filter_mode == "linear":
        return sample(tex)
    levels = mip_pyramid(tex, max_mip_level)
    with torch.no_grad():
        if lod is not None:
            if tuple(lod.shape) != tuple(uv.shape[:3]):
                got = tuple(lod.shape)
                raise ValueError(f"lod: expected shape {tuple(uv.shape[:3])}, got {got}")
            lam = lod.detach().to(tex.dtype).clamp(0.0, float(len(levels) - 1))
        else:
            da = _finite_difference_da(uv.detach()) if uv_da is None else uv_da.detach()
            lam = mip_level(da, tex.shape[-2], tex.shape[-1], len(levels)).to(tex.dtype)
        used = sorted({int(x) for x in torch.unique(torch.floor(lam))})
        used = sorted(set(used) | {min(k + 1, len(levels) - 1) for k in used})
    out = None
    for k in used:
        weight = (1.0 - (lam - k).abs()).clamp(min=0.0)
        if not bool((weight > 0).any()):
            continue
        term = weight[:, None] * sample(levels[k])
        out = term if out is None else out + term
    return out
