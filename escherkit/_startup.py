"""The command line's start-up, made shorter (imported first by :mod:`escherkit.cli`).

SciPy's sparse module, on import, copies numpy's namespace into its array-API layer and
asks ``hasattr`` of every name ``dir(numpy)`` lists.  Two of those names are numpy's
lazily imported submodules ``numpy.f2py`` (the Fortran wrapper generator) and
``numpy.testing``, which escherkit never uses; asking for them imports them: about 0.07 s
of the command's 0.4 s of imports here.  :func:`defer_numpy_extras` puts them in place
as lazy modules (``importlib.util.LazyLoader``): the names exist, and a module runs its
code the first time one of its attributes is read, so any later use of them is the same
as before.  A submodule already imported (a test process, a notebook) is left alone.
"""

from __future__ import annotations

import importlib.util
import sys

__all__ = ["DEFERRED", "defer_numpy_extras"]

DEFERRED = ("numpy.f2py", "numpy.testing")
"""numpy's submodules that SciPy's import touches and the command line never uses."""


def defer_numpy_extras(names=DEFERRED) -> list[str]:
    """Put each of ``names`` (numpy submodules not yet imported) in place as a lazy
    module; the names so deferred (none where numpy cannot say where they are)."""
    import numpy

    done = []
    for name in names:
        attr = name.rsplit(".", 1)[1]
        if name in sys.modules or attr in vars(numpy):
            continue
        try:
            spec = importlib.util.find_spec(name)
        except (ImportError, ValueError):
            continue
        if spec is None or spec.loader is None:
            continue
        spec.loader = importlib.util.LazyLoader(spec.loader)
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)     # (lazy: runs on the first attribute read)
        # bound on numpy as an import binds it, so that numpy's __getattr__ (which would
        # import it now) is not asked
        setattr(numpy, attr, module)
        done.append(name)
    return done


defer_numpy_extras()
