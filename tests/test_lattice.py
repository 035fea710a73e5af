import math

import numpy as np
import pytest
import torch

import escherkit as ek
from escherkit.groups import isometry as iso
from escherkit.groups.lattice import deform_group, lattice_kind, lattice_matrix, n_lattice_params

SHEAR = np.array([[1.0, 0.7], [0.0, 1.0]])
STRETCH = np.diag([1.6, 1 / 1.6])


def _keeps(group, A) -> bool:
    try:
        group.deformed(A)
    except ValueError:
        return False
    return True


def test_lattice_kind_matches_what_the_group_allows(group_name):
    """The table agrees with the definition: a map keeps the group iff every conjugated
    generator is an isometry (checked by GroupSpec.deformed)."""
    g = ek.get_group(group_name)
    kind = lattice_kind(g)
    rng = np.random.default_rng(3)
    generic = np.array([[1.3, 0.4], [-0.2, 0.9]]) + 0.1 * rng.standard_normal((2, 2))
    assert _keeps(g, generic) == (kind == "similarity")
    assert _keeps(g, SHEAR) == (kind == "similarity")
    assert _keeps(g, STRETCH) == (kind in ("similarity", "stretch"))
    # similarities keep every group
    c, s = np.cos(0.3), np.sin(0.3)
    assert _keeps(g, 1.7 * np.array([[c, -s], [s, c]]))
    assert n_lattice_params(g) == {"similarity": 2, "stretch": 1, "none": 0}[kind]


def test_lattice_kind_table():
    assert {n for n in ek.group_names() if lattice_kind(n) == "similarity"} == {
        "o", "o/hexagon", "2222", "2222/hexagon"}
    assert {n for n in ek.group_names() if lattice_kind(n) == "stretch"} == {
        "xx", "xx/hexagon", "**", "*x", "22x", "22x/hexagon", "22*", "2*22", "*2222"}


@pytest.mark.parametrize("name", ek.group_names())
def test_lattice_kind_is_exactly_the_maps_that_keep_the_group(name):
    """A kind admits its maps (the group deforms) and no wider family: a shear is refused
    by a stretch group, an axis stretch by a rigid lattice."""
    g = ek.get_group(name)
    kind = lattice_kind(name)
    shear = np.array([[1.0, 0.4], [0.0, 1.0]])
    stretch = np.diag([1.5, 1 / 1.5])
    if kind == "similarity":
        g.deformed(shear @ stretch)
    else:
        with pytest.raises(ValueError, match="does not keep group"):
            g.deformed(shear)
    if kind == "stretch":
        g.deformed(stretch)
    elif kind == "none":
        with pytest.raises(ValueError, match="does not keep group"):
            g.deformed(stretch)


@pytest.mark.parametrize("name", ["2222", "22x", "632"])
def test_lattice_matrix_det_one_identity_and_gradient(name):
    n = n_lattice_params(name)
    torch.testing.assert_close(lattice_matrix(name), torch.eye(2, dtype=torch.float64))
    torch.testing.assert_close(lattice_matrix(name, torch.zeros(n)), torch.eye(2))
    p = torch.tensor([0.4, -0.8][:n], dtype=torch.float64, requires_grad=True)
    A = lattice_matrix(name, p).detach()
    assert A.dtype == torch.float64 and A.shape == (2, 2)
    assert float(torch.det(A)) == pytest.approx(1.0, abs=1e-12)
    if n:
        assert torch.autograd.gradcheck(lambda q: lattice_matrix(name, q), (p,))
        assert float(A[0, 0]) == pytest.approx(np.exp(0.4))
    if n == 2:
        assert float(A[0, 1]) == pytest.approx(-0.8) and float(A[1, 0]) == 0.0
    if n == 1:
        assert float(A[0, 1]) == 0.0 and float(A[1, 0]) == 0.0
    # keeps the tensor's dtype
    assert lattice_matrix(name, torch.zeros(n, dtype=torch.float32)).dtype == torch.float32


