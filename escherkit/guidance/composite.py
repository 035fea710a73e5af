"""Offline guidance that sees only the picture, as SDS does: the target over a plain background.

:class:`~escherkit.guidance.ImageTargetGuidance` reads the tile's coverage ``alpha``
directly, so it cannot be fooled by the background colour, and the paper's strategies
against trivial square tiles (Sec. 3.4: random backgrounds, texture drop, a higher
learning rate for the geometry) change little under it. Score Distillation sees only
the rendered picture. :class:`CompositeTargetGuidance` does the same offline: the render
must look like the target picture composited on a plain background of *any* grey level

    L = mean_s || G_s * (x - (m t + c (1 - m))) ||^2,      c = mean of x where m = 0,

with ``x`` the render, ``t``, ``m`` the target picture and mask, ``G_s`` Gaussian blurs
of several widths (plus the sharp term) and ``c`` solved in closed form per image and
channel (no gradient through it). With a fixed background colour the texture can paint
the part of the tile outside the target in that colour and the shape need not move
(the failure of the paper's Fig. "Ablation"); with random backgrounds only the
geometry can make the area outside the target show the background.
"""

from __future__ import annotations

import torch

from .base import GuidanceOutput, check_images
from .image_target import ImageTargetGuidance

__all__ = ["CompositeTargetGuidance", "composite_on_plain", "plain_background"]


def plain_background(images: torch.Tensor, target: torch.Tensor,
                     mask: torch.Tensor) -> torch.Tensor:
    """(B, C) least-squares plain colour ``c`` of ``images`` (B, C, H, W) around the target
    (1|B, C, H, W) with mask (1|B, 1, H, W): the minimiser of
    ``|| x - m t - (1 - m) c ||^2``, i.e. ``sum (1-m)(x - m t) / sum (1-m)^2``; detached."""
    out = (1.0 - mask).expand(images.shape[0], 1, *images.shape[-2:])
    w = out.square().sum(dim=(2, 3)).clamp_min(1e-8)
    return ((images.detach() - mask * target) * out).sum(dim=(2, 3)) / w


def composite_on_plain(images: torch.Tensor, target: torch.Tensor,
                       mask: torch.Tensor) -> torch.Tensor:
    """The target over the plain background that fits ``images`` best.

    Parameters
    ----------
    images : torch.Tensor
        (B, C, H, W) renders.
    target : torch.Tensor
        (1 or B, C, H, W) target picture.
    mask : torch.Tensor
        (1 or B, 1, H, W) target mask in [0, 1].

    Returns
    -------
    torch.Tensor
        (B, C, H, W) ``m t + c (1 - m)``, ``c`` (B, C) the mean of ``images`` weighted by
        ``1 - m`` (:func:`plain_background`).
    """
    c = plain_background(images, target, mask)[:, :, None, None]
    return mask * target + (1.0 - mask) * c


class CompositeTargetGuidance(ImageTargetGuidance):
    """Make the render look like the target picture on a plain background.

    Parameters are those of :class:`ImageTargetGuidance` (``target``, ``mask``,
    ``blur_sigmas``; the two weights are unused). ``alpha`` is optional and used only
    for the ``iou`` diagnostic, never in the loss.

    Diagnostics: ``loss``, ``background`` (mean fitted plain colour) and, when ``alpha``
    is given, ``iou`` of ``alpha > 0.5`` against ``mask > 0.5``.
    """

    def __call__(self, images: torch.Tensor, alpha: torch.Tensor | None = None) -> GuidanceOutput:
        check_images(images, alpha)
        target, mask = self.resized(
            tuple(images.shape[-2:]), images.shape[1], images.device, images.dtype
        )
        # 1. The target composited on the best plain background for these renders.
        goal = composite_on_plain(images, target, mask)
        # 2. Multi-scale squared error: the sharp term and Gaussian blurs of several widths.
        terms = [(images - goal).square().mean()]
        for sigma in self.blur_sigmas:
            terms.append((self._blur(images, sigma) - self._blur(goal, sigma)).square().mean())
        loss = torch.stack(terms).mean()
        diag = {"loss": float(loss.detach()),
                "background": float(plain_background(images, target, mask).mean())}
        if alpha is not None:
            with torch.no_grad():
                a, m = alpha > 0.5, (mask > 0.5).expand_as(alpha)
                inter = (a & m).sum(dim=(1, 2, 3)).float()
                union = (a | m).sum(dim=(1, 2, 3)).float()
                diag["iou"] = float((inter / union.clamp_min(1)).mean())
        return GuidanceOutput(loss=loss, diagnostics=diag)
