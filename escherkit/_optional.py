"""Optional dependencies: import them lazily, and say which extra installs a missing one.

The core package (offline escherization, tiles, tilings, PNG/SVG/OBJ export) needs only
the packages of ``[project] dependencies``; the rest come with extras, installed from
where escherkit itself comes from (:func:`install_command` says how)::

    pip install ".[sds]"        # from a checkout: diffusers, transformers (SDS)
    pip install ".[notebooks]"  # papermill, nbconvert, ipywidgets, ...: reports
    pip install ".[print]"      # pyvista: STL solids and 3D pictures
    pip install ".[all]"
"""

from __future__ import annotations

import importlib
import importlib.metadata
import json
import os
import sys
from pathlib import Path
from types import ModuleType
from urllib.parse import unquote, urlparse

#: extra -> the import names it provides (pyproject.toml lists the distributions)
EXTRAS = {
    "sds": ("diffusers", "transformers", "huggingface_hub", "tokenizers"),
    "notebooks": ("papermill", "nbformat", "nbconvert", "nbclient", "ipykernel", "ipywidgets",
                  "IPython", "jupyter_client", "latex2mathml"),
    "print": ("pyvista", "vtk"),
    "cluster": ("ray", "pandas"),
}


PACKAGE_DIR = Path(__file__).resolve().parent


def _checkout_root() -> Path | None:
    """The source checkout this package runs from (its ``pyproject.toml`` beside the
    package, an editable install included), or None for an installed copy."""
    root = PACKAGE_DIR.parent
    toml = root / "pyproject.toml"
    try:
        if toml.is_file() and 'name = "escherkit"' in toml.read_text():
            return root
    except OSError:
        pass
    return None


def _installed_from() -> str | None:
    """Where pip installed this copy from (PEP 610 ``direct_url.json``): a local folder or
    wheel that still exists, else None (an index, or unknown)."""
    try:
        dist = importlib.metadata.distribution("escherkit")
        if Path(str(dist.locate_file("escherkit"))).resolve() != PACKAGE_DIR:
            return None  # the metadata of another copy
        info = json.loads(dist.read_text("direct_url.json") or "null")
    except (importlib.metadata.PackageNotFoundError, OSError, ValueError):
        return None
    url = urlparse(info.get("url", "")) if isinstance(info, dict) else None
    if url is None or url.scheme != "file":
        return None
    path = Path(unquote(url.path))
    return str(path) if path.exists() else None


def install_command(extra: str) -> str:
    """The pip command that adds ``extra`` to this escherkit.

    escherkit is not on a package index: from a checkout it is ``pip install ".[extra]"``
    (the checkout's path when the current folder is elsewhere); an installed copy is
    named by the folder or wheel pip installed it from, when pip recorded one, else by
    the package name (e.g. for an index of your own).
    """
    root = _checkout_root()
    if root is not None:
        try:
            here = Path.cwd().resolve() == root
        except OSError:
            here = False
        where = "." if here else str(root)
    else:
        where = _installed_from() or "escherkit"
    return f'pip install "{where}[{extra}]"'


class MissingExtraError(ImportError):
    """An optional dependency is not installed; the message names the extra to install."""

    def __init__(self, module: str, extra: str, purpose: str | None = None):
        self.module, self.extra = module, extra
        need = f"{purpose} needs" if purpose else "this needs"
        super().__init__(
            f"{need} the optional package {module!r}, which is not installed: "
            f"install the extra with `{install_command(extra)}` "
            f"(or `{install_command('all')}`)", name=module)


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