@pytest.mark.parametrize("name,params", [("o", [0.3, -1.2]), ("*x", [-0.7]), ("632", [])])
def test_lattice_params_from_matrix_inverts_lattice_matrix(name, params):
    A = lattice_matrix(name, torch.tensor(params, dtype=torch.float64))
    back = ek.lattice_params_from_matrix(name, A.numpy())
    torch.testing.assert_close(back, torch.tensor(params, dtype=torch.float64))
    with pytest.raises(ValueError, match="not a lattice map"):
        ek.lattice_params_from_matrix(name, np.array([[1.0, 0.0], [0.4, 1.0]]))


def test_lattice_matrix_wrong_length():
    with pytest.raises(ValueError, match=r"expected shape \(2,\), got \(1,\)"):
        lattice_matrix("2222", torch.zeros(1))
    with pytest.raises(ValueError, match=r"expected shape \(0,\), got \(1,\)"):
        lattice_matrix("442", [0.3])
    with pytest.raises(ValueError, match=r"expected shape \(1,\)"):
        lattice_matrix("*x", torch.zeros(2, 1))


def test_deformed_group_data():
    g = ek.get_group("2222")
    A = np.array([[1.5, 0.3], [0.0, 1 / 1.5]])
    d = g.deformed(A)
    assert d.name == "2222" and d.base is g and g.base is g
    assert d.is_deformed and not g.is_deformed
    np.testing.assert_array_equal(g.linear, np.eye(2))
    np.testing.assert_allclose(d.linear, A)
    np.testing.assert_allclose(d.corners, g.corners @ A.T)
    assert d.area == pytest.approx(g.area)
    assert d.cones == g.cones and d.mirrors == g.mirrors
    # the deformed lattice is A times the canonical one (same lattice, another basis)
    L, Ld = g.lattice @ A.T, d.lattice
    coeff = np.linalg.solve(L.T, Ld.T)
    np.testing.assert_allclose(coeff, np.round(coeff), atol=1e-9)
    assert abs(np.linalg.det(np.round(coeff))) == pytest.approx(1.0)
    assert len(d.cell_isometries) == g.copies_per_cell
    # deforming twice composes; a torch matrix is accepted
    dd = deform_group(d, torch.as_tensor(np.linalg.inv(A)))
    np.testing.assert_allclose(dd.linear, np.eye(2), atol=1e-12)
    np.testing.assert_allclose(dd.corners, g.corners, atol=1e-12)
    assert dd.base is g


def test_deformed_refuses_maps_that_change_the_group():
    with pytest.raises(ValueError, match="does not keep group 442"):
        ek.get_group("442").deformed(STRETCH)
    with pytest.raises(ValueError, match="does not keep group 22x"):
        ek.get_group("22x").deformed(SHEAR)
    with pytest.raises(ValueError, match="mirror"):
        ek.get_group("*2222").deformed(SHEAR)
    with pytest.raises(ValueError, match="positive determinant"):
        ek.get_group("o").deformed(np.diag([1.0, -1.0]))
    with pytest.raises(ValueError, match=r"\(2, 2\)"):
        ek.get_group("o").deformed(np.eye(3))


@pytest.mark.parametrize("name", [n for n in ek.group_names() if lattice_kind(n) != "none"])
def test_embedding_is_affine_covariant(name):
    """V solves the canonical system -> V A^T meets every boundary condition of the
    deformed group (pairings, mirrors, fixed cone points) with no new solve."""
    g = ek.get_group(name)
    mesh = ek.make_mesh(g, 7)
    emb = ek.OrbifoldTutte(mesh, g)
    theta = ek.random_theta(mesh, 1.5, seed=1)
    params = torch.tensor([0.5, -0.6][: n_lattice_params(g)], dtype=torch.float64)
    A = lattice_matrix(g, params).numpy()
    d = g.deformed(A)
    V = emb(theta).detach().numpy() @ A.T
    for p in d.pairings:
        a, b = mesh.sides[p.a], mesh.sides[p.b]
        if not p.reverses_orientation:
            b = b[::-1]
        np.testing.assert_allclose(iso.apply(p.g, V[a]), V[b], atol=1e-10)
    for k, r in zip(d.mirrors, d.mirror_reflections()):
        np.testing.assert_allclose(iso.apply(r, V[mesh.sides[k]]), V[mesh.sides[k]],
                                   atol=1e-10)
    for c, _ in d.cones + d.mirror_corners:
        np.testing.assert_allclose(V[mesh.corners[c]], d.corners[c], atol=1e-10)


