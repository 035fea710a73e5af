import atexit
import os
import shutil
import signal
import tempfile

import numpy as np
import pytest
import torch

os.environ.setdefault("MPLBACKEND", "Agg")
# the fit's disk cache (escherkit.fit.setup_cache) in a folder of the test session's own,
# not the user's ~/.cache
if "ESCHERKIT_CACHE_DIR" not in os.environ:
    _cache = tempfile.mkdtemp(prefix="escherkit-test-cache-")
    os.environ["ESCHERKIT_CACHE_DIR"] = _cache
    atexit.register(shutil.rmtree, _cache, ignore_errors=True)
torch.set_num_threads(2)

import escherkit as ek  # noqa: E402

ALL_GROUPS = ek.group_names()


@pytest.fixture(params=ALL_GROUPS)
def group_name(request):
    return request.param


def random_theta(n_edges, sigma, seed):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(n_edges, generator=g, dtype=torch.float64) * sigma


def central_difference(f, P, h):
    """d f / d P by central differences, one coordinate of ``P`` (any shape) at a time,
    for a scalar function ``f`` of an array."""
    P = np.asarray(P, dtype=np.float64)
    num = np.zeros_like(P)
    for k in np.ndindex(P.shape):
        Q = P.copy()
        Q[k] += h
        up = f(Q)
        Q[k] -= 2 * h
        num[k] = (up - f(Q)) / (2 * h)
    return num


@pytest.fixture
def rng():
    return np.random.default_rng(0)


@pytest.fixture
def default_sigint():
    """Ctrl-C as an interactive Python has it (KeyboardInterrupt), whatever the suite was
    started from: a shell starts a background job with SIGINT ignored, and Python keeps
    that (``signal.SIG_IGN``), so a test of Ctrl-C would see nothing."""
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, previous)

