"""Write PyTorch ``.pt`` files without importing torch.

:func:`save_pt` writes a dict of numpy arrays as the file ``torch.save`` writes for the
same dict of CPU tensors (its default zip format), so a command that needs only numpy
can save a run's ``params.pt`` without torch's import (about 2 s);
``torch.load(path, weights_only=True)`` reads it back as a dict of tensors.

The file mirrors torch 2.13's own layout record by record: a stored (uncompressed) ZIP
whose members share one top folder, in torch's order ``data.pkl``, ``.format_version``,
``.storage_alignment``, ``byteorder``, ``data/0``, ``data/1``, ..., ``version``,
``.data/serialization_id``; each member's data starts on a 64-byte boundary (the local
header's extra field is padded) and is followed by a data descriptor, as torch's writer
(miniz) does.  The layout matters: with ``.format_version`` 1, ``torch.load(mmap=True)``
may compute the storages' offsets from that layout instead of reading the headers
(``torch.utils.serialization.config.load.calculate_storage_offsets``), so a file laid
out otherwise would be read as garbage there.  ``data.pkl`` is the pickle (protocol 2)
torch writes, opcode for opcode, emitted here by hand: each tensor is
``torch._utils._rebuild_tensor_v2(<storage>, 0, size, stride, False, OrderedDict())``
with its storage a persistent id ``('storage', torch.<Type>Storage, key, 'cpu', numel)``.

This module never imports torch.
"""

from __future__ import annotations

import hashlib
import struct
import zlib
from pathlib import Path

import numpy as np

from .atomic import atomic_path

__all__ = ["save_pt"]

# numpy dtype (little-endian) -> torch storage class
_STORAGES = {
    np.dtype("<f8"): "DoubleStorage",
    np.dtype("<f4"): "FloatStorage",
    np.dtype("<f2"): "HalfStorage",
    np.dtype("<i8"): "LongStorage",
    np.dtype("<i4"): "IntStorage",
    np.dtype("<i2"): "ShortStorage",
    np.dtype("i1"): "CharStorage",
    np.dtype("u1"): "ByteStorage",
    np.dtype("?"): "BoolStorage",
}
_SUPPORTED = "float64, float32, float16, int64, int32, int16, int8, uint8 or bool"
_EXPECTED = (f"a numpy array (or numpy scalar) of dtype {_SUPPORTED}, or a Python float, "
             "int or bool")

_ALIGNMENT = 64          # torch's default storage alignment (.storage_alignment)
_FILE_VERSION = b"3\n"   # torch's "version" record for a plain torch.save
_U32 = 0xFFFFFFFF
_U16 = 0xFFFF
_CHUNK = 1 << 24         # bytes written (and CRC'd) at a time


# --------------------------------------------------------------------------- inputs
def _as_tensor(key, value) -> np.ndarray:
    """``value`` as a little-endian array of a supported dtype (not yet contiguous)."""
    if isinstance(value, (bool, np.bool_)):
        return np.asarray(value, dtype=np.bool_)
    if isinstance(value, int) and not isinstance(value, np.generic):
        if not -(1 << 63) <= value < (1 << 63):
            raise ValueError(f"tensors[{key!r}]: expected {_EXPECTED}; got the int "
                             f"{value}, outside int64's range")
        return np.asarray(value, dtype=np.int64)
    if isinstance(value, float) and not isinstance(value, np.generic):
        return np.asarray(value, dtype=np.float64)
    if isinstance(value, np.generic) or (isinstance(value, np.ndarray)
                                         and not isinstance(value, np.ma.MaskedArray)):
        dtype = value.dtype
        little = dtype.newbyteorder("<") if dtype.byteorder in "<>=" else dtype
        if little in _STORAGES and not dtype.fields and not dtype.subdtype:
            return np.asarray(value).astype(little, copy=False)
        what = "scalar" if isinstance(value, np.generic) else "array"
        raise ValueError(f"tensors[{key!r}]: expected {_EXPECTED}; got a numpy {what} of "
                         f"dtype {dtype}")
    hint = ""
    if hasattr(value, "detach") and hasattr(value, "numpy"):
        hint = " (for a torch tensor pass t.detach().cpu().numpy())"
    elif isinstance(value, np.ma.MaskedArray):
        hint = " (a masked array: pass its .filled() data)"
    kind = type(value)
    name = kind.__qualname__ if kind.__module__ == "builtins" else \
        f"{kind.__module__}.{kind.__qualname__}"
    raise ValueError(f"tensors[{key!r}]: expected {_EXPECTED}; got {name}{hint}")


