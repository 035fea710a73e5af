"""The paper's Theorem 1, checked numerically, and the solver's gradients."""

import numpy as np
import pytest
import scipy.sparse as sp
import torch
from conftest import random_theta

import escherkit as ek
from escherkit.groups import isometry as iso
from escherkit.tile.inverse import reproducing_theta, reproducing_weights

TRIALS = 50


@pytest.mark.parametrize("res", [6, 13])
def test_any_positive_weights_give_a_valid_tile(group_name, res):
    """Validity: 50 random theta, std up to 6 (weights at both ends of [0.05, 0.95])."""
    mesh = ek.make_mesh(group_name, res)
    emb = ek.OrbifoldTutte(mesh, group_name)
    sigmas = np.linspace(0.5, 6.0, TRIALS)
    theta = torch.stack([random_theta(mesh.n_edges, s, seed=i) for i, s in enumerate(sigmas)])
    w = emb.weights(theta)
    assert w.min() < 0.06 and w.max() > 0.94
    with torch.no_grad():
        Vs = emb(theta)
    for V in Vs:
        r = ek.check_tile(mesh, group_name, V)
        assert r.flipped == 0
        assert r.boundary_residual < 1e-9
        assert r.overlap < 1e-9 and r.gap < 1e-9
        assert r.simple and r.ok


def test_every_valid_tile_is_reached(group_name):
    """Completeness: mean-value weights of a valid tile reproduce it exactly."""
    mesh = ek.make_mesh(group_name, 9)
    emb = ek.OrbifoldTutte(mesh, group_name)
    with torch.no_grad():
        target = emb(random_theta(mesh.n_edges, 3.0, seed=7)).numpy()
    directed = ek.OrbifoldTutte(mesh, group_name, laplacian="directed")
    w, _ = reproducing_weights(directed.system, target)
    assert w.min() > 0
    np.testing.assert_allclose(directed.system.solve(w), target, atol=1e-9)
    assert directed.system.harmonic_residual(target, w) < 1e-9
    # and through the public parameterisation, for a tile within the weight bounds
    with torch.no_grad():
        mild = emb(random_theta(mesh.n_edges, 0.3, seed=8)).numpy()
    theta = torch.from_numpy(reproducing_theta(directed.system, mild))
    np.testing.assert_allclose(directed(theta).detach().numpy(), mild, atol=1e-9)


@pytest.mark.parametrize("name,seed", [("442/pentagon", 5), ("2222/hexagon", 3)])
def test_saturated_tiles_are_given_back_to_round_off(name, seed):
    """A tile made by weights at the ends of the range has nearly degenerate vertices
    (mean-value weights spread by 1e6 and more): the linear program's weights must still
    reproduce it to round-off (its default tolerance moved such a vertex by 3e-7), and
    within the range, with finite theta."""
    mesh = ek.make_mesh(name, 13)
    emb = ek.OrbifoldTutte(mesh, name)
    directed = ek.OrbifoldTutte(mesh, name, laplacian="directed")
    with torch.no_grad():
        V = emb(ek.random_theta(mesh, 4.0, seed)).numpy()
    w, equations = reproducing_weights(directed.system, V)
    assert max(w[ids].max() / w[ids].min() for ids in equations) > 1e5
    theta = reproducing_theta(directed.system, V)
    assert np.isfinite(theta).all()
    with torch.no_grad():
        again = directed(torch.from_numpy(theta)).numpy()
    assert np.abs(again - V).max() < 1e-10


def test_negative_weights_fold_and_are_caught():
    """Negative control: the same system with some negative weights folds."""
    mesh = ek.make_mesh("442", 8)
    system = ek.TutteSystem(mesh, "442")
    w = np.full(mesh.n_edges, 0.5)
    w[np.random.default_rng(0).random(mesh.n_edges) < 0.3] *= -1
    V = system.solve(w)
    assert system.boundary_residual(V) < 1e-9  # the boundary conditions still hold
    r = ek.check_tile(mesh, "442", V)
    assert r.flipped > 0 and not r.ok


