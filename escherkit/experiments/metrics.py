"""Numbers that say how good a tile is: validity, background, intricacy, distortion, fit.

The paper judges its results by eye (Sec. 4); these are the measurable proxies the
reports use for its claims:

- **validity** - folded triangles, overlap and gap of the tiling (:func:`escherkit.check_tile`);
- **background fraction** - the share of the tile's area whose texture is flat (local
  standard deviation below a threshold) or equal to the render background: "areas
  unoccupied by the foreground", the failure mode of Fig. "Ablation" and "Baseline
  comparisons". A target drawn in flat tones scores above 0 itself
  (:func:`target_background_fraction` gives that reference);
- **outside target** - for a target picture, the share of the tile's area outside the
  target's silhouette (in the guidance's window): background measured exactly;
- **shape intricacy** - the isoperimetric quotient ``4 pi A / P^2`` of the outline (1 for a
  disk, pi/4 for a square; lower is more intricate) and the distance of the outline from
  the basic tile (area of the symmetric difference over the tile's area, after moving
  both centroids to the origin; 0 for the rest mesh). :func:`tile_metrics` measures it
  from the initial tile, the uniform-weight embedding (``theta = 0``) the optimisation
  starts from;
- **distortion** - per-triangle log area ratio to the initial tile (min, max, std) and the
  smallest and largest triangle angle in degrees;
- **guidance fit** - the guidance loss (mean over renders on black, grey and white
  backgrounds), the IoU of the silhouette with the target for target guidances, and a
  CLIP score when CLIP weights are on this machine;
- **a carried picture** (issue 20; computed by the fit wing for result.json, defined in
  :mod:`escherkit.tile.quality` and re-exported here): :func:`colour_error` (the textured
  tile against its picture at the aligned points, per channel in [0, 1]),
  :func:`texture_stretch` (the ratio of the singular values of the map from the triangle
  in texture pixels to the tile triangle: area-weighted mean, share of the area above 4)
  and :func:`sliver_share` (triangles with an angle under 5 degrees);
  :func:`run_picture_quality` measures a saved run against its picture.

:func:`tile_metrics` computes all of them for an optimiser or a result.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from shapely.geometry import Polygon

from .._optional import MissingExtraError, require
from ..fit.optimize import OptimizeConfig, TileOptimizer
from ..fit.outline import picture_outline, procrustes_align
from ..fit.outline import procrustes_distance as _pd
from ..groups import GroupSpec
from ..groups.lattice import lattice_params_from_matrix
from ..guidance.image_target import Picture, load_picture
from ..pictures.tiling import render_tile_image
from ..tile.checks import check_tile, signed_areas
from ..tile.mesh import TileMesh
from ..tile.quality import colour_error, mesh_quality, sliver_share, texture_stretch

__all__ = [
    "DEFAULT_CLIP", "ClipUnavailableError", "background_fraction", "clip_available",
    "clip_score", "distortion", "isoperimetric_quotient", "load_clip", "local_std",
    "outline_distance", "procrustes_distance", "target_background_fraction", "tile_metrics",
    "tile_render", "colour_error", "mesh_quality", "run_picture_quality", "sliver_share",
    "texture_stretch", "triangle_angles", "validity",
]

#: CLIP checkpoint used for the CLIP score (looked up in the local Hugging Face cache only).
DEFAULT_CLIP = "openai/clip-vit-base-patch32"
#: Render backgrounds over which the guidance loss is averaged.
EVAL_BACKGROUNDS = (0.0, 0.5, 1.0)


# ------------------------------------------------------------------------------ validity
def validity(mesh: TileMesh, group: GroupSpec | str, V) -> dict:
    """Folded triangles, overlap and gap of the tiling, and the verdict.

    Returns ``{"valid": bool, "flipped": int, "overlap": float, "gap": float,
    "boundary_residual": float}`` from :func:`escherkit.check_tile`.
    """
    r = check_tile(mesh, group, V)
    return {"valid": bool(r.ok), "flipped": int(r.flipped), "overlap": float(r.overlap),
            "gap": float(r.gap), "boundary_residual": float(r.boundary_residual)}


# ---------------------------------------------------------------------------- background
def _chw(x, what: str) -> torch.Tensor:
    t = torch.as_tensor(np.asarray(x) if not isinstance(x, torch.Tensor) else x)
    t = t.detach().to(torch.float64).cpu()
    if t.ndim == 2:
        t = t[None]
    if t.ndim != 3:
        raise ValueError(f"{what}: expected (H, W) or (C, H, W), got {tuple(t.shape)}")
    return t


def local_std(image, weight, window: int = 7) -> torch.Tensor:
    """Standard deviation of ``image`` in a ``window`` x ``window`` neighbourhood.

    Parameters
    ----------
    image : (C, H, W) or (H, W) array or tensor
    weight : (1, H, W) or (H, W) array or tensor
        Which pixels enter the statistics (e.g. the tile's interior); others are ignored.
    window : int
        Odd side of the neighbourhood in pixels.

    Returns
    -------
    torch.Tensor
        (H, W) float64: the largest over channels of the weighted local std.
    """
    if window < 1 or window % 2 == 0:
        raise ValueError(f"window: expected an odd positive int, got {window}")
    x, w = _chw(image, "image"), _chw(weight, "weight")
    if w.shape[0] != 1 or w.shape[1:] != x.shape[1:]:
        raise ValueError(f"weight: expected shape {(1, *x.shape[1:])}, got {tuple(w.shape)}")

    def box(t):
        return F.avg_pool2d(t[None], window, stride=1, padding=window // 2,
                            count_include_pad=True)[0]

    sw = box(w).clamp_min(1e-12)
    mean = box(w * x) / sw
    var = (box(w * x * x) / sw - mean * mean).clamp_min(0.0)
    return var.sqrt().amax(dim=0)


def background_fraction(image, alpha, background=None, window: int = 7,
                        flat_std: float = 0.01, background_tol: float = 0.06) -> float:
    """Share of the tile's area whose texture is flat or equal to the render background.

    Parameters
    ----------
    image : (C, H, W) or (H, W) array or tensor
        The tile's straight (not premultiplied) colour, values in [0, 1].
    alpha : (1, H, W) or (H, W) array or tensor
        Coverage of the tile; pixels with ``alpha > 0.5`` are its area.
    background : float or (C,) sequence, optional
        Colour of the render background during optimisation when it was fixed; pixels
        within ``background_tol`` of it (every channel) count as background. ``None``
        (random backgrounds): only flatness counts.
    window : int
        Odd side in pixels of the neighbourhood of :func:`local_std` (taken inside the
        tile only, so the outline itself is not texture).
    flat_std : float
        A pixel is flat when its local std is below this (an untouched initial texture
        has std about 0.005).

    Returns
    -------
    float
        In [0, 1]; ``nan`` for an empty tile.
    """
    x = _chw(image, "image")
    inside = (_chw(alpha, "alpha") > 0.5).to(torch.float64)
    n = float(inside.sum())
    if n == 0:
        return float("nan")
    bg = local_std(x, inside, window) < flat_std
    if background is not None:
        c = torch.as_tensor(background, dtype=torch.float64).reshape(-1, 1, 1)
        bg |= ((x - c).abs() <= background_tol).all(dim=0)
    return float((bg.to(torch.float64) * inside[0]).sum() / n)


def target_background_fraction(guidance, size: int = 256, channels: int = 1,
                               **kwargs) -> float:
    """:func:`background_fraction` of a target guidance's own picture inside its mask: the
    value a perfect fit of a flat-toned drawing scores (a reference, not 0)."""
    image, mask = guidance.resized((size, size), channels)
    return background_fraction(image[0], mask[0], **kwargs)


# ----------------------------------------------------------------------------- intricacy
def isoperimetric_quotient(P) -> float:
    """``4 pi A / P^2`` of the polygon ``P`` (b, 2): 1 for a disk, pi/4 for a square."""
    poly = Polygon(np.asarray(P, dtype=np.float64))
    if poly.length == 0:
        raise ValueError("isoperimetric_quotient: expected a polygon with a positive perimeter")
    return float(4.0 * math.pi * poly.area / poly.length ** 2)


def outline_distance(P, P0) -> float:
    """Area of the symmetric difference of polygons ``P`` and ``P0`` (b, 2) over the area of
    ``P0``, after moving both area centroids to the origin (0 for the same outline)."""
    a, b = Polygon(np.asarray(P, dtype=np.float64)), Polygon(np.asarray(P0, dtype=np.float64))
    ca, cb = np.asarray(a.centroid.coords[0]), np.asarray(b.centroid.coords[0])
    a = Polygon(np.asarray(P, dtype=np.float64) - ca)
    b = Polygon(np.asarray(P0, dtype=np.float64) - cb)
    if not (a.is_valid and b.is_valid):
        import shapely

        a, b = shapely.make_valid(a), shapely.make_valid(b)
    return float(a.symmetric_difference(b).area / b.area)


# ---------------------------------------------------------------------------- distortion
def triangle_angles(V, F) -> np.ndarray:
    """(m, 3) interior angles in radians of triangles ``F`` (m, 3) at ``V`` (n, 2)."""
    V = np.asarray(V.detach().cpu().numpy() if hasattr(V, "detach") else V, dtype=np.float64)
    F = np.asarray(F)
    out = []
    for i in range(3):
        p, q, r = V[F[:, i]], V[F[:, (i + 1) % 3]], V[F[:, (i + 2) % 3]]
        u, v = q - p, r - p
        cross = u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]
        out.append(np.arctan2(np.abs(cross), (u * v).sum(axis=1)))
    return np.stack(out, axis=1)


def distortion(V, V0, F) -> dict:
    """Triangle-wise distortion of ``V`` against the rest positions ``V0`` (both (n, 2)).

    Returns ``log_area_min``, ``log_area_max``, ``log_area_std`` (natural log of each
    triangle's area over its rest area; a similarity gives a constant and std 0) and
    ``angle_min``, ``angle_max`` (degrees, over all triangles of ``V``).
    """
    a, a0 = signed_areas(V, F), signed_areas(V0, F)
    if np.any(a0 <= 0):
        raise ValueError("distortion: the rest mesh V0 has folded or degenerate triangles")
    r = np.log(np.clip(a, 1e-300, None) / a0)
    ang = np.degrees(triangle_angles(V, F))
    return {"log_area_min": float(r.min()), "log_area_max": float(r.max()),
            "log_area_std": float(r.std()), "angle_min": float(ang.min()),
            "angle_max": float(ang.max())}


# ---------------------------------------------------------------------------------- CLIP
class ClipUnavailableError(RuntimeError):
    """CLIP weights are not on this machine (they are never downloaded here)."""


_CLIP_CACHE: dict = {}


def load_clip(name: str = DEFAULT_CLIP):
    """``(model, tokenizer)`` of a CLIP checkpoint from the local cache or a folder.

    Raises
    ------
    ClipUnavailableError
        With a message that starts with "skipped:" and says what was looked for.
    """
    if name in _CLIP_CACHE:
        return _CLIP_CACHE[name]
    try:
        require("transformers", extra="sds", purpose="the CLIP score")
    except MissingExtraError as exc:
        raise ClipUnavailableError(f"skipped: {exc}") from None
    from transformers import CLIPModel, CLIPTokenizer

    try:
        model = CLIPModel.from_pretrained(name, local_files_only=True).eval()
        tokenizer = CLIPTokenizer.from_pretrained(name, local_files_only=True)
    except (OSError, ValueError) as exc:
        raise ClipUnavailableError(
            f"skipped: no CLIP weights found for {name!r} (looked in the local Hugging Face "
            f"cache and for a folder of that name, local_files_only=True; "
            f"{type(exc).__name__}). Copy the checkpoint's cache folder here or pass a "
            "local folder to score with CLIP.") from None
    _CLIP_CACHE[name] = (model, tokenizer)
    return model, tokenizer


def clip_available(name: str = DEFAULT_CLIP) -> str | None:
    """``None`` when :func:`load_clip` works, else its "skipped: ..." message."""
    try:
        load_clip(name)
    except ClipUnavailableError as exc:
        return str(exc)
    return None


_CLIP_MEAN = (0.48145466, 0.4578275, 0.40821073)
_CLIP_STD = (0.26862954, 0.26130258, 0.27577711)


def clip_score(images: torch.Tensor, prompt: str, model, tokenizer) -> float:
    """CLIP score ``100 * cos(image, text)`` (mean over the batch; higher is closer).

    Parameters
    ----------
    images : torch.Tensor
        (B, C, H, W) float in [0, 1], C in {1, 3}; resized to the model's input size.
    prompt : str
    model : transformers.CLIPModel
    tokenizer : transformers.CLIPTokenizer
    """
    from kornia.geometry.transform import resize

    if images.ndim != 4 or images.shape[1] not in (1, 3):
        raise ValueError(f"images: expected (B, C, H, W) with C in (1, 3), got "
                         f"{tuple(images.shape)}")
    size = int(model.config.vision_config.image_size)
    x = images.detach().float()
    x = x.expand(-1, 3, -1, -1) if x.shape[1] == 1 else x
    x = resize(x, (size, size), antialias=True)
    mean = torch.tensor(_CLIP_MEAN).view(1, 3, 1, 1)
    std = torch.tensor(_CLIP_STD).view(1, 3, 1, 1)
    tokens = tokenizer([prompt], padding=True, return_tensors="pt")
    with torch.no_grad():
        img = model.get_image_features(pixel_values=(x - mean) / std)
        txt = model.get_text_features(input_ids=tokens["input_ids"],
                                      attention_mask=tokens.get("attention_mask"))
        img = getattr(img, "pooler_output", img)
        txt = getattr(txt, "pooler_output", txt)
        cos = F.cosine_similarity(img, txt.expand_as(img), dim=-1)
    return float(100.0 * cos.mean())


# ------------------------------------------------------------------------ whole tile
def tile_render(mesh: TileMesh, V, texture, size: int = 256) -> tuple[torch.Tensor, torch.Tensor]:
    """The textured tile framed in a ``size`` square: straight colour (C, H, W) and alpha
    (1, H, W), float32 (the tile's own frame, no rotation; :func:`render_tile_image`)."""

    pic = render_tile_image(mesh, V, texture, size=size, margin=0.02, band=None)
    return torch.from_numpy(pic.straight()), torch.from_numpy(pic.alpha)


def _logit_texture(tex: np.ndarray) -> torch.Tensor:
    y = np.clip((np.asarray(tex, dtype=np.float64) - 0.05) / 0.9, 1e-6, 1 - 1e-6)
    return torch.as_tensor(np.log(y / (1 - y)), dtype=torch.float32)


def _evaluation_optimizer(obj, guidance):
    """A TileOptimizer (batch 1, no augmentation) holding ``obj``'s tile and texture."""

    if isinstance(obj, TileOptimizer):
        cfg, guidance = obj.config, guidance if guidance is not None else obj.guidances
        theta, phi = obj.embedding.theta.detach(), obj.phi.detach()
        potential = None if obj.embedding.potential is None else obj.embedding.potential.detach()
        logits = obj.texture_logits.detach().cpu()
        lattice = obj.lattice_params.detach()
    else:
        cfg = getattr(obj, "config", None)
        if cfg is None and getattr(obj, "run_dir", None) is not None:
            cfg = OptimizeConfig.from_dict(json.loads((Path(obj.run_dir) /
                                                       "config.json").read_text()))
        if cfg is None:
            raise ValueError("tile_metrics: the result has neither .config nor a run_dir "
                             "with config.json; pass a TileOptimizer instead")
        theta = torch.as_tensor(obj.theta, dtype=torch.float64)
        potential = getattr(obj, "potential", None)
        phi = torch.tensor(float(obj.phi), dtype=torch.float64)
        logits = _logit_texture(obj.texture)
        group = getattr(obj, "group", None)
        lattice = None if group is None or not group.is_deformed else \
            lattice_params_from_matrix(group, group.linear)
    ev = TileOptimizer(dataclasses.replace(cfg, batch_size=1, augment=False,
                                           device="cpu"), guidance)
    with torch.no_grad():
        ev.embedding.theta.copy_(theta)
        if potential is not None and ev.embedding.potential is not None:
            ev.embedding.potential.copy_(torch.as_tensor(potential, dtype=torch.float64))
        ev.phi.copy_(phi)
        ev.texture_logits.copy_(logits)
        if lattice is not None:
            ev.lattice_params.copy_(lattice)
    return ev


def tile_metrics(obj, guidance=None, clip_prompt: str | None = None,
                 clip_model: str = DEFAULT_CLIP, size: int = 256) -> dict:
    """Every metric of this module for one tile.

    Parameters
    ----------
    obj : TileOptimizer or OptimizeResult
        A result needs its config (``result.config`` or ``run_dir/config.json``).
    guidance : Guidance, optional
        The guidance to score with; by default the optimiser's, or one built from the
        result's config.
    clip_prompt : str, optional
        Also compute ``clip_score`` (``nan`` when CLIP weights are not here; see
        :func:`clip_available` for the reason).
    size : int
        Pixels of the tile picture for the background fraction.

    Returns
    -------
    dict of str -> float | bool | int
        ``valid, flipped, overlap, gap, background_fraction, isoperimetric,
        rest_distance, log_area_min, log_area_max, log_area_std, angle_min, angle_max,
        loss`` and, for target guidances, ``iou, outside_target``; ``clip_score`` when asked.
    """
    ev = _evaluation_optimizer(obj, guidance)
    mesh, cfg = ev.mesh, ev.config
    with torch.no_grad():
        V = ev.vertices().detach().cpu().numpy()
        tex = ev.texture().detach().cpu().numpy()
    out = validity(mesh, ev.deformed_group(), V)
    # 1. Background: flat texture, or the fixed render background (white) when it was fixed.
    colour, alpha = tile_render(mesh, V, tex, size)
    fixed = None if cfg.random_background else 1.0
    out["background_fraction"] = background_fraction(colour, alpha, background=fixed)
    # 2. Intricacy of the outline and 3. distortion, both against the initial tile (the
    #    uniform-weight embedding the optimisation starts from).
    with torch.no_grad():
        V0 = ev.embedding(torch.zeros_like(ev.embedding.theta)).detach().cpu().numpy()
    P, P0 = V[mesh.boundary_loop], V0[mesh.boundary_loop]
    out["isoperimetric"] = isoperimetric_quotient(P)
    out["rest_distance"] = outline_distance(P, P0)
    out.update(distortion(V, V0, mesh.faces))
    # 4. Guidance fit: loss averaged over backgrounds; IoU and outside-target from alpha.
    g = ev.guidances[0]
    Vt = torch.as_tensor(V)
    losses, diag = [], {}
    with torch.no_grad():
        for b in EVAL_BACKGROUNDS:
            r = ev.render(Vt, textured=True, background=torch.full((1, cfg.channels), b))
            o = g(r.image, r.alpha)
            losses.append(float(o.loss))
            diag = o.diagnostics
        out["loss"] = float(np.mean(losses))
        if "iou" in diag:
            out["iou"] = float(diag["iou"])
        if hasattr(g, "resized"):
            m = g.resized(tuple(r.alpha.shape[-2:]), cfg.channels)[1]
            a = r.alpha
            out["outside_target"] = float((a * (1 - m)).sum() / a.sum().clamp_min(1e-8))
        if clip_prompt is not None:
            try:
                model, tok = load_clip(clip_model)
                white = alpha * colour + (1 - alpha)
                out["clip_score"] = clip_score(white[None], clip_prompt, model, tok)
            except ClipUnavailableError:
                out["clip_score"] = float("nan")
    return out


# ------------------------------------------------------------------------------ tables
#: Columns the reports show, in order, with short headers.
TABLE_COLUMNS = {"valid": "valid", "iou": "IoU", "outside_target": "outside",
                 "background_fraction": "bg frac", "isoperimetric": "4piA/P^2",
                 "rest_distance": "moved", "log_area_std": "logA std", "angle_min": "min ang",
                 "loss": "loss", "clip_score": "CLIP"}


def metrics_table(rows: dict, columns=None) -> str:
    """Plain-text table of ``rows`` (name -> :func:`tile_metrics` dict), one line a row.

    ``columns``: keys to show (default those of :data:`TABLE_COLUMNS` present in a row).
    """
    first = next(iter(rows.values()), {})
    keys = list(columns) if columns is not None else [k for k in TABLE_COLUMNS if any(
        k in r for r in rows.values())] or list(first)
    heads = [TABLE_COLUMNS.get(k, k) for k in keys]

    def cell(v):
        if isinstance(v, bool):
            return "yes" if v else "NO"
        if isinstance(v, float):
            return f"{v:.3f}"
        return "-" if v is None else str(v)

    body = [[str(name)] + [cell(r.get(k)) for k in keys] for name, r in rows.items()]
    widths = [max(len(x) for x in col) for col in zip([""] + heads, *body)]
    lines = ["  ".join(x.rjust(w) if i else x.ljust(w) for i, (x, w) in
                       enumerate(zip(row, widths))) for row in [[""] + heads] + body]
    return "\n".join(lines)


# ------------------------------------------------------------------------ outline fit
def procrustes_distance(tile_outline, target_outline, n: int = 120) -> float:
    """Outline distance of issue 8: both closed outlines resampled by arc length to ``n``
    points (counter-clockwise), the minimum over the ``n`` cyclic shifts and over
    similarities ``T`` (no reflection, closed form) of
    ``sum |T(u_i) - w_i|^2 / sum |w_i - mean(w)|^2``; 0 = the same shape.
    See :mod:`escherkit.fit.outline`."""

    return _pd(tile_outline, target_outline, n)


def run_picture_quality(run, picture=None) -> dict:
    """Slivers, texture stretch and (for a picture) the colour error of a saved run
    (:func:`escherkit.load_run`) against ``picture`` (a path, a shipped name or a
    :class:`~escherkit.guidance.image_target.Picture`; default the run's own target)."""
    out = mesh_quality(run.mesh, run.V, run.mesh.uv, run.texture.shape[1:])
    if picture is None and run.config.guidance.get("kind") == "image":
        picture = run.config.guidance["target"]
    if picture is None:
        return out
    pic = picture if isinstance(picture, Picture) else load_picture(picture)
    a = procrustes_align(run.V[run.mesh.boundary_loop], picture_outline(pic))
    c, s = math.cos(a["rotation"]), math.sin(a["rotation"])
    R = a["scale"] * np.array([[c, -s], [s, c]])
    img = np.concatenate([pic.image(), pic.coverage[None]], axis=0)
    out["colour_error"] = colour_error(run.mesh.faces, run.V, run.mesh.uv, run.texture, img,
                                       lambda p: p @ R.T + a["translation"])
    return out