def _contiguous_strides(shape) -> tuple:
    """The strides (in elements) torch gives a contiguous tensor of ``shape``."""
    strides, step = [], 1
    for n in reversed(shape):
        strides.append(step)
        step *= max(int(n), 1)
    return tuple(reversed(strides))


# --------------------------------------------------------------------------- data.pkl
class _Pickle:
    """The opcodes of a protocol-2 pickle, with a memo as :class:`pickle.Pickler` keeps."""

    def __init__(self):
        self.out = bytearray(b"\x80\x02")  # PROTO 2
        self.memo: dict = {}

    def put(self, memo_key=None) -> None:
        index = len(self.memo)
        self.memo[object() if memo_key is None else memo_key] = index
        self.out += (b"q" + bytes([index]) if index < 256 else
                     b"r" + struct.pack("<I", index))  # BINPUT / LONG_BINPUT

    def get(self, memo_key) -> bool:
        """Emit a memo get for ``memo_key`` if it was put; whether it was."""
        index = self.memo.get(memo_key)
        if index is None:
            return False
        self.out += (b"h" + bytes([index]) if index < 256 else
                     b"j" + struct.pack("<I", index))  # BINGET / LONG_BINGET
        return True

    def text(self, text: str, shared: bool = False) -> None:
        """A str (BINUNICODE); ``shared``: one object reused, as torch's constants are."""
        if shared and self.get(("str", text)):
            return
        data = text.encode("utf-8", "surrogatepass")
        self.out += b"X" + struct.pack("<I", len(data)) + data
        self.put(("str", text) if shared else None)

    def integer(self, n: int) -> None:
        if 0 <= n <= 0xFF:
            self.out += b"K" + bytes([n])                    # BININT1
        elif 0 <= n <= 0xFFFF:
            self.out += b"M" + struct.pack("<H", n)          # BININT2
        elif -(1 << 31) <= n < (1 << 31):
            self.out += b"J" + struct.pack("<i", n)          # BININT
        else:
            data = n.to_bytes((n.bit_length() >> 3) + 1, "little", signed=True)
            self.out += b"\x8a" + bytes([len(data)]) + data  # LONG1

    def glob(self, module: str, name: str) -> None:
        if not self.get(("global", module, name)):
            self.out += b"c" + f"{module}\n{name}\n".encode("ascii")  # GLOBAL
            self.put(("global", module, name))

    def int_tuple(self, values) -> None:
        if not values:
            self.out += b")"  # EMPTY_TUPLE (not memoized)
            return
        if len(values) > 3:
            self.out += b"("  # MARK
        for v in values:
            self.integer(int(v))
        self.out += {1: b"\x85", 2: b"\x86", 3: b"\x87"}.get(len(values), b"t")
        self.put()

    def tensor(self, storage: str, key: str, numel: int, shape: tuple) -> None:
        """``_rebuild_tensor_v2(storage, 0, shape, strides, False, OrderedDict())``."""
        self.glob("torch._utils", "_rebuild_tensor_v2")
        self.out += b"(("  # MARK (the call's arguments), MARK (the persistent id)
        self.text("storage", shared=True)
        self.glob("torch", storage)
        self.text(key)
        self.text("cpu", shared=True)
        self.integer(numel)
        self.out += b"t"   # TUPLE
        self.put()
        self.out += b"Q"   # BINPERSID
        self.integer(0)        # storage offset
        self.int_tuple(shape)
        self.int_tuple(_contiguous_strides(shape))
        self.out += b"\x89"  # NEWFALSE: requires_grad
        self.glob("collections", "OrderedDict")
        self.out += b")R"  # EMPTY_TUPLE, REDUCE: OrderedDict() (no backward hooks)
        self.put()
        self.out += b"t"   # TUPLE
        self.put()
        self.out += b"R"   # REDUCE
        self.put()


