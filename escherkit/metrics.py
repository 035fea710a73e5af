"""``escherkit.metrics``: the public name of :mod:`escherkit.experiments.metrics`
(importing this path gives that module)."""

import sys

from .experiments import metrics as _impl

sys.modules[__name__] = _impl
