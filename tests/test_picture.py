"""A picture carried onto its escherized tile (issue 20): the texture is the picture, the
mesh is clean, the tile is a point of the always-valid space; pictures of every kind read
or refused with a clear message (issues 18, 19)."""

import json
import math
import struct
import zlib

import numpy as np
import pytest
import torch
from PIL import Image

import escherkit as ek
import escherkit.metrics
from escherkit.cli import main
from escherkit.fit.escherize import FitConfig, FitResult, fit_group
from escherkit.fit.optimize import OptimizeConfig, save_result
from escherkit.fit.outline import load_outline, picture_outline, procrustes_distance
from escherkit.fit.runs import optimizer_from_run
from escherkit.fit.saving import carry_picture, prepare_tile, save_fit
from escherkit.guidance.image_target import load_picture
from escherkit.studio.shaping import save_run, shaper_from_run
from escherkit.tile.embedding import circulation_matrix
from escherkit.tile.inverse import reproducing_theta, tile_parameters
from escherkit.tile.quality import (
    clean_interior,
    mesh_quality,
    sample_texture,
    sliver_share,
    texture_stretch,
)

TINY = dict(offsets=8, rotations=4, refine_corners=2, starts=1, fit_steps=10, steps=10,
            explore_steps=5)


def colourful(h=64, w=64, figure=(8, 56, 8, 56), alpha=True):
    """An RGBA picture: a hue ramp with dark stripes and a black eye in the ``figure``
    rectangle (rows r0:r1, columns c0:c1) on a transparent (or white) background."""
    r0, r1, c0, c1 = figure
    img = np.zeros((h, w, 4), dtype=np.uint8)
    if not alpha:
        img[..., :3] = 255
    yy, xx = np.mgrid[r0:r1, c0:c1]
    hue = (xx - c0) / max(c1 - c0 - 1, 1)
    img[r0:r1, c0:c1, 0] = (255 * hue).astype(np.uint8)
    img[r0:r1, c0:c1, 1] = (255 * (1 - hue)).astype(np.uint8)
    img[r0:r1, c0:c1, 2] = (128 + 100 * ((yy - r0) / (r1 - r0))).astype(np.uint8)
    stripes = ((yy - r0) // 4) % 3 == 0
    img[r0:r1, c0:c1, :3][stripes] //= 4
    ey, ex = r0 + (r1 - r0) // 3, c0 + 2 * (c1 - c0) // 3
    eye = (yy - ey) ** 2 + (xx - ex) ** 2 <= 9
    img[r0:r1, c0:c1, :3][eye] = 0
    img[r0:r1, c0:c1, 3] = 255
    return img if alpha else img[..., :3]


def square_fit(resolution=9):
    """The rest tile of group o: a square, which tiles exactly."""
    g = ek.get_group("o")
    mesh = ek.make_mesh(g, resolution)
    cfg = FitConfig(mesh_resolution=resolution)
    emb = ek.OrbifoldTutte(mesh, g, weight_range=cfg.weight_range)
    with torch.no_grad():
        V = emb().numpy()
    return FitResult("o", mesh, np.zeros(mesh.n_edges), np.zeros(2), V, 0.0, 0.0, 0.0,
                     True, 0.0, cfg)


def test_the_texture_is_the_picture_and_the_map_finds_its_colours(tmp_path):
    """A square picture escherized onto the square of group o: the texture holds the
    picture's own pixels, vt lie in [0, 1], every vertex looks up the colour of the
    aligned point, and the colour error is near 0."""
    path = tmp_path / "square.png"
    Image.fromarray(colourful()).save(path)
    pic = load_picture(path)
    fit = square_fit()
    outline = picture_outline(pic)
    uv, texture, align = carry_picture(fit.mesh, fit.V, outline, pic)
    c0, r0, T = align["crop"]
    assert texture.shape == (3, T, T) and 0 <= uv.min() and uv.max() <= 1
    # the figure's pixels, unchanged (no grey, no blur), at the crop's offset
    rows, cols = np.nonzero(pic.mask)
    np.testing.assert_array_equal(texture[:, rows - r0, cols - c0], pic.pixels[:, rows, cols])
    # each vertex's uv looks up the picture's colour at its aligned point
    R = align["scale"] * np.array([[math.cos(align["rotation"]), -math.sin(align["rotation"])],
                                   [math.sin(align["rotation"]), math.cos(align["rotation"])]])
    q = fit.V @ R.T + align["translation"]
    seen = sample_texture(texture / 255.0, uv)
    truth = sample_texture(pic.image(), np.c_[q[:, 0] / 64, 1 + q[:, 1] / 64])
    inner = fit.mesh.interior
    assert np.abs(seen - truth)[inner].max() < 0.05
    saved = prepare_tile(fit, pic, outline)
    assert saved.quality["colour_error"] < 0.02
    assert saved.quality["stretch"] < 1.05 and saved.quality["slivers"] == 0
    # through the run folder: texture.png and params.pt hold the picture
    run_dir = tmp_path / "run"
    save_fit(fit, run_dir, str(path), picture=pic, tiling_size=128)
    run = ek.load_run(run_dir)
    png = np.asarray(Image.open(run_dir / "texture.png"))
    np.testing.assert_array_equal(png[rows - r0, cols - c0], pic.pixels[:, rows, cols].T)
    np.testing.assert_array_equal(np.round(run.texture * 255).astype(np.uint8), texture)
    np.testing.assert_allclose(run.mesh.uv, saved.mesh.uv)
    vt = [ln.split()[1:] for ln in (run_dir / "mesh.obj").read_text().splitlines()
          if ln.startswith("vt ")]
    np.testing.assert_allclose(np.array(vt, float), run.mesh.uv, atol=1e-8)
    # the measures of the saved run, as escherkit.metrics computes them
    again = ek.metrics.run_picture_quality(run, pic)
    assert again["colour_error"] == pytest.approx(saved.quality["colour_error"], abs=1e-3)
    assert again["slivers"] == saved.quality["slivers"]


def test_a_grey_picture_stays_grey_and_a_white_background_is_read():
    """The shipped bird (grey, alpha) gives a one-channel texture of its own pixels."""
    pic = load_picture("bird")
    assert pic.channels == 1 and pic.background == "transparent"
    saved = prepare_tile(square_fit(5), pic)
    assert saved.texture.shape[0] == 1 and saved.report.ok


@pytest.mark.parametrize("target,group", [("fish", "442"), ("lizard", "2222")])
def test_the_saved_mesh_is_cleaner_than_the_fit_and_stays_valid(target, group):
    # the fit's default steps (a tiny fit leaves the tile farther from the picture, and the
    # bars are stated for the tiles escherize saves)
    fit = fit_group(load_outline(target), group, FitConfig(mesh_resolution=9))
    before = mesh_quality(fit.mesh, fit.tile)
    saved = prepare_tile(fit, load_picture(target))
    q = saved.quality
    assert saved.report.ok and not saved.notes
    assert saved.mesh.remeshed  # re-triangulated (tile.remesh), not the regular mesh
    assert q["slivers"] <= min(before["slivers"], 0.01)
    assert q["smallest_angle_degrees"] >= before["smallest_angle_degrees"]
    # the picture map keeps to the goals (a weaker pull where a strong one stretches)
    assert q["stretch"] <= 1.3 and q["stretch_above_4"] <= 0.01
    if fit.mesh.remeshed:   # the fit made the clean tile itself: it is saved as it is
        assert np.array_equal(saved.mesh.faces, fit.mesh.faces)
        np.testing.assert_allclose(saved.V, fit.tile, atol=1e-12 * np.abs(fit.tile).max())
        return
    # the boundary is the fitted one, its vertices the new mesh's first (edges may be
    # split at their midpoints): the procrustes distance does not move
    loop = fit.mesh.boundary_loop
    kept = saved.V[:len(loop)]
    np.testing.assert_allclose(kept, fit.tile[loop], atol=1e-12 * np.abs(kept).max())
    assert procrustes_distance(kept, fit.tile[loop]) < 1e-12


def test_an_outline_target_s_uv_is_the_tile_laid_on_the_target(tmp_path):
    """An outline target (no picture): the saved tile's texture coordinates are the tile
    put onto the target by the best similarity, in the square around the target - a
    known answer for the square of group o and a turned, scaled, shifted square target:
    uv's corners are the target's corners in that square; no stretch; the run folder's
    uv (params.pt, mesh.obj's vt) are the same."""
    fit = square_fit(7)
    c, s = math.cos(0.4), math.sin(0.4)
    corners = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])
    target = corners @ (3.0 * np.array([[c, -s], [s, c]])).T + [5.0, -2.0]
    saved = prepare_tile(fit, outline=target)
    assert saved.quality["stretch"] == pytest.approx(1.0, abs=1e-9)
    assert saved.quality["stretch_above_4"] == 0
    uv = saved.mesh.uv
    assert uv.min() >= 0 and uv.max() <= 1
    lo, hi = target.min(axis=0), target.max(axis=0)
    side = (hi - lo).max() * 1.04
    back = uv * side + (0.5 * (lo + hi) - 0.5 * side)   # uv in the target's frame
    loop = saved.mesh.boundary_loop
    for p in target:   # every target corner is a corner of the laid tile
        assert np.linalg.norm(back[loop] - p, axis=1).min() < 1e-6
    assert procrustes_distance(back[loop], target) < 1e-9
    # the whole tile is laid by one similarity: its interior too, no triangle turned
    from escherkit.tile.checks import signed_areas
    assert (signed_areas(back, saved.mesh.faces) > 0).all()
    run_dir = tmp_path / "run"
    save_fit(fit, run_dir, outline=target, tiling_size=64)
    run = ek.load_run(run_dir)
    np.testing.assert_allclose(run.mesh.uv, uv, atol=1e-12)
    vt = [ln.split()[1:] for ln in (run_dir / "mesh.obj").read_text().splitlines()
          if ln.startswith("vt ")]
    np.testing.assert_allclose(np.array(vt, float), uv, atol=1e-8)
    assert json.loads((run_dir / "result.json").read_text())["quality"]["stretch"] < 1.001


