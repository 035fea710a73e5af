import re
import xml.etree.ElementTree as ET

import numpy as np
import pytest
import pyvista as pv
import shapely
import torch
from PIL import Image
from shapely.geometry import Point, Polygon

import escherkit as ek
from escherkit.pictures import export as ex
from escherkit.pictures import tiling as T

SVG = "{http://www.w3.org/2000/svg}"


@pytest.fixture(scope="module")
def tile():
    g = ek.get_group("442")
    m = ek.make_mesh(g, 8)
    gen = torch.Generator().manual_seed(3)
    with torch.no_grad():
        V = ek.OrbifoldTutte(m, g)(torch.randn(m.n_edges, generator=gen,
                                               dtype=torch.float64) * 1.5)
    return g, m, V


def signed_volume(surface):
    """Divergence theorem: positive when every triangle's normal points outward."""
    tri = np.asarray(surface.points)[surface.regular_faces]
    return float(np.sum(np.linalg.det(tri)) / 6.0)


def leftovers(folder):
    return [p.name for p in folder.iterdir() if ".tmp" in p.name]


# --------------------------------------------------------------------------- PNG, atomic
@pytest.mark.parametrize("shape", [(5, 7), (5, 7, 3), (5, 7, 4), (3, 5, 7)])
def test_png_round_trip(tmp_path, shape):
    img = np.random.default_rng(0).random(shape).astype(np.float32)
    ex.save_png(tmp_path / "a.png", img)
    back = np.asarray(Image.open(tmp_path / "a.png"))
    want = ex._as_uint8(img)
    assert back.shape[:2] == (5, 7) and np.array_equal(back, want)
    assert leftovers(tmp_path) == []


def test_png_bad_input_leaves_nothing(tmp_path):
    with pytest.raises(ValueError, match=r"image: expected shape .*got \(5, 7, 2\)"):
        ex.save_png(tmp_path / "a.png", np.zeros((5, 7, 2)))
    with pytest.raises(ValueError, match="expected uint8 or floats"):
        ex.save_png(tmp_path / "a.png", np.zeros((5, 7), dtype=np.int32))
    assert list(tmp_path.iterdir()) == []


def test_atomic_write_failure_keeps_the_old_file(tmp_path):
    target = tmp_path / "out.txt"
    with ex.atomic_open(target, "w") as f:
        f.write("old")
    with pytest.raises(RuntimeError, match="boom"), ex.atomic_open(target, "w") as f:
        f.write("half of the new")
        raise RuntimeError("boom")
    assert target.read_text() == "old" and leftovers(tmp_path) == []
    with pytest.raises(RuntimeError), ex.atomic_open(tmp_path / "new.txt", "w") as f:
        f.write("partial")
        raise RuntimeError("boom")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.txt"]


def test_atomic_write_needs_an_existing_folder(tmp_path):
    with pytest.raises(ValueError, match="existing folder"):
        ex.save_png(tmp_path / "nope" / "a.png", np.zeros((2, 2)))


# ---------------------------------------------------------------------------------- STL
def test_stl_is_watertight_with_the_tile_volume(tmp_path, tile):
    g, m, V = tile
    solid = ex.save_stl(tmp_path / "t.stl", m, V, thickness_mm=3.0, size_mm=50.0)
    back = pv.read(tmp_path / "t.stl")
    scale, origin = ex.mm_frame(V, 50.0)
    area = ek.signed_areas(scale * (V.numpy() - origin), m.faces).sum()
    for s in (solid, back):
        assert s.n_open_edges == 0 and s.is_manifold
        assert s.volume == pytest.approx(area * 3.0, rel=1e-6)
    lo, hi = np.array(back.bounds[0::2]), np.array(back.bounds[1::2])
    assert np.max(hi[:2] - lo[:2]) == pytest.approx(50.0, rel=1e-6)
    assert hi[2] - lo[2] == pytest.approx(3.0)
    assert signed_volume(solid) == pytest.approx(area * 3.0, rel=1e-9)  # normals point out
    assert leftovers(tmp_path) == []


