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

Neither outline's first point matters (issue 20): the shift of ``u`` is continuous (its
samples start anywhere along it, :func:`best_phase`: the best of the ``n`` whole-sample
shifts at four sub-sample phases, then narrowed to 1e-7 of a sample), and the target is
sampled from a point fixed by its shape, not by its vertex order (the vertex farthest
from its area centroid, :func:`canonical_start`).  The same polygon started at another
vertex gives the same distance to rounding (tests/test_outline.py); with whole-sample
shifts only it moved by up to 4.7e-3 at ``n = 120``.  What remains is the sampling
itself: sliding the target's samples by a fraction of a sample changes the distance by
the quadrature error of ``n`` points (benchmarks/bench_escherize.py prints it).
"""

from __future__ import annotations

import functools
import math
import sys
import warnings
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..data import target_names, target_path
from ..data.picture import MAX_TARGET_SIDE, Picture, load_picture

if TYPE_CHECKING:
    import torch

__all__ = [
    "PICTURE_SUFFIXES", "as_outline", "best_phase", "canonical_start", "load_outline",
    "picture_outline", "procrustes_align", "procrustes_distance", "procrustes_loss",
    "procrustes_value_grad", "resample_batch", "resample_closed", "signed_area",
    "simplify_outline", "target_samples", "thinness_value_grad",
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
def resample_closed(P, n: int, phase: float = 0.0):
    """``n`` points spaced evenly by arc length along the closed polygon ``P`` (b, 2),
    starting at ``P[0]`` (``phase``: that many samples further along, any real number).
    Works on numpy arrays and (differentiably) on torch tensors."""
    if not isinstance(n, (int, np.integer)) or n < 3:
        raise ValueError(f"n: expected an int >= 3, got {n!r}")
    phase = float(phase) % n
    torch = sys.modules.get("torch")  # (a tensor exists only where torch is imported)
    if torch is not None and isinstance(P, torch.Tensor):
        seg = torch.roll(P, -1, dims=0) - P
        length = torch.sqrt((seg ** 2).sum(1) + 1e-30)
        cum = torch.cat([length.new_zeros(1), torch.cumsum(length, 0)])
        s = (torch.arange(n, dtype=P.dtype, device=P.device) + phase) * (cum[-1] / n)
        if phase:
            s = torch.where(s >= cum[-1], s - cum[-1], s)
        idx = torch.searchsorted(cum[1:].detach(), s.detach(), right=True)
        idx = idx.clamp(max=len(P) - 1)
        frac = (s - cum[idx]) / length[idx]
        return P[idx] + frac[:, None] * seg[idx]
    P = np.asarray(P, dtype=np.float64)
    seg = np.roll(P, -1, axis=0) - P
    length = np.linalg.norm(seg, axis=1)
    cum = np.concatenate([[0.0], np.cumsum(length)])
    s = (np.arange(n) + phase) * (cum[-1] / n)
    if phase:
        s = np.where(s >= cum[-1], s - cum[-1], s)
    idx = np.minimum(np.searchsorted(cum[1:], s, side="right"), len(P) - 1)
    frac = (s - cum[idx]) / np.maximum(length[idx], 1e-300)
    return P[idx] + frac[:, None] * seg[idx]


def resample_batch(P: np.ndarray, n: int, phase=0.0) -> np.ndarray:
    """:func:`resample_closed` of K polygons at once: (K, b, 2) -> (K, n, 2) (numpy),
    ``phase`` a number or one per polygon (K,), or per polygon and sample (K, n)."""
    P = np.asarray(P, dtype=np.float64)
    K, b = P.shape[:2]
    seg = np.empty_like(P)                                     # P[i + 1] - P[i], closed
    np.subtract(P[:, 1:], P[:, :-1], out=seg[:, :-1])
    np.subtract(P[:, 0], P[:, -1], out=seg[:, -1])
    sx, sy = seg[..., 0], seg[..., 1]
    length = np.sqrt(sx * sx + sy * sy)                        # (K, b)
    cum = np.cumsum(length, axis=1)                            # (K, b): cum[:, -1] = L
    L = cum[:, -1:]
    if np.ndim(phase):
        phase = np.broadcast_to(np.asarray(phase, dtype=np.float64).reshape(K, -1), (K, n))
        s = np.mod((np.arange(n) + phase) / n, 1.0)            # arc-length fractions
    else:   # one phase for all: the fractions made once
        s = np.broadcast_to(np.mod((np.arange(n) + float(phase)) / n, 1.0), (K, n))
    # one searchsorted for all rows: row k's fractions shifted by k
    rows = np.arange(K)[:, None]
    flat = (cum / np.maximum(L, 1e-300) + rows).ravel()
    idx = np.searchsorted(flat, (s + rows).ravel(), side="right").reshape(K, n) - rows * b
    idx = np.clip(idx, 0, b - 1) + rows * b                    # into the flattened rows
    frac = (s * L - (cum - length).ravel()[idx]) / np.maximum(length.ravel()[idx], 1e-300)
    out = np.empty((K, n, 2))
    for c in (0, 1):    # one coordinate at a time: gathers from contiguous arrays
        pc, sc = np.ascontiguousarray(P[..., c]).ravel(), np.ascontiguousarray(seg[..., c])
        np.add(pc[idx], frac * sc.ravel()[idx], out=out[..., c])
    return out


def canonical_start(P) -> np.ndarray:
    """``P`` (b, 2) rolled to start at the vertex farthest from its area centroid (the
    first of them, within rounding): a start fixed by the shape, not by how the vertices
    were listed."""
    P = np.asarray(P, dtype=np.float64)
    x, y = P[:, 0], P[:, 1]
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    cross = x * yn - xn * y
    a = cross.sum()
    c = np.array([((x + xn) * cross).sum(), ((y + yn) * cross).sum()]) / (3 * a) \
        if abs(a) > 0 else P.mean(0)
    r = ((P - c) ** 2).sum(1)
    k = int(np.argmax(r >= r.max() * (1 - 1e-9)))
    return np.roll(P, -k, axis=0)


def target_samples(target, n: int) -> np.ndarray:
    """The target outline as the procrustes distance samples it: ``n`` points by arc
    length from its :func:`canonical_start`, centred (n, 2)."""
    w = resample_closed(canonical_start(as_outline(target, "target_outline")), n)
    return w - w.mean(0)


# ---------------------------------------------------------------------------- procrustes
def _shift_scores(u, w) -> np.ndarray:
    """(..., n) distance for each cyclic shift k (u_{i+k} against w_i); u, w centred
    (..., n, 2) (u may hold a batch of outlines).

    ``sum_i conj(u_{i+k}) w_i`` for all k at once: a circular cross-correlation (FFT).
    """
    u = u.detach().cpu().numpy() if hasattr(u, "detach") else np.asarray(u)
    w = w.detach().cpu().numpy() if hasattr(w, "detach") else np.asarray(w)
    return _spectrum_scores(_complex(u), *_spectrum(w))


def _complex(u: np.ndarray) -> np.ndarray:
    """(..., n, 2) points as (..., n) complex numbers x + iy (a view of ``u`` where its
    pairs lie in memory as complex numbers do)."""
    if u.dtype == np.float64 and u.flags.c_contiguous and u.shape[-1] == 2:
        return u.view(np.complex128)[..., 0]
    z = np.empty(u.shape[:-1], dtype=np.complex128)
    z.real, z.imag = u[..., 0], u[..., 1]
    return z


def _spectrum(w: np.ndarray, keep: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """``(conj(fft(zw)), |zw|^2)`` of the target samples w (..., n, 2), the target's part
    of :func:`_shift_scores`.  ``keep``: the last target's is kept and given again for the
    same array object (a fit scores thousands of outlines against one target's samples,
    which it never changes)."""
    last = _SPECTRUM
    if keep and last and last[0] is w:
        return last[1]
    zw = _complex(w)
    out = np.conj(np.fft.fft(zw, axis=-1)), np.sum(np.abs(zw) ** 2, axis=-1)
    if keep:
        _SPECTRUM[:] = [w, out]
    return out


_SPECTRUM: list = []


def _spectrum_scores(zu: np.ndarray, fw: np.ndarray, ww: np.ndarray) -> np.ndarray:
    corr = np.fft.ifft(fw * np.fft.fft(zu, axis=-1), axis=-1)
    norms = np.sum(np.abs(zu) ** 2, axis=-1) * ww
    return 1.0 - np.abs(corr) ** 2 / norms[..., None]


class _Arc:
    """A closed polygon (b, 2) read by arc length: points at any phases, for many at once."""

    def __init__(self, P: np.ndarray, n: int):
        self.P, self.n = P, n
        self.seg = _next(P) - P
        self.length = np.sqrt((self.seg ** 2).sum(1))
        self.cum = np.concatenate([[0.0], np.cumsum(self.length)])
        self.step = self.cum[-1] / n
        self.ticks = np.arange(n)
        # (the coordinates apart, contiguous: two gathers of a column are quicker than one
        # of the rows, and give the same numbers)
        self.cols = [(np.ascontiguousarray(P[:, c]), np.ascontiguousarray(self.seg[:, c]))
                     for c in (0, 1)]

    def complex_samples(self, phases: np.ndarray) -> np.ndarray:
        """(k, n) complex: the n samples from each phase of ``phases`` (k,), x + iy."""
        L = self.cum[-1]
        s = np.mod((phases[:, None] + self.ticks) * self.step, L)
        idx = np.minimum(np.searchsorted(self.cum[1:], s, side="right"), len(self.P) - 1)
        frac = (s - self.cum[idx]) / np.maximum(self.length[idx], 1e-300)
        (px, sx), (py, sy) = self.cols
        return (px[idx] + frac * sx[idx]) + 1j * (py[idx] + frac * sy[idx])


def _next(P: np.ndarray) -> np.ndarray:
    """``np.roll(P, -1, axis=0)``: each row's next, the first after the last."""
    out = np.empty_like(P)
    out[:-1], out[-1] = P[1:], P[0]
    return out


