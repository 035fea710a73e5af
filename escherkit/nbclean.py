"""``python -m escherkit.nbclean``: the entry point; the code is in
:mod:`escherkit.experiments.nbclean` (importing this path gives that module)."""

import sys

from .experiments import nbclean as _impl

if __name__ == "__main__":
    sys.exit(_impl.main())
else:
    sys.modules[__name__] = _impl
