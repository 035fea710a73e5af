"""``python -m escherkit.reports``: the entry point; the code is in
:mod:`escherkit.experiments.reports` (importing this path gives that module)."""

import sys

from .experiments import reports as _impl

if __name__ == "__main__":
    sys.exit(_impl.main())
else:
    sys.modules[__name__] = _impl