def test_without_a_clean_tile_the_fit_s_own_is_saved_exactly(monkeypatch):
    """Where neither the re-triangulation nor the clean interior gives parameters (never
    expected; forced here), the saved tile is the fit's own, its potential included."""
    import escherkit.fit.saving as saving

    fit = fit_group(load_outline("lizard"), "o", FitConfig(mesh_resolution=7, **TINY))
    assert fit.potential is not None and np.abs(fit.potential).max() > 0

    def refuse(*args, **kwargs):
        raise ValueError("forced")

    monkeypatch.setattr(saving, "remesh_tile", refuse)
    monkeypatch.setattr(saving, "clean_interior", refuse)
    saved = prepare_tile(fit)
    assert saved.notes == ["remesh: not representable (forced)",
                           "clean: not representable (forced)"]
    assert saved.mesh is fit.mesh and saved.report.ok
    np.testing.assert_allclose(saved.V, fit.tile, atol=1e-12)
    np.testing.assert_array_equal(saved.potential, fit.potential)


def test_clean_interior_keeps_the_boundary_and_folds_nothing():
    fit = fit_group(load_outline("bird"), "632", FitConfig(mesh_resolution=9, **TINY))
    V = clean_interior(fit.mesh, fit.tile)
    b = fit.mesh.boundary_loop
    np.testing.assert_array_equal(V[b], fit.tile[b])
    assert ek.check_tile(fit.mesh, fit.deformed_group, V).ok
    assert sliver_share(V, fit.mesh.faces) <= sliver_share(fit.tile, fit.mesh.faces)


