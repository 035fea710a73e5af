"""Offline guidance towards a target picture: silhouette plus interior texture.

This is the "Escherization" setting of Kaplan and Salesin (2000): instead of a
text prompt, the tile should take the shape of a given figure. It needs no
model weights, so it runs anywhere and gives notebooks and tests a guidance
whose optimum is known.

The loss has two terms, both invariant to the background colour of the render:

- silhouette, on the coverage ``alpha`` only: a soft Dice loss
  ``1 - 2 sum(a m) / (sum a^2 + sum m^2)`` plus the mean squared error between
  ``alpha`` and the mask ``m``, at full resolution and after Gaussian blurs of
  several widths. The blurred terms make a pixel feel a boundary that is far
  away, so the gradient reaches it.
- texture, on the colours: a mean squared error between the render and the
  target picture, weighted by ``clamp(2 alpha m - 1, 0, 1)`` (no grad through the
  weight), i.e. only where both the tile and the target cover the pixel; the
  background seen through ``alpha = 0`` never enters.
"""

from __future__ import annotations

import math
import os

import numpy as np
import torch

from ..data import target_names
from ..data.picture import (  # noqa: F401  (read here as before)
    BACKGROUND_TOLERANCE,
    MAX_PICTURE_SIDE,
    MAX_TARGET_PIXELS,
    MAX_TARGET_RATIO,
    MAX_TARGET_SIDE,
    MIN_TARGET_SIDE,
    PICTURE_FORMATS,
    Picture,
    load_picture,
)
from .base import Guidance, GuidanceOutput, check_images

__all__ = ["ImageTargetGuidance", "Picture", "load_picture", "load_target", "mask_from_image",
           "target_names"]

def mask_from_image(image: torch.Tensor, white: float = 0.9) -> torch.Tensor:
    """Mask of a picture drawn on white paper: pixels darker than ``white``.

    Parameters
    ----------
    image : torch.Tensor
        (C, H, W) float in [0, 1], C in {1, 3}.
    white : float, default 0.9
        Luminance at or above which a pixel counts as background.

    Returns
    -------
    torch.Tensor
        (1, H, W) float32 with values in {0, 1}.
    """
    from kornia.color import rgb_to_grayscale  # (kornia costs 0.4 s to import: when used)

    grey = rgb_to_grayscale(image) if image.shape[0] == 3 else image
    return (grey < white).to(torch.float32)


def _as_chw(x, what: str) -> torch.Tensor:
    """(H, W) or (C, H, W) array-like -> (C, H, W) float32 tensor in [0, 1]."""
    t = x if isinstance(x, torch.Tensor) else torch.from_numpy(np.array(x))
    if t.dtype == torch.uint8:
        t = t.to(torch.float32) / 255.0
    t = t.detach().to(torch.float32).cpu()
    if t.ndim == 2:
        t = t[None]
    if t.ndim != 3 or t.shape[0] not in (1, 3, 4):
        raise ValueError(
            f"expected {what} of shape (H, W) or (C, H, W) with C in (1, 3, 4), "
            f"got {tuple(t.shape)}"
        )
    return t


def _reduce(x: torch.Tensor, side: int) -> torch.Tensor:
    """(C, H, W) box-reduced by an integer factor to at most ``side`` pixels a side."""
    f = math.ceil(max(x.shape[-2:]) / side)
    if f <= 1:
        return x
    return torch.nn.functional.avg_pool2d(x[None], f, ceil_mode=True)[0]


def load_target(name_or_path: str | os.PathLike) -> tuple[torch.Tensor, torch.Tensor]:
    """Load a target picture and its mask for the image guidance.

    Parameters
    ----------
    name_or_path : str or os.PathLike
        One of :func:`target_names` or the path of a picture file (PNG, JPEG, WebP).

    Returns
    -------
    image : torch.Tensor
        (C, H, W) float32 in [0, 1]; C = 3 for colour pictures, 1 for grey ones.
    mask : torch.Tensor
        (1, H, W) float32 in [0, 1]: the figure's coverage (:func:`load_picture`).

    Raises
    ------
    ValueError
        As :func:`load_picture`.  Pictures with a side above ``MAX_TARGET_SIDE`` (1024)
        are reduced by an integer box filter to at most that side.
    """
    pic = load_picture(name_or_path)
    image = torch.from_numpy(pic.image())
    mask = torch.from_numpy(pic.coverage)[None]
    return _reduce(image, MAX_TARGET_SIDE), _reduce(mask, MAX_TARGET_SIDE)


