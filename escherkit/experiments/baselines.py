"""The paper's baselines (Fig. "Baseline comparisons"), with the same guidances as ours.

- **OTE + guidance**: the Orbifold Tutte Embedding with fixed uniform weights (the rest
  mesh: a valid but arbitrary tile) and only its texture optimised,
  :func:`ote_baseline`;
- **tiled image**: a square image optimised through a ``grid x grid`` tiling of itself,
  scored on random crops, :func:`tiled_image_baseline`. With SDS any crop may show the
  object anywhere; offline, the crop must match the target picture composited on a
  plain background at the best circular shift (:func:`tiled_target_loss`), so the
  loss, like SDS, does not care where the object sits;
- **prompt only**: Stable Diffusion asked for a tiling by prompt engineering (the
  paper's list, :data:`PROMPT_ENGINEERING`), :func:`prompt_only`; it needs weights and
  otherwise returns a "skipped: ..." message.
"""

from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass, field

import numpy as np
import torch

from .._optional import require
from ..fit.optimize import OptimizeConfig, OptimizeResult, optimize
from ..guidance import ImageTargetGuidance
from ..guidance.base import LossGuidance
from ..guidance.composite import plain_background
from ..guidance.sds import DEFAULT_MODEL, WeightsNotFoundError, resolve_model_folder
from .metrics import background_fraction

__all__ = [
    "PROMPT_ENGINEERING", "PromptOnlyResult", "TiledImageResult", "best_circular_shift",
    "ote_baseline", "ote_config", "prompt_only", "prompts_for", "tiled_image_baseline",
    "tiled_image_metrics", "tiled_target_loss",
]

#: The paper's "prompt engineering" attempts (appendix "Comparisons"); ``{x}`` is the object.
PROMPT_ENGINEERING = (
    "a {x}",
    "a children's book illustration of a {x}",
    "An Escher drawing of a children's book illustration of a {x}",
    "An Escher tiling of a children's book illustration of a {x}",
    "An Escher pattern of a children's book illustration of a {x}",
    "An Escherization of a children's book illustration of a {x}",
    "An Escher-like drawing of a children's book illustration of a {x}",
    "An Escher-like tiling of a children's book illustration of a {x}",
    "An Escher-like pattern of a children's book illustration of a {x}",
    "An Escher-like image of a children's book illustration of a {x}",
    "An Escher-like picture of a children's book illustration of a {x}",
    "a children's book illustration of a {x} in the style of Escher",
    "An image composed of the repetition of a children's book illustration of a {x}",
    "An image composed of the repetition of a children's book illustration of a {x}just like "
    "Escher drawings in the metamorphosis series.",
    "An image composed of the repetition of a children's book illustration of a  {x}just like "
    "Escher drawings.",
    "An image composed of the repetition of a children's book illustration of a  {x} in the "
    "style of Escher",
    "An image composed of the repetition of a children's book illustration of a  {x} in the "
    "style of Escher. There should be no gaps nor overlaps.",
    "An image composed of the repetition of a children's book illustration of a {x}. There "
    "should be no gaps nor overlaps.",
    "An image composed of the repetition of a children's book illustration of a {x}. There "
    "should be no gaps nor overlaps. The object is always the same in all repetitions",
    "An image made by repeating a children's book illustration of a {x} with translations in "
    "such a way that there is no gaps nor overlaps. It is always the same object.",
    "An image made by repeating a children's book illustration of a {x} with translations in "
    "such a way that there is no gaps nor overlaps. It is always the same object. The style "
    "is Escher-like.",
    "An Escher drawing of a {x}",
    "An Escher tiling of a {x}",
    "An Escher pattern of a {x}",
    "An Escherization of a {x}",
    "An Escher-like drawing of a {x}",
    "An Escher-like tiling of a {x}",
    "An Escher-like pattern of a {x}",
    "An Escher-like image of a {x}",
    "An Escher-like picture of a {x}",
    "a {x} in the style of Escher",
    "An image composed of the repetition of a {x}",
    "An image composed of the repetition of a {x} just like Escher drawings in the "
    "metamorphosis series.",
    "An image composed of the repetition of a {x} just like Escher drawings.",
    "An image composed of the repetition of a {x} in the style of Escher",
    "An image composed of the repetition of a {x} in the style of Escher. There should be no "
    "gaps nor overlaps.",
    "An image composed of the repetition of a {x}. There should be no gaps nor overlaps.",
    "An image composed of the repetition of a {x}. There should be no gaps nor overlaps. The "
    "object is always the same in all repetitions",
    "An image made by repeating a {x} with translations in such a way that there is no gaps "
    "nor overlaps. It is always the same object.",
    "An image made by repeating a {x} with translations in such a way that there is no gaps "
    "nor overlaps. It is always the same object. The style is Escher-like.",
)


