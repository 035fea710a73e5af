import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
import torch  # noqa: E402

import escherkit as ek  # noqa: E402
from escherkit.pictures import tiling as T  # noqa: E402

WHITE = torch.ones(1, 4, 4)


def random_tile(name, res=8, sigma=1.5, seed=0):
    g = ek.get_group(name)
    m = ek.make_mesh(g, res)
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        V = ek.OrbifoldTutte(m, g)(torch.randn(m.n_edges, generator=gen,
                                               dtype=torch.float64) * sigma)
    return g, m, V.numpy()


def inner_point(m, V):
    """The point of the tile farthest from its outline (pole of inaccessibility)."""
    from shapely.geometry import Polygon
    from shapely.ops import polylabel

    p = polylabel(Polygon(V[m.boundary_loop]), tolerance=1e-4)
    return np.array([p.x, p.y])


def to_pixel(p, extent, size):
    xmin, xmax, ymin, ymax = extent
    ppu = size / (xmax - xmin)
    return int((ymax - p[1]) * ppu), int((p[0] - xmin) * ppu)


@pytest.mark.parametrize("name,count", [("632", 6), ("o", 1), ("xx", 2), ("442", 4),
                                        ("*632", 12), ("2222", 2)])
def test_orientation_classes_count_distinct_linear_parts(name, count):
    maps = ek.tile_copies(name, rings=1)
    labels = T.orientation_classes(maps)
    assert labels.dtype == np.int64 and labels.shape == (len(maps),)
    assert labels[0] == 0 and len(np.unique(labels)) == count
    for k in range(len(maps)):  # same label <=> same linear part (a pure translation apart)
        same = np.all(np.isclose(maps[:, :, :2], maps[k, :, :2], atol=1e-9), axis=(1, 2))
        assert np.array_equal(same, labels == labels[k])


def test_orientation_classes_bad_shape():
    with pytest.raises(ValueError, match=r"expected shape \(K, 2, 3\), got \(4, 2, 2\)"):
        T.orientation_classes(np.zeros((4, 2, 2)))


@pytest.mark.parametrize("name", ["632", "442", "xx", "*x"])
def test_white_texture_covers_the_window_without_seams(name):
    g, m, V = random_tile(name)
    img = T.tiling_image(m, V, WHITE, g, phi=0.4, size=160, colouring="none", outline=False,
                         background="black")
    assert img.shape == (160, 160, 3) and img.dtype == np.float32
    assert img.min() > 0.999  # white everywhere: no seam, no uncovered pixel


def test_uncovered_pixels_show_the_background():
    g, m, V = random_tile("442")
    # the copies of one lattice cell, in a window with room around them
    maps = ek.tile_copies(g, V, rings=0)
    pts = np.concatenate([V @ gk[:, :2].T + gk[:, 2] for gk in maps])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    c, r = (lo + hi) / 2, 0.6 * float(np.max(hi - lo))
    ext = (c[0] - r, c[0] + r, c[1] - r, c[1] + r)
    img = T.tiling_image(m, V, WHITE, g, size=128, rings=0, colouring="none", outline=False,
                         background="black", extent=ext)
    cover = img[..., 0].sum() / (128 / (2 * r)) ** 2  # covered area in tile units
    assert cover == pytest.approx(len(maps) * g.area, rel=1e-4)
    assert img[0, 0].max() == 0.0


def test_copies_of_different_classes_get_different_tints():
    g, m, V = random_tile("632", res=10)
    size, ext = 200, T.default_extent(g, V)
    img = T.tiling_image(m, V, WHITE, g, size=size, extent=ext, colouring="orientation",
                         outline=False)
    maps = ek.tile_copies(g, V, rings=1)
    labels = T.orientation_classes(maps)
    p = inner_point(m, V)
    seen = {}
    for lab, gk in zip(labels, maps):
        r, c = to_pixel(gk[:, :2] @ p + gk[:, 2], ext, size)
        if 0 <= r < size and 0 <= c < size:
            seen.setdefault(int(lab), []).append(img[r, c])
    assert len(seen) == 6
    palette = np.stack([T._rgb(c) for c in T.PALETTE])
    for lab, cols in seen.items():
        assert np.allclose(cols, palette[lab], atol=2e-3)  # white x tint = tint
    means = np.stack([np.mean(v, axis=0) for v in seen.values()])
    gaps = np.linalg.norm(means[:, None] - means[None], axis=-1)
    assert gaps[~np.eye(len(means), dtype=bool)].min() > 0.05