def _previous(P: np.ndarray) -> np.ndarray:
    """``np.roll(P, 1, axis=0)``: each row's previous, the last before the first."""
    out = np.empty_like(P)
    out[1:], out[0] = P[:-1], P[-1]
    return out


def _phase_scores(arc: _Arc, zw: np.ndarray, ww: float, phases) -> np.ndarray:
    """Distance of the outline of ``arc`` sampled from each phase of ``phases`` against
    the centred target samples ``zw`` (n,) complex of squared norm ``ww``."""
    zu = arc.complex_samples(phases)
    zu = zu - zu.mean(1, keepdims=True)
    return 1.0 - np.abs(zu.conj() @ zw) ** 2 / (np.sum(zu.real ** 2 + zu.imag ** 2, axis=1) * ww)


def best_phase(P, w, sub: int = 4, tol: float = 1e-5) -> tuple[float, float]:
    """``(distance, phase)``: the continuous shift of the outline ``P`` (b, 2) that fits the
    centred target samples ``w`` (n, 2) best, ``P`` sampled by
    ``resample_closed(P, n, phase)``.  The best of the ``n`` whole-sample shifts at ``sub``
    sub-sample phases (one FFT each), then the bracket around it narrowed (nine phases at
    a time, by 4) to ``tol`` samples (the distance is then within ~1e-10 of its minimum
    over the phase)."""
    P = P.detach().cpu().numpy() if hasattr(P, "detach") else np.asarray(P, np.float64)
    w = w.detach().cpu().numpy() if hasattr(w, "detach") else np.asarray(w, np.float64)
    n = len(w)
    arc = _Arc(P, n)
    zw = w[:, 0] + 1j * w[:, 1]
    ww = float(np.sum(w ** 2))
    zu = arc.complex_samples(np.arange(sub) / sub)
    zu = zu - zu.mean(1, keepdims=True)
    corr = np.fft.ifft(np.conj(np.fft.fft(zw)) * np.fft.fft(zu, axis=-1), axis=-1)
    scores = 1.0 - np.abs(corr) ** 2 / (np.sum(np.abs(zu) ** 2, axis=1)[:, None] * ww)
    j, k = np.unravel_index(int(np.argmin(scores)), scores.shape)
    best_t, best_d = k + j / sub, float(scores[j, k])
    half = 1.0 / sub
    grid = np.linspace(-1.0, 1.0, 9)
    while half > tol:
        ts = best_t + half * grid
        d = _phase_scores(arc, zw, ww, ts)
        i = int(np.argmin(d))
        if d[i] < best_d:
            best_t, best_d = float(ts[i]), float(d[i])
        half *= 0.25
    return max(best_d, 0.0), best_t % n