LATTICE_GROUPS = [n for n in ek.group_names() if lattice_kind(n) != "none"]


def deformed_tile(name, res=7, seed=0, params=(0.45, -0.5)):
    g = ek.get_group(name)
    mesh = ek.make_mesh(g, res)
    with torch.no_grad():
        V = ek.OrbifoldTutte(mesh, g)(ek.random_theta(mesh, 1.5, seed=seed)).numpy()
    A = lattice_matrix(g, torch.tensor(params[: n_lattice_params(g)])).numpy()
    return g, g.deformed(A), mesh, V @ A.T


@pytest.mark.parametrize("name", LATTICE_GROUPS)
def test_deformed_tile_tiles_the_plane(name):
    """Random theta and lattice map: the deformed tile is valid for the deformed group
    (folds, boundary conditions, and its copies cover a window exactly once), and is not
    a tile of the canonical group."""
    rng = np.random.default_rng(len(name))
    params = tuple(rng.uniform(-0.6, 0.6, size=2))
    g, d, mesh, V = deformed_tile(name, seed=int(rng.integers(100)), params=params)
    report = ek.check_tile(mesh, d, V)
    assert report.ok, str(report)
    assert report.n_copies >= g.copies_per_cell
    wrong = ek.check_tile(mesh, g, V)
    assert not wrong.ok
    maps = ek.tile_copies(d, V, rings=1)
    assert maps.shape == (9 * g.copies_per_cell, 2, 3)
    np.testing.assert_allclose(maps[0], iso.IDENTITY, atol=1e-12)


def test_a_map_the_group_refuses_never_reaches_the_tile():
    """A tile stretched for 442 (which only keeps similarities) cannot be described: the
    deformed group is refused, and as a 442 tile it fails the check."""
    g = ek.get_group("442")
    mesh = ek.make_mesh(g, 6)
    with torch.no_grad():
        V = ek.OrbifoldTutte(mesh, g)(ek.random_theta(mesh, 1.0, seed=2)).numpy()
    with pytest.raises(ValueError, match="does not keep group 442"):
        deform_group(g, STRETCH)
    assert not ek.check_tile(mesh, g, V @ STRETCH.T).ok
    # and a shear of a stretch group leaves its deformed-by-stretch group's tiling
    g, d, mesh, V = deformed_tile("22x")
    assert not ek.check_tile(mesh, d, V @ SHEAR.T).ok


def test_check_tile_refuses_a_mesh_of_another_group():
    g, d, mesh, V = deformed_tile("2222")
    with pytest.raises(ValueError, match="mesh was made for group '2222', got group 'o'"):
        ek.check_tile(mesh, "o", V)


def test_embedding_and_system_need_the_canonical_group():
    g, d, mesh, V = deformed_tile("2222")
    with pytest.raises(ValueError, match="canonical group"):
        ek.OrbifoldTutte(mesh, d)
    with pytest.raises(ValueError, match="canonical group"):
        ek.TutteSystem(mesh, d)
    assert ek.make_mesh(d, 7).group == "2222"  # meshes live in the canonical frame
    np.testing.assert_array_equal(ek.make_mesh(d, 7).vertices, mesh.vertices)


def test_pictures_and_exports_of_a_deformed_tiling(tmp_path):
    import xml.etree.ElementTree as ET

    from escherkit.pictures import export as ex
    from escherkit.pictures import tiling as T

    g, d, mesh, V = deformed_tile("2222", params=(0.5, 0.6))
    img = T.tiling_image(mesh, V, torch.ones(1, 4, 4), d, phi=0.3, size=96,
                         colouring="none", outline=False, background="black")
    assert img.min() > 0.999  # the deformed copies cover the picture, no seam
    maps = ek.tile_copies(d, V, rings=1)
    labels = T.orientation_classes(maps)
    assert len(np.unique(labels)) == 2  # 2222: the tile and its half-turned copies
    ex.save_tiling_svg(tmp_path / "t.svg", mesh, V, d, colouring="orientation", rings=1)
    paths = ET.parse(tmp_path / "t.svg").getroot().findall(".//{http://www.w3.org/2000/svg}path")
    assert len(paths) == len(maps)
    pieces = ex.tiling_pieces(mesh, V, d, n_pieces=3, thickness_mm=2.0, size_mm=20.0)
    assert len(pieces) == 3 and all(p.n_open_edges == 0 for p in pieces)
    # left out, the tile is the deformed group's rest tile
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots()
    coll = T.plot_tiling(ax, mesh, d, rings=0)
    rest = mesh.vertices @ d.linear.T
    np.testing.assert_allclose(coll.get_paths()[0].vertices[:len(mesh.boundary_loop)],
                               rest[mesh.boundary_loop], atol=1e-12)
    assert ek.check_tile(mesh, d, rest).ok
    plt.close(fig)


