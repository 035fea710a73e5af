"""save_pt writes the file torch.save writes, without torch: torch.load reads it back bit
for bit, escherkit's reader accepts it, bad input is refused before anything is written,
and the writer never imports torch."""

import ast
import struct
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch

import escherkit.io.ptfile as ptfile
from escherkit.io.ptfile import save_pt
from escherkit.io.runfolder import load_pt

REPO = Path(__file__).resolve().parents[1]

DTYPES = {
    np.float64: torch.float64, np.float32: torch.float32, np.float16: torch.float16,
    np.int64: torch.int64, np.int32: torch.int32, np.int16: torch.int16,
    np.int8: torch.int8, np.uint8: torch.uint8, np.bool_: torch.bool,
}
SHAPES = [(), (0,), (5,), (3, 4), (2, 3, 4), (0, 3), (3, 0), (2, 0, 3)]


def values(dtype, shape, seed=0):
    """An array of ``dtype`` and ``shape`` with awkward values: the dtype's extremes,
    and for floats NaN, infinities, -0.0 and subnormals."""
    rng = np.random.default_rng(seed)
    n = int(np.prod(shape))
    dtype = np.dtype(dtype)
    if dtype == np.bool_:
        flat = rng.integers(0, 2, n).astype(bool)
    elif dtype.kind == "i" or dtype.kind == "u":
        info = np.iinfo(dtype)
        flat = rng.integers(info.min, info.max, n, dtype=dtype, endpoint=True)
        flat[:2] = [info.min, info.max][:min(n, 2)]
    else:
        flat = (rng.standard_normal(n) * 1e3).astype(dtype)
        special = np.array([np.nan, np.inf, -np.inf, -0.0, np.finfo(dtype).smallest_subnormal,
                            np.finfo(dtype).max], dtype=dtype)
        flat[:min(n, special.size)] = special[:n]
    return flat.reshape(shape)


def layouts(dtype):
    """Arrays of ``dtype``: every shape, a transposed (non-contiguous) one, a strided
    slice, a Fortran-ordered one and a big-endian one."""
    out = {f"shape{shape}": values(dtype, shape, i) for i, shape in enumerate(SHAPES)}
    base = values(dtype, (4, 6), 10)
    out["transposed"] = base.T
    out["sliced"] = base[::2, 1::3]
    out["fortran"] = np.asfortranarray(values(dtype, (3, 5), 11))
    big = values(dtype, (2, 3), 12)
    out["big-endian"] = big.astype(big.dtype.newbyteorder(">"))
    return out


def assert_same(loaded, expected: dict):
    assert isinstance(loaded, dict)
    assert list(loaded) == list(expected)
    for key, array in expected.items():
        t = loaded[key]
        assert isinstance(t, torch.Tensor), key
        assert t.dtype == DTYPES[array.dtype.type], key
        assert tuple(t.shape) == array.shape, key
        assert t.is_contiguous(), key
        assert t.stride() == torch.empty(array.shape).stride(), key
        assert t.storage_offset() == 0, key
        assert not t.requires_grad, key
        assert t.device.type == "cpu", key
        native = np.asarray(array, dtype=array.dtype.newbyteorder("="))
        got = t.numpy()
        assert got.dtype == native.dtype, key
        assert got.tobytes() == np.ascontiguousarray(native).tobytes(), key  # bit for bit


# ------------------------------------------------------------------------ round trip
@pytest.mark.parametrize("dtype", list(DTYPES), ids=lambda d: np.dtype(d).name)
def test_round_trip_every_dtype_and_layout(tmp_path, dtype):
    tensors = layouts(dtype)
    path = save_pt(tmp_path / "params.pt", tensors)
    assert path == tmp_path / "params.pt"
    assert_same(torch.load(path, weights_only=True), tensors)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["params.pt"]  # no temp left