def test_shifted_copy_shows_overlap_and_gap():
    mesh = ek.make_mesh("632", 9)
    emb = ek.OrbifoldTutte(mesh, "632")
    V = emb(random_theta(mesh.n_edges, 2.0, seed=3)).detach().numpy()
    maps = ek.tile_copies("632", V, rings=2)
    assert ek.check_tile(mesh, "632", V, maps=maps).ok
    k = int(np.argmin(np.linalg.norm(maps[:, :, 2] - maps[0, :, 2], axis=1)[1:])) + 1
    bad = maps.copy()
    bad[k, 0, 2] += 1e-3
    r = ek.check_tile(mesh, "632", V, maps=bad)
    assert r.overlap > 1e-6 and r.gap > 1e-6 and not r.ok


@pytest.mark.parametrize("name", ["333", "4*2"])  # complex form, real form
def test_gradient_matches_finite_differences(name):
    mesh = ek.make_mesh(name, 4)
    emb = ek.OrbifoldTutte(mesh, name)
    assert (emb.system.complex is not None) == (name == "333")
    theta = random_theta(mesh.n_edges, 1.0, seed=1).requires_grad_()
    assert torch.autograd.gradcheck(lambda t: emb(t), (theta,), eps=1e-6, atol=1e-7)


@pytest.mark.parametrize("name", ["333", "4*2"])  # complex form, real form
def test_batched_gradient_is_the_gradients_of_its_columns(name):
    """``Factorization.gradient`` with k cotangents (2n, k) is k gradients from one
    solve; with unit cotangents it is the Jacobian dx/dw, checked by finite differences."""
    mesh = ek.make_mesh(name, 4)
    system = ek.OrbifoldTutte(mesh, name).system
    rng = np.random.default_rng(0)
    w = rng.uniform(0.1, 0.9, mesh.n_edges)
    factors = system.factorize(w)
    x = factors.solve()
    G = rng.standard_normal((len(x), 3))
    batched = factors.gradient(x, G)
    assert batched.shape == (mesh.n_edges, 3)
    for j in range(3):
        np.testing.assert_allclose(batched[:, j], factors.gradient(x, G[:, j]), rtol=1e-12,
                                   atol=1e-14)
    e, h = 5, 1e-6
    dw = np.zeros(mesh.n_edges)
    dw[e] = h
    fd = (system.factorize(w + dw).solve() - system.factorize(w - dw).solve()) / (2 * h)
    rows = np.argsort(-np.abs(fd))[:8]  # the coordinates that edge e moves most
    assert np.abs(fd[rows]).min() > 1e-4
    J = factors.gradient(x, np.eye(len(x))[:, rows])  # those rows of dx/dw
    np.testing.assert_allclose(J[e], fd[rows], rtol=1e-6, atol=1e-9)


def test_gradient_through_symmetric_laplacian():
    mesh = ek.make_mesh("o", 4)
    emb = ek.OrbifoldTutte(mesh, "o", laplacian="symmetric")
    assert emb.laplacian == "symmetric" and emb.potential is None
    theta = random_theta(mesh.n_edges, 1.0, seed=2).requires_grad_()
    assert torch.autograd.gradcheck(lambda t: emb(t), (theta,), eps=1e-6, atol=1e-7)


def _dense_system(emb, w):
    s = emb.system
    return s.matrix(w).toarray(), s.rhs


@pytest.mark.parametrize("name", ["o", "632", "*x", "4*2", "333/hexagon"])
def test_sparse_solve_equals_dense_solve(name):
    mesh = ek.make_mesh(name, 7)
    emb = ek.OrbifoldTutte(mesh, name)
    theta = random_theta(mesh.n_edges, 2.0, seed=4)
    w = emb.weights(theta).detach().numpy()
    A, b = _dense_system(emb, w)
    dense = np.linalg.solve(A, b).reshape(-1, 2)
    np.testing.assert_allclose(emb(theta).detach().numpy(), dense, atol=1e-10)
    assert sp.issparse(emb.system.matrix(w))


def test_batched_theta_equals_one_by_one():
    mesh = ek.make_mesh("2222", 6)
    emb = ek.OrbifoldTutte(mesh, "2222")
    theta = torch.stack([random_theta(mesh.n_edges, 1.0, seed=s) for s in range(3)])
    out = emb(theta)
    assert out.shape == (3, mesh.n_vertices, 2) and out.dtype == torch.float64
    for b in range(3):
        torch.testing.assert_close(out[b], emb(theta[b]))


