"""Proper colourings of the tilings: neighbours differ, the pattern repeats, few colours.

Adjacency here is geometric (independent of the side pairings that ``colour_copies``
uses): two copies are neighbours when their outlines share a segment of positive length.
"""

import numpy as np
import pytest
import shapely
from shapely.geometry import LineString, Polygon

import escherkit as ek
from escherkit.pictures import tiling as T

ALL = ek.group_names()


def random_tile(name, res=8, seed=3):
    g = ek.get_group(name)
    m = ek.make_mesh(g, res)
    emb = ek.OrbifoldTutte(m, g)
    import torch

    with torch.no_grad():
        V = emb(ek.random_theta(m, 1.5, seed)).numpy()
    return g, m, V


def outlines(m, V, maps):
    P = V[m.boundary_loop]
    return np.einsum("kij,bj->kbi", maps[:, :, :2], P) + maps[:, None, :, 2]


def geometric_neighbours(polys, tol):
    """Pairs (k, l) of outlines that share a boundary segment longer than ``tol``."""
    rings = [LineString(np.r_[p, p[:1]]) for p in polys]
    tree = shapely.STRtree([Polygon(p) for p in polys])
    pairs = set()
    for k, ring in enumerate(rings):
        for l in tree.query(Polygon(polys[k]).buffer(tol)):
            if l > k:
                shared = ring.intersection(rings[l].buffer(tol * 1e-3))
                if shared.length > tol:
                    pairs.add((k, int(l)))
    return pairs


def two_colourable(n, pairs):
    adj = [[] for _ in range(n)]
    for a, b in pairs:
        adj[a].append(b)
        adj[b].append(a)
    side = [-1] * n
    for s in range(n):
        if side[s] >= 0:
            continue
        side[s], stack = 0, [s]
        while stack:
            u = stack.pop()
            for v in adj[u]:
                if side[v] < 0:
                    side[v] = 1 - side[u]
                    stack.append(v)
                elif side[v] == side[u]:
                    return False
    return True


@pytest.mark.parametrize("name", ALL)
def test_proper_colouring_at_a_random_tile(name):
    g, m, V = random_tile(name)
    maps = ek.tile_copies(g, V, rings=2)
    colours = ek.colour_copies(g, V, maps)
    assert colours.dtype == np.int64 and colours.shape == (len(maps),) and colours[0] == 0
    polys = outlines(m, V, maps)
    size = float(np.ptp(V, axis=0).max())
    pairs = geometric_neighbours(polys, 1e-6 * size)
    # every side of the tile is shared with exactly the copy its pairing or mirror gives
    def key(gk):
        return tuple(np.round(np.asarray(gk).ravel(), 6) + 0.0)

    tile_nbrs = {key(maps[b]) for a, b in pairs if a == 0}
    assert len(tile_nbrs) >= 3 and tile_nbrs == {key(h) for h in g.generators()}
    assert all(colours[a] != colours[b] for a, b in pairs), "neighbours share a colour"
    # fewest colours: the patch itself needs as many (1 colour fails on any edge, 2 on an
    # odd cycle), so no colouring at all, periodic or not, does better
    k = int(colours.max()) + 1
    assert set(colours.tolist()) == set(range(k))
    assert k in (2, 3)
    if k == 3:
        assert not two_colourable(len(polys), pairs)
    # periodic: translating a copy by a period of the colouring keeps its colour
    pc = T.proper_colouring(g)
    assert pc.n_colours == k
    L = g.lattice
    assert np.allclose(np.linalg.solve(L.T, pc.periods.T), np.round(np.linalg.solve(
        L.T, pc.periods.T)))  # periods are lattice vectors
    assert abs(np.linalg.det(pc.periods)) == pytest.approx(pc.index * abs(np.linalg.det(L)))
    colour_of = {key(gk): c for gk, c in zip(maps, colours)}
    checked = 0
    for gk, c in zip(maps, colours):
        for u in pc.periods:
            moved = gk.copy()
            moved[:, 2] += u
            other = colour_of.get(key(moved))
            if other is not None:
                assert other == c
                checked += 1
    assert checked > len(maps) // 2


@pytest.mark.parametrize("name,count", [("o", 2), ("o/hexagon", 3), ("2222", 2), ("333", 3),
                                        ("632", 2), ("*632", 2), ("3*3", 3)])
def test_colour_counts_known_from_the_geometry(name, count):
    # square torus: a checkerboard; hexagonal torus (6 neighbours, 3 around a point): 3;
    # 632 and *632: the triangle grids are 2-colourable; 333 and 3*3: 3 around a point
    assert T.proper_colouring(name).n_colours == count


def test_colouring_is_deterministic_and_independent_of_the_window():
    g, m, V = random_tile("442")
    small, big = ek.tile_copies(g, V, rings=1), ek.tile_copies(g, V, rings=3)
    a = ek.colour_copies(g, V, small)
    assert np.array_equal(a, ek.colour_copies(g, V, small))
    assert np.array_equal(a, ek.colour_copies(g, V, big)[:len(small)])
    T._PROPER_CACHE.clear()
    assert np.array_equal(a, ek.colour_copies(g, V, small))


def test_other_schemes():
    g, m, V = random_tile("632")
    maps = ek.tile_copies(g, V, rings=1)
    labels = ek.colour_copies(g, V, maps, "orientation")
    # one label per linear part: copies a translation apart share it, the others differ
    for i in range(len(maps)):
        for j in range(len(maps)):
            same = np.allclose(maps[i][:, :2], maps[j][:, :2], atol=1e-9)
            assert (labels[i] == labels[j]) == same
    assert len(set(labels.tolist())) == 6  # 632: six rotations
    assert np.array_equal(ek.colour_copies(g, V, maps, "none"), np.zeros(len(maps)))


