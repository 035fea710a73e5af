"""The numpy twin of the picture path (escherkit.pictures._raster) against the torch
renderer it ports, known answers, and that it imports without torch."""

import subprocess
import sys

import numpy as np
import pytest
import torch
import torch.nn.functional as F

import escherkit as ek
from escherkit.pictures import _raster as npr
from escherkit.render import Camera, frame_tile, render_tiles
from escherkit.render import raster as t_raster
from escherkit.render import render as t_render
from escherkit.render import silhouette as t_sil
from escherkit.render import texturing as t_tex

CASES = [("632", 0), ("442", 1), ("o", 2), ("*632", 3), ("333", 4), ("2222", 5)]


def _tile(group, seed, resolution=8):
    mesh = ek.make_mesh(group, resolution)
    emb = ek.OrbifoldTutte(mesh, group)
    V = emb(ek.random_theta(mesh, 1.0, seed)).detach().to(torch.float64)
    return mesh, V


def _cameras(V):
    """(camera, H, W): the tile framed in 64 x 64, and scaled, turned and shifted into
    97 x 131 so that part of it lies outside the image."""
    framed = frame_tile(V, 64, 64)
    out = Camera(phi=torch.tensor([0.3], dtype=torch.float64),
                 scale=framed.scale * 2.2,
                 translation=framed.translation * 2.2 + torch.tensor([[0.9, -0.5]],
                                                                    dtype=torch.float64))
    return [(framed, 64, 64), (out, 97, 131)]


def _scenes():
    for group, seed in CASES:
        mesh, V = _tile(group, seed)
        for k, (cam, h, w) in enumerate(_cameras(V)):
            yield pytest.param(mesh, V, cam, h, w, k == 1, id=f"{group}-{seed}-{h}x{w}")


SCENES = list(_scenes())


@pytest.mark.parametrize("mesh, V, cam, h, w, outside", SCENES)
def test_ids_and_coverage_equal_the_torch_renderer(mesh, V, cam, h, w, outside):
    vp = cam.to_pixels(V, h, w)  # (1, n, 2) float64
    px = vp[0].numpy()
    if outside:
        assert (px[:, 0] < 0).any() or (px[:, 0] > w).any() or (px[:, 1] < 0).any() \
            or (px[:, 1] > h).any()
        assert ((px[:, 0] > 0) & (px[:, 0] < w) & (px[:, 1] > 0) & (px[:, 1] < h)).any()
    faces = torch.as_tensor(mesh.faces)
    ids = npr.rasterize_ids(px, mesh.faces, h, w)
    assert ids.dtype == np.int64 and ids.shape == (h, w)
    np.testing.assert_array_equal(ids, t_raster.rasterize_ids(vp, faces, h, w)[0].numpy())
    assert (ids >= 0).sum() > 100

    edges, edge_face = npr.boundary_edges(mesh.faces)
    t_edges, t_face = t_sil.boundary_edges(faces)
    np.testing.assert_array_equal(edges, t_edges.numpy())
    np.testing.assert_array_equal(edge_face, t_face.numpy())

    alpha, fringe = npr.coverage(px, mesh.faces, h, w)
    t_alpha, t_fringe = t_sil.coverage(vp, faces, h, w)
    assert alpha.shape == (h, w) and fringe.dtype == np.int64
    assert np.abs(alpha - t_alpha[0, 0].numpy()).max() < 1e-9
    np.testing.assert_array_equal(fringe, t_fringe[0].numpy())
    assert 0.0 <= alpha.min() and alpha.max() <= 1.0
    partial = (alpha > 1e-9) & (alpha < 1 - 1e-9)  # interior sums round to 1 - 1e-16
    assert partial.any() and (fringe[partial] >= 0).all()


@pytest.mark.parametrize("mesh, V, cam, h, w, outside", SCENES)
@pytest.mark.parametrize("texture", ["random", "flat"])
def test_render_mesh_equals_render_tiles(mesh, V, cam, h, w, outside, texture):
    gen = torch.Generator().manual_seed(h * w)
    tex = (torch.rand(3, 64, 48, generator=gen, dtype=torch.float64) if texture == "random"
           else torch.ones(1, 1, 1, dtype=torch.float64))
    ref = render_tiles(V, mesh.faces, mesh.uv, tex, cam, h, w)
    px = cam.to_pixels(V, h, w)[0].numpy()
    image, alpha, tri_id = npr.render_mesh(px, mesh.faces, mesh.uv, tex.numpy(), h, w)
    assert image.shape == (tex.shape[0], h, w) and image.dtype == np.float64
    assert np.abs(image - ref.image[0].numpy()).max() < 1e-6
    assert np.abs(alpha - ref.alpha[0, 0].numpy()).max() < 1e-9
    np.testing.assert_array_equal(tri_id, ref.tri_id[0].numpy())
    if texture == "flat":
        np.testing.assert_allclose(image[0], alpha, atol=1e-12)