def procrustes_loss(tile_outline: torch.Tensor, target: torch.Tensor, n: int = 120,
                    shift: float | None = None) -> tuple[torch.Tensor, float]:
    """Differentiable procrustes distance of a tile outline (b, 2) tensor, counter-
    clockwise, to a target outline (already resampled to ``n`` points, centred, CCW; see
    :func:`target_samples`).

    ``shift``: the phase (in samples, continuous) from which the tile outline is sampled
    (``None``: the best one now, :func:`best_phase`).  Returns the distance (a scalar
    tensor, differentiable in ``tile_outline``; the phase is held, which at the best phase
    changes no first derivative) and the phase used.
    """
    if shift is None:
        shift = best_phase(tile_outline, target)[1]
    u = resample_closed(tile_outline, n, phase=shift)
    u = u - u.mean(0)
    w = target.to(u.dtype)
    re = (u[:, 0] * w[:, 0] + u[:, 1] * w[:, 1]).sum()
    im = (u[:, 0] * w[:, 1] - u[:, 1] * w[:, 0]).sum()
    return 1.0 - (re ** 2 + im ** 2) / ((u ** 2).sum() * (w ** 2).sum()), shift


def procrustes_value_grad(P: np.ndarray, w: np.ndarray, n: int, phase: float):
    """:func:`procrustes_loss` in numpy, with its gradient: ``(distance, d distance / d P)``
    for the outline ``P`` (b, 2) sampled from ``phase`` against the centred target samples
    ``w`` (n, 2) (the phase held)."""
    b = len(P)
    seg = _next(P) - P
    length = np.sqrt((seg ** 2).sum(1) + 1e-30)
    cum = np.empty(b + 1)
    cum[0] = 0.0
    np.cumsum(length, out=cum[1:])
    L = cum[-1]
    phase = float(phase) % n
    rel = (np.arange(n) + phase) / n                 # d s / d L before the wrap
    s = rel * L
    wrap = s >= L
    s = np.where(wrap, s - L, s)
    dsdL = rel - wrap
    idx = np.minimum(np.searchsorted(cum[1:], s, side="right"), b - 1)
    f = (s - cum[idx]) / length[idx]
    u = P[idx] + f[:, None] * seg[idx]
    uc = u - u.mean(0)
    re = float(np.sum(uc * w))
    im = float(np.sum(uc[:, 0] * w[:, 1] - uc[:, 1] * w[:, 0]))
    A, B = float(np.sum(uc ** 2)), float(np.sum(w ** 2))
    c2 = re * re + im * im
    d = 1.0 - c2 / (A * B)
    # d d / d u (the mean drops out: w is centred, and so is uc)
    dc2 = np.empty_like(w)
    dc2[:, 0] = re * w[:, 0] + im * w[:, 1]
    dc2[:, 1] = re * w[:, 1] - im * w[:, 0]
    dc2 *= 2.0
    gu = -dc2 / (A * B) + (2.0 * c2 / (A * A * B)) * uc
    # u_i = P_a + f_i seg_a, f_i = (s_i - cum_a) / len_a, s_i = rel_i L (mod L)
    # (both ends of each sample's segment at once, in the order np.add.at would add them)
    ends = np.concatenate([idx, (idx + 1) % b])
    share = np.concatenate([(1.0 - f)[:, None] * gu, f[:, None] * gu])
    gP = np.stack([np.bincount(ends, share[:, c], b) for c in (0, 1)], 1)
    gf = (gu * seg[idx]).sum(1) / length[idx]
    g_len = np.bincount(idx, weights=-gf * f, minlength=b)
    g_cum = np.bincount(idx, weights=-gf, minlength=b)       # cum_a = sum_{j<a} len_j
    g_len += np.cumsum(g_cum[::-1])[::-1] - g_cum + float(np.sum(gf * dsdL))
    g_seg = (g_len / length)[:, None] * seg
    gP += _previous(g_seg) - g_seg
    return d, gP