def test_stl_clearance_is_the_inset_area(tmp_path, tile):
    g, m, V = tile
    c = 0.5
    back_full = ex.tile_solid(m, V, 2.0, 40.0)
    ex.save_stl(tmp_path / "c.stl", m, V, thickness_mm=2.0, size_mm=40.0, clearance_mm=c)
    back = pv.read(tmp_path / "c.stl")
    scale, origin = ex.mm_frame(V, 40.0)
    outline = Polygon(scale * (V.numpy()[m.boundary_loop] - origin))
    inset = outline.buffer(-c, join_style="mitre", mitre_limit=4.0)
    assert back.n_open_edges == 0 and back.is_manifold
    assert back.volume == pytest.approx(inset.area * 2.0, rel=1e-6)
    assert back.volume < back_full.volume
    # the inset stays at least the clearance away from the outline
    pts = np.asarray(back.points)[:, :2]
    assert min(outline.exterior.distance(Point(p)) for p in pts) >= c - 1e-4
    assert signed_volume(back) > 0


def bodies(surface):
    """Connected pieces of a triangle surface."""
    return int(surface.connectivity(extraction_mode="all").point_data["RegionId"].max()) + 1


def dumbbell(neck=0.04, at=0.3, res=16):
    """A tile of ``o`` pinched around x = ``at``: y scaled by ``neck + (1 - neck) s^2``."""
    g = ek.get_group("o")
    m = ek.make_mesh(g, res)
    X = m.vertices
    s = (X[:, 0] - at) / (1 + abs(at))
    V = np.c_[X[:, 0], X[:, 1] * (neck + (1 - neck) * s**2)]
    assert np.all(ek.signed_areas(V, m.faces) > 0)
    return m, V


def test_stl_clearance_that_would_split_a_thin_tile_names_its_neck(tmp_path):
    m, V = dumbbell()
    scale, origin = ex.mm_frame(V, 50.0)
    P = scale * (V[m.boundary_loop] - origin)
    top = np.where((abs(V[m.boundary_loop, 0] - 0.3) < 0.25) & (P[:, 1] > 25.0), P[:, 1],
                   np.inf)
    neck = 2 * top.min() - 50.0  # at x = 0.3, and the bottom mirrors the top
    near = P[np.argmin(top), 0]
    c = 0.6 * neck  # more than half the neck: the inset cuts it
    with pytest.raises(ValueError) as err:
        ex.save_stl(tmp_path / "t.stl", m, V, 2.0, 50.0, clearance_mm=c)
    msg = str(err.value)
    assert f"got {c} mm, which splits it into 2 bodies" in msg
    width = float(re.search(r"narrowest neck is ([\d.]+) mm wide", msg).group(1))
    keep = float(re.search(r"largest clearance that keeps it whole is ([\d.]+) mm", msg)
                 .group(1))
    x, y = map(float, re.search(r"near \(([\d.]+), ([\d.]+)\) mm", msg).groups())
    assert width == pytest.approx(neck, rel=0.01) and keep == pytest.approx(neck / 2, rel=0.01)
    assert abs(x - near) < 2.0 and y == pytest.approx(25.0, abs=0.5)
    assert "on_split='largest'" in msg and list(tmp_path.iterdir()) == []
    # asked beyond the inradius (the inset is empty there): the first split still counts
    d, where = ex.largest_whole_clearance(Polygon(P), 30.0)
    assert d == pytest.approx(keep, abs=2e-3) and abs(where[0] - near) < 2.0
    # the clearance named keeps the tile whole; a bit more splits it
    back = ex.save_stl(tmp_path / "k.stl", m, V, 2.0, 50.0, clearance_mm=keep)
    assert bodies(pv.read(tmp_path / "k.stl")) == 1 and back.n_open_edges == 0
    with pytest.raises(ValueError, match="splits it into 2 bodies"):
        ex.tile_solid(m, V, 2.0, 50.0, clearance_mm=keep + 0.01)
    # opt-in: the largest body only, still one closed body
    big = ex.save_stl(tmp_path / "b.stl", m, V, 2.0, 50.0, clearance_mm=c, on_split="largest")
    parts = Polygon(P).buffer(-c, join_style="mitre", mitre_limit=4.0)
    assert len(parts.geoms) == 2
    back = pv.read(tmp_path / "b.stl")
    assert bodies(back) == 1 and back.n_open_edges == 0
    assert big.volume == pytest.approx(max(p.area for p in parts.geoms) * 2.0, rel=1e-6)
    with pytest.raises(ValueError, match="on_split: expected 'error' or 'largest'"):
        ex.tile_solid(m, V, 2.0, 50.0, clearance_mm=c, on_split="all")


