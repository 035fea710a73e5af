"""Guards: input that would hang, exhaust memory or be silently wrong is refused at once
with a message naming what was expected and what was given."""

import dataclasses
import time

import numpy as np
import pytest
import torch

import escherkit as ek
from escherkit.fit.optimize import OptimizeConfig
from escherkit.tile.embedding import TutteSystem, random_theta, theta_from_weights


@pytest.fixture(scope="module")
def mesh442():
    return ek.make_mesh("442", 6)


def _png_header(width: int, height: int) -> bytes:
    """A greyscale PNG that claims the given size but holds no pixel data."""
    import struct
    import zlib

    def chunk(kind: bytes, data: bytes) -> bytes:
        return (struct.pack(">I", len(data)) + kind + data
                + struct.pack(">I", zlib.crc32(kind + data)))

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b""))
            + chunk(b"IEND", b""))


def _quick(fn, seconds=2.0):
    """Run ``fn`` (which must raise) and check that it failed fast: the time is checked
    while its exception passes (a slow refusal turns into an AssertionError)."""
    t = time.perf_counter()
    try:
        fn()
    finally:
        elapsed = time.perf_counter() - t
        assert elapsed < seconds, f"took {elapsed:.2f} s, expected under {seconds} s"


# ----------------------------------------------------------------------------- item 5
def test_mesh_resolution_cap():
    with pytest.raises(ValueError, match="resolution: expected at most 256 vertices per side "
                                         "for group 442, got 2000"):
        _quick(lambda: ek.make_mesh("442", 2000))


def test_huge_targets_are_reduced_or_refused(tmp_path):
    from PIL import Image

    from escherkit.guidance import ImageTargetGuidance
    from escherkit.guidance.image_target import load_target

    big = np.zeros((2500, 1800), dtype=np.uint8)
    big[800:1600, 400:1200] = 255
    t = time.perf_counter()
    g = ImageTargetGuidance(big, mask=big)
    image, mask = g.resized((64, 64), 1)
    assert time.perf_counter() - t < 5.0
    assert max(g.image.shape[-2:]) <= 1024 and g.image.shape[-2:] == g.mask.shape[-2:]
    assert 0.1 < float(mask.mean()) < 0.25  # the picture, reduced, not cropped
    wide = np.full((2000, 3000), 255, dtype=np.uint8)
    wide[500:1500, 800:2200] = 0  # a figure on white
    Image.fromarray(wide).save(tmp_path / "wide.png")
    assert max(load_target(tmp_path / "wide.png")[0].shape[-2:]) <= 1024
    (tmp_path / "huge.png").write_bytes(_png_header(9000, 8000))  # header only: no pixels
    with pytest.raises(ValueError, match=r"at most 64 MP \(67108864 pixels\), got 9000 x 8000"):
        _quick(lambda: load_target(tmp_path / "huge.png"))


