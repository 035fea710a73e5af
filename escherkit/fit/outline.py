"""Closed outlines: loading targets (PNG mask, SVG path, polygon text), arc-length
resampling and the procrustes distance between two outlines (numpy and differentiable).

The procrustes distance of a tile outline ``u`` to a target outline ``w`` (issue 8): both
are resampled by arc length to ``n`` points, counter-clockwise; over the ``n`` cyclic
shifts of ``u`` and every similarity ``T`` (rotation, uniform scale, translation; no
reflection)

    d = min sum_i |T(u_i) - w_i|^2 / sum_i |w_i - mean(w)|^2.

With complex numbers and centred outlines the best ``T`` is multiplication by
``a = <u, w> / <u, u>`` and ``d = 1 - |<u, w>|^2 / (|u|^2 |w|^2)``: scale-free, 0 for the
same shape, at most 1.
"""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import numpy as np
import torch

from ..data import target_names, target_path
from ..guidance.image_target import MAX_TARGET_SIDE, Picture, load_picture

__all__ = [
    "PICTURE_SUFFIXES", "as_outline", "load_outline", "picture_outline", "procrustes_align",
    "procrustes_distance", "procrustes_loss", "resample_closed", "signed_area", "simplify_outline",
]


#: File suffixes read as pictures (:func:`escherkit.guidance.image_target.load_picture`).
PICTURE_SUFFIXES = (".png", ".jpg", ".jpeg", ".webp")


