"""The guidance protocol: renders in, a scalar loss and a few diagnostics out.

The paper treats Score Distillation Sampling as a black box that turns renders
into a loss ("SDS serves as a blackbox. Any other differentiable loss can be
used"). Every guidance of escherkit therefore has one call signature::

    out = guidance(images, alpha=None)
    out.loss.backward()

Tensor contract
---------------
images : torch.Tensor, (B, C, H, W), float, values in [0, 1]
    Renders of the tile over a background; ``C`` is 1 (greyscale) or 3 (RGB).
    May require grad; the loss is differentiable with respect to it.
alpha : torch.Tensor, (B, 1, H, W), float in [0, 1], optional
    Coverage of the tile in each pixel (1 inside, 0 on the background). Text
    guidance (SDS) ignores it; silhouette guidance needs it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import torch

__all__ = ["Guidance", "GuidanceOutput", "LossGuidance", "check_images"]


@dataclass
class GuidanceOutput:
    """What a guidance returns.

    Attributes
    ----------
    loss : torch.Tensor
        Scalar (0-dim) tensor to minimise; differentiable with respect to the
        images (and alpha, where the guidance uses it).
    diagnostics : dict[str, float]
        Plain Python floats for logging (e.g. ``t``, ``grad_norm``, ``iou``).
    """

    loss: torch.Tensor
    diagnostics: dict[str, float] = field(default_factory=dict)


class Guidance:
    """Base class of guidances: a callable ``(images, alpha=None) -> GuidanceOutput``.

    Subclasses implement :meth:`__call__`; they hold configuration and any
    frozen model, never optimisation state.
    """

    def __call__(self, images: torch.Tensor, alpha: torch.Tensor | None = None) -> GuidanceOutput:
        raise NotImplementedError


class LossGuidance(Guidance):
    """Wrap any differentiable function of the renders as a guidance.

    Parameters
    ----------
    fn : callable
        ``fn(images) -> loss`` or, with ``uses_alpha=True``, ``fn(images, alpha) -> loss``;
        the loss must be a tensor with one element.
    uses_alpha : bool, default False
        Whether ``fn`` takes the coverage ``alpha`` as second argument.
    name : str, optional
        Key of the loss value in the diagnostics (default ``"loss"``).

    Examples
    --------
    >>> g = LossGuidance(lambda x: (x - 0.5).square().mean())
    >>> out = g(torch.rand(2, 1, 8, 8))
    >>> out.loss.ndim
    0
    """

    def __init__(
        self,
        fn: Callable[..., torch.Tensor],
        uses_alpha: bool = False,
        name: str = "loss",
    ):
        if not callable(fn):
            raise TypeError(f"LossGuidance expects a callable, got {type(fn).__name__}")
        self.fn = fn
        self.uses_alpha = uses_alpha
        self.name = name

    def __call__(self, images: torch.Tensor, alpha: torch.Tensor | None = None) -> GuidanceOutput:
        check_images(images)
        if self.uses_alpha:
            if alpha is None:
                raise ValueError("this LossGuidance uses alpha: expected alpha (B,1,H,W), got None")
            loss = self.fn(images, alpha)
        else:
            loss = self.fn(images)
        if not isinstance(loss, torch.Tensor) or loss.numel() != 1:
            got = tuple(loss.shape) if isinstance(loss, torch.Tensor) else type(loss).__name__
            raise ValueError(f"fn: expected a function returning a one-element tensor, got {got}")
        loss = loss.reshape(())
        return GuidanceOutput(loss=loss, diagnostics={self.name: float(loss.detach())})


def check_images(images: torch.Tensor, alpha: torch.Tensor | None = None) -> None:
    """Raise ``ValueError`` unless ``images`` (and ``alpha``) follow the tensor contract.

    Parameters
    ----------
    images : torch.Tensor
        Expected (B, C, H, W) floating point with C in {1, 3}.
    alpha : torch.Tensor, optional
        Expected (B, 1, H, W) floating point, same B, H, W as ``images``.
    """
    if not isinstance(images, torch.Tensor):
        raise ValueError(f"expected images as a torch.Tensor, got {type(images).__name__}")
    if images.ndim != 4 or images.shape[1] not in (1, 3):
        raise ValueError(
            f"expected images of shape (B, C, H, W) with C in (1, 3), got {tuple(images.shape)}"
        )
    if not images.is_floating_point():
        raise ValueError(f"expected floating point images, got {images.dtype}")
    if alpha is not None:
        b, _, h, w = images.shape
        if not isinstance(alpha, torch.Tensor) or tuple(alpha.shape) != (b, 1, h, w):
            got = tuple(alpha.shape) if isinstance(alpha, torch.Tensor) else type(alpha).__name__
            raise ValueError(f"expected alpha of shape {(b, 1, h, w)}, got {got}")
