"""Pictures shipped with escherkit: the target pictures in ``targets/`` (grey drawings made
by ``make_targets.py``, shipped names) and colour pictures in ``pictures/`` (a Twemoji
graphic under CC BY 4.0, see ``pictures/LICENSE.md``; ``PICTURES_DIR / "tropical_fish.png"``).

The one resolver of shipped target names: :func:`target_names` and :func:`target_path`
(the guidance, the outline loader and the configs all ask here), and the one reader of a
target picture, :func:`escherkit.data.picture.load_picture` (numpy and PIL, no torch).
"""

from __future__ import annotations

import os
from pathlib import Path

TARGETS_DIR = Path(__file__).resolve().parent / "targets"
PICTURES_DIR = Path(__file__).resolve().parent / "pictures"

__all__ = ["PICTURES_DIR", "TARGETS_DIR", "target_names", "target_path"]


def target_names() -> list[str]:
    """Names of the shipped target pictures (e.g. ``"bird"``): the PNG files' stems."""
    return sorted(p.stem for p in TARGETS_DIR.glob("*.png"))


def target_path(name) -> Path | None:
    """The file of the shipped target ``name``, or None when ``name`` is not one (a
    path-like or a string naming an existing file is never taken for a name)."""
    if not isinstance(name, (str, os.PathLike)):
        return None
    name = os.fspath(name)
    if name in target_names():
        return TARGETS_DIR / f"{name}.png"
    return None