@pytest.mark.parametrize("c", [0.0, 0.2, 1.0])
def test_every_stl_of_a_fat_tile_is_one_body(tmp_path, tile, c):
    g, m, V = tile
    ex.save_stl(tmp_path / "t.stl", m, V, 3.0, 50.0, clearance_mm=c)
    back = pv.read(tmp_path / "t.stl")
    assert bodies(back) == 1 and back.n_open_edges == 0
    scale, origin = ex.mm_frame(V, 50.0)
    outline = Polygon(scale * (V.numpy()[m.boundary_loop] - origin))
    assert ex.largest_whole_clearance(outline, 1.0) == (1.0, None)


def test_stl_bad_input(tmp_path, tile):
    g, m, V = tile
    with pytest.raises(ValueError, match="thickness_mm: expected a positive finite number"):
        ex.save_stl(tmp_path / "t.stl", m, V, thickness_mm=0.0)
    with pytest.raises(ValueError, match="clearance_mm: expected a non-negative"):
        ex.save_stl(tmp_path / "t.stl", m, V, clearance_mm=-1.0)
    with pytest.raises(ValueError, match="clearance_mm: expected an inset"):
        ex.save_stl(tmp_path / "t.stl", m, V, clearance_mm=100.0)
    folded = V.clone()
    folded[:, 0] *= -1  # mirrored: every triangle clockwise
    with pytest.raises(ValueError, match="expected a valid tile.*got \\d+ folded"):
        ex.save_stl(tmp_path / "t.stl", m, folded)
    assert list(tmp_path.iterdir()) == []


def test_stl_writer_failure_leaves_no_file(tmp_path, tile, monkeypatch):
    g, m, V = tile

    def half_then_fail(self, filename, *args, **kwargs):
        with open(filename, "wb") as f:
            f.write(b"solid half")
        raise OSError("disk full")

    monkeypatch.setattr(pv.PolyData, "save", half_then_fail)
    with pytest.raises(OSError, match="disk full"):
        ex.save_stl(tmp_path / "t.stl", m, V)
    assert list(tmp_path.iterdir()) == []


def test_tiling_pieces_are_closed_copies(tile):
    g, m, V = tile
    pieces = ex.tiling_pieces(m, V, g, n_pieces=5, thickness_mm=2.0, size_mm=30.0)
    assert len(pieces) == 5
    vols = [p.volume for p in pieces]
    assert all(p.n_open_edges == 0 for p in pieces) and np.allclose(vols, vols[0], rtol=1e-9)
    # laid out as a tiling: the footprints (bottom outlines) meet without overlapping
    n = m.n_vertices
    feet = [Polygon(np.asarray(p.points)[:n, :2][m.boundary_loop]) for p in pieces]
    union = shapely.union_all(feet)
    assert union.area == pytest.approx(sum(f.area for f in feet), rel=1e-9)
    assert union.geom_type == "Polygon"  # the pieces touch each other
    assert all(signed_volume(p) > 0 for p in pieces)  # mirrored pieces still point outward


# ---------------------------------------------------------------------------------- SVG
def test_svg_parses_with_one_path_and_clip_per_copy(tmp_path, tile):
    g, m, V = tile
    pic = T.render_tile_image(m, V, torch.rand(1, 16, 16), pixels_per_unit=30.0)
    ex.save_tiling_svg(tmp_path / "t.svg", m, V, g, tile_png=pic, phi=0.3, rings=1)
    root = ET.parse(tmp_path / "t.svg").getroot()
    K = len(ek.tile_copies(g, V, rings=1))
    paths = root.findall(f".//{SVG}path")
    clips = root.findall(f".//{SVG}clipPath")
    assert len(paths) == K and len(clips) == K
    assert len(root.findall(f".//{SVG}image")) == 1  # the picture is embedded once
    assert root.get("width").endswith("mm")
    # each copy's picture transform puts the picture's outline onto the copy's path
    ppu, (x0, y1) = pic.pixels_per_unit, pic.origin
    Q = V.numpy()[m.boundary_loop]
    Q_pic = np.c_[(Q[:, 0] - x0) * ppu, (y1 - Q[:, 1]) * ppu]  # picture pixels, y down
    groups = root.findall(f".//{SVG}g[@clip-path]")
    assert len(groups) == K
    by_id = {p.get("id"): p for p in paths}
    for grp in groups:
        k = re.search(r"clip-(\d+)", grp.get("clip-path")).group(1)
        use = grp.find(f"{SVG}use")
        a, b, c, d, e, f = map(float, re.search(r"matrix\(([^)]*)\)",
                                                use.get("transform")).group(1).split())
        mapped = Q_pic @ np.array([[a, b], [c, d]]) + (e, f)
        d_attr = by_id[f"outline-{k}"].get("d")
        pts = np.array([[float(v) for v in q.split(",")] for q in d_attr[2:-2].split()])
        assert np.allclose(mapped, pts, atol=2e-3)