def test_round_trip_mixed_dict_keeps_key_order(tmp_path):
    tensors = {}
    for i, dtype in enumerate(reversed(list(DTYPES))):
        tensors[f"z{i}"] = values(dtype, (i + 1, 2), i)
    tensors.update({"": np.arange(3.0), "θ ключ 鍵": np.eye(2), "a/b\\c.pt": np.ones(1),
                    "huge-empty": np.zeros((0, 2**40)), "long": np.arange(70000)})
    path = save_pt(tmp_path / "params.pt", tensors)
    assert_same(torch.load(path, weights_only=True), tensors)


def test_many_keys(tmp_path):
    # more than pickle's batch of 1000 items and than 256 memo entries
    tensors = {f"k{i}": np.full(i % 3, i, dtype=np.int32) for i in range(2500)}
    assert_same(torch.load(save_pt(tmp_path / "many.pt", tensors), weights_only=True),
                tensors)


def test_empty_dict(tmp_path):
    assert torch.load(save_pt(tmp_path / "e.pt", {}), weights_only=True) == {}


def test_memory_mapped_and_computed_offsets(tmp_path, monkeypatch):
    """The file is laid out as torch's writer lays it out: torch.load(mmap=True) may
    compute the storages' offsets from that layout (.format_version 1) instead of reading
    the headers; with torch's debug check it asserts the two agree."""
    from torch.utils.serialization import config

    tensors = {**layouts(np.float32), **{f"i{k}": v for k, v in layouts(np.int8).items()}}
    path = save_pt(tmp_path / "params.pt", tensors)
    monkeypatch.setenv("TORCH_SERIALIZATION_DEBUG", "1")
    for calculate in (False, True):
        with config.patch({"load.calculate_storage_offsets": calculate}):
            for mmap in (False, True):
                assert_same(torch.load(path, weights_only=True, mmap=mmap), tensors)
    with zipfile.ZipFile(path) as z:
        assert z.testzip() is None  # CRCs right
        names = z.namelist()
        assert all(n.startswith("params/") for n in names)
        with open(path, "rb") as f:
            for info in z.infolist():
                f.seek(info.header_offset + 26)
                name_len, extra_len = struct.unpack("<HH", f.read(4))
                assert (info.header_offset + 30 + name_len + extra_len) % 64 == 0, info
    assert names[:4] == ["params/data.pkl", "params/.format_version",
                         "params/.storage_alignment", "params/byteorder"]
    assert names[-2:] == ["params/version", "params/.data/serialization_id"]


# ------------------------------------------------------------------------ escherkit's reader
def test_load_pt_accepts_it(tmp_path):
    tensors = {"theta": values(np.float64, (12,)), "texture": values(np.uint8, (3, 4, 4)),
               "mesh_faces": values(np.int64, (5, 3)), "picture": np.array(True)}
    path = save_pt(tmp_path / "params.pt", tensors)
    assert_same(load_pt(path, "parameters", required=["theta", "texture", "mesh_faces"]),
                tensors)


# ------------------------------------------------------------------------ same as torch.save
def torch_tensor(array):
    """The CPU tensor torch.save would be given for ``array`` (contiguous, with torch's
    strides: numpy's zero strides of an empty array would pickle differently)."""
    t = torch.from_numpy(np.array(array, dtype=array.dtype.newbyteorder("="), order="C"))
    return torch.empty(t.shape, dtype=t.dtype).copy_(t)


def mixed():
    out = {}
    for dtype in DTYPES:
        for name, array in layouts(dtype).items():
            out[f"{np.dtype(dtype).name} {name}"] = array
    out["long"] = np.arange(70000, dtype=np.int64)
    out["huge-empty"] = np.zeros((0, 2**40), dtype=np.float32)
    return out


def test_loads_as_torch_save_would(tmp_path):
    tensors = mixed()
    ours = torch.load(save_pt(tmp_path / "ours.pt", tensors), weights_only=True)
    torch.save({k: torch_tensor(v) for k, v in tensors.items()}, tmp_path / "theirs.pt")
    theirs = torch.load(tmp_path / "theirs.pt", weights_only=True)
    assert type(ours) is type(theirs)
    assert list(ours) == list(theirs)
    for key in theirs:
        a, b = ours[key], theirs[key]
        assert (a.dtype, a.shape, a.stride(), a.storage_offset(), a.requires_grad,
                a.untyped_storage().nbytes()) == (b.dtype, b.shape, b.stride(),
                                                  b.storage_offset(), b.requires_grad,
                                                  b.untyped_storage().nbytes()), key
        assert a.numpy().tobytes() == b.numpy().tobytes(), key