# ----------------------------------------------------------------------- weight range
def test_default_weight_range_is_bit_identical():
    theta = torch.linspace(-8, 8, 101, dtype=torch.float64)
    assert torch.equal(ek.weights_from_theta(theta), 0.05 + 0.9 * torch.sigmoid(theta))
    assert torch.equal(ek.weights_from_theta(theta, [0.05, 0.95]),
                       ek.weights_from_theta(theta))


def test_weight_range_round_trip_and_bounds():
    rng = (0.01, 0.99)
    theta = torch.linspace(-6, 6, 41, dtype=torch.float64)
    w = ek.weights_from_theta(theta, rng)
    assert float(w.min()) > 0.01 and float(w.max()) < 0.99
    np.testing.assert_allclose(ek.theta_from_weights(w.numpy(), rng), theta.numpy(),
                               rtol=1e-9, atol=1e-9)
    with pytest.raises(ValueError,
                       match=r"weights: expected values in \(0.05, 0.95\), got \[0.02, 0.02\]"):
        ek.theta_from_weights([0.02])
    for bad in ([0.5, 0.5], [0.0, 1.0], [-1, 2], [0.1], "ab"):
        with pytest.raises(ValueError, match="weight_range"):
            ek.weights_from_theta(theta, bad)


def test_wider_weight_range_gives_valid_and_thinner_tiles():
    """The same theta, a wider range: still a valid tile (any positive weights tile), and
    the largest weight ratio of a vertex can exceed the paper's cap of 19."""
    g = ek.get_group("442")
    mesh = ek.make_mesh(g, 8)
    theta = 6.0 * ek.random_theta(mesh, 1.0, seed=4)
    wide = ek.OrbifoldTutte(mesh, g, weight_range=(0.002, 0.998))
    with torch.no_grad():
        V = wide(theta).numpy()
        w = wide.weights(theta).numpy()
    assert ek.check_tile(mesh, g, V).ok
    assert w.max() / w.min() > 19
    with pytest.raises(ValueError, match="0 < lo < hi"):
        ek.OrbifoldTutte(mesh, g, weight_range=(0.9, 0.1))


def test_reproducing_theta_in_a_wider_range():
    """The inverse direction accepts the range: theta found for the wide range reproduces
    a tile made with weights spread beyond the paper's range."""
    from escherkit.tile.inverse import reproducing_theta

    g = ek.get_group("442")
    mesh = ek.make_mesh(g, 7)
    rng = (0.001, 0.999)
    emb = ek.OrbifoldTutte(mesh, g, laplacian="directed", weight_range=rng)
    with torch.no_grad():
        th = 2.0 * ek.random_theta(mesh, 1.0, seed=0)
        V = emb(th).numpy()
        w = emb.weights(th).numpy()
    assert w.max() / w.min() > 19  # beyond what (0.05, 0.95) can write edge by edge
    theta = reproducing_theta(emb.system, V, weight_range=rng)
    with torch.no_grad():
        again = emb(torch.from_numpy(theta)).numpy()
    np.testing.assert_allclose(again, V, atol=1e-8)