def test_face_uv_maps_and_texture_lookup_equal_torch():
    mesh, V = _tile("442", 7)
    cam = frame_tile(V, 80, 80)
    vp = cam.to_pixels(V, 80, 80)
    faces = torch.as_tensor(mesh.faces)
    uv = torch.as_tensor(mesh.uv)
    for size in ((64, 48), (4, 4), (1000, 7)):
        table = npr.face_uv_maps(vp[0].numpy(), mesh.faces, mesh.uv, size)
        ref = t_render.face_uv_maps(vp, faces, uv, size)[0].numpy()
        assert table.shape == (len(mesh.faces), 9)
        np.testing.assert_allclose(table, ref, rtol=1e-12, atol=1e-12)

    rng = np.random.default_rng(3)
    for shape in ((3, 64, 48), (1, 37, 21), (2, 1, 9), (3, 1, 1)):
        tex = rng.random(shape)
        levels = npr.mip_pyramid(tex)
        t_levels = t_tex.mip_pyramid(torch.as_tensor(tex)[None])
        assert len(levels) == len(t_levels)
        for a, b in zip(levels, t_levels):
            np.testing.assert_allclose(a, b[0].numpy(), rtol=0, atol=1e-14)
        uv_px = rng.uniform(-0.3, 1.3, (23, 17, 2))
        lod = rng.uniform(-1.0, len(levels) + 1.0, (23, 17))
        lod[0, :4] = [0.0, 1.0, 2.0, float(len(levels) - 1)]
        got = npr.sample_texture(tex, uv_px, lod)
        want = t_tex.texture(torch.as_tensor(tex)[None], torch.as_tensor(uv_px)[None],
                             lod=torch.as_tensor(lod)[None])[0].numpy()
        assert got.shape == (shape[0], 23, 17)
        assert np.abs(got - want).max() < 1e-12


def test_a_square_on_pixel_corners_covers_exactly_its_pixels():
    h, w = 12, 15
    for flip in (False, True):
        verts = np.array([[3.0, 2.0], [9.0, 2.0], [9.0, 7.0], [3.0, 7.0]])
        faces = np.array([[0, 1, 2], [0, 2, 3]])
        if flip:
            faces = faces[:, ::-1].copy()
        alpha, fringe = npr.coverage(verts, faces, h, w)
        inside = np.zeros((h, w), dtype=bool)
        inside[2:7, 3:9] = True
        np.testing.assert_allclose(alpha[inside], 1.0, atol=1e-12)
        assert (alpha[~inside] == 0).all()
        assert alpha.sum() == pytest.approx(30.0, abs=1e-9)
        ids = npr.rasterize_ids(verts, faces, h, w)
        assert ((ids >= 0) == inside).all()
        assert set(np.unique(ids[inside])) == {0, 1}
        image, a2, _ = npr.render_mesh(verts, faces, np.zeros((4, 2)), np.full((1, 1, 1), 0.5),
                                       h, w)
        np.testing.assert_allclose(image[0], 0.5 * alpha, atol=1e-12)


def _cross(a, b):
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _clipped_area(tri, h, w):
    """Area of a triangle (3, 2) inside the box [0, w] x [0, h] (Sutherland-Hodgman)."""
    poly = [tuple(p) for p in tri]
    for axis, bound, keep_below in ((0, 0.0, False), (0, w, True), (1, 0.0, False),
                                    (1, h, True)):
        side = [(p[axis] <= bound) if keep_below else (p[axis] >= bound) for p in poly]
        out = []
        for i, p in enumerate(poly):
            q = poly[(i + 1) % len(poly)]
            if side[i]:
                out.append(p)
            if side[i] != side[(i + 1) % len(poly)]:
                t = (bound - p[axis]) / (q[axis] - p[axis])
                out.append((p[0] + t * (q[0] - p[0]), p[1] + t * (q[1] - p[1])))
        poly = out
        if not poly:
            return 0.0
    x, y = np.array(poly).T
    return 0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