def procrustes_distance(tile_outline, target_outline, n: int = 120) -> float:
    """Procrustes distance between two closed outlines (b, 2) and (m, 2) (see the module
    docstring): 0 for the same shape up to rotation, scale, translation, sampling and
    where either outline starts."""
    P = as_outline(tile_outline, "tile_outline")
    return best_phase(P, target_samples(target_outline, n))[0]


def procrustes_align(tile_outline, target_outline, n: int = 120) -> dict:
    """The similarity that maps the tile outline best onto the target outline.

    Returns ``{"distance", "shift", "rotation" (radians), "scale", "translation" (2,)}``:
    ``target ~ scale * R(rotation) @ p + translation`` for points ``p`` of the tile;
    ``shift`` is the tile's phase (:func:`best_phase`) against the target sampled from its
    :func:`canonical_start`.
    """
    P = as_outline(tile_outline, "tile_outline")
    Q = canonical_start(as_outline(target_outline, "target_outline"))
    w0 = resample_closed(Q, n)
    mw = w0.mean(0)
    dist, t = best_phase(P, w0 - mw)
    u0 = resample_closed(P, n, phase=t)
    mu = u0.mean(0)
    uc, wc = u0 - mu, w0 - mw
    zu, zw = uc[:, 0] + 1j * uc[:, 1], wc[:, 0] + 1j * wc[:, 1]
    a = np.vdot(zu, zw) / np.vdot(zu, zu).real
    R = np.array([[a.real, -a.imag], [a.imag, a.real]])
    return {"distance": dist, "shift": t, "rotation": float(np.angle(a)),
            "scale": float(abs(a)), "translation": mw - R @ mu}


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
    except (OSError, ValueError) as err:  # the file's text is not quoted back (it may be
        # anything a link points to); only the kind of failure is named
        raise ValueError(f"{path}: expected a polygon text file, one 'x y' pair per line, "
                         f"got text that is not numbers in two columns "
                         f"({type(err).__name__})") from None
    with np.errstate(over="raise"):
        try:
            return as_outline(P, str(path), check_simple=True)
        except FloatingPointError:
            raise ValueError(f"{path}: expected coordinates float64 can square (below about "
                             "1e150), got larger ones") from None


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
    if path.is_dir():
        raise ValueError(f"target {str(path)!r}: expected a picture (.png, .jpg, .webp), an "
                         f".svg or a polygon .txt file, got a folder")
    suffix = path.suffix.lower()
    if suffix in PICTURE_SUFFIXES:
        return picture_outline(load_picture(path))
    if suffix == ".svg":
        return _svg_outline(path)
    if suffix in (".txt", ".csv", ".xy", ".dat"):
        return _text_outline(path)
    raise ValueError(f"target {str(path)!r}: expected a picture (.png, .jpg, .webp), an .svg "
                     f"or a polygon .txt file, got {suffix or 'no suffix'!r}")



