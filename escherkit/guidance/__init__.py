"""Guidance: losses on renders of the tile (Score Distillation Sampling, image targets).

Every guidance is a callable ``guidance(images, alpha=None) -> GuidanceOutput``
with ``images`` (B, C, H, W) in [0, 1] and ``alpha`` (B, 1, H, W) the tile's
coverage; see :mod:`escherkit.guidance.base`. Importing this package does not
import diffusers or transformers; :class:`SDSGuidance` and :func:`build_tiny_sd`
import them when called.

Wing ``guidance`` (above ``render``): imports only ``_optional`` and ``data`` of escherkit;
a new guidance goes here, with the same call protocol.
"""

from .base import Guidance, GuidanceOutput, LossGuidance
from .composite import CompositeTargetGuidance
from .image_target import ImageTargetGuidance, load_target, target_names
from .sds import SDSGuidance, WeightsNotFoundError
from .tiny import build_tiny_sd

__all__ = [
    "CompositeTargetGuidance",
    "Guidance",
    "GuidanceOutput",
    "ImageTargetGuidance",
    "LossGuidance",
    "SDSGuidance",
    "WeightsNotFoundError",
    "build_tiny_sd",
    "load_target",
    "target_names",
]