def test_bad_inputs_name_expected_and_got():
    g, m, V = random_tile("442")
    maps = ek.tile_copies(g, V, rings=1)
    with pytest.raises(ValueError, match="scheme: expected one of .*got 'rainbow'"):
        ek.colour_copies(g, V, maps, "rainbow")
    with pytest.raises(ValueError, match=r"maps: expected shape \(K, 2, 3\), got \(\d+, 2, 2\)"):
        ek.colour_copies(g, V, maps[:, :, :2])
    with pytest.raises(ValueError, match="before any rotation phi"):
        ek.colour_copies(g, V, T.shown_maps(maps, 0.3))
    shifted = maps.copy()
    shifted[:, 0, 2] += 0.37
    with pytest.raises(ValueError, match="not an integer number"):
        ek.colour_copies(g, V, shifted)
    with pytest.raises(ValueError, match="index <= 1; expected a larger max_index"):
        ek.colour_copies("o", None, ek.tile_copies("o"), max_index=1)  # needs index 2
    with pytest.raises(ValueError, match="group: expected the wallpaper group"):
        T.copy_colours(maps, "proper")
    with pytest.raises(ValueError, match="palette: expected at least 2 colours"):
        T.copy_colours(maps, "proper", palette=["#ffffff"], group=g)


def test_tiling_picture_default_is_proper():
    """Inside each copy the picture shows its proper colour: neighbours differ."""
    import torch

    g, m, V = random_tile("o", res=10)
    size, ext = 160, T.default_extent(g, V)
    img = T.tiling_image(m, V, torch.ones(1, 4, 4), g, size=size, extent=ext, outline=False)
    maps = ek.tile_copies(g, V, rings=1)
    colours = ek.colour_copies(g, V, maps)
    pal = np.stack([T._rgb(c) for c in T.ESCHER_PALETTES[2]])
    from shapely.ops import polylabel

    p = polylabel(Polygon(V[m.boundary_loop]), tolerance=1e-4)
    p = np.array([p.x, p.y])
    xmin, xmax, ymin, ymax = ext
    ppu = size / (xmax - xmin)
    seen = set()
    for c, gk in zip(colours, maps):
        q = gk[:, :2] @ p + gk[:, 2]
        r, col = int((ymax - q[1]) * ppu), int((q[0] - xmin) * ppu)
        if 0 <= r < size and 0 <= col < size:
            assert np.allclose(img[r, col], pal[c], atol=2e-3)
            seen.add(int(c))
    assert seen == {0, 1}


@pytest.mark.parametrize("name", ["o", "2222", "xx", "*x", "22*"])
def test_proper_colouring_of_a_deformed_tiling(name):
    """A stretched lattice (``group.deformed``): still proper."""
    import torch

    A = np.diag([1.4, 1 / 1.4])  # a stretch along the mirror / glide axes keeps these groups
    base = ek.get_group(name)
    g = base.deformed(A)
    m = ek.make_mesh(base, 8)
    with torch.no_grad():
        V = ek.OrbifoldTutte(m, base)(ek.random_theta(m, 1.5, 3)).numpy() @ A.T
    maps = ek.tile_copies(g, V, rings=2)
    colours = ek.colour_copies(g, V, maps)
    pairs = geometric_neighbours(outlines(m, V, maps), 1e-6 * float(np.ptp(V, axis=0).max()))
    assert len(pairs) > len(maps) and all(colours[a] != colours[b] for a, b in pairs)
    assert int(colours.max()) + 1 == T.proper_colouring(base).n_colours


def test_svg_default_fills_follow_the_proper_colouring(tmp_path):
    import re

    from matplotlib.colors import to_hex

    from escherkit.pictures import export as ex

    g, m, V = random_tile("333")
    path = ex.save_tiling_svg(tmp_path / "t.svg", m, V, g, rings=1)
    text = path.read_text()
    found = re.findall(r'class="copy orientation-\d+ colour-(\d+)" fill="(#[0-9a-f]{6})"', text)
    colours = ek.colour_copies(g, V, ek.tile_copies(g, V, rings=1))
    assert [int(c) for c, _ in found] == colours.tolist()
    assert [f for _, f in found] == [to_hex(T._rgb(T.ESCHER_PALETTES[3][c])) for c in colours]


def test_colours_are_read_and_written_as_matplotlib_does():
    # hex colours are parsed here (no matplotlib import while a run is saved), names by
    # matplotlib; hex_colour is to_hex
    from matplotlib.colors import to_hex, to_rgb

    rng = np.random.default_rng(3)
    hexes = [T.hex_colour(v) for v in rng.random((300, 3))]
    for c in [*T.PALETTE, T.INK, T.PAPER, "#abc", "#ABCDEF", "#000", "red", "tab:blue",
              (0.1, 0.2, 0.3), *hexes]:
        assert np.array_equal(T._rgb(c), np.asarray(to_rgb(c))), c
    for v in [*rng.random((300, 3)), (0.0, 0.0, 0.0), (1.0, 1.0, 1.0), (0.5, 0.25, 0.75)]:
        assert T.hex_colour(v) == to_hex(v)
    for bad in ("#12", "#ggg", "nocolour"):
        with pytest.raises(ValueError):
            T._rgb(bad)