@functools.lru_cache(maxsize=16)
def _far_pairs(b: int) -> np.ndarray:
    """(b, b) bool: vertex i and edge k of a closed loop of b vertices share no vertex and
    no neighbour (the edge starts two steps after i or more, and ends two before)."""
    gap = (np.arange(b)[None, :] - np.arange(b)[:, None]) % b
    out = (gap >= 2) & (gap <= b - 3)
    out.flags.writeable = False
    return out


def thinness_value_grad(P: np.ndarray, width: float, angle: float = 0.0):
    """How near the closed counter-clockwise outline ``P`` (b, 2) comes to a thread or a
    needle, with its gradient: ``(value, d value / d P)``.

    Two terms, both 0 on an outline with neither and smooth in ``P`` (``width`` held):

    - for every vertex and every edge that is not its own or its neighbours' (the edge's
      ends at least two steps away along the loop), the distance ``d`` from the vertex to
      the edge: ``(1 - d / width)^2`` over the pairs nearer than ``width`` (a thread of
      zero width costs about its length in vertices);
    - for every vertex whose interior angle ``a`` is under ``angle`` (radians; 0: none),
      ``(1 - a / angle)^2`` (a needle's tip; a slit, whose angle is near 2 pi, costs
      nothing: the tile's inside is wide there).

    The sum is divided by b."""
    b = len(P)
    value, g = 0.0, np.zeros_like(P)
    x, y = P[:, 0], P[:, 1]
    ex, ey = _next(x) - x, _next(y) - y                  # edge k: P_k + t E_k, t in [0, 1]
    rx, ry = np.subtract.outer(x, x), np.subtract.outer(y, y)   # (vertex i, edge k)
    # (the (b, b) arrays worked on in place: the same numbers, fewer made)
    t = rx * ex
    t += ry * ey
    t /= ex * ex + ey * ey + 1e-300
    np.clip(t, 0.0, 1.0, out=t)
    dx, dy = t * ex, t * ey
    np.subtract(rx, dx, out=dx)
    np.subtract(ry, dy, out=dy)
    d2 = dx * dx
    d2 += dy * dy
    near = d2 < width * width
    near &= _far_pairs(b)
    if near.any():
        vi, ek = np.nonzero(near)
        diff = np.stack([dx[vi, ek], dy[vi, ek]], axis=1)
        dn = np.maximum(np.sqrt((diff * diff).sum(1)), 1e-300)
        r = 1.0 - dn / width
        value += float((r * r).sum()) / b
        # d value / d d = -2 r / (width b); d d / d P_i = diff / d, d d / d (P_k, P_k+1) =
        # -(1 - t, t) diff / d (the derivative through t vanishes: diff is normal to the
        # edge where t is inside (0, 1), and t is constant where it is clipped)
        u = (-2.0 * r / (width * b) / dn)[:, None] * diff
        tk = t[vi, ek][:, None]
        for k in range(2):
            g[:, k] += (np.bincount(vi, u[:, k], b)
                        - np.bincount(ek, (1.0 - tk[:, 0]) * u[:, k], b)
                        - np.bincount((ek + 1) % b, tk[:, 0] * u[:, k], b))
    if angle > 0:
        u, v = _next(P) - P, _previous(P) - P           # to next, to previous
        cr = u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]
        dt = (u * v).sum(1)
        a = np.arctan2(cr, dt)
        a = np.where(a < 0, a + 2 * np.pi, a)           # the interior angle, in [0, 2 pi)
        sharp = a < angle
        if sharp.any():
            r = 1.0 - a[sharp] / angle
            value += float((r * r).sum()) / b
            ga = -2.0 * r / (angle * b)                 # d value / d a
            us, vs, cs, ds = u[sharp], v[sharp], cr[sharp], dt[sharp]
            den = (cs * cs + ds * ds)[:, None] + 1e-300
            da_du = (ds[:, None] * np.stack([vs[:, 1], -vs[:, 0]], 1) - cs[:, None] * vs) / den
            da_dv = (ds[:, None] * np.stack([-us[:, 1], us[:, 0]], 1) - cs[:, None] * us) / den
            idx = np.nonzero(sharp)[0]
            np.add.at(g, (idx + 1) % b, ga[:, None] * da_du)
            np.add.at(g, (idx - 1) % b, ga[:, None] * da_dv)
            np.add.at(g, idx, -ga[:, None] * (da_du + da_dv))
    return value, g