# ------------------------------------------------------------------------------- checks
def signed_area(P) -> float:
    """Signed area of the closed polygon ``P`` (b, 2): positive when counter-clockwise."""
    P = np.asarray(P, dtype=np.float64)
    x, y = P[:, 0], P[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def as_outline(P, what: str = "outline", check_simple: bool = False) -> np.ndarray:
    """``P`` as a (b, 2) float64 counter-clockwise closed polygon (a repeated end point is
    dropped); raises ValueError naming what was expected for anything else."""
    if hasattr(P, "detach"):
        P = P.detach().cpu().numpy()
    P = np.asarray(P, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] != 2:
        raise ValueError(f"{what}: expected an array of shape (b, 2) of points, got shape "
                         f"{P.shape}")
    if not np.all(np.isfinite(P)):
        raise ValueError(f"{what}: expected finite coordinates, got NaN or inf")
    if len(P) > 1 and np.allclose(P[0], P[-1]):
        P = P[:-1]
    keep = np.ones(len(P), dtype=bool)
    keep[1:] = np.any(np.abs(np.diff(P, axis=0)) > 0, axis=1)
    P = P[keep]
    if len(P) < 3:
        raise ValueError(f"{what}: expected a closed polygon of at least 3 distinct points, "
                         f"got {len(P)}")
    area = signed_area(P)
    scale = float(np.ptp(P, axis=0).max())
    if abs(area) <= 1e-12 * scale ** 2:
        raise ValueError(f"{what}: expected a polygon with a positive area, got area {area:.3g}")
    if check_simple:
        from shapely.geometry import Polygon

        if not Polygon(P).is_valid:
            raise ValueError(f"{what}: expected a simple polygon, got a self-intersecting one "
                             f"({len(P)} points)")
    return P if area > 0 else P[::-1].copy()


# --------------------------------------------------------------------------- resampling
def resample_closed(P, n: int):
    """``n`` points spaced evenly by arc length along the closed polygon ``P`` (b, 2),
    starting at ``P[0]``.  Works on numpy arrays and (differentiably) on torch tensors."""
    if not isinstance(n, (int, np.integer)) or n < 3:
        raise ValueError(f"n must be an int >= 3, got {n!r}")
    if isinstance(P, torch.Tensor):
        seg = torch.roll(P, -1, dims=0) - P
        length = torch.sqrt((seg ** 2).sum(1) + 1e-30)
        cum = torch.cat([length.new_zeros(1), torch.cumsum(length, 0)])
        s = torch.arange(n, dtype=P.dtype, device=P.device) * (cum[-1] / n)
        idx = torch.searchsorted(cum[1:].detach(), s.detach(), right=True)
        idx = idx.clamp(max=len(P) - 1)
        frac = (s - cum[idx]) / length[idx]
        return P[idx] + frac[:, None] * seg[idx]
    P = np.asarray(P, dtype=np.float64)
    seg = np.roll(P, -1, axis=0) - P
    length = np.linalg.norm(seg, axis=1)
    cum = np.concatenate([[0.0], np.cumsum(length)])
    s = np.arange(n) * (cum[-1] / n)
    idx = np.minimum(np.searchsorted(cum[1:], s, side="right"), len(P) - 1)
    frac = (s - cum[idx]) / np.maximum(length[idx], 1e-300)
    return P[idx] + frac[:, None] * seg[idx]


# ---------------------------------------------------------------------------- procrustes
def _shift_scores(u, w) -> np.ndarray:
    """(n,) distance for each cyclic shift k (u_{i+k} against w_i); u, w centred (n, 2).

    ``sum_i conj(u_{i+k}) w_i`` for all k at once: a circular cross-correlation (FFT).
    """
    u = u.detach().cpu().numpy() if hasattr(u, "detach") else np.asarray(u)
    w = w.detach().cpu().numpy() if hasattr(w, "detach") else np.asarray(w)
    zu, zw = u[:, 0] + 1j * u[:, 1], w[:, 0] + 1j * w[:, 1]
    corr = np.fft.ifft(np.conj(np.fft.fft(zw)) * np.fft.fft(zu))
    return 1.0 - np.abs(corr) ** 2 / (np.sum(np.abs(zu) ** 2) * np.sum(np.abs(zw) ** 2))


def procrustes_loss(tile_outline: torch.Tensor, target: torch.Tensor, n: int = 120,
                    shift: int | None = None) -> tuple[torch.Tensor, int]:
    """Differentiable procrustes distance of a tile outline (b, 2) tensor, counter-
    clockwise, to a target outline (already resampled to ``n`` points, centred, CCW).

    ``shift``: the cyclic shift to use (``None``: the best one now).  Returns the distance
    (a scalar tensor, differentiable in ``tile_outline``) and the shift used.
    """
    u = resample_closed(tile_outline, n)
    u = u - u.mean(0)
    w = target.to(u.dtype)
    if shift is None:
        shift = int(np.argmin(_shift_scores(u, w)))
    us = torch.roll(u, -shift, dims=0)
    re = (us[:, 0] * w[:, 0] + us[:, 1] * w[:, 1]).sum()
    im = (us[:, 0] * w[:, 1] - us[:, 1] * w[:, 0]).sum()
    return 1.0 - (re ** 2 + im ** 2) / ((u ** 2).sum() * (w ** 2).sum()), shift


def _prepared(P, n: int, what: str) -> torch.Tensor:
    w = torch.from_numpy(resample_closed(as_outline(P, what), n))
    return w - w.mean(0)


def procrustes_distance(tile_outline, target_outline, n: int = 120) -> float:
    """Procrustes distance between two closed outlines (b, 2) and (m, 2) (see the module
    docstring): 0 for the same shape up to rotation, scale, translation and sampling."""
    u = _prepared(tile_outline, n, "tile_outline")
    w = _prepared(target_outline, n, "target_outline")
    return float(max(_shift_scores(u, w).min(), 0.0))


def procrustes_align(tile_outline, target_outline, n: int = 120) -> dict:
    """The similarity that maps the tile outline best onto the target outline.

    Returns ``{"distance", "shift", "rotation" (radians), "scale", "translation" (2,)}``:
    ``target ~ scale * R(rotation) @ p + translation`` for points ``p`` of the tile.
    """
    P = as_outline(tile_outline, "tile_outline")
    Q = as_outline(target_outline, "target_outline")
    u0, w0 = resample_closed(P, n), resample_closed(Q, n)
    mu, mw = u0.mean(0), w0.mean(0)
    u, w = torch.from_numpy(u0 - mu), torch.from_numpy(w0 - mw)
    scores = _shift_scores(u, w)
    k = int(np.argmin(scores))
    uc = np.roll(u0 - mu, -k, axis=0)
    wc = w0 - mw
    zu, zw = uc[:, 0] + 1j * uc[:, 1], wc[:, 0] + 1j * wc[:, 1]
    a = np.vdot(zu, zw) / np.vdot(zu, zu).real
    R = np.array([[a.real, -a.imag], [a.imag, a.real]])
    return {"distance": float(max(scores[k], 0.0)), "shift": k,
            "rotation": float(np.angle(a)), "scale": float(abs(a)),
            "translation": mw - R @ mu}


# ------------------------------------------------------------------------------ loading
def simplify_outline(P, max_points: int = 60) -> np.ndarray:
    """Fewest-change simplification (Douglas-Peucker, by bisection on the tolerance) of
    the closed outline ``P`` to at most ``max_points`` vertices, counter-clockwise."""
    from shapely.geometry import Polygon

    P = as_outline(P)
    if len(P) <= max_points:
        return P
    poly = Polygon(P)
    lo, hi = 0.0, float(np.ptp(P, axis=0).max())
    best = None
    for _ in range(40):
        tol = 0.5 * (lo + hi)
        s = poly.simplify(tol, preserve_topology=True)
        m = len(s.exterior.coords) - 1
        if m <= max_points:
            best, hi = s, tol
        else:
            lo = tol
    return as_outline(np.asarray(best.exterior.coords))


def _mask_outline(mask: np.ndarray, source: str) -> np.ndarray:
    from scipy import ndimage
    from skimage import measure

    if not mask.any():
        raise ValueError(f"{source}: expected a mask with a shape in it (dark or opaque "
                         "pixels), got an empty mask")
    labels, count = ndimage.label(mask)
    if count > 1:
        sizes = np.bincount(labels.ravel())[1:]
        warnings.warn(f"{source}: the mask has {count} separate components; using the "
                      f"largest ({int(sizes.max())} of {int(sizes.sum())} pixels)",
                      stacklevel=3)
        mask = labels == 1 + int(np.argmax(sizes))
    mask = ndimage.binary_fill_holes(mask)  # the outer contour only: holes are ignored
    padded = np.pad(mask.astype(np.float64), 1)
    contours = measure.find_contours(padded, 0.5)
    c = max(contours, key=len)
    P = np.stack([c[:, 1] - 1, -(c[:, 0] - 1)], axis=1)  # (col, -row): y up
    return as_outline(P, source)


def picture_outline(picture: Picture) -> np.ndarray:
    """The outer contour of the largest component of the picture's figure, (m, 2)
    counter-clockwise, in the picture's pixel frame: x to the right and y up from its
    top-left corner, the picture spanning ``[0, W] x [-H, 0]`` (so ``uv = (x / W,
    1 + y / H)``).  Traced on the figure reduced to at most 1024 pixels a side (as the
    image guidance sees it); holes are ignored, several components give a warning."""
    cover = picture.coverage
    f = math.ceil(max(cover.shape) / MAX_TARGET_SIDE)
    if f > 1:
        H, W = cover.shape
        pad = np.pad(cover, ((0, -H % f), (0, -W % f)))
        cover = pad.reshape(pad.shape[0] // f, f, pad.shape[1] // f, f).mean(axis=(1, 3))
    P = _mask_outline(cover > 0.5, picture.source)
    # (col, -row) of the reduced pixel centres -> the full picture's pixel frame
    return f * (P + np.array([0.5, -0.5]))


def _svg_outline(path: Path, samples_per_segment: int = 16) -> np.ndarray:
    from svgelements import SVG, Close, Move, Shape
    from svgelements import Path as SvgPath

    try:
        svg = SVG.parse(str(path))
    except Exception as err:
        raise ValueError(f"{path}: expected a readable SVG file, could not parse it ({err})") \
            from err
    for element in svg.elements():
        if not isinstance(element, Shape):
            continue
        candidates = []
        for sub in SvgPath(element).as_subpaths():
            segs = list(SvgPath(sub))
            pts = []
            for seg in segs:
                if isinstance(seg, Move) or seg.start is None or seg.end is None:
                    continue
                if isinstance(seg, Close) and np.allclose(np.asarray(seg.start, float),
                                                          np.asarray(seg.end, float)):
                    continue
                t = np.linspace(0.0, 1.0, samples_per_segment, endpoint=False)
                pts.append(np.asarray(seg.npoint(t), dtype=np.float64))
            if not pts:
                continue
            closed = isinstance(segs[-1], Close) or np.allclose(
                pts[0][0], np.asarray(segs[-1].end, dtype=np.float64))
            if closed:
                P = np.concatenate(pts)
                candidates.append(P * np.array([1.0, -1.0]))  # SVG's y points down
        if candidates:
            # the first closed path; of its sub-paths the largest (the others are holes
            # or details inside it, e.g. an eye)
            P = max(candidates, key=lambda q: abs(signed_area(q)))
            return as_outline(P, str(path), check_simple=True)
    raise ValueError(f"{path}: expected an SVG with a closed path (ending in 'Z' or at its "
                     "start), found none")


def _text_outline(path: Path) -> np.ndarray:
    try:
        P = np.loadtxt(path, ndmin=2, comments="#", delimiter=None)
    except (OSError, ValueError) as err:
        raise ValueError(f"{path}: expected a polygon text file, one 'x y' pair per line, "
                         f"could not read it ({err})") from err
    return as_outline(P, str(path), check_simple=True)


def load_outline(target) -> np.ndarray:
    """A target outline (m, 2) float64, counter-clockwise, y up, from

    - a picture (PNG, JPEG, WebP): :func:`picture_outline` of
      :func:`~escherkit.guidance.image_target.load_picture` (the figure: the opaque part,
      or what differs from a plain background), in the picture's pixel frame;
    - an SVG: the first closed path (of its sub-paths the largest);
    - a text file (.txt, .csv, .xy): one ``x y`` pair per line, ``#`` comments;
    - a shipped target name (``bird``, ``fish``, ``lizard``);
    - an array (m, 2) of points.
    """
    if not isinstance(target, (str, Path)):
        return as_outline(target, "target", check_simple=True)

    path = Path(target)
    if not path.exists():
        if target_path(target) is None:
            raise ValueError(f"target {str(target)!r}: expected a picture (PNG, JPEG, WebP), "
                             f"SVG or polygon text file, or a shipped target name "
                             f"({', '.join(target_names())}); no such file")
        path = target_path(target)
    suffix = path.suffix.lower()
    if suffix in PICTURE_SUFFIXES:
        return picture_outline(load_picture(path))
    if suffix == ".svg":
        return _svg_outline(path)
    if suffix in (".txt", ".csv", ".xy", ".dat"):
        return _text_outline(path)
    raise ValueError(f"target {str(path)!r}: expected a picture (.png, .jpg, .webp), an .svg "
                     f"or a polygon .txt file, got {suffix or 'no suffix'!r}")

