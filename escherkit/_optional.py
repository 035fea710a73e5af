"""Optional dependencies: import them lazily, and say which extra installs a missing one.

The core package (offline escherization, tiles, tilings, PNG/SVG/OBJ export) needs only
the packages of ``[project] dependencies``; the rest come with extras::

    pip install "escherkit[sds]"        # diffusers, transformers: text-guided generation
    pip install "escherkit[notebooks]"  # papermill, nbconvert, ipywidgets, ...: reports
    pip install "escherkit[print]"      # pyvista: STL solids and 3D pictures
    pip install "escherkit[all]"
"""

from __future__ import annotations

import importlib
import os
import sys
from types import ModuleType

#: extra -> the import names it provides (pyproject.toml lists the distributions)
EXTRAS = {
    "sds": ("diffusers", "transformers", "huggingface_hub", "tokenizers"),
    "notebooks": ("papermill", "nbformat", "nbconvert", "nbclient", "ipykernel", "ipywidgets",
                  "IPython", "jupyter_client"),
    "print": ("pyvista", "vtk"),
    "cluster": ("ray", "pandas"),
}


class MissingExtraError(ImportError):
    """An optional dependency is not installed; the message names the extra to install."""

    def __init__(self, module: str, extra: str, purpose: str | None = None):
        self.module, self.extra = module, extra
        need = f"{purpose} needs" if purpose else "this needs"
        super().__init__(
            f"{need} the optional package {module!r}, which is not installed: "
            f"install the extra with `pip install \"escherkit[{extra}]\"` "
            f"(or `pip install \"escherkit[all]\"`)", name=module)


def require(module: str, extra: str, purpose: str | None = None) -> ModuleType:
    """Import ``module`` (e.g. ``"diffusers"`` or ``"papermill"``) and return it.

    Raises :class:`MissingExtraError` (an ImportError) naming ``extra`` when the module's
    top-level package is not installed; an ImportError from inside an installed package
    (a broken install) is passed on unchanged.
    """
    if extra not in EXTRAS:
        raise ValueError(f"extra: expected one of {sorted(EXTRAS)}, got {extra!r}")
    top = module.split(".")[0]
    if module == "pyvista" or top == "vtk":
        headless_vtk()
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as exc:
        if exc.name is not None and exc.name.split(".")[0] != top:
            raise  # a dependency of an installed package is missing: not ours to rename
        raise MissingExtraError(top, extra, purpose) from None


def headless_vtk() -> None:
    """On Linux without a display, make VTK render off screen with EGL directly.

    VTK otherwise first tries X and prints a "bad X server connection" warning before it
    falls back to EGL. A choice already made in ``VTK_DEFAULT_OPENGL_WINDOW`` is kept.
    """
    if (sys.platform.startswith("linux") and not os.environ.get("DISPLAY")
            and not os.environ.get("WAYLAND_DISPLAY")):
        os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