def test_stretch_is_one_for_a_similarity_and_the_ratio_otherwise():
    mesh = ek.make_mesh("442", 5)
    V = mesh.vertices
    s = texture_stretch(V, mesh.faces, mesh.uv, (100, 100))
    assert s["mean"] == pytest.approx(1.0) and s["above_4"] == 0
    W = V * np.array([5.0, 1.0])  # stretched 5:1 everywhere
    s = texture_stretch(W, mesh.faces, mesh.uv, (100, 100))
    assert s["mean"] == pytest.approx(5.0) and s["above_4"] == pytest.approx(1.0)


@pytest.mark.parametrize("name", ["442", "632", "2222/hexagon", "*x"])
def test_the_interior_rings_weighed_at_once_are_the_ring_by_ring_weights(name):
    """The mean-value weights of every interior vertex computed at once are those of
    the ring-by-ring computation, bit for bit; a ring that meets a neighbour twice (two
    neighbours at one point) is left to the ring-by-ring solve, which merges them."""
    from escherkit.tile.embedding import tutte_system
    from escherkit.tile.inverse import _interior_mvc, _mvc

    g = ek.get_group(name)
    mesh = ek.make_mesh(g, 9)
    with torch.no_grad():
        V = ek.OrbifoldTutte(mesh, g)(ek.random_theta(mesh, 1.5, 2)).numpy()
    s = tutte_system(mesh, g)
    ptr, dst = s._out_ptr, mesh.edges[:, 1]
    w, done = _interior_mvc(V, mesh.edges, ptr, s.roles.interior)
    assert done.all()
    for i in s.roles.interior:
        out = np.arange(ptr[i], ptr[i + 1])
        assert np.array_equal(w[out], _mvc(V[i], V[dst[out]]))
    # two stars: the first's six neighbours distinct, the second's two of them at one
    # point (its vertex 11 where 10 is)
    ang = np.arange(6) * np.pi / 3
    ring = np.c_[np.cos(ang), np.sin(ang)]
    P = np.concatenate([[[0.0, 0.0]], ring, [[5.0, 0.0]], ring + [5.0, 0.0]])
    P[11] = P[10]
    edges = np.array([(0, j) for j in range(1, 7)] + [(7, j) for j in range(8, 14)])
    w, done = _interior_mvc(P, edges, np.array([0, 6, 6, 6, 6, 6, 6, 6, 12]),
                            np.array([0, 7]))
    assert done.tolist() == [True, False]
    np.testing.assert_allclose(w[:6], 2 * np.tan(np.pi / 6))   # a regular star