def test_bad_theta_raises():
    mesh = ek.make_mesh("442", 5)
    emb = ek.OrbifoldTutte(mesh, "442")
    E = mesh.n_edges
    with pytest.raises(ValueError, match=rf"\({E},\).*got \(3,\)"):
        emb(torch.zeros(3, dtype=torch.float64))
    bad = torch.zeros(E, dtype=torch.float64)
    bad[0] = float("nan")
    with pytest.raises(ValueError, match="finite"):
        emb(bad)
    bad[0] = float("inf")
    with pytest.raises(ValueError, match="finite"):
        emb(bad)
    with pytest.raises(ValueError, match="made for group"):
        ek.OrbifoldTutte(mesh, "632")
    with pytest.raises(ValueError, match="laplacian"):
        ek.OrbifoldTutte(mesh, "442", laplacian="cotan")


def test_mirror_only_groups_keep_their_polygon(group_name):
    """Rigid groups keep the boundary; in every group boundary vertices stay on their
    side between its fixed ends (the failure mode of an earlier implementation)."""
    g = ek.get_group(group_name)
    mesh = ek.make_mesh(g, 9)
    emb = ek.OrbifoldTutte(mesh, g)
    V = emb(random_theta(mesh.n_edges, 5.0, seed=5)).detach().numpy()
    for s in g.mirrors:
        p0, p1 = g.side_endpoints(s)
        d = (p1 - p0) / np.linalg.norm(p1 - p0)
        ids = mesh.sides[s]
        off = (V[ids] - p0) @ np.array([-d[1], d[0]])
        along = (V[ids] - p0) @ d
        assert np.abs(off).max() < 1e-9  # on the mirror line
        assert np.all(np.diff(along) > 0)  # strictly between the side's two end vertices
        fixed_ends = [c for c in (s, (s + 1) % g.n_sides)
                      if np.allclose(V[mesh.corners[c]], g.corners[c], atol=1e-12)]
        if len(fixed_ends) == 2:
            assert along.min() > -1e-9 and along.max() < np.linalg.norm(p1 - p0) + 1e-9
    for p in g.pairings:
        a = mesh.sides[p.a]
        b = mesh.sides[p.b] if p.reverses_orientation else mesh.sides[p.b][::-1]
        np.testing.assert_allclose(iso.apply(p.g, V[a]), V[b], atol=1e-9)


def test_rigid_groups_have_fixed_outline():
    for name in ["*2222", "*333", "*442", "*632"]:
        g = ek.get_group(name)
        mesh = ek.make_mesh(g, 7)
        V = ek.OrbifoldTutte(mesh, g)(random_theta(mesh.n_edges, 4.0, seed=0)).detach()
        from shapely.geometry import Polygon
        poly = Polygon(V.numpy()[mesh.boundary_loop])
        assert poly.symmetric_difference(Polygon(g.corners)).area < 1e-9


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_cuda_theta_comes_back_on_cuda():
    mesh = ek.make_mesh("632", 6)
    emb = ek.OrbifoldTutte(mesh, "632").cuda()
    V = emb()
    assert V.is_cuda
    V.sum().backward()
    assert emb.theta.grad.is_cuda


@pytest.mark.parametrize("name", ["442", "4*2"])
def test_solves_do_not_depend_on_history(name):
    """Bitwise the same numbers from a fresh system and one that has solved before
    (exact resume relies on it)."""
    mesh = ek.make_mesh(name, 7)
    w1, w2 = (np.random.default_rng(s).uniform(0.05, 0.95, mesh.n_edges) for s in (1, 2))
    for ordering in ("auto", "metis"):
        warm = ek.TutteSystem(mesh, name, ordering=ordering)
        warm.solve(w1)
        warm.solve(w1)
        np.testing.assert_array_equal(warm.solve(w2),
                                      ek.TutteSystem(mesh, name, ordering=ordering).solve(w2))


@pytest.mark.parametrize("name", ["442", "4*2", "o"])  # complex form, real form, gauge
def test_every_ordering_equals_the_dense_solve(name):
    """The fill-reducing ordering changes the factorisation, not the answer."""
    mesh = ek.make_mesh(name, 12)
    theta = random_theta(mesh.n_edges, 2.0, seed=6)
    dense = None
    for ordering in ("mmd", "metis", "auto"):
        system = ek.TutteSystem(mesh, name, ordering=ordering)
        w = ek.OrbifoldTutte(mesh, name).weights(theta).detach().numpy()
        if dense is None:
            dense = np.linalg.solve(system.matrix(w).toarray(), system.rhs).reshape(-1, 2)
        np.testing.assert_allclose(system.solve(w), dense, rtol=0, atol=1e-12)
        assert system.ordering_used == ordering or (
            ordering == "auto" and system.ordering_used in ("mmd", "metis"))