def test_texture_tint_multiplies_luminance_and_outline_is_dark():
    g, m, V = random_tile("442", res=10)
    size, ext = 256, T.default_extent(g, V)
    grey = torch.full((3, 4, 4), 0.5)
    img = T.tiling_image(m, V, grey, g, size=size, extent=ext, outline=True,
                         outline_width=3.0, dtype="uint8")
    assert img.dtype == np.uint8 and img.shape == (size, size, 3)
    r, c = to_pixel(inner_point(m, V), ext, size)
    assert np.allclose(img[r, c] / 255, 0.5 * T._rgb(T.PALETTE[0]), atol=3 / 255)
    # the middle of a boundary edge lies under the outline
    b = m.boundary_loop
    r, c = to_pixel(0.5 * (V[b[1]] + V[b[2]]), ext, size)
    assert img[r, c].max() < 80


def test_random_colouring_is_seeded():
    maps = ek.tile_copies("o", rings=2)
    a = T.copy_colours(maps, "random", seed=1)
    assert np.array_equal(a, T.copy_colours(maps, "random", seed=1))
    assert not np.array_equal(a, T.copy_colours(maps, "random", seed=2))
    assert len({tuple(c) for c in a}) > 1


def test_tile_image_alpha_is_the_tile_area():
    g, m, V = random_tile("632")
    tile = T.render_tile_image(m, V, WHITE, pixels_per_unit=40.0)
    assert float(tile.alpha.sum()) / 40.0**2 == pytest.approx(g.area, rel=1e-4)
    rgba = tile.rgba()
    assert rgba.shape == (*tile.shape, 4) and rgba.dtype == np.float32



@pytest.mark.parametrize("framing", [{"pixels_per_unit": 40.0}, {"size": 96, "margin": 0.1}],
                         ids=["scale", "square"])
@pytest.mark.parametrize("phi", [0.0, 0.7])
def test_tile_image_frame_maps_its_pixels_back_to_the_tile(framing, phi):
    """The one tile picture: its area is the tile's, and its alpha-weighted pixel centroid,
    mapped back through (origin, pixels_per_unit, phi), is the tile's area centroid."""
    from shapely.geometry import Polygon

    g, m, V = random_tile("442")
    tile = T.render_tile_image(m, V, WHITE, phi=phi, band=None, **framing)
    ppu, a = tile.pixels_per_unit, tile.alpha[0].astype(np.float64)
    assert tile.distance is None and tile.phi == phi
    assert a.sum() / ppu**2 == pytest.approx(g.area, rel=2e-3)
    rows, cols = np.indices(a.shape) + 0.5
    p = tile.origin + np.array([(a * cols).sum(), -(a * rows).sum()]) / (a.sum() * ppu)
    c = Polygon(V[m.boundary_loop]).centroid
    assert T.rotation(phi).T @ p == pytest.approx([c.x, c.y], abs=0.5 / ppu)
    if "size" in framing:  # the turned bounding box fits the square inside its margin
        assert tile.shape == (96, 96)
        rim = np.ones_like(a, dtype=bool)
        rim[9:-9, 9:-9] = False
        assert a[rim].max() < 1e-6 and a.max() > 0.99