@pytest.mark.parametrize("n_keys", [None, 1200])
def test_same_bytes_as_torch_save_but_the_id(tmp_path, n_keys):
    """torch 2.13's file, record for record: the same members at the same offsets with
    the same CRCs and the same data.pkl bytes; only .data/serialization_id (which
    torch.load only logs) is computed otherwise."""
    tensors = mixed() if n_keys is None else {
        f"k{i}": values(np.float32, (i % 4,), i) for i in range(n_keys)}
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    ours = save_pt(tmp_path / "a" / "params.pt", tensors)
    theirs = tmp_path / "b" / "params.pt"
    torch.save({k: torch_tensor(v) for k, v in tensors.items()}, theirs)
    with zipfile.ZipFile(ours) as za, zipfile.ZipFile(theirs) as zb:
        a, b = za.infolist(), zb.infolist()
        assert [i.filename for i in a] == [i.filename for i in b]
        for x, y in zip(a, b):
            fields = ("header_offset", "file_size", "compress_size", "compress_type",
                      "flag_bits", "extra", "create_version", "extract_version")
            assert [getattr(x, f) for f in fields] == [getattr(y, f) for f in fields]
            if not x.filename.endswith("serialization_id"):
                assert x.CRC == y.CRC, x.filename
        assert za.read("params/data.pkl") == zb.read("params/data.pkl")
    blob_a, blob_b = ours.read_bytes(), theirs.read_bytes()
    assert len(blob_a) == len(blob_b)
    start = za.getinfo("params/.data/serialization_id").header_offset
    assert blob_a[:start] == blob_b[:start]


def test_deterministic(tmp_path):
    tensors = mixed()
    a = save_pt(tmp_path / "a.pt", tensors).read_bytes()
    save_pt(tmp_path / "a.pt", tensors)  # overwrites
    assert (tmp_path / "a.pt").read_bytes() == a
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.pt"]


# ------------------------------------------------------------------------ Python scalars
def test_python_scalars(tmp_path):
    loaded = torch.load(save_pt(tmp_path / "s.pt", {
        "f": 1.5, "i": -3, "b": True, "big": 2**62, "nf": np.float32(2.5), "ni": np.int16(7),
        "nb": np.bool_(False), "n64": np.float64(0.25)}), weights_only=True)
    expect = {"f": (torch.float64, 1.5), "i": (torch.int64, -3), "b": (torch.bool, True),
              "big": (torch.int64, 2**62), "nf": (torch.float32, 2.5),
              "ni": (torch.int16, 7), "nb": (torch.bool, False), "n64": (torch.float64, 0.25)}
    assert list(loaded) == list(expect)
    for key, (dtype, value) in expect.items():
        t = loaded[key]
        assert t.dtype == dtype and t.shape == () and not t.requires_grad, key
        assert t.item() == value and type(t.item()) is type(value), key


# ------------------------------------------------------------------------ bad input
class HasNumpy:
    def numpy(self):
        return np.zeros(2)


