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
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ..data import target_names, target_path
from .base import Guidance, GuidanceOutput, check_images

__all__ = ["ImageTargetGuidance", "Picture", "load_picture", "load_target", "mask_from_image",
           "target_names"]

#: Pictures wider or taller are box-reduced to this side for the guidance and the outline
#: (renders are far smaller).
MAX_TARGET_SIDE = 1024
#: Larger pictures are refused before they are decoded (their decoding alone takes GBs).
MAX_TARGET_PIXELS = 1 << 26
#: Targets must have at least this many pixels per side...
MIN_TARGET_SIDE = 8
#: ... and at most this ratio of their sides.
MAX_TARGET_RATIO = 64
#: Pictures are kept at their own resolution up to this side (a texture's largest side),
#: larger ones box-reduced by an integer factor.
MAX_PICTURE_SIDE = 4096
#: Formats a picture may have (as PIL names them; MPO is a JPEG with several frames).
PICTURE_FORMATS = {"PNG": "PNG", "JPEG": "JPEG", "MPO": "JPEG", "WEBP": "WebP"}
#: A pixel of a plain background differs from its colour by at most this (per channel).
BACKGROUND_TOLERANCE = 0.1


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


@dataclass(frozen=True, eq=False)
class Picture:
    """A target picture as read: its pixels, the figure in it and where it came from.

    Attributes
    ----------
    pixels : (C, H, W) uint8 ndarray
        The picture's own pixels, C = 1 (grey) or 3 (colour); row 0 is the top.
    coverage : (H, W) float32 ndarray in [0, 1]
        How much of each pixel is figure: the alpha channel, or 1 where the colour
        differs from the plain background's.
    source : str
        The file read (or the shipped name).
    background : str
        ``"transparent"`` or ``"plain"``.
    background_colour : (C,) float ndarray or None
        The plain background's colour in [0, 1] (None for a transparent one).
    notes : tuple of str
        What the reader should be told (a dark border taken as the background, a
        picture reduced for its size).
    reduction : int
        The integer factor the file was reduced by (1: its own resolution).
    """

    pixels: np.ndarray
    coverage: np.ndarray
    source: str
    background: str
    background_colour: np.ndarray | None = None
    notes: tuple = ()
    reduction: int = 1

    @property
    def mask(self) -> np.ndarray:
        """(H, W) bool: the figure."""
        return self.coverage > 0.5

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) in pixels."""
        return self.pixels.shape[2], self.pixels.shape[1]

    @property
    def channels(self) -> int:
        return self.pixels.shape[0]

    def image(self) -> np.ndarray:
        """(C, H, W) float32 in [0, 1]."""
        return self.pixels.astype(np.float32) / 255.0


def _resolve_picture(name_or_path) -> Path:
    if not isinstance(name_or_path, (str, os.PathLike)):
        raise ValueError(f"target: expected a shipped target name or a picture file, got "
                         f"{type(name_or_path).__name__}")
    shipped = target_path(name_or_path)
    path = shipped if shipped is not None else Path(os.fspath(name_or_path)).expanduser()
    if not path.is_file():
        raise ValueError(f"target: expected a shipped target name in {target_names()} or an "
                         f"existing picture file (PNG, JPEG, WebP), got "
                         f"{os.fspath(name_or_path)!r}")
    return path


def _decode(im, where: str) -> tuple[np.ndarray, np.ndarray | None]:
    """(C, H, W) uint8 pixels (C = 1 or 3) and the (H, W) uint8 alpha or None."""
    mode = im.mode
    if mode in ("I;16", "I;16B", "I;16L", "I;16N", "I"):
        # 16-bit grey (PNG): scaled, not clipped, to 8 bits
        a = np.asarray(im).astype(np.float64)
        return np.round(np.clip(a / 65535.0, 0, 1) * 255).astype(np.uint8)[None], None
    if mode == "F":
        a = np.asarray(im).astype(np.float64)
        return np.round(np.clip(a, 0, 1) * 255).astype(np.uint8)[None], None
    has_alpha = mode in ("RGBA", "LA", "PA", "La", "RGBa") or "transparency" in im.info
    grey = mode in ("1", "L", "LA", "La")
    target = ("LA" if grey else "RGBA") if has_alpha else ("L" if grey else "RGB")
    a = np.asarray(im.convert(target))
    if a.ndim == 2:
        a = a[..., None]
    a = np.moveaxis(a, -1, 0)
    pixels, alpha = (a[:-1], a[-1]) if has_alpha else (a, None)
    if pixels.shape[0] == 3 and np.array_equal(pixels[0], pixels[1]) and \
            np.array_equal(pixels[0], pixels[2]):
        pixels = pixels[:1]  # a grey picture stored as colour: the same pixels
    return np.ascontiguousarray(pixels), alpha


def _border(a: np.ndarray) -> np.ndarray:
    """The outermost ring of pixels of (..., H, W), as (..., k)."""
    return np.concatenate([a[..., 0, :], a[..., -1, :], a[..., 1:-1, 0], a[..., 1:-1, -1]],
                          axis=-1)


def _figure(pixels: np.ndarray, alpha: np.ndarray | None, where: str):
    """(coverage, background kind, background colour, notes) of a decoded picture."""
    if alpha is not None and alpha.min() < 128:
        cover = alpha.astype(np.float32) / 255.0
        if not (cover > 0.5).any():
            raise ValueError(f"{where}: expected a figure, got a fully transparent picture")
        edge = _border(cover > 0.5).mean()
        if edge > 0.5:
            raise ValueError(f"{where}: expected a figure on a transparent background, got "
                             f"opaque pixels on {100 * edge:.0f}% of the picture's border (a "
                             "figure covering the border is the background: make the "
                             "background transparent)")
        return cover, "transparent", None, ()
    img = pixels.astype(np.float32) / 255.0
    ring = _border(img)
    colour = np.median(ring, axis=1)
    near = np.abs(img - colour[:, None, None]).max(axis=0) <= BACKGROUND_TOLERANCE
    shown = tuple(int(round(255 * c)) for c in np.broadcast_to(colour, (3,)))
    if _border(near).mean() < 0.5:
        raise ValueError(f"{where}: expected a figure on a plain background or a transparent "
                         f"one, got a border of no one colour (its median colour {shown} "
                         f"covers {100 * _border(near).mean():.0f}% of it)")
    if near.all():
        raise ValueError(f"{where}: expected a figure, got a picture of one colour {shown} "
                         "(no pixel differs from its border)")
    notes = ()
    if float(colour.mean()) < 0.5:
        notes = (f"{where}: its border is dark {shown}: taking that as the background and "
                 "the light part as the figure",)
    return (~near).astype(np.float32), "plain", colour, notes


def load_picture(name_or_path, what: str = "target") -> Picture:
    """Read a target picture: PNG, JPEG or WebP, colour or grey (8 or 16 bits, palette,
    CMYK), with an alpha channel or on a plain background.

    The figure is the opaque part of a picture with transparent pixels; otherwise what
    differs (by more than ``BACKGROUND_TOLERANCE`` in a channel) from the background,
    the median colour of the picture's border - so a white figure on black is read as a
    figure (and a note says so).  Every check happens before the picture is decoded or
    as it is: ValueError naming the file and what was expected for a file that is not a
    PNG, JPEG or WebP picture, one of more than 64 MP (``MAX_TARGET_PIXELS``), fewer
    than 8 pixels a side or sides in a ratio above 64, a fully transparent one, one whose
    opaque part covers its border, one of one colour (no figure), one whose border has no
    one colour.  Pictures with a side above 4096 are box-reduced by an integer factor
    (noted).
    """
    from PIL import Image

    path = _resolve_picture(name_or_path)
    where = f"{what} {str(path)!r}"
    limit, Image.MAX_IMAGE_PIXELS = Image.MAX_IMAGE_PIXELS, None  # our own limit below
    try:
        im = Image.open(path)
    except (Image.UnidentifiedImageError, OSError, ValueError) as exc:
        raise ValueError(f"{where}: expected a PNG, JPEG or WebP picture, got a file that is "
                         f"not one ({type(exc).__name__})") from None
    finally:
        Image.MAX_IMAGE_PIXELS = limit
    with im:
        fmt = PICTURE_FORMATS.get(im.format)
        if fmt is None:
            raise ValueError(f"{where}: expected a PNG, JPEG or WebP picture, got "
                             f"{im.format or 'an unknown format'}")
        w, h = im.size
        if w * h > MAX_TARGET_PIXELS:
            raise ValueError(f"{where}: expected a picture of at most 64 MP "
                             f"({MAX_TARGET_PIXELS} pixels), got {w} x {h} "
                             f"({w * h / 1e6:.0f} MP)")
        if min(w, h) < MIN_TARGET_SIDE or max(w, h) > MAX_TARGET_RATIO * min(w, h):
            raise ValueError(f"{where}: expected a picture of at least {MIN_TARGET_SIDE} x "
                             f"{MIN_TARGET_SIDE} pixels with sides in a ratio of at most "
                             f"{MAX_TARGET_RATIO}, got {w} x {h}")
        factor = math.ceil(max(w, h) / MAX_PICTURE_SIDE)
        try:
            if factor > 1:
                im = im.reduce(factor)
            pixels, alpha = _decode(im, where)
        except (OSError, ValueError, SyntaxError) as exc:  # a truncated or corrupt file
            raise ValueError(f"{where}: cannot decode the picture ({type(exc).__name__}: "
                             f"{str(exc)[:120]})") from None
    cover, kind, colour, notes = _figure(pixels, alpha, where)
    if factor > 1:
        notes = notes + (f"{where}: {w} x {h} pixels, reduced by {factor} to "
                         f"{pixels.shape[2]} x {pixels.shape[1]}",)
    return Picture(pixels, cover, str(path), kind, colour, notes, factor)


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