# ------------------------------------------------------------------------- OTE + guidance
def ote_config(config: OptimizeConfig) -> OptimizeConfig:
    """``config`` with the geometry frozen at uniform weights (texture-only optimisation)."""
    return dataclasses.replace(config, optimize_geometry=False)


def ote_baseline(config: OptimizeConfig, guidance=None, out_dir=None,
                 **kwargs) -> OptimizeResult:
    """"OTE + guidance": optimise only the texture of the uniform-weight Orbifold Tutte tile.

    ``kwargs`` go to :func:`escherkit.fit.optimize` (e.g. ``overwrite=True``).
    """
    return optimize(ote_config(config), guidance=guidance, out_dir=out_dir, **kwargs)


# ---------------------------------------------------------------------------- tiled image
def _corr(f: torch.Tensor, g: torch.Tensor) -> torch.Tensor:
    """Circular correlation ``c[s] = sum_p f(p) g(p - s)`` over the last two axes."""
    return torch.fft.ifft2(torch.fft.fft2(f) * torch.conj(torch.fft.fft2(g))).real


def best_circular_shift(x: torch.Tensor, target: torch.Tensor,
                        mask: torch.Tensor) -> tuple[int, int]:
    """Shift ``(dy, dx)`` of the target (``torch.roll``) that composited on the best plain
    background fits ``x`` with the least squared error.

    Parameters
    ----------
    x : torch.Tensor
        (C, H, W) image.
    target : torch.Tensor
        (C, H, W) target picture.
    mask : torch.Tensor
        (1, H, W) target mask in [0, 1].

    Notes
    -----
    For every shift ``s`` at once (FFT correlations): the error inside the shifted mask
    ``sum m_s (x - t_s)^2`` plus, per channel, the variance term of the best plain colour
    outside it, ``sum (1 - m_s) x^2 - (sum (1 - m_s) x)^2 / sum (1 - m_s)``.
    """
    x, t, m = (a.detach().to(torch.float64) for a in (x, target, mask))
    n = float(x.shape[-1] * x.shape[-2])
    inside = _corr(x * x, m) - 2 * _corr(x, t * m) + (t * t * m).sum(dim=(-2, -1), keepdim=True)
    n_out = n - float(m.sum())
    s1 = x.sum(dim=(-2, -1), keepdim=True) - _corr(x, m)
    s2 = (x * x).sum(dim=(-2, -1), keepdim=True) - _corr(x * x, m)
    outside = s2 - s1 * s1 / max(n_out, 1e-8)
    err = (inside + outside).sum(dim=0)
    k = int(torch.argmin(err))
    return k // err.shape[-1], k % err.shape[-1]