@pytest.mark.parametrize("name", ["o", "xx", "**", "*x", "o/hexagon"])
@pytest.mark.parametrize("weight_range", [(0.05, 0.95), (0.005, 0.995)])
def test_the_balanced_inverse_reproduces_the_tile(name, weight_range):
    """Item 9 (issue 18): (theta, potential) for the balanced form gives the tile back to
    round-off, in the paper's weight range and in escherize's (the smoothed |c| of the
    inverse is the embedding's, whatever the range); directed theta read into the
    balanced embedding does not."""
    g = ek.get_group(name)
    mesh = ek.make_mesh(g, 5)
    emb = ek.OrbifoldTutte(mesh, g, weight_range=weight_range)
    assert emb.laplacian == "balanced"
    rng = np.random.default_rng(1)
    with torch.no_grad():
        emb.potential.copy_(torch.from_numpy(rng.normal(0, 0.3, len(mesh.faces))))
        V = emb(ek.random_theta(mesh, 2.0, 3)).numpy()
    theta, potential = tile_parameters(emb, V)
    back = ek.OrbifoldTutte(mesh, g, weight_range=weight_range)
    with torch.no_grad():
        back.potential.copy_(torch.from_numpy(potential))
        W = back(torch.from_numpy(theta)).numpy()
    assert np.abs(W - V).max() < 1e-10
    C = circulation_matrix(mesh, g)
    assert C.shape == (mesh.n_edges, len(mesh.faces))
    with torch.no_grad():
        back.potential.zero_()
        wrong = back(torch.from_numpy(reproducing_theta(emb.system, V))).numpy()
    assert np.abs(wrong - V).max() > 1e-3