def test_svg_refuses_a_turned_tile_picture(tmp_path, tile):
    """The SVG places its picture by each copy's map from the tile's own frame: a picture
    of the turned tile would be placed wrong, so it is refused and nothing is written."""
    g, m, V = tile
    pic = T.render_tile_image(m, V, torch.rand(1, 16, 16), size=32, phi=0.5, band=None)
    with pytest.raises(ValueError, match=r"tile_png: expected a TileImage in the tile's own "
                                         r"frame \(phi 0\), got one turned by 0.5"):
        ex.save_tiling_svg(tmp_path / "t.svg", m, V, g, tile_png=pic, rings=1)
    assert not any(tmp_path.iterdir())


def test_svg_without_picture_is_flat_outlines(tmp_path, tile):
    g, m, V = tile
    ex.save_tiling_svg(tmp_path / "flat.svg", m, V, g, colouring="none", rings=0)
    root = ET.parse(tmp_path / "flat.svg").getroot()
    paths = root.findall(f".//{SVG}path")
    assert len(paths) == g.copies_per_cell and not root.findall(f".//{SVG}clipPath")
    assert all(p.get("fill") == "none" for p in paths)


# ---------------------------------------------------------------------------------- OBJ
def test_obj_round_trip(tmp_path, tile):
    g, m, V = tile
    ex.save_obj(tmp_path / "tile.obj", m, V, texture=torch.rand(3, 8, 8))
    lines = (tmp_path / "tile.obj").read_text().splitlines()
    count = {k: sum(1 for ln in lines if ln.split(" ", 1)[0] == k) for k in ("v", "vt", "f")}
    assert count == {"v": m.n_vertices, "vt": m.n_vertices, "f": len(m.faces)}
    assert "mtllib tile.mtl" in lines
    assert "map_Kd tile.png" in (tmp_path / "tile.mtl").read_text()
    assert np.asarray(Image.open(tmp_path / "tile.png")).shape == (8, 8, 3)
    back = pv.read(tmp_path / "tile.obj")
    assert back.n_cells == len(m.faces)
    assert np.allclose(np.asarray(back.points)[:, :2].min(axis=0), V.numpy().min(axis=0))
    assert leftovers(tmp_path) == []


def test_obj_reads_in_meshio_and_trimesh(tmp_path, tile):
    meshio = pytest.importorskip("meshio")
    trimesh = pytest.importorskip("trimesh")
    g, m, V = tile
    path = ex.save_obj(tmp_path / "tile.obj", m, V, texture=torch.rand(3, 8, 8))
    a = meshio.read(path)
    assert a.points.shape == (m.n_vertices, 3)
    assert np.allclose(a.points[:, :2], V.numpy())
    faces = np.concatenate([c.data for c in a.cells if c.type == "triangle"])
    assert np.array_equal(faces, m.faces)
    b = trimesh.load(path, force="mesh", process=False)
    assert b.vertices.shape == (m.n_vertices, 3) and b.faces.shape == (len(m.faces), 3)
    assert np.allclose(b.vertices[b.faces][:, :, :2], V.numpy()[m.faces])
    assert np.allclose(b.face_normals, [0, 0, 1])  # counter-clockwise faces, normal +z


def test_obj_bad_input(tmp_path, tile):
    g, m, V = tile
    with pytest.raises(ValueError, match=r"V: expected shape \(\d+, 2\)"):
        ex.save_obj(tmp_path / "t.obj", m, V[:, :1])
    with pytest.raises(ValueError, match=r"texture: expected shape \(C, Ht, Wt\)"):
        ex.save_obj(tmp_path / "t.obj", m, V, texture=torch.rand(8, 8))
    assert list(tmp_path.iterdir()) == []