@pytest.mark.parametrize("name", ["333", "4*2"])  # complex form, real form
def test_gradient_with_nested_dissection(name):
    mesh = ek.make_mesh(name, 5)
    system = ek.TutteSystem(mesh, name, ordering="metis")
    emb = ek.OrbifoldTutte(mesh, name)
    theta = random_theta(mesh.n_edges, 1.0, seed=3).requires_grad_()
    fn = lambda t: ek.tile.embedding.solve_tutte(system, emb.weights(t))  # noqa: E731
    assert torch.autograd.gradcheck(fn, (theta,), eps=1e-6, atol=1e-7)
    assert system.ordering_used == "metis"


def test_auto_ordering_picks_nested_dissection_where_it_saves_work():
    """The choice follows the multiply-adds of the candidates' LU at the fixed reference
    weights, so it never depends on the first solve."""
    from escherkit.tile.tutte import METIS_GAIN, _lu_multiply_adds, _lu_ordered
    mesh = ek.make_mesh("4*2", 60)
    costs = {}
    for ordering in ("mmd", "metis"):
        s = ek.TutteSystem(mesh, "4*2", ordering=ordering)
        _, gather, rows, indptr = s.fill_ordering()
        data = s._data(np.full(mesh.n_edges, 0.5))[gather]
        size = s._pattern()[2]
        costs[ordering] = _lu_multiply_adds(_lu_ordered(data, rows, indptr, size))
    assert costs["metis"] < METIS_GAIN * costs["mmd"]  # a real saving on this mesh
    for seed in range(2):
        s = ek.TutteSystem(mesh, "4*2")
        s.solve(np.random.default_rng(seed).uniform(0.05, 0.95, mesh.n_edges))
        assert s.ordering_used == "metis" and s.ordering_costs == costs


def test_without_pymetis_auto_falls_back(monkeypatch):
    import sys
    monkeypatch.setitem(sys.modules, "pymetis", None)  # import pymetis -> ImportError
    mesh = ek.make_mesh("442", 8)
    w = np.full(mesh.n_edges, 0.3)
    s = ek.TutteSystem(mesh, "442")
    V = s.solve(w)
    assert s.ordering_used == "mmd"
    np.testing.assert_allclose(
        V, np.linalg.solve(s.matrix(w).toarray(), s.rhs).reshape(-1, 2), atol=1e-12)
    with pytest.raises(ImportError, match="pymetis"):
        ek.TutteSystem(mesh, "442", ordering="metis").solve(w)


def test_bad_ordering_raises():
    mesh = ek.make_mesh("442", 4)
    with pytest.raises(ValueError, match=r"ordering: expected one of 'auto'.*got 'amd'"):
        ek.TutteSystem(mesh, "442", ordering="amd")


def test_large_systems_run_blas_on_one_thread(monkeypatch):
    """Above SERIAL_BLAS_MIN unknowns SuperLU's BLAS runs on one thread (restored after);
    the answer is the same as with the BLAS left alone."""
    threadpoolctl = pytest.importorskip("threadpoolctl")
    from escherkit.tile import tutte as embedding

    def blas_threads():
        return [d["num_threads"] for d in threadpoolctl.threadpool_info()
                if d["user_api"] == "blas"]

    before = blas_threads()
    with embedding._serial_blas(embedding.SERIAL_BLAS_MIN):
        assert blas_threads() and set(blas_threads()) == {1}
    assert blas_threads() == before
    with embedding._serial_blas(embedding.SERIAL_BLAS_MIN - 1):
        assert blas_threads() == before
    mesh = ek.make_mesh("4*2", 34)  # 1156 vertices: 2312 real unknowns
    assert 2 * mesh.n_vertices >= embedding.SERIAL_BLAS_MIN
    w = np.random.default_rng(3).uniform(0.05, 0.95, mesh.n_edges)
    serial = ek.TutteSystem(mesh, "4*2").solve(w)
    monkeypatch.setattr(embedding, "SERIAL_BLAS_MIN", 10 ** 9)
    np.testing.assert_allclose(serial, ek.TutteSystem(mesh, "4*2").solve(w), rtol=0,
                               atol=1e-12)