def _data_pkl(entries) -> bytes:
    """The pickle of the dict: ``entries`` are (key, storage name, numel, shape)."""
    p = _Pickle()
    p.out += b"}"  # EMPTY_DICT
    p.put()
    for start in range(0, len(entries), 1000):  # pickle's batches of SETITEMS
        batch = entries[start:start + 1000]
        if len(batch) > 1:
            p.out += b"("  # MARK
        for i, (key, storage, numel, shape) in enumerate(batch, start):
            p.text(key)
            p.tensor(storage, str(i), numel, shape)
        p.out += b"u" if len(batch) > 1 else b"s"  # SETITEMS / SETITEM
    p.out += b"."  # STOP
    return bytes(p.out)


# --------------------------------------------------------------------------- the zip
def _zip64_extra(fields) -> bytes:
    return struct.pack(f"<HH{len(fields)}Q", 1, 8 * len(fields), *fields)


class _ZipWriter:
    """A stored ZIP laid out as torch's writer (miniz) lays it out: zeroed times and
    versions, CRC and sizes in a data descriptor after each non-empty member (bit 3),
    each member's data aligned by an ``FB`` extra field, ZIP64 records at the end."""

    def __init__(self, f):
        self.f = f
        self.pos = 0
        self.central: list[bytes] = []
        self.names: list[str] = []
        self.crcs: list[int] = []

    def _write(self, data) -> None:
        self.f.write(data)
        self.pos += len(data)

    def add(self, name: str, data) -> None:
        """Add the member ``name`` holding the bytes of ``data`` (a buffer)."""
        view = memoryview(data).cast("B")
        size, offset = view.nbytes, self.pos
        name_b = name.encode("utf-8")
        zip64 = size >= _U32 or offset >= _U32
        local64 = central64 = b""
        if zip64:  # ZIP64 extra fields: the sizes (if large), then the offset (if large)
            big_offset = (offset,) if offset >= _U32 else ()
            # the local one has the compressed size 0 (not known yet), as miniz writes it
            local64 = _zip64_extra(((size, 0) if size >= _U32 else ()) + big_offset)
            central64 = _zip64_extra(((size, size) if size >= _U32 else ()) + big_offset)
        start = offset + 30 + len(name_b) + len(local64) + 4
        pad = -start % _ALIGNMENT
        extra = local64 + b"FB" + struct.pack("<H", pad) + b"Z" * pad
        flags = 0x0808 if size else 0x0800  # UTF-8 names; sizes in a data descriptor
        self._write(struct.pack("<IHHHHHIIIHH", 0x04034B50, 0, flags, 0, 0, 0, 0, 0, 0,
                                len(name_b), len(extra)) + name_b + extra)
        crc = 0
        for i in range(0, size, _CHUNK):
            chunk = view[i:i + _CHUNK]
            crc = zlib.crc32(chunk, crc)
            self._write(chunk)
        if size:
            if zip64:
                self._write(struct.pack("<IIQQ", 0x08074B50, crc, size, size))
            else:
                self._write(struct.pack("<IIII", 0x08074B50, crc, size, size))
        self.central.append(
            struct.pack("<IHHHHHHIIIHHHHHII", 0x02014B50, 0, 0, flags, 0, 0, 0, crc,
                        min(size, _U32), min(size, _U32), len(name_b), len(central64), 0,
                        0, 0, 0, min(offset, _U32)) + name_b + central64)
        self.names.append(name)
        self.crcs.append(crc)

    def serialization_id(self) -> bytes:
        """40 digits derived from the names and CRCs of the members written so far (torch
        derives its id from them too; this is not its hash, and torch.load only logs it):
        the same tensors give the same file."""
        names = hashlib.blake2b("\0".join(self.names).encode("utf-8", "surrogatepass"),
                                digest_size=8).digest()
        crcs = hashlib.blake2b(struct.pack(f"<{len(self.crcs)}I", *self.crcs),
                               digest_size=8).digest()
        return (f"{int.from_bytes(names, 'little') % 10**20:020d}"
                f"{int.from_bytes(crcs, 'little') % 10**20:020d}").encode("ascii")

    def finish(self) -> None:
        """Write the central directory and the (ZIP64 and classic) end records."""
        cd_offset = self.pos
        for record in self.central:
            self._write(record)
        cd_size, n = self.pos - cd_offset, len(self.central)
        eocd64 = self.pos
        self._write(struct.pack("<IQHHIIQQQQ", 0x06064B50, 44, 0x031E, 0x002D, 0, 0, n, n,
                                cd_size, cd_offset))
        self._write(struct.pack("<IIQI", 0x07064B50, 0, eocd64, 1))
        self._write(struct.pack("<IHHHHIIH", 0x06054B50, 0, 0, min(n, _U16), min(n, _U16),
                                min(cd_size, _U32), min(cd_offset, _U32), 0))