def tiled_target_loss(target, size: int, channels: int = 1) -> LossGuidance:
    """Loss of square crops (B, C, size, size): the target at ``size`` px composited on the
    best plain background, placed at the best circular shift (:func:`best_circular_shift`),
    mean squared error. ``target`` is an :class:`ImageTargetGuidance` or a target name."""

    g = target if hasattr(target, "resized") else ImageTargetGuidance(target)
    t, m = g.resized((size, size), channels)

    def loss(images: torch.Tensor) -> torch.Tensor:
        if tuple(images.shape[-2:]) != (size, size) or images.shape[1] != channels:
            raise ValueError(f"expected crops (B, {channels}, {size}, {size}), got "
                             f"{tuple(images.shape)}")
        terms = []
        for x in images:
            dy, dx = best_circular_shift(x, t[0], m[0])
            ts, ms = torch.roll(t, (dy, dx), (-2, -1)), torch.roll(m, (dy, dx), (-2, -1))
            c = plain_background(x[None], ts, ms)[:, :, None, None]
            terms.append((x[None] - (ms * ts + (1 - ms) * c)).square().mean())
        return torch.stack(terms).mean()

    return LossGuidance(loss, name="loss")


@dataclass
class TiledImageResult:
    """A square tile optimised through its own tiling.

    ``image`` (C, S, S) in [0, 1]; ``target``: the target guidance; ``history`` rows with
    ``step`` and ``loss``; ``shift``: where the target sits (``torch.roll`` of the target).
    """

    image: np.ndarray
    target: ImageTargetGuidance
    history: list = field(default_factory=list)
    shift: tuple[int, int] = (0, 0)
    grid: int = 5

    def tiling(self, n: int | None = None) -> np.ndarray:
        """(n S, n S, 3) float picture of ``n x n`` copies (default ``grid``)."""
        n = self.grid if n is None else n
        img = np.tile(self.image, (1, n, n))
        img = np.repeat(img, 3, axis=0) if img.shape[0] == 1 else img
        return np.moveaxis(img, 0, -1)


def tiled_image_baseline(target="bird", size: int = 64, steps: int = 300, lr: float = 0.05,
                         grid: int = 5, batch_size: int = 1, channels: int = 1,
                         seed: int = 0) -> TiledImageResult:
    """"Tiled image": optimise a ``size`` px square through a ``grid x grid`` tiling.

    Numbered steps per iteration: (1) the image is ``0.05 + 0.9 sigmoid(logits)`` (the
    texture's parameterisation); (2) it is repeated ``grid x grid`` times; (3) a random
    ``size x size`` crop (any offset, so across the seams) per batch item; (4) the crops'
    loss (:func:`tiled_target_loss`), Adam on the logits.
    """
    if grid < 2:
        raise ValueError(f"grid: expected at least 2, got {grid}")

    g = target if hasattr(target, "resized") else ImageTargetGuidance(target)
    guidance = tiled_target_loss(g, size, channels)
    gen = torch.Generator().manual_seed(seed)
    logits = torch.nn.Parameter(0.02 * torch.randn(channels, size, size, generator=gen))
    opt = torch.optim.Adam([logits], lr=lr)
    history = []
    for step in range(steps):
        opt.zero_grad(set_to_none=True)
        image = 0.05 + 0.9 * torch.sigmoid(logits)
        big = image.repeat(1, grid, grid)
        off = torch.randint(0, (grid - 1) * size, (batch_size, 2), generator=gen)
        crops = torch.stack([big[:, i:i + size, j:j + size] for i, j in off.tolist()])
        out = guidance(crops)
        out.loss.backward()
        opt.step()
        history.append({"step": step + 1, "loss": float(out.loss.detach())})
    with torch.no_grad():
        image = 0.05 + 0.9 * torch.sigmoid(logits)
    t, m = g.resized((size, size), channels)
    shift = best_circular_shift(image, t[0], m[0])
    return TiledImageResult(image.numpy(), g, history, shift, grid)