def test_an_escherized_picture_run_loads_and_goes_on_in_the_raster_loop(tmp_path, capsys):
    path = tmp_path / "blob.png"
    img = np.zeros((80, 80, 4), dtype=np.uint8)
    yy, xx = np.mgrid[:80, :80]
    blob = ((yy - 40) / 30.0) ** 2 + ((xx - 40) / 22.0) ** 2 <= 1
    blob |= (np.abs(xx - 62) < 6) & (yy > 20) & (yy < 45)
    img[blob] = colourful(80, 80, (5, 75, 5, 75))[blob]
    Image.fromarray(img).save(path)
    out = tmp_path / "run"
    rc = main(["escherize", "--target", str(path), "--groups", "442", "--out",
               str(out), "--steps", "5", "--mesh-resolution", "7"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "slivers" in text and "texture stretch" in text and "colour error" in text
    result = json.loads((out / "result.json").read_text())
    q = result["quality"]
    assert {"slivers", "stretch", "stretch_above_4", "colour_error"} <= set(q)
    assert result["texture"] == "picture"
    run = ek.load_run(out)
    assert run.report.ok and run.texture.shape[0] == 3
    opt = optimizer_from_run(run, steps=2, guidance={"kind": "image", "target": str(path)},
                             optimize_geometry=True, render_size=32)
    with torch.no_grad():
        np.testing.assert_allclose(opt.vertices().numpy(), run.V, atol=1e-9)
    opt.step()
    with torch.no_grad():
        assert ek.check_tile(opt.mesh, opt.deformed_group(), opt.vertices().numpy()).ok
    # the saved tile is re-triangulated: its mesh travels with every run made from it
    assert run.mesh.remeshed
    again = save_result(opt, tmp_path / "refined")
    back = ek.load_run(again.run_dir)
    assert back.mesh.remeshed and np.array_equal(back.mesh.faces, run.mesh.faces)
    np.testing.assert_allclose(back.V, again.V, atol=1e-12)
    # a checkpoint carries it too: an interrupted run resumes on the same mesh
    cfg = OptimizeConfig.from_dict({**run.config.to_dict(), "steps": 2, "render_size": 32,
                                    "guidance": {"kind": "image", "target": str(path)},
                                    "checkpoint_every": 1})
    first = ek.optimize(cfg, out_dir=tmp_path / "resumed", mesh=run.mesh, progress=False)
    resumed = ek.optimize(OptimizeConfig.from_dict({**cfg.to_dict(), "steps": 3}),
                          out_dir=tmp_path / "resumed", resume=True, progress=False)
    assert np.array_equal(resumed.mesh.faces, run.mesh.faces) and resumed.report.ok
    assert len(resumed.history) == 3 and first.report.ok
    # and the editor opens it, and saves it back on the same mesh
    shaper, _ = shaper_from_run(out)
    assert shaper.mesh.remeshed and shaper.mesh.n_vertices == run.mesh.n_vertices
    save_run(shaper, tmp_path / "edited")
    assert np.array_equal(ek.load_run(tmp_path / "edited").mesh.faces, run.mesh.faces)


# ------------------------------------------------------------------------- bad pictures
def _png_with_size(path, w, h):
    """A PNG whose header claims w x h (its pixels are never decoded)."""
    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(
            ">I", zlib.crc32(kind + data) & 0xFFFFFFFF)
    ihdr = struct.pack(">IIBBBBB", w, h, 8, 0, 0, 0, 0)
    raw = zlib.compress(b"\x00" * (w + 1) * 2)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", raw)
                     + chunk(b"IEND", b""))
    return path


def test_pictures_of_every_kind_are_read(tmp_path):
    shape = np.zeros((60, 60), dtype=bool)
    shape[15:45, 10:50] = True
    # 16-bit grey: a shape at 20000/65535 on white
    a16 = np.where(shape, 20000, 65535).astype(np.uint16)
    Image.fromarray(a16).save(tmp_path / "g16.png")
    pic = load_picture(tmp_path / "g16.png")
    assert pic.channels == 1 and pic.mask.sum() == shape.sum()
    assert int(pic.pixels[0, 30, 30]) == round(20000 / 65535 * 255)
    # palette with a transparent index
    rgba = colourful(60, 60, (15, 45, 10, 50))
    Image.fromarray(rgba).quantize(64).save(tmp_path / "pal.png")
    pal = Image.open(tmp_path / "pal.png").convert("RGBA")
    pal.putalpha(Image.fromarray(np.where(shape, 255, 0).astype(np.uint8)))
    pal.convert("P", palette=Image.Palette.ADAPTIVE).save(tmp_path / "pal.png",
                                                          transparency=0)
    assert load_picture(tmp_path / "pal.png").channels == 3
    # grey with alpha
    la = np.stack([np.full((60, 60), 90, np.uint8), np.where(shape, 255, 0).astype(
        np.uint8)], axis=-1)
    Image.fromarray(la, "LA").save(tmp_path / "la.png")
    pic = load_picture(tmp_path / "la.png")
    assert pic.channels == 1 and pic.background == "transparent"
    assert pic.mask.sum() == shape.sum()
    # CMYK JPEG
    rgb = colourful(60, 60, (15, 45, 10, 50), alpha=False)
    Image.fromarray(rgb).convert("CMYK").save(tmp_path / "c.jpg", quality=95)
    pic = load_picture(tmp_path / "c.jpg")
    assert pic.channels == 3 and abs(int(pic.mask.sum()) - int(shape.sum())) < 40
    # WebP, and a figure touching the border
    touch = colourful(60, 60, (20, 60, 10, 50), alpha=False)
    Image.fromarray(touch).save(tmp_path / "t.webp", lossless=True)
    P = load_outline(tmp_path / "t.webp")
    assert abs(ek.fit.outline.signed_area(P) - 40 * 40) < 0.1 * 1600


def test_a_light_figure_on_black_is_the_figure_not_the_frame(tmp_path, capsys):
    m = np.zeros((64, 64), dtype=np.uint8)
    m[20:44, 12:40] = 255  # a white figure on black, the usual mask convention
    Image.fromarray(m).save(tmp_path / "mask.png")
    pic = load_picture(tmp_path / "mask.png")
    assert pic.mask.sum() == 24 * 28 and "dark" in pic.notes[0]
    P = load_outline(tmp_path / "mask.png")
    assert abs(ek.fit.outline.signed_area(P) - 24 * 28) < 0.1 * 24 * 28


@pytest.mark.parametrize("make,message", [
    (lambda p: Image.fromarray(np.zeros((1, 1), np.uint8)).save(p),
     r"at least 8 x 8 pixels .*, got 1 x 1"),
    (lambda p: Image.fromarray(np.zeros((100, 4), np.uint8)).save(p), r"got 4 x 100"),
    (lambda p: Image.fromarray(np.zeros((8, 5000), np.uint8)).save(p), r"got 5000 x 8"),
    (lambda p: _png_with_size(p, 20000, 20000), r"at most 64 MP .*got 20000 x 20000"),
    (lambda p: Image.fromarray(np.zeros((40, 40, 4), np.uint8)).save(p),
     "fully transparent"),
    (lambda p: Image.fromarray(np.zeros((40, 40, 3), np.uint8)).save(p),
     r"expected a figure, got a picture of one colour \(0, 0, 0\)"),
    (lambda p: Image.fromarray(np.pad(np.zeros((30, 30, 4), np.uint8), ((5, 5), (5, 5),
                                                                        (0, 0)),
                                      constant_values=255)).save(p),
     "opaque pixels on 100% of the picture's border"),
    (lambda p: Image.fromarray(np.random.default_rng(0).integers(
        0, 255, (40, 40, 3), dtype=np.uint8)).save(p), "border of no one colour"),
    (lambda p: p.write_bytes(b"GIF89a" + bytes(40)), "expected a PNG, JPEG or WebP"),
])
def test_bad_pictures_are_refused_before_any_work(tmp_path, capsys, make, message):
    path = tmp_path / "bad.png"
    make(path)
    with pytest.raises(ValueError, match=message) as err:
        load_picture(path)
    text = str(err.value)
    assert text.count("expected") == 1 and "bad.png" in text  # one message, the file named
    out = tmp_path / "out"
    assert main(["escherize", "--target", str(path), "--group", "442", "--out",
                 str(out)]) == 2
    cli = capsys.readouterr().err
    assert "Traceback" not in cli and cli.count("expected") == 1 and "bad.png" in cli
    assert not out.exists()  # refused before any work: nothing written


def test_the_save_splits_inside_spikes_when_the_plain_mesh_has_slivers(monkeypatch):
    """The fitted skimage horse (tests/data): the plain re-triangulation keeps fans of
    slivers in its spikes (above the 1% bar); the save goes on to the split one, which
    the inverse takes and check_tile passes, within the bar."""
    from pathlib import Path
    from types import SimpleNamespace

    from escherkit.fit import saving
    from escherkit.tile.quality import sliver_share
    data = np.load(Path(__file__).parent / "data" / "fitted_tile_with_spikes.npz")
    g = ek.get_group(str(data["group"]))
    fit = SimpleNamespace(mesh=ek.make_mesh(g, int(data["res"])), A=data["A"],
                          config=FitConfig())
    deformed = g.deformed(data["A"])

    def clean(tries):
        monkeypatch.setattr(saving, "REMESH_TRIES", tries)
        seconds = {}
        mesh, theta, potential, V, report = saving._clean_tile(
            fit, "remesh", data["tile"], g, deformed, seconds)
        assert report.ok and seconds["remesh"] > 0 and seconds["inverse"] > 0
        return sliver_share(V, mesh.faces)

    tries = saving.REMESH_TRIES
    plain = clean(tries[:1])
    assert plain > saving.SLIVER_GOAL
    assert clean(tries) <= saving.SLIVER_GOAL < plain