W = "tensors['w']"
BAD = {
    "object array": ({"w": np.array([1, "a"], dtype=object)}, W),
    "complex array": ({"w": np.zeros(3, dtype=complex)}, W),
    "uint16 array": ({"w": np.zeros(3, dtype=np.uint16)}, W),
    "string array": ({"w": np.array(["ab"])}, W),
    "structured array": ({"w": np.zeros(2, dtype=[("x", "f8")])}, W),
    "string value": ({"w": "abc"}, W),
    "bytes value": ({"w": b"abc"}, W),
    "complex value": ({"w": 1j}, W),
    "None": ({"w": None}, W),
    "list": ({"w": [1.0, 2.0]}, W),
    "torch tensor": ({"w": torch.zeros(2)}, W),
    "torch tensor 0-d": ({"w": torch.tensor(1.0)}, ".numpy()"),
    "object with .numpy()": ({"w": HasNumpy()}, W),
    "masked array": ({"w": np.ma.masked_array([1.0, 2.0], mask=[0, 1])}, W),
    "int beyond int64": ({"w": 2**63}, W),
    "non-str key": ({1: np.zeros(2)}, "key 1"),
    "bytes key": ({b"w": np.zeros(2)}, "key b'w'"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_input_refused_and_nothing_written(tmp_path, case):
    tensors, named = BAD[case]
    tensors = {"ok": np.zeros(2), **tensors}  # a good entry before the bad one
    with pytest.raises(ValueError) as err:
        save_pt(tmp_path / "params.pt", tensors)
    message = str(err.value)
    assert named in message and "expected" in message, message
    assert list(tmp_path.iterdir()) == []


def test_bad_input_leaves_an_existing_file_alone(tmp_path):
    path = save_pt(tmp_path / "params.pt", {"a": np.arange(3)})
    before = path.read_bytes()
    with pytest.raises(ValueError, match=r"tensors\['b'\].*expected"):
        save_pt(path, {"a": np.arange(4), "b": object()})
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["params.pt"]


def test_not_a_dict(tmp_path):
    with pytest.raises(ValueError, match="expected a dict"):
        save_pt(tmp_path / "p.pt", [("a", np.zeros(1))])
    assert list(tmp_path.iterdir()) == []


def test_failure_while_writing_leaves_nothing(tmp_path, monkeypatch):
    path = save_pt(tmp_path / "params.pt", {"a": np.arange(3)})
    before = path.read_bytes()
    real_add = ptfile._ZipWriter.add

    def failing_add(self, name, data):
        if name.endswith("data/1"):
            raise OSError("disk full")
        return real_add(self, name, data)

    monkeypatch.setattr(ptfile._ZipWriter, "add", failing_add)
    with pytest.raises(OSError, match="disk full"):
        save_pt(path, {"a": np.arange(4), "b": np.arange(5)})
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["params.pt"]


def test_missing_folder(tmp_path):
    with pytest.raises(ValueError, match="existing folder"):
        save_pt(tmp_path / "nope" / "params.pt", {"a": np.zeros(1)})
    assert list(tmp_path.iterdir()) == []


# ------------------------------------------------------------------------ no torch
def test_never_imports_torch(tmp_path):
    path = tmp_path / "params.pt"
    code = ("import sys, numpy as np\n"
            "from escherkit.io.ptfile import save_pt\n"
            "save_pt(sys.argv[1], {'theta': np.arange(5.0), 'n': 3, 'texture': "
            "np.zeros((3, 2, 2), np.uint8)})\n"
            "assert 'torch' not in sys.modules, 'torch was imported'\n"
            "print('no torch')\n")
    out = subprocess.run([sys.executable, "-c", code, str(path)], cwd=REPO,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "no torch"
    loaded = torch.load(path, weights_only=True)
    assert list(loaded) == ["theta", "n", "texture"]
    assert loaded["theta"].tolist() == [0.0, 1.0, 2.0, 3.0, 4.0]


def test_source_has_no_torch_import():
    tree = ast.parse(Path(ptfile.__file__).read_text(encoding="utf-8"))
    imported = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            imported |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            imported.add(node.module.split(".")[0])
        elif isinstance(node, ast.Call) and getattr(node.func, "id", None) == "__import__":
            imported.add("__import__")
    assert "torch" not in imported and "__import__" not in imported and "importlib" not in \
        imported, imported


# ------------------------------------------------------------------------ large
def test_large_array_round_trips(tmp_path):
    # (its speed is measured in benchmarks/bench_saving.py, not here)
    rng = np.random.default_rng(3)
    big = {"x": rng.standard_normal(1_000_000), "y": rng.standard_normal((1000, 1000)).T}
    path = save_pt(tmp_path / "big.pt", big)
    assert_same(torch.load(path, weights_only=True, mmap=True), big)
    assert path.stat().st_size < 16_001_000 + 4096
