"""Old module paths of escherkit 0.1, kept for one release as aliases that warn.

The library moved into wings (``escherkit.tile``, ``escherkit.fit``, ...). Each old flat
module (``escherkit.optimize``, ``escherkit.checks``, ...) is made on import by a finder
installed from ``escherkit/__init__``: a stand-in that warns (DeprecationWarning), says
where its code went and forwards every name there. No file stands for it.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import sys
import types
import warnings

# old flat module -> its home now
MOVED = {
    "checks": "tile.checks", "embedding": "tile.embedding", "inverse": "tile.inverse",
    "mesh": "tile.mesh", "lattice": "groups.lattice",
    "atomic": "io.atomic", "runfolder": "io.runfolder",
    "optimize": "fit.optimize", "escherize": "fit.escherize", "outline": "fit.outline",
    "runs": "fit.runs",
    "tiling": "pictures.tiling", "export": "pictures.export", "display": "pictures.display",
    "sweep": "experiments.sweep", "baselines": "experiments.baselines",
}


class _Forwarding(types.ModuleType):
    """A module that forwards attribute reads to its new home; called like the function of
    its own name where the new module has one (importing ``escherkit.optimize`` rebinds
    the package's ``optimize`` attribute, the function, to this module)."""

    def __getattr__(self, name):
        target = self.__dict__.get("_target")
        if target is None or name.startswith("__"):
            raise AttributeError(name)
        return getattr(target, name)

    def __dir__(self):
        return sorted(set(dir(self.__dict__.get("_target"))))

    def __call__(self, *args, **kwargs):
        short = self.__name__.rpartition(".")[2]
        fn = getattr(self.__dict__["_target"], short, None)
        if not callable(fn) or isinstance(fn, types.ModuleType):
            raise TypeError(f"module {self.__name__!r} is not callable")
        return fn(*args, **kwargs)


class _OldPaths(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    def __init__(self, package: str):
        self.package = package

    def find_spec(self, fullname, path=None, target=None):
        head, _, short = fullname.rpartition(".")
        if head != self.package or short not in MOVED:
            return None
        return importlib.machinery.ModuleSpec(fullname, self)

    def create_module(self, spec):
        return _Forwarding(spec.name)

    def exec_module(self, module):
        new = f"{self.package}.{MOVED[module.__name__.rpartition('.')[2]]}"
        warnings.warn(f"{module.__name__} moved to {new}; the old path works for one "
                      f"release (import from {new}, or use the names on escherkit)",
                      DeprecationWarning, stacklevel=2)
        module.__dict__["_target"] = importlib.import_module(new)
        module.__doc__ = f"Deprecated path: moved to {new}."


def install(package: str) -> None:
    """Let ``import package.<old name>`` work (with a warning) for every moved module."""
    if not any(isinstance(f, _OldPaths) and f.package == package for f in sys.meta_path):
        sys.meta_path.append(_OldPaths(package))