def tiled_image_metrics(res: TiledImageResult, size: int = 256) -> dict:
    """The metrics of :func:`escherkit.metrics.tile_metrics` that a square image has.

    The tile is the whole square (valid, isoperimetric quotient pi/4, at distance 0 from
    the basic square, no distortion); its "silhouette" is where it differs from the
    fitted plain background by more than 0.1, compared with the target placed at the
    best shift; ``outside_target`` is the share of the square outside that target. The
    background fraction is measured on the image resized to ``size`` px, as for meshes.
    """
    x = torch.as_tensor(res.image, dtype=torch.float32)
    C, S = x.shape[0], x.shape[-1]
    t, m = res.target.resized((S, S), C)
    ms = torch.roll(m[0], res.shift, (-2, -1))
    ts = torch.roll(t[0], res.shift, (-2, -1))
    c = plain_background(x[None], ts[None], ms[None])[0][:, None, None]
    fg = ((x - c).abs() > 0.1).any(dim=0)
    tm = ms[0] > 0.5
    iou = float((fg & tm).sum()) / max(float((fg | tm).sum()), 1.0)
    # the background fraction at the resolution tile_metrics uses (its window is in pixels)
    big = torch.nn.functional.interpolate(x[None], size=(size, size), mode="bilinear",
                                          align_corners=False)[0]
    bg = background_fraction(big, torch.ones(1, size, size))
    loss = float((x - (ms * ts + (1 - ms) * c)).square().mean())
    return {"valid": True, "flipped": 0, "overlap": 0.0, "gap": 0.0,
            "background_fraction": bg, "isoperimetric": math.pi / 4, "rest_distance": 0.0,
            "log_area_min": 0.0, "log_area_max": 0.0, "log_area_std": 0.0,
            "angle_min": 90.0, "angle_max": 90.0, "loss": loss, "iou": iou,
            "outside_target": float((1 - ms).mean())}


# ---------------------------------------------------------------------------- prompt only
def prompts_for(obj: str, templates=PROMPT_ENGINEERING) -> list[str]:
    """The prompt-engineering list with ``{x}`` replaced by ``obj`` (e.g. ``"penguin"``)."""
    return [p.format(x=obj) for p in templates]


@dataclass
class PromptOnlyResult:
    """Images from Stable Diffusion asked for a tiling, or why there are none.

    ``skipped`` is ``None`` when images were made, else a message "skipped: ...".
    """

    prompts: list
    images: list = field(default_factory=list)
    skipped: str | None = None


def prompt_only(obj: str = "penguin", model: str | os.PathLike | None = None,
                prompts=None, steps: int = 25, size: int = 512, guidance_scale: float = 7.5,
                seed: int = 0, device: str = "cpu") -> PromptOnlyResult:
    """"Prompt + diffusion": sample Stable Diffusion for each prompt (no tiling guarantee).

    Parameters
    ----------
    obj : str
        The object ``{x}`` of :data:`PROMPT_ENGINEERING`.
    model : str or os.PathLike, optional
        A diffusers folder or a hub id in the local cache; default
        :data:`escherkit.guidance.sds.DEFAULT_MODEL`. Never downloaded.
    prompts : list of str, optional
        Default: all of :func:`prompts_for` ``(obj)``.

    Returns
    -------
    PromptOnlyResult
        With ``skipped = "skipped: no Stable Diffusion weights found (...)"`` when the
        weights are not on this machine.
    """

    prompts = list(prompts) if prompts is not None else prompts_for(obj)
    name = os.fspath(model) if model is not None else DEFAULT_MODEL
    try:
        folder = resolve_model_folder(name, local_files_only=True)
    except WeightsNotFoundError as exc:
        first = str(exc).splitlines()[0]
        return PromptOnlyResult(prompts, [], f"skipped: no Stable Diffusion weights found "
                                             f"({first})")
    StableDiffusionPipeline = require("diffusers", extra="sds",
                                      purpose="the prompt-only baseline").StableDiffusionPipeline
    pipe = StableDiffusionPipeline.from_pretrained(folder, safety_checker=None,
                                                   requires_safety_checker=False)
    pipe = pipe.to(device)
    pipe.set_progress_bar_config(disable=True)
    images = []
    for i, p in enumerate(prompts):
        gen = torch.Generator(device).manual_seed(seed + i)
        out = pipe(p, num_inference_steps=steps, height=size, width=size,
                   guidance_scale=guidance_scale, generator=gen, output_type="np")
        images.append(np.asarray(out.images[0], dtype=np.float32))
    return PromptOnlyResult(prompts, images, None)