def test_tile_image_wants_one_framing():
    g, m, V = random_tile("o")
    for kw, got in (({}, "neither"), ({"pixels_per_unit": 10.0, "size": 32}, "both")):
        with pytest.raises(ValueError, match=f"expected pixels_per_unit or size, got {got}"):
            T.render_tile_image(m, V, WHITE, **kw)
    with pytest.raises(ValueError, match="size: expected a positive int, got 0"):
        T.render_tile_image(m, V, WHITE, size=0)

def test_bad_inputs_name_expected_and_got():
    g, m, V = random_tile("442")
    with pytest.raises(ValueError, match=r"texture: expected shape \(C, Ht, Wt\).*got \(2, 4, 4\)"):
        T.tiling_image(m, V, torch.ones(2, 4, 4), g, size=32)
    with pytest.raises(ValueError, match=r"V: expected shape \(\d+, 2\).*got \(3, 2\)"):
        T.tiling_image(m, V[:3], WHITE, g, size=32)
    with pytest.raises(ValueError, match="colouring: expected one of"):
        T.tiling_image(m, V, WHITE, g, size=32, colouring="rainbow")
    with pytest.raises(ValueError, match="size: expected a positive int"):
        T.tiling_image(m, V, WHITE, g, size=0)
    with pytest.raises(ValueError, match="extent: expected xmin < xmax"):
        T.tiling_image(m, V, WHITE, g, size=32, extent=(1, 0, 0, 1))


def test_plot_helpers_draw_every_copy():
    g, m, V = random_tile("xx")
    fig, (a, b) = plt.subplots(1, 2)
    T.plot_tile(a, m, g, V)
    g4 = ek.get_group("442")
    T.plot_tile(b, ek.make_mesh(g4, 5), g4)
    labels = sorted(t.get_text() for t in b.texts if t.get_text())
    assert labels == sorted(str(o) for _, o in g4.cones)
    b.clear()
    coll = T.plot_tiling(b, m, g, V, rings=1, phi=0.3)
    assert len(coll.get_paths()) == len(ek.tile_copies(g, V, rings=1))
    gm = ek.get_group("*632")
    T.plot_tile(a, ek.make_mesh(gm, 5), gm, show_mesh=False)
    plt.close(fig)


# ------------------------------------------------------------------ pictures at a size
@pytest.mark.parametrize("name,phi", [("632", 0.4), ("2222/hexagon", 1.1), ("*x", 0.0)])
@pytest.mark.parametrize("size", [(48, 120), (120, 48)], ids=["landscape", "portrait"])
def test_tiling_picture_covers_its_frame_edge_to_edge(name, phi, size):
    g, m, V = random_tile(name)
    ext = T.frame_extent(g, V, phi, size)
    assert (ext[1] - ext[0]) / (ext[3] - ext[2]) == pytest.approx(size[1] / size[0])
    img = T.tiling_image(m, V, WHITE, g, phi=phi, size=size, colouring="none", outline=False,
                         background="black")
    assert img.shape == (*size, 3) and img.min() > 0.999  # no paper shows anywhere


@pytest.mark.parametrize("name", ["632", "2222/hexagon", "*x", "22x"])
def test_the_window_s_copies_are_those_of_the_square_of_rings(name):
    """The window's cells counted along each lattice vector give the same copies meeting
    it as the square of rings does, in the same order, from fewer copies made."""
    g, m, V = random_tile(name)
    ext = T.frame_extent(g, V, 0.7, (64, 160))
    square = ek.tile_copies(g, V, T.rings_to_cover(g, V, ext, 0.7))
    pair = T.cells_to_cover(g, V, ext, 0.7)
    fewer = T.window_copies(g, V, 0.7, ext)
    assert len(fewer) <= len(square)
    a = square[T.copies_meeting(g, V, square, 0.7, ext)]
    b = fewer[T.copies_meeting(g, V, fewer, 0.7, ext)]
    np.testing.assert_array_equal(a, b)
    assert len(fewer) == g.copies_per_cell * (2 * pair[0] + 1) * (2 * pair[1] + 1)