@pytest.mark.parametrize("name", LATTICE_GROUPS)
def test_strongly_deformed_groups_keep_their_cell(name):
    """Even at a 50:1 stretch the deformed group finds copies_per_cell copies per cell of
    area copies x tile area (glides sit at exact ties of the lattice reduction)."""
    g = ek.get_group(name)
    for params in ([-1.95, 0.0], [1.95, 1.7], [0.6, -2.5]):
        p = torch.tensor(params[: n_lattice_params(g)], dtype=torch.float64)
        d = g.deformed(lattice_matrix(g, p))
        assert len(d.cell_isometries) == g.copies_per_cell
        assert abs(np.linalg.det(d.lattice)) == pytest.approx(g.copies_per_cell * g.area,
                                                               rel=1e-9)


@pytest.mark.parametrize("name", ek.group_names())
def test_a_deformed_group_carries_the_lattice_the_closure_search_finds(name):
    """deform() takes the lattice and the cell's copies from the base group by A; a group
    built from the deformed data alone (found by the closure search) has the same lattice
    (the same cell area and reduced basis lengths) and the same copies per cell, and a
    strong stretch costs no search at all."""
    import time

    from escherkit.groups.spec import GroupSpec

    n = n_lattice_params(name)
    A = (lattice_matrix(name, torch.tensor([0.5, -0.3][:n])).numpy() if n
         else np.array([[math.cos(0.3), -math.sin(0.3)], [math.sin(0.3), math.cos(0.3)]]))
    d = ek.get_group(name).deformed(A)
    fresh = GroupSpec(d.name, d.iuc, d.corners, d.pairings, d.mirrors, d.copies_per_cell)
    np.testing.assert_allclose(abs(np.linalg.det(d.lattice)), abs(np.linalg.det(fresh.lattice)))
    np.testing.assert_allclose(np.linalg.norm(d.lattice, axis=1),
                               np.linalg.norm(fresh.lattice, axis=1), atol=1e-9)
    assert len(d.cell_isometries) == len(fresh.cell_isometries)
    np.testing.assert_allclose(d.cell_isometries[0], iso.IDENTITY, atol=1e-12)
    if lattice_kind(name) != "none":
        t0 = time.perf_counter()
        far = ek.get_group(name).deformed(lattice_matrix(name, torch.tensor([6.0, 0.0][:n])))
        assert far.lattice.shape == (2, 2) and time.perf_counter() - t0 < 0.5


def test_the_step_guard_judges_the_deformed_tile():
    """Issue 18 item 3: a legal lattice map can stretch a valid tile past the extent bound;
    the guard judged only the canonical tile, so a ``lattice=True`` run could end on a tile
    that saving refuses.  A lattice step of s = 8 (a stretch of e^8 ~ 3000) is shortened
    until the deformed tile is within the bound, by safe_step and in a run."""
    from escherkit.tile.bounds import MAX_EXTENT_RATIO, extent_ratio
    from escherkit.tile.embedding import safe_step

    g = ek.get_group("xx")
    mesh = ek.make_mesh(g, 6)
    emb = ek.OrbifoldTutte(mesh, g)
    lat = torch.zeros(1, dtype=torch.float64, requires_grad=True)
    opt = torch.optim.SGD([emb.theta, lat], lr=1.0)
    emb.theta.grad = torch.zeros_like(emb.theta)
    lat.grad = torch.tensor([-8.0], dtype=torch.float64)
    frac = safe_step(emb, opt.step, lattice_params=lat)
    assert 0 < frac < 1 and 0 < float(lat.detach()) < 8
    A = lattice_matrix(g, lat.detach())
    V = emb().detach() @ A.T
    assert extent_ratio(g, V) <= MAX_EXTENT_RATIO
    assert ek.check_tile(mesh, g.deformed(A.numpy()), V).ok

    # a run whose lattice rate makes Adam's first step s = 8 ends on a valid tile
    cfg = ek.OptimizeConfig(group="xx", guidance={"kind": "image", "target": "bird"},
                            mesh_resolution=6, render_size=32, batch_size=1, steps=2,
                            texture_size=16, lattice=True, lr_lattice=8.0, augment=False)
    run = ek.TileOptimizer(cfg)
    for _ in range(cfg.steps):
        run.step()
    group = run.deformed_group()
    V = run.vertices().detach()
    assert ek.check_tile(run.mesh, group, V).ok, str(ek.check_tile(run.mesh, group, V))
