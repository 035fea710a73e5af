"""A disk cache of what the outline fit makes once per group and mesh resolution.

Every ``escherkit escherize`` is a new process, and each of its worker processes needs
the meshes of the groups it fits: the regular triangulation (:func:`~escherkit.tile.
mesh.make_mesh`), the affine space of tileable boundaries (its null space, an SVD) and
the fill-reducing ordering of the Tutte system (METIS and minimum degree, each tried by
a factorisation).  They depend only on the group, the resolution and the code, so they
are kept on disk after the first time, one ``.npz`` per group and resolution (about 0.1
MB at the fit's resolutions; none above :data:`MAX_BYTES`), and read back in a
millisecond: the same arrays, so the same fit bit for bit.

- **Where**: ``$ESCHERKIT_CACHE_DIR``, else ``$XDG_CACHE_HOME/escherkit``, else
  ``~/.cache/escherkit``; ``ESCHERKIT_CACHE_DIR=off`` (or empty) turns the cache off.
- **Which code**: a file's name holds a key of the escherkit files that make what it
  holds (``tile/``, ``groups/``, ``fit/escherize.py``) and of the numpy, SciPy and pymetis
  versions: changed code or libraries read none of the old files (and a new file removes
  its group's files of other keys).
- **Safe**: files are read with ``allow_pickle=False`` (no code runs) and checked; one
  that is unreadable or does not fit is ignored and made anew.  Files are written to a
  temporary name and renamed, so a reader never sees half a file; a folder that cannot be
  written to leaves the fit as it is, without the cache.
"""

from __future__ import annotations

import functools
import hashlib
import os
import tempfile
import zipfile
from pathlib import Path

import numpy as np

__all__ = ["CACHE_ENV", "cache_dir", "load", "store"]

CACHE_ENV = "ESCHERKIT_CACHE_DIR"
"""The environment variable that names the cache's folder (``off`` or empty: no cache)."""

_FORMAT = 1
_OFF = ("", "0", "off", "none", "false", "no")


def cache_dir() -> Path | None:
    """The cache's folder, or None when the cache is off (see the module docs)."""
    given = os.environ.get(CACHE_ENV)
    if given is not None:
        return None if given.strip().lower() in _OFF else Path(given).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "escherkit"


@functools.cache
def code_key() -> str:
    """A digest of the code and libraries that make what the cache holds."""
    import scipy

    root = Path(__file__).resolve().parent.parent
    files = sorted([*(root / "tile").glob("*.py"), *(root / "groups").glob("*.py"),
                    root / "fit" / "escherize.py", Path(__file__).resolve()])
    h = hashlib.sha256(f"format {_FORMAT}".encode())
    for f in files:
        h.update(f.name.encode() + b"\0" + f.read_bytes() + b"\0")
    h.update(f"numpy {np.__version__} scipy {scipy.__version__} pymetis {_metis_version()}"
             .encode())
    return h.hexdigest()[:16]


def _metis_version() -> str:
    """pymetis's version, from its installed metadata where there is some (a worker
    process then need not import it: 0.01 s), else from the module; "none" without it."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("pymetis")
    except (PackageNotFoundError, ValueError):
        pass
    try:
        import pymetis
    except ImportError:
        return "none"
    return getattr(pymetis, "__version__", None) or str(getattr(pymetis, "version", "?"))


def _path(folder: Path, group: str, resolution: int, faces: int = 0) -> Path:
    name = group.encode().hex()   # group names hold '/' and '*'
    graded = f"f{int(faces)}" if faces else ""
    return folder / f"setup-{name}-r{int(resolution)}{graded}-{code_key()}.npz"


def load(group: str, resolution: int, faces: int = 0, keys=None) -> dict | None:
    """The arrays stored for ``group`` at ``resolution`` (and the graded interior of
    ``faces`` triangles, 0: the regular mesh) by this code, or None (no cache, no file,
    or a file that cannot be read).  ``keys``: only the arrays of these names (an npz is
    read array by array), None where one is missing."""
    folder = cache_dir()
    if folder is None:
        return None
    path = _path(folder, group, resolution, faces)
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in (z.files if keys is None else keys)}
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile):
        return None   # absent, truncated, not an npz


MAX_BYTES = 32 * 2 ** 20
"""A setup larger than this is not kept (the boundary space of a very fine mesh: at mesh
resolution 256 one group's would be about 30 MB)."""


def store(group: str, resolution: int, arrays: dict, faces: int = 0) -> bool:
    """Keep ``arrays`` (name -> ndarray) for ``group`` at ``resolution`` (and ``faces``,
    as :func:`load`): written under a temporary name and renamed.  False where the
    folder cannot be written (no error) or the arrays hold more than :data:`MAX_BYTES`."""
    folder = cache_dir()
    if folder is None or sum(np.asarray(a).nbytes for a in arrays.values()) > MAX_BYTES:
        return False
    path = _path(folder, group, resolution, faces)
    tmp = None
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=".setup-", suffix=".npz", dir=folder)
        with os.fdopen(fd, "wb") as f:
            np.savez(f, **arrays)
        os.replace(tmp, path)
    except OSError:
        if tmp is not None:
            try:
                os.unlink(tmp)
            except OSError:
                pass
        return False
    # the files an earlier version of the code kept for this group and resolution
    for old in folder.glob(path.name.rsplit("-", 1)[0] + "-*.npz"):
        if old != path:
            try:
                old.unlink()
            except OSError:
                pass
    return True