@pytest.mark.parametrize("seed", range(8))
def test_a_triangle_covers_its_area_inside_the_image(seed):
    rng = np.random.default_rng(seed)
    h, w = 37, 53
    tri = np.column_stack((rng.uniform(0, w, 3), rng.uniform(0, h, 3)))
    if seed >= 4:  # one corner well outside the image, on a side chosen by the seed
        tri[0] = [(-0.4, 1.4)[seed % 2] * w, (-0.3, 1.3)[seed // 2 % 2] * h]
    full = 0.5 * abs(_cross(tri[1] - tri[0], tri[2] - tri[0]))
    area = _clipped_area(tri, h, w)
    assert area > 1.0 and (area < full - 1.0 if seed >= 4 else area == pytest.approx(full))
    alpha, _ = npr.coverage(tri, np.array([[0, 1, 2]]), h, w)
    assert alpha.sum() == pytest.approx(area, abs=1e-9)


def test_a_triangle_partly_outside_counts_only_the_part_inside():
    tri = np.array([[-10.0, 5.0], [30.0, -4.0], [12.0, 40.0]])
    h, w = 20, 25
    alpha, _ = npr.coverage(tri, np.array([[0, 1, 2]]), h, w)
    full = 0.5 * abs(_cross(tri[1] - tri[0], tri[2] - tri[0]))
    inside = _clipped_area(tri, h, w)
    assert inside < full - 50.0
    assert alpha.sum() == pytest.approx(inside, abs=1e-9)


def test_a_folded_mesh_gives_the_largest_index():
    verts = np.array([[2.0, 2.0], [30.0, 3.0], [4.0, 25.0],
                      [10.0, 8.0], [40.0, 12.0], [12.0, 30.0],
                      [1.0, 1.0], [20.0, 1.5], [2.0, 20.0]])
    faces = np.array([[0, 1, 2], [3, 4, 5], [6, 7, 8]])
    h, w = 32, 44
    ids = npr.rasterize_ids(verts, faces, h, w)
    centres = np.stack(np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5), -1)

    def sides(k):
        a, b, c = verts[faces[k]]
        return [_cross(q - p, centres - p) for p, q in ((a, b), (b, c), (c, a))]

    def inside(k):
        d = sides(k)
        return ((d[0] > 0) & (d[1] > 0) & (d[2] > 0)) | ((d[0] < 0) & (d[1] < 0) & (d[2] < 0))

    expect = np.full((h, w), -1)
    for k in range(3):
        expect[inside(k)] = k
    on_edge = np.any([d == 0 for k in range(3) for d in sides(k)], axis=0)
    assert (inside(0) & inside(1)).sum() > 50 and (inside(0) & inside(1) & inside(2)).any()
    np.testing.assert_array_equal(ids[~on_edge], expect[~on_edge])
    t_ids = t_raster.rasterize_ids(torch.as_tensor(verts)[None], torch.as_tensor(faces), h, w)
    np.testing.assert_array_equal(ids, t_ids[0].numpy())
    np.testing.assert_array_equal(npr.rasterize_ids(verts, faces, h, w, chunk_size=7), ids)


@pytest.mark.parametrize("padding", ["border", "zeros"])
@pytest.mark.parametrize("shape", [(3, 7, 5), (1, 1, 1), (2, 1, 6), (4, 9, 1), (3, 32, 40)])
def test_sample_bilinear_equals_grid_sample(padding, shape):
    rng = np.random.default_rng(sum(shape))
    img = rng.random(shape)
    _, hh, ww = shape
    x = rng.uniform(-2.0, ww + 2.0, (31, 29))
    y = rng.uniform(-2.0, hh + 2.0, (31, 29))
    x[0, :6] = [0.0, 0.5, ww - 0.5, ww, -0.5, ww + 0.5]  # edges and centres of the border
    y[1, :6] = [0.0, 0.5, hh - 0.5, hh, -0.5, hh + 0.5]
    gx, gy = 2.0 * x / ww - 1.0, 2.0 * y / hh - 1.0
    grid = torch.as_tensor(np.stack((gx, gy), -1))[None]
    want = F.grid_sample(torch.as_tensor(img)[None], grid, mode="bilinear",
                         padding_mode=padding, align_corners=False)[0].numpy()
    got = npr.sample_bilinear(img, x, y, padding)
    assert got.shape == (shape[0], 31, 29)
    assert np.abs(got - want).max() < 1e-6
    assert np.abs(npr.grid_sample(img, gx, gy, padding) - want).max() < 1e-6
    # texel centres read the texel itself
    j, i = ww // 2, hh // 2
    np.testing.assert_allclose(npr.sample_bilinear(img, j + 0.5, i + 0.5, padding),
                               img[:, i, j], atol=1e-15)


def test_bad_arguments_raise_value_error():
    with pytest.raises(ValueError, match="padding"):
        npr.sample_bilinear(np.zeros((1, 2, 2)), 0.5, 0.5, "reflect")
    with pytest.raises(ValueError, match="finite"):
        npr.sample_bilinear(np.zeros((1, 2, 2)), np.nan, 0.5)
    with pytest.raises(ValueError, match="verts_px"):
        npr.rasterize_ids(np.zeros((3, 3)), np.array([[0, 1, 2]]), 4, 4)
    with pytest.raises(ValueError, match="faces"):
        npr.coverage(np.zeros((3, 2)), np.array([[0, 1, 3]]), 4, 4)
    with pytest.raises(ValueError, match="height"):
        npr.rasterize_ids(np.zeros((3, 2)), np.array([[0, 1, 2]]), 0, 4)


def test_the_module_imports_without_torch():
    code = ("import sys, escherkit.pictures._raster as r; "
            "assert 'torch' not in sys.modules, 'torch imported'; "
            "import numpy as np; "
            "img, a, ids = r.render_mesh(np.array([[1., 1.], [6., 1.], [1., 6.]]), "
            "np.array([[0, 1, 2]]), np.zeros((3, 2)), np.ones((3, 4, 4)), 8, 8); "
            "assert 'torch' not in sys.modules and abs(a.sum() - 12.5) < 1e-9")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr


def test_render_mesh_looks_colours_up_in_chunks_that_change_nothing(monkeypatch):
    """The per-pixel lookups go a chunk of pixels at a time (bounded memory on a large
    picture): any chunk size gives the same image, bit for bit."""
    mesh, V = _tile("632", 3)
    cam, h, w = _cameras(V)[1]
    px = cam.to_pixels(V, h, w)[0].numpy()
    tex = np.random.default_rng(5).random((3, 40, 56))
    whole = npr.render_mesh(px, mesh.faces, mesh.uv, tex, h, w)[0]
    monkeypatch.setattr(npr, "LOOKUP_CHUNK", 37)
    chunked = npr.render_mesh(px, mesh.faces, mesh.uv, tex, h, w)[0]
    assert (whole > 0).sum() > 37 * 10   # many chunks
    np.testing.assert_array_equal(chunked, whole)


def test_a_flat_texture_gives_its_colour_and_one_texel_apart_is_looked_up(monkeypatch):
    """A texture whose texels are all one colour per channel is sampled as that colour
    (what the lookups give, to the last bit of a blend); one texel apart, anywhere, and
    every lookup is made."""
    from escherkit.pictures import _raster

    rng = np.random.default_rng(0)
    uv = rng.uniform(-0.2, 1.2, (50, 2))
    lod = rng.uniform(0.0, 5.0, 50)
    flat = np.empty((3, 32, 32), np.float32)
    flat[:] = np.array([0.9, 0.5, 0.25], np.float32)[:, None, None]
    fast = _raster.sample_texture(flat, uv, lod)
    assert fast.shape == (3, 50) and fast.dtype == np.float64
    assert np.array_equal(fast, np.repeat(flat[:, 0, 0].astype(np.float64)[:, None], 50, 1))
    with monkeypatch.context() as m:
        m.setattr(_raster, "_flat_colour", lambda img: None)
        np.testing.assert_allclose(_raster.sample_texture(flat, uv, lod), fast, rtol=1e-12)
    odd = flat.copy()
    odd[1, 7, 20] = 0.0           # (a texel the quick comparisons do not see)
    assert _raster._flat_colour(odd) is None
    near = _raster.sample_texture(odd, np.array([[20.5 / 32, 1 - 7.5 / 32]]), np.zeros(1))
    assert near[1, 0] == 0.0 and near[0, 0] == np.float32(0.9)
    assert _raster._flat_colour(np.zeros((1, 0, 0), np.float32)) is None
