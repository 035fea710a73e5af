"""Reading a target picture (PNG, JPEG, WebP; colour or grey; alpha or a plain
background): its own pixels and the figure in it, as a :class:`Picture`.

numpy and PIL only, so that the outline fit reads pictures without torch; the guidance
(:mod:`escherkit.guidance.image_target`, which gives these names too) and the outline
loader (:mod:`escherkit.fit.outline`) both read here.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import target_names, target_path

__all__ = ["MAX_PICTURE_SIDE", "MAX_TARGET_PIXELS", "MAX_TARGET_SIDE", "Picture",
           "load_picture"]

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