def test_an_elongated_tile_s_tiling_is_drawn_edge_to_edge():
    """A 200:1 rectangle (group o, the lattice stretched) used to need 232 rings of cells,
    216,225 copies, and was refused; counted along each lattice vector its window needs
    49 x 7 cells."""
    g = ek.get_group("o")
    A = np.diag([200.0 ** 0.5, 200.0 ** -0.5])
    d = g.deformed(A)
    m = ek.make_mesh(g, 5)
    with torch.no_grad():
        V = ek.OrbifoldTutte(m, g)().numpy() @ A.T
    ext = T.frame_extent(d, V, 0.0, 96)
    assert len(T.window_copies(d, V, 0.0, ext)) < 1000
    img = T.tiling_image(m, V, WHITE, d, size=96, colouring="none", outline=False,
                         background="black")
    assert img.shape == (96, 96, 3) and img.min() > 0.999
    with pytest.raises(ValueError, match="non-negative int or a pair"):
        ek.tile_copies(d, V, (1, -1))


def _half(a):
    return a.reshape(a.shape[0] // 2, 2, a.shape[1] // 2, 2, 3).mean(axis=(1, 3))


def test_a_larger_picture_shows_more_detail_or_more_copies():
    g, m, V = random_tile("442", res=10)
    # 8 x 8 random squares of 8 texels: too fine for 64 px, resolved at 128 px
    tex = torch.rand(1, 8, 8, generator=torch.Generator().manual_seed(3))
    tex = tex.repeat_interleave(8, 1).repeat_interleave(8, 2)
    kw = dict(colouring="none", outline=False, phi=0.3)
    # cells fixed: the same copies, and the larger picture is rendered at its own scale,
    # not upscaled: it is much closer to the truth (rendered finer still, then reduced)
    small = T.tiling_image(m, V, tex, g, size=64, cells=2, **kw)
    large = T.tiling_image(m, V, tex, g, size=128, cells=2, **kw)
    truth = _half(T.tiling_image(m, V, tex, g, size=256, cells=2, **kw))
    upscaled = small.repeat(2, axis=0).repeat(2, axis=1)
    assert np.abs(large - truth).mean() < 0.5 * np.abs(upscaled - truth).mean()
    # cell size fixed: the same scale; the larger picture holds the smaller one in its
    # middle and more copies around it
    small = T.tiling_image(m, V, tex, g, size=64, cell_size=24.0, **kw)
    large = T.tiling_image(m, V, tex, g, size=128, cell_size=24.0, **kw)
    assert np.abs(large[32:96, 32:96] - small).mean() < 0.01
    a = T.frame_extent(g, V, 0.3, 64, cell_size=24.0)
    b = T.frame_extent(g, V, 0.3, 128, cell_size=24.0)
    assert (b[1] - b[0]) * (b[3] - b[2]) == pytest.approx(4 * (a[1] - a[0]) * (a[3] - a[2]))
    with pytest.raises(ValueError, match="cells, cell_size: expected one of them"):
        T.frame_extent(g, V, 0.0, 64, cells=2, cell_size=10)
    with pytest.raises(ValueError, match="cell_size: expected a positive number, got -1"):
        T.tiling_image(m, V, tex, g, size=32, cell_size=-1)


def _svg_copies(path):
    import re
    import xml.etree.ElementTree as ET

    from shapely.geometry import Polygon

    ns = "{http://www.w3.org/2000/svg}"
    root = ET.parse(path).getroot()
    polys = [Polygon([tuple(map(float, q.split(","))) for q in p.get("d")[2:-2].split()])
             for p in root.iter(f"{ns}path")]
    w, h = (float(v) for v in root.get("viewBox").split()[2:])
    clipped = root.find(f".//{ns}g[@clip-path='url(#frame)']")
    rect = root.find(f".//{ns}clipPath[@id='frame']/{ns}rect")
    return root, polys, (w, h), clipped, rect, re


@pytest.mark.parametrize("name,phi", [("632", 0.4), ("22x/hexagon", 2.0)])
@pytest.mark.parametrize("page", [(300.0, 200.0), (150.0, 240.0)], ids=["landscape",
                                                                         "portrait"])
def test_tiling_svg_fills_its_frame_edge_to_edge(tmp_path, name, phi, page):
    import shapely
    from shapely.geometry import box

    from escherkit.pictures import export as ex

    g, m, V = random_tile(name)
    pic = T.render_tile_image(m, V, torch.rand(1, 8, 8), pixels_per_unit=20.0)
    path = ex.save_tiling_svg(tmp_path / "t.svg", m, V, g, tile_png=pic, phi=phi,
                              width_mm=page[0], height_mm=page[1])
    root, polys, (w, h), clipped, rect, _ = _svg_copies(path)
    assert (w, h) == page and root.get("height") == f"{page[1]:g}mm"
    frame = box(0, 0, w, h)
    union = shapely.union_all(polys)
    assert frame.difference(union).area < 1e-6 * frame.area  # covered, edge to edge
    assert all(box(*p.bounds).intersects(frame) for p in polys)  # none wholly outside
    assert clipped is not None and len(clipped.findall(".//{http://www.w3.org/2000/svg}path")) \
        == len(polys)  # everything is clipped at the frame
    assert [float(rect.get(k)) for k in ("x", "y", "width", "height")] == [0, 0, w, h]


def test_tiling_svg_larger_page_more_detail_or_more_copies(tmp_path):
    from escherkit.pictures import export as ex

    g, m, V = random_tile("442")
    counts = {}
    for key, kw in {"cells": {"cells": 3}, "cell_mm": {"cell_mm": 40.0}}.items():
        for width in (100.0, 300.0):
            ex.save_tiling_svg(tmp_path / "t.svg", m, V, g, width_mm=width, **kw)
            counts[key, width] = len(_svg_copies(tmp_path / "t.svg")[1])
    assert counts["cells", 300.0] == counts["cells", 100.0]  # the same copies, larger
    assert counts["cell_mm", 300.0] > 4 * counts["cell_mm", 100.0]  # nine times the area
    with pytest.raises(ValueError, match="rings: a patch of whole copies has no frame"):
        ex.save_tiling_svg(tmp_path / "t.svg", m, V, g, rings=1, cells=2)


def test_outline_distance_is_the_exact_distance_within_its_band():
    # a long, wiggly outline (many segments, many bins of pixels): every pixel within the
    # band has its exact distance to the closed polyline, the others band + 1
    t = np.linspace(0, 2 * np.pi, 400, endpoint=False)
    r = 150 + 40 * np.sin(7 * t) + 15 * np.cos(23 * t)
    P = np.stack([200 + r * np.cos(t), 190 + 0.8 * r * np.sin(t)], 1)
    h, w, band = 380, 410, 6.0
    dist = T._outline_distance(P, h, w, band)[0]
    ys, xs = np.mgrid[0:h, 0:w]
    q = np.stack([xs.ravel() + 0.5, ys.ravel() + 0.5], 1)
    A, B = P, np.roll(P, -1, 0)
    exact = np.full(len(q), np.inf)
    for a, b in zip(A, B):   # float64, every segment for every pixel
        d = b - a
        s = np.clip(((q - a) @ d) / (d @ d), 0, 1)
        exact = np.minimum(exact, np.linalg.norm(q - (a + s[:, None] * d), axis=1))
    exact = exact.reshape(h, w)
    inside = exact <= band
    assert inside.sum() > 20000
    assert np.abs(dist[inside] - exact[inside]).max() < 1e-3
    # beyond the band: the exact distance where it was measured, else band + 1 (never less
    # than the band, so that an outline drawn within the band is the same)
    assert np.all(dist[~inside] > band - 1e-3)
    assert np.all((dist[~inside] == np.float32(band + 1))
                  | (np.abs(dist[~inside] - exact[~inside]) < 1e-3))