def _top_folder(path: Path) -> str:
    """The archive's top folder: the file's stem, as torch.save names it."""
    stem = path.stem
    try:
        stem.encode("utf-8")
    except UnicodeEncodeError:  # an undecodable file name (surrogate escapes)
        return "archive"
    return stem if stem and "/" not in stem and "\\" not in stem else "archive"


# --------------------------------------------------------------------------- save_pt
def save_pt(path, tensors: dict) -> Path:
    """Write ``tensors`` to ``path`` as ``torch.save`` would write them as CPU tensors.

    Parameters
    ----------
    path : path
        The ``.pt`` file (its folder must exist).  Written atomically: a temporary file
        in the same folder, renamed onto ``path`` once complete.
    tensors : dict
        str keys; values numpy arrays of any shape (0-d and empty included) of dtype
        float64, float32, float16, int64, int32, int16, int8, uint8 or bool (numpy
        scalars of those dtypes are taken as 0-d arrays), or Python floats, ints and
        bools (saved as 0-d float64, int64 and bool tensors).  Arrays are written
        C-contiguous and little-endian whatever their strides and byte order.

    Returns
    -------
    Path
        ``Path(path)``.  ``torch.load(path, weights_only=True)`` gives a dict with the
        same keys in the same order, each a contiguous CPU tensor of the array's dtype,
        shape and values, with ``requires_grad`` False.

    Raises
    ------
    ValueError
        ``tensors`` is not a dict, a key is not a str, or a value is anything else (a
        torch tensor, an object, complex, string or unsigned >8-bit array, a masked
        array, ...), naming the key; nothing is written then.  torch is never imported.
    """
    path = Path(path)
    if not isinstance(tensors, dict):
        raise ValueError(f"tensors: expected a dict of str keys to arrays, got "
                         f"{type(tensors).__name__}")
    arrays, entries = [], []
    for key, value in tensors.items():
        if not isinstance(key, str):
            raise ValueError(f"tensors: expected str keys, got the key {key!r} "
                             f"({type(key).__name__})")
        array = _as_tensor(key, value)
        arrays.append(array)
        entries.append((key, _STORAGES[array.dtype], int(array.size),
                        tuple(int(n) for n in array.shape)))
    pkl = _data_pkl(entries)
    top = _top_folder(path)
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        z = _ZipWriter(f)
        z.add(f"{top}/data.pkl", pkl)
        z.add(f"{top}/.format_version", b"1")
        z.add(f"{top}/.storage_alignment", str(_ALIGNMENT).encode())
        z.add(f"{top}/byteorder", b"little")
        for i, array in enumerate(arrays):
            data = np.ascontiguousarray(array).reshape(-1).view(np.uint8)
            z.add(f"{top}/data/{i}", data)
        z.add(f"{top}/version", _FILE_VERSION)
        z.add(f"{top}/.data/serialization_id", z.serialization_id())
        z.finish()
    return path
