"""The run's config (:class:`OptimizeConfig`, config.json) and the field checks shared by
the fit wing's configs (it and :class:`~escherkit.fit.escherize.FitConfig`).  No torch: a
config is made and checked (and a command's bad input refused) before torch is imported.

Each check returns the value (normalised where that is said) or raises one ValueError in
the package's one phrasing, ``"name: expected ..., got ..."``.  A bool is never taken for
a number (``True`` is an ``int`` in Python, never a step count or a rate in a config).
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

from ..data import target_names
from ..groups import get_group
from ..tile.mesh import MAX_RESOLUTION, MIN_RESOLUTION
from ..tile.tutte import WEIGHT_RANGE, weight_range_bounds

__all__ = ["LAPLACIANS", "LIMITS", "OUTLINE_KEYS", "TARGET_KINDS", "OptimizeConfig",
           "check_bool", "check_choice", "check_device", "check_int", "check_number",
           "check_weight_range", "config_dict", "legacy_config", "resolve_device"]


def _is_int(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def check_int(name: str, value, low: int = 0, high: int | None = None,
              what: str | None = None) -> int:
    """``value`` if it is an int in ``[low, high]`` (``high`` None: no upper limit).

    ``what`` replaces the phrase for the lower bound ("a positive int", "a non-negative
    int", "an int >= low"); above ``high`` the message is "expected at most high".
    """
    if not _is_int(value) or value < low:
        phrase = what or {1: "a positive int", 0: "a non-negative int"}.get(low,
                                                                            f"an int >= {low}")
        raise ValueError(f"{name}: expected {phrase}, got {value!r}")
    if high is not None and value > high:
        raise ValueError(f"{name}: expected at most {high}, got {value!r}")
    return value


def check_number(name: str, value, low: float | None = None, high: float | None = None,
                 low_open: bool = False) -> float:
    """``value`` as a float if it is a finite number in the interval from ``low`` to ``high``
    (closed, or open at ``low`` when ``low_open``; None: unbounded on that side)."""
    ok = _is_number(value) and math.isfinite(value)
    if ok and low is not None:
        ok = value > low if low_open else value >= low
    if ok and high is not None:
        ok = value <= high
    if not ok:
        if low is not None and high is not None:
            phrase = f"a number in {'(' if low_open else '['}{low:g}, {high:g}]"
        elif low is not None:
            phrase = f"a finite number {'>' if low_open else '>='} {low:g}"
        elif high is not None:
            phrase = f"a finite number <= {high:g}"
        else:
            phrase = "a finite number"
        raise ValueError(f"{name}: expected {phrase}, got {value!r}")
    return float(value)


def check_bool(name: str, value) -> bool:
    """``value`` if it is True or False (not 0, 1 or "yes")."""
    if not isinstance(value, bool):
        raise ValueError(f"{name}: expected True or False, got {value!r}")
    return value


def check_choice(name: str, value, choices) -> object:
    """``value`` if it is one of ``choices``."""
    if value not in choices:
        raise ValueError(f"{name}: expected one of {tuple(choices)}, got {value!r}")
    return value


def check_weight_range(value, name: str = "weight_range") -> tuple[float, float]:
    """``(lo, hi)`` as a tuple of floats, ``0 < lo < hi`` finite, from any pair (a JSON
    list included): the one type both configs hold."""
    if isinstance(value, (str, bytes)) or not hasattr(value, "__len__") or len(value) != 2:
        raise ValueError(f"{name}: expected two numbers (lo, hi), got {value!r}")
    if not all(_is_number(x) for x in value):
        raise ValueError(f"{name}: expected two numbers (lo, hi), got {value!r}")
    weight_range_bounds(value)  # 0 < lo < hi, finite
    return tuple(float(x) for x in value)


def config_dict(config) -> dict:
    """A config dataclass as a JSON-ready dict: its fields, tuples written as lists."""
    return {k: list(v) if isinstance(v, tuple) else v
            for k, v in dataclasses.asdict(config).items()}


# ------------------------------------------------------------------ the run's config
#: Keys of ``OptimizeConfig.guidance`` for the outline term beside any guidance:
#: ``"outline"`` a target outline (PNG, SVG, polygon text or shipped name), ``"outline_weight"``
#: its weight (default 1): the procrustes distance of the tile's boundary to it
#: (:func:`escherkit.fit.outline.procrustes_loss`, no rendering).
OUTLINE_KEYS = ("outline", "outline_weight")
#: Guidance kinds with a target picture: rendered in a fixed window scaled to its mask.
TARGET_KINDS = ("image", "composite")


LAPLACIANS = ("auto", "directed", "symmetric")
#: Upper limits of the size fields of OptimizeConfig (memory and time grow with them: a
#: render of 2048^2 pixels in a batch of 64 needs tens of GB).
LIMITS = {"mesh_resolution": MAX_RESOLUTION, "render_size": 2048, "batch_size": 64,
          "texture_size": 4096, "split": 16, "checkpoint_every": 10**9}


_DEVICE = re.compile(r"(cpu|cuda|mps|xpu|meta|hpu|mtia|xla|ipu|privateuseone)(:[0-9]+)?")


def check_device(device) -> str:
    """``device`` if it is ``"auto"`` or a torch device string (e.g. "cpu", "cuda:0"), else
    a ValueError.  Read without torch (a config is checked before torch is imported);
    whether the device exists on this machine is checked by
    :func:`resolve_device`."""
    if not isinstance(device, str):
        raise ValueError(f"device: expected a string such as 'auto', 'cpu' or 'cuda', got "
                         f"{device!r}")
    if device == "auto" or _DEVICE.fullmatch(device):
        return device
    raise ValueError(f"device: expected 'auto', 'cpu', 'cuda' or 'cuda:N' (a torch device), "
                     f"got {device!r}")


def resolve_device(device: str):
    """The torch device a run uses: ``"auto"`` is CUDA when available, else the CPU.

    Raises ValueError for a CUDA (or MPS) device that this machine does not have.  torch
    is imported here, when a device is resolved: checking a config needs no torch.
    """
    check_device(device)
    import torch

    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    dev = torch.device(device)
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            raise ValueError(f"device {device!r} was asked for, but CUDA is not available on "
                             "this machine; use device 'cpu' or 'auto'")
        if dev.index is not None and dev.index >= torch.cuda.device_count():
            raise ValueError(f"device {device!r}: this machine has "
                             f"{torch.cuda.device_count()} CUDA device(s)")
    elif dev.type == "mps" and not (getattr(torch.backends, "mps", None)
                                    and torch.backends.mps.is_available()):
        raise ValueError(f"device {device!r} was asked for, but MPS is not available")
    elif dev.type not in ("cpu", "cuda", "mps"):
        raise ValueError(f"device {device!r}: expected 'auto', 'cpu', 'cuda' or 'mps'")
    return dev


def _check_guidance_spec(spec, check_files: bool) -> None:
    """Check ``OptimizeConfig.guidance`` (its kind, and its target or prompt)."""
    kinds = ("image", "composite", "sds")
    if not isinstance(spec, dict) or "kind" not in spec:
        raise ValueError(f"guidance: expected a dict with a 'kind', got {spec!r}")
    kind = spec["kind"]
    if kind in TARGET_KINDS:
        target = spec.get("target")
        if not isinstance(target, (str, os.PathLike)) or not os.fspath(target):
            raise ValueError(f"guidance {kind!r} needs a 'target': a shipped target name or "
                             f"an image file, got {target!r}")
        if check_files:

            if os.fspath(target) not in target_names() and not \
                    Path(target).expanduser().is_file():
                raise ValueError(f"target: expected a shipped target name in "
                                 f"{target_names()} or an existing image file, got "
                                 f"{os.fspath(target)!r}")
    elif kind == "sds":
        prompt = spec.get("prompt")
        ok = isinstance(prompt, str) or (isinstance(prompt, list) and prompt and all(
            isinstance(p, str) for p in prompt))
        if not ok:
            raise ValueError(f"guidance 'sds' needs a 'prompt': a string or a list of "
                             f"strings, got {prompt!r}")
    elif not isinstance(kind, str):  # other kinds are checked by make_guidance
        raise ValueError(f"unknown guidance kind {kind!r}; expected one of {kinds}")


@dataclass
class OptimizeConfig:
    """Everything a run depends on (saved as ``config.json``; JSON-serialisable).

    The defaults are the paper's for SDS (batch 8, 6000 steps, learning rates 0.1 for
    theta and 0.01 for the texture, greyscale, random backgrounds, texture dropped in half
    of the steps).  ``guidance`` describes how to rebuild the guidance on resume, e.g.
    ``{"kind": "image", "target": "bird"}``, ``{"kind": "composite", "target": "bird"}``
    (the picture alone must match the target on a plain background) or
    ``{"kind": "sds", "prompt": "A dolphin"}``.

    ``lattice``: also optimise the group's area-preserving lattice map (shear and stretch
    for o, 2222; a stretch along the axes for the rectangular and rhombic groups; nothing
    for the others), at rate ``lr_lattice``.  Off by default (the paper keeps the lattice
    fixed); the escherize command turns it on.  ``weight_range``: ``(lo, hi)`` of the edge
    weights, ``0 < lo < hi`` (the paper's (0.05, 0.95) by default; any pair is taken and
    held as a tuple, written to config.json as a list).

    Every field is checked when the config is made (ValueError naming the field, what was
    expected and what was given).  Limits: ``mesh_resolution`` in [3, 256] (``make_mesh``),
    ``render_size`` <= 2048, ``batch_size`` <= 64, ``texture_size`` <= 4096, ``split``
    <= 16; learning rates finite and > 0; ``seed`` an int in [0, 2**63 - 8).  ``device``
    is ``"auto"`` (default: CUDA when available, else the CPU; stored as "auto", so a run
    folder resumes on another machine), ``"cpu"``, ``"cuda"`` or ``"cuda:N"``.  A
    ``target`` must be a shipped name or an existing file (``check_files=False`` skips
    that, e.g. to redraw a run whose target picture is elsewhere).
    """

    group: str = "632"
    guidance: dict = field(default_factory=lambda: {"kind": "image", "target": "bird"})
    mesh_resolution: int = 40
    render_size: int = 512
    batch_size: int = 8
    steps: int = 6000
    lr_theta: float = 0.1
    lr_texture: float = 0.01
    lr_phi: float = 0.01
    texture_size: int = 512
    rgb: bool = False
    random_background: bool = True
    texture_drop: float = 0.5
    equal_learning_rates: bool = False
    augment: bool = True
    optimize_geometry: bool = True
    split: int = 1
    internal_symmetry: bool = False
    laplacian: str = "auto"
    lattice: bool = False
    lr_lattice: float = 0.01
    weight_range: tuple = WEIGHT_RANGE
    seed: int = 0
    checkpoint_every: int = 200
    device: str = "auto"

    check_files: dataclasses.InitVar[bool] = True

    def __post_init__(self, check_files: bool = True):
        get_group(self.group)  # raises for an unknown name
        for name, cap in LIMITS.items():
            low = MIN_RESOLUTION if name == "mesh_resolution" else 1
            check_int(name, getattr(self, name), low, cap)
        check_int("steps", self.steps, 0)
        check_int("seed", self.seed, 0, 2**63 - 9, what="an int in [0, 2**63 - 8)")
        for name in ("lr_theta", "lr_texture", "lr_phi", "lr_lattice"):
            check_number(name, getattr(self, name), 0.0, low_open=True)
        check_number("texture_drop", self.texture_drop, 0.0, 1.0)
        for name in ("rgb", "random_background", "equal_learning_rates", "augment",
                     "optimize_geometry", "internal_symmetry", "lattice"):
            check_bool(name, getattr(self, name))
        check_choice("laplacian", self.laplacian, LAPLACIANS)
        check_device(self.device)
        _check_guidance_spec(self.guidance, check_files)
        self.weight_range = check_weight_range(self.weight_range)

    @property
    def channels(self) -> int:
        return 3 if self.rgb else 1

    def to_dict(self) -> dict:
        return config_dict(self)

    @classmethod
    def from_dict(cls, d: dict, check_files: bool = True) -> OptimizeConfig:
        """The config of a dict from :meth:`to_dict` (or config.json: its ``"format"`` key
        is dropped).  ``check_files=False``: do not require the target file to exist."""
        if not isinstance(d, dict):
            raise ValueError(f"config: expected a dict, got {type(d).__name__}")
        d = {k: v for k, v in d.items() if k != "format"}
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise ValueError(f"unknown config keys {sorted(unknown)}; expected {sorted(names)}")
        return cls(**d, check_files=check_files)

    def differences(self, other: OptimizeConfig, ignore=("steps", "checkpoint_every",
                                                          "device")) -> dict:
        a, b = self.to_dict(), other.to_dict()
        for x in (a, b):  # whether weights may be downloaded does not change a run
            x["guidance"] = {k: v for k, v in x["guidance"].items() if k != "local_files_only"}
        return {k: (a[k], b[k]) for k in a if k not in ignore and a[k] != b[k]}


def legacy_config(config_dict: dict) -> None:
    """Raise ``TypeError``/``ValueError`` unless ``config_dict`` is an escherkit config (for
    a config.json written before the run-folder format key; see
    :func:`escherkit.io.runfolder.read_config_dict`)."""
    OptimizeConfig.from_dict(config_dict, check_files=False)