class ImageTargetGuidance(Guidance):
    """Pull the tile's silhouette towards a mask and its texture towards a picture.

    Parameters
    ----------
    target : str, os.PathLike, numpy.ndarray or torch.Tensor
        A name of :func:`target_names`, a PNG path, or a picture of shape (H, W)
        or (C, H, W), C in {1, 3, 4}, float in [0, 1] or uint8. With C = 4 (or an
        RGBA file) the last channel is the mask.
    mask : array-like, optional
        (H, W) or (1, H, W) mask in [0, 1], same size as ``target``; overrides the
        alpha channel. If neither is given the mask is where the picture is
        darker than near-white (:func:`mask_from_image`).
    silhouette_weight : float, default 1.0
        Weight of the silhouette term (Dice + multi-scale MSE on ``alpha``).
    texture_weight : float, default 1.0
        Weight of the texture term (masked MSE on the colours).
    blur_sigmas : sequence of float, default (0.01, 0.03, 0.1)
        Widths of the extra Gaussian blurs of the silhouette MSE, as fractions of
        the render's shorter side; ``()`` keeps only the sharp term.

    Notes
    -----
    Limits: a target has at least 8 pixels a side; one with a side above 1024 is reduced
    by an integer box filter (cheap) to at most 1024.

    Call contract: ``images`` (B, C, H, W) float in [0, 1], C in {1, 3}, and
    ``alpha`` (B, 1, H, W) are both required. The target is resized to (H, W)
    with antialiasing and, for greyscale renders, turned to grey. Diagnostics:
    ``iou`` (hard IoU of ``alpha > 0.5`` against ``mask > 0.5``, batch mean),
    ``dice``, ``silhouette``, ``texture`` and ``loss``.
    """

    def __init__(
        self,
        target,
        mask=None,
        silhouette_weight: float = 1.0,
        texture_weight: float = 1.0,
        blur_sigmas: tuple[float, ...] = (0.01, 0.03, 0.1),
    ):
        if isinstance(target, (str, os.PathLike)):
            image, own_mask = load_target(target)
        else:
            image = _as_chw(target, "target")
            own_mask = None
            if image.shape[0] == 4:
                image, own_mask = image[:3], image[3:]
        if mask is not None:
            own_mask = _as_chw(mask, "mask")
            if own_mask.shape[0] != 1 or own_mask.shape[1:] != image.shape[1:]:
                raise ValueError(
                    f"expected mask of shape {(1, *image.shape[1:])} or {tuple(image.shape[1:])}, "
                    f"got {tuple(own_mask.shape)}"
                )
        if min(image.shape[-2:]) < MIN_TARGET_SIDE:
            raise ValueError(f"target: expected at least {MIN_TARGET_SIDE} x "
                             f"{MIN_TARGET_SIDE} pixels, got {tuple(image.shape[-2:])}")
        if own_mask is None:
            own_mask = mask_from_image(image)
        image, own_mask = _reduce(image, MAX_TARGET_SIDE), _reduce(own_mask, MAX_TARGET_SIDE)
        if not bool((own_mask > 0.5).any()):
            raise ValueError(
                f"the target mask is empty: expected some pixels > 0.5, "
                f"got max {float(own_mask.max()):.3g}"
            )
        if any(s <= 0 for s in blur_sigmas):
            raise ValueError(f"expected positive blur_sigmas, got {tuple(blur_sigmas)}")
        self.image = image
        self.mask = own_mask.clamp(0.0, 1.0)
        self.silhouette_weight = float(silhouette_weight)
        self.texture_weight = float(texture_weight)
        self.blur_sigmas = tuple(float(s) for s in blur_sigmas)
        self._cache: dict = {}

    def resized(
        self, size: tuple[int, int], channels: int, device=None, dtype=torch.float32
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Target and mask at render size.

        Returns
        -------
        image : torch.Tensor
            (1, channels, H, W).
        mask : torch.Tensor
            (1, 1, H, W).
        """
        key = (tuple(size), channels, str(device), dtype)
        if key not in self._cache:
            from kornia.color import rgb_to_grayscale
            from kornia.geometry.transform import resize

            image, mask = self.image[None], self.mask[None]
            if tuple(image.shape[-2:]) != tuple(size):
                image = resize(image, size, antialias=True).clamp(0, 1)
                mask = resize(mask, size, antialias=True).clamp(0, 1)
            if channels == 1 and image.shape[1] == 3:
                image = rgb_to_grayscale(image)
            elif channels == 3 and image.shape[1] == 1:
                image = image.expand(-1, 3, -1, -1)
            self._cache = {key: (image.to(device, dtype), mask.to(device, dtype))}
        return self._cache[key]

    def _blur(self, x: torch.Tensor, sigma: float) -> torch.Tensor:
        """Gaussian blur of width ``sigma`` (fraction of the shorter side).

        Wide blurs run on a box-downsampled copy (a factor that leaves about 2 pixels of
        sigma), so their cost does not grow with the width: a 25-pixel blur of a 256
        render costs what a 3-pixel one does.
        """
        s = sigma * min(x.shape[-2:])
        f = 2 ** max(0, int(math.floor(math.log2(max(s / 2.0, 1.0)))))
        if f > 1:
            x = torch.nn.functional.avg_pool2d(x, f, ceil_mode=True)
            s = s / f
        k = 2 * math.ceil(3 * s) + 1
        from kornia.filters import gaussian_blur2d

        return gaussian_blur2d(x, (k, k), (s, s), border_type="constant")

    def silhouette_loss(self, alpha: torch.Tensor, mask: torch.Tensor) -> dict:
        """Dice and multi-scale MSE between ``alpha`` (B,1,H,W) and ``mask`` (1,1,H,W)."""
        mask = mask.expand_as(alpha)
        inter = (alpha * mask).sum(dim=(1, 2, 3))
        denom = alpha.square().sum(dim=(1, 2, 3)) + mask.square().sum(dim=(1, 2, 3))
        dice = (1.0 - 2.0 * inter / denom.clamp_min(1e-8)).mean()
        mse = [(alpha - mask).square().mean()]
        for sigma in self.blur_sigmas:
            mse.append((self._blur(alpha, sigma) - self._blur(mask, sigma)).square().mean())
        return {"dice": dice, "mse": torch.stack(mse).mean()}

    def __call__(self, images: torch.Tensor, alpha: torch.Tensor | None = None) -> GuidanceOutput:
        """Loss of renders ``images`` (B, C, H, W) with coverage ``alpha`` (B, 1, H, W)."""
        if alpha is None:
            raise ValueError("ImageTargetGuidance needs alpha: expected (B, 1, H, W), got None")
        check_images(images, alpha)
        target, mask = self.resized(
            tuple(images.shape[-2:]), images.shape[1], images.device, images.dtype
        )
        # 1. Silhouette: soft Dice + MSE at several blur scales, on alpha only.
        sil = self.silhouette_loss(alpha, mask)
        silhouette = sil["dice"] + sil["mse"]
        # 2. Texture: MSE where both tile and target cover the pixel (weight not differentiated).
        weight = (2.0 * alpha * mask - 1.0).clamp(0.0, 1.0).detach()
        sq = (images - target).square() * weight
        norm = weight.sum(dim=(1, 2, 3)) * images.shape[1]
        texture = (sq.sum(dim=(1, 2, 3)) / norm.clamp_min(1e-8)).mean()
        loss = self.silhouette_weight * silhouette + self.texture_weight * texture
        # 3. Diagnostics: hard IoU of the silhouettes.
        with torch.no_grad():
            a, m = alpha > 0.5, (mask > 0.5).expand_as(alpha)
            inter = (a & m).sum(dim=(1, 2, 3)).float()
            union = (a | m).sum(dim=(1, 2, 3)).float()
            iou = float((inter / union.clamp_min(1)).mean())
        return GuidanceOutput(
            loss=loss,
            diagnostics={
                "iou": iou,
                "dice": float(sil["dice"].detach()),
                "silhouette": float(silhouette.detach()),
                "texture": float(texture.detach()),
                "loss": float(loss.detach()),
            },
        )