def test_render_size_caps():
    with pytest.raises(ValueError, match="render_size: expected at most 2048, got 100000"):
        OptimizeConfig(render_size=100000)
    V = torch.tensor([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    cam = ek.render.frame_tile(V, 8, 8)
    with pytest.raises(ValueError, match=r"at most 67108864 pixels \(8192 x 8192\), got "
                                         "100000 x 100000"):
        _quick(lambda: ek.render.render_tiles(V, [[0, 1, 2]], V, torch.ones(1, 2, 2), cam,
                                              100000, 100000))


@pytest.mark.parametrize("kwargs, match", [
    (dict(size=(1, 8000)), "copies of the tile"),
    (dict(size=20000), "at most 67108864 pixels"),
    (dict(size=64, extent=(-1e4, 1e4, -1e4, 1e4)), "copies of the tile"),
    (dict(size=64, extent=(0, 1e-6, 0, 1e-6)), "pixels_per_unit"),
    (dict(size=64, rings=1000), "copies of the tile"),
    (dict(size=64, extent=(0, float("inf"), 0, 1)), "finite"),
    (dict(size=0), "positive int"),
])
def test_tiling_image_caps(mesh442, kwargs, match):
    V = mesh442.vertices
    with pytest.raises(ValueError, match=match):
        _quick(lambda: ek.tiling_image(mesh442, V, np.ones((1, 4, 4)), "442", **kwargs))


def test_extreme_and_bad_raw_weights(mesh442):
    s = TutteSystem(mesh442, "442")
    E = mesh442.n_edges
    rng = np.random.default_rng(0)
    w = np.exp(rng.uniform(np.log(1e-8), np.log(1e8), E))
    with pytest.raises(ValueError, match=r"max\|w\| / min\|w\| <= 1e\+12"):
        _quick(lambda: s.solve(w))
    for bad, match in [(np.zeros(E), "non-zero"), (np.full(E, np.nan), "finite"),
                       (np.r_[np.ones(E - 1), np.inf], "finite"), (np.ones(E - 1), "shape"),
                       (np.ones(E, dtype=complex), "real")]:
        with pytest.raises(ValueError, match=match):
            s.solve(bad)
    # a wide but accepted range still solves, with the harmonic equations satisfied
    w = np.exp(rng.uniform(np.log(1e-3), np.log(1e3), E))
    V = s.solve(w)
    assert s.harmonic_residual(V, w) < 1e-8 and s.boundary_residual(V) < 1e-9


# ----------------------------------------------------------------------------- item 6
def test_embedding_bad_input(mesh442):
    with pytest.raises(ValueError, match="mesh: expected a TileMesh"):
        ek.OrbifoldTutte(None, "442")
    emb = ek.OrbifoldTutte(mesh442, "442")
    E = mesh442.n_edges
    with pytest.raises(ValueError, match="batch of at least one row"):
        emb(torch.zeros(0, E, dtype=torch.float64))
    for dtype in (torch.complex128, torch.bool):
        with pytest.raises(ValueError, match="real floating tensor"):
            emb(torch.zeros(E, dtype=dtype))
    assert emb(torch.zeros(2, E, dtype=torch.float32)).shape == (2, mesh442.n_vertices, 2)


# ----------------------------------------------------------------------------- item 7
def test_theta_helpers_refuse_nan(mesh442):
    with pytest.raises(ValueError, match="finite"):
        theta_from_weights([np.nan])
    with pytest.raises(ValueError, match="finite"):
        theta_from_weights([0.5, np.inf])
    for std in (np.nan, np.inf, -1.0):
        with pytest.raises(ValueError, match="std: expected a finite number >= 0"):
            random_theta(mesh442, std, 0)
    with pytest.raises(ValueError, match="modes: expected a positive int, got 0"):
        random_theta(mesh442, 1.0, 0, modes=0)
    th = random_theta(mesh442, 2.0, 0, modes=1)
    assert torch.isfinite(th).all() and float(th.numpy().std()) == pytest.approx(2.0, rel=1e-6)


@pytest.mark.parametrize("field, value, match", [
    ("lr_theta", 0.0, "lr_theta: expected a finite number > 0, got 0.0"),
    ("lr_texture", -0.1, "lr_texture: expected a finite number > 0, got -0.1"),
    ("lr_phi", float("nan"), "lr_phi: expected a finite number > 0, got nan"),
    ("lr_theta", float("inf"), "finite"),
    ("lr_theta", "0.1", "lr_theta: expected a finite number > 0, got '0.1'"),
    ("laplacian", "cotan", "laplacian: expected one of"),
    ("device", "banana", "device: expected 'auto'"),
    ("device", 3, "device: expected a string"),
    ("seed", -1, r"seed: expected an int in \[0, 2\*\*63 - 8\), got -1"),
    ("seed", 1.5, "seed: expected an int in .*, got 1.5"),
    ("checkpoint_every", 0, "checkpoint_every: expected a positive int, got 0"),
    ("steps", True, "steps: expected a non-negative int, got True"),
    ("rgb", "yes", "rgb: expected True or False, got 'yes'"),
    ("texture_drop", float("nan"), r"texture_drop: expected a number in \[0, 1\], got nan"),
    ("guidance", {"kind": "image"}, "needs a 'target'"),
    ("guidance", {"kind": "image", "target": "no/such/picture.png"}, "existing image file"),
    ("guidance", {"kind": "sds", "prompt": 7}, "needs a 'prompt'"),
])
def test_every_config_field_is_checked(field, value, match):
    with pytest.raises(ValueError, match=match):
        OptimizeConfig(**{field: value})


def test_config_round_trip_and_files_check():
    cfg = OptimizeConfig(guidance={"kind": "image", "target": "gone.png"}, check_files=False)
    d = cfg.to_dict()
    assert "check_files" not in d and OptimizeConfig.from_dict(d, check_files=False) == cfg
    with pytest.raises(ValueError, match="existing image file"):
        OptimizeConfig.from_dict(d)
    from escherkit.fit.optimize import resolve_device

    assert resolve_device("auto").type == ("cuda" if torch.cuda.is_available() else "cpu")
    with pytest.raises(ValueError, match="device 'cuda:99'"):
        resolve_device("cuda:99")  # no CUDA at all, or not 100 devices


def test_one_pixel_target_is_refused():
    from escherkit.guidance import ImageTargetGuidance

    with pytest.raises(ValueError, match=r"at least 8 x 8 pixels, got \(1, 1\)"):
        ImageTargetGuidance(np.zeros((1, 1)))


def test_clockwise_mesh_is_refused(mesh442):
    with pytest.raises(ValueError, match="counter-clockwise"):
        dataclasses.replace(mesh442, faces=mesh442.faces[:, [0, 2, 1]])
    one = mesh442.faces.copy()
    one[3] = one[3, [0, 2, 1]]
    with pytest.raises(ValueError, match="got 1 of"):
        dataclasses.replace(mesh442, faces=one)
    with pytest.raises(ValueError, match="indices in"):
        dataclasses.replace(mesh442, faces=mesh442.faces + 10**6)