@pytest.mark.parametrize("group,laplacian", [("632", "auto"), ("o", "auto"), ("xx", "auto"),
                                             ("*442", "symmetric"), ("2222", "directed"),
                                             ("333", "balanced")])
def test_the_numpy_tile_map_is_the_embedding(group, laplacian):
    """TutteMap (numpy, no torch: the saved tile of the outline fit) gives the tile of
    OrbifoldTutte for the same theta and potential, to rounding, and refuses what the
    module refuses."""
    from escherkit.tile.tutte import TutteMap

    mesh = ek.make_mesh(group, 9)
    rng = np.random.default_rng(4)
    emb = ek.OrbifoldTutte(mesh, group, laplacian=laplacian, weight_range=(0.02, 0.98))
    tile_map = TutteMap(mesh, group, laplacian=laplacian, weight_range=(0.02, 0.98))
    assert tile_map.laplacian == emb.laplacian
    theta = rng.normal(size=mesh.n_edges)
    potential = None
    if emb.potential is not None:
        potential = 0.01 * rng.normal(size=len(mesh.faces))
        with torch.no_grad():
            emb.potential.copy_(torch.from_numpy(potential))
    with torch.no_grad():
        V = emb(torch.from_numpy(theta)).numpy()
        w = emb.weights(torch.from_numpy(theta)).numpy()
    np.testing.assert_allclose(tile_map.weights(theta, potential), w, rtol=1e-14, atol=0)
    np.testing.assert_allclose(tile_map(theta, potential), V, rtol=0, atol=1e-12)
    assert ek.check_tile(mesh, group, tile_map(theta, potential)).ok
    with pytest.raises(ValueError, match="theta: expected"):
        tile_map(theta[:-1])
    with pytest.raises(ValueError, match="laplacian: expected"):
        TutteMap(mesh, group, laplacian="upwind")


@pytest.mark.parametrize("name", ek.group_names())
def test_the_complex_form_is_found_exactly_for_the_rotation_groups(name):
    """The system is solved as n complex equations exactly where the group's copies are
    all turned, never mirrored (o, 2222, 333, 442, 632 and their general tiles): then
    every 2x2 block is a complex number, and the complex solve gives the real one."""
    g = ek.get_group(name)
    rotations_only = all(np.linalg.det(np.asarray(m)[:2, :2]) > 0 for m in g.cell_isometries)
    mesh = ek.make_mesh(g, 5)
    system = ek.OrbifoldTutte(mesh, g).system
    assert (system.complex is not None) == rotations_only
    if system.complex is not None:
        w = np.random.default_rng(1).uniform(0.1, 0.9, mesh.n_edges)
        x = system.factorize(w).solve()
        A = system.matrix(w)
        assert np.abs(A @ x - system.rhs).max() < 1e-10


def test_the_weights_check_names_what_is_wrong_and_passes_good_weights_as_they_are():
    from escherkit.tile.tutte import MAX_WEIGHT_RATIO, tutte_system

    mesh = ek.make_mesh("442", 4)
    system = tutte_system(mesh, "442")
    E = mesh.n_edges
    good = np.random.default_rng(0).uniform(0.1, 0.9, E)
    assert system.check_weights(good) is good                      # float64: as it is
    assert np.array_equal(system.check_weights(good.astype(np.float32)),
                          good.astype(np.float32))                 # other dtypes: float64
    assert system.check_weights([1] * E).dtype == np.float64
    mixed = good.copy()
    mixed[:3] *= -1                                                # signs: |w| counts
    assert system.check_weights(mixed) is not None
    for value, match in ((np.nan, "finite"), (np.inf, "finite"), (0.0, "non-zero"),
                         (0.9 * MAX_WEIGHT_RATIO * 2, "max"), (-np.inf, "finite")):
        bad = good.copy()
        bad[5] = value
        with pytest.raises(ValueError, match=match):
            system.check_weights(bad)
    with pytest.raises(ValueError, match=rf"\({E},\)"):
        system.check_weights(good[:-1])
    with pytest.raises(ValueError, match="real"):
        system.check_weights(good.astype(complex))
