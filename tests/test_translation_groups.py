"""The full theorem for the translation groups (issue 9, item 8) and the LP inverse (item 9)."""

import sys

import numpy as np
import pytest
import torch
from conftest import ALL_GROUPS

import escherkit as ek
from escherkit.tile.embedding import circulation_matrix
from escherkit.tile.inverse import (
    balanced_weights,
    harmonic_matrix,
    reproducing_theta,
    reproducing_weights,
    symmetric_weights,
)

TRANSLATION = ["o", "o/hexagon", "xx", "**", "*x"]


def pinned_defect(system, w, V):
    """Residual of the pinned vertex's own glued harmonic equation, along the gauge."""
    dst = system.mesh.edges[:, 1]
    klass, force = system.roles.regular[0], np.zeros(2)
    for m, g in zip(klass.members, klass.isometries):
        e = np.arange(system._out_ptr[m], system._out_ptr[m + 1])
        force += g[:, :2].T @ (w[e, None] * (V[dst[e]] - V[m])).sum(0)
    return float(np.abs(system.roles.gauge @ force).max() / w.max())


def draw(emb, rng, std, scale):
    with torch.no_grad():
        emb.theta.copy_(torch.as_tensor(std * rng.standard_normal(emb.n_edges)))
        emb.potential.copy_(torch.as_tensor(scale * rng.standard_normal(len(emb.mesh.faces))))
        return emb().numpy()


@pytest.mark.parametrize("name", TRANSLATION)
def test_balanced_weights_are_directed_drift_free_and_valid(name):
    """Many draws with a large potential: weights up to ~100% asymmetric, every tile valid,
    the pinned vertex harmonic (no defect) - it folded with plain directed weights."""
    g = ek.get_group(name)
    for res in (4, 11):
        mesh = ek.make_mesh(g, res)
        emb = ek.OrbifoldTutte(mesh, g)
        assert emb.laplacian == "balanced" and emb.potential.shape == (len(mesh.faces),)
        assert emb.theta.shape == (mesh.n_edges,)
        rng = np.random.default_rng(res)
        asym = 0.0
        for k in range(15):
            V = draw(emb, rng, 3.0, 20.0 * (k + 1) / 15)
            w = emb.weights().detach().numpy()
            assert w.min() > 0
            wr = w[emb.system.reverse]
            asym = max(asym, np.max(np.abs(w - wr) / (w + wr)))
            assert pinned_defect(emb.system, w, V) < 1e-12
            r = ek.check_tile(mesh, g, V)
            assert r.ok, str(r)
        assert asym > 0.95
        # in-weight equals out-weight at every vertex of the plain interior
        i = mesh.interior
        out = np.bincount(mesh.edges[:, 0], weights=w, minlength=mesh.n_vertices)
        inn = np.bincount(mesh.edges[:, 1], weights=w, minlength=mesh.n_vertices)
        np.testing.assert_allclose(out[i], inn[i], rtol=1e-12)


@pytest.mark.parametrize("name", ["o", "xx", "*x"])
def test_a_circulation_with_flux_drifts(name):
    """Negative control: an antisymmetric part that is not a co-boundary (random) leaves a
    defect at the pinned vertex - the construction is what makes the weights work."""
    mesh = ek.make_mesh(name, 9)
    system = ek.TutteSystem(mesh, name)
    rng = np.random.default_rng(0)
    a = rng.standard_normal(mesh.n_edges)
    c = a - a[system.reverse]
    w = 0.5 + np.abs(c) + c
    assert pinned_defect(system, w, system.solve(w)) > 1e-3
    # the co-boundary of a random potential: no defect
    c = circulation_matrix(mesh, name) @ rng.standard_normal(len(mesh.faces))
    w = 0.5 + np.abs(c) + c
    assert pinned_defect(system, w, system.solve(w)) < 1e-12


def test_balanced_reaches_tiles_symmetric_weights_cannot():
    """Completeness: for valid tiles made by balanced weights, a linear program finds no
    positive symmetric weights (for some), and always finds balanced drift-free ones, which
    reproduce the tile."""
    found_gap = {}
    for name in TRANSLATION:
        g = ek.get_group(name)
        mesh = ek.make_mesh(g, 5)
        emb = ek.OrbifoldTutte(mesh, g)
        C = circulation_matrix(mesh, g)
        rng = np.random.default_rng(0)
        found_gap[name] = 0
        for _ in range(4):
            V = draw(emb, rng, 1.0, 20.0)
            assert ek.check_tile(mesh, g, V).ok
            sym = symmetric_weights(emb.system, V)
            if sym is None:
                found_gap[name] += 1
            else:  # where symmetric weights exist they do reproduce the tile
                np.testing.assert_allclose(emb.system.solve(sym), V, atol=1e-9)
            w, phi = balanced_weights(emb.system, V, C)
            assert w.min() >= 1 - 1e-9
            np.testing.assert_allclose(w - w[emb.system.reverse], 2 * C @ phi, atol=1e-8)
            np.testing.assert_allclose(emb.system.solve(w), V, atol=1e-9)
    assert found_gap["o"] > 0 and sum(found_gap.values()) >= 5, found_gap


def test_gradient_through_balanced_laplacian():
    mesh = ek.make_mesh("o", 4)
    emb = ek.OrbifoldTutte(mesh, "o")
    theta = torch.randn(mesh.n_edges, dtype=torch.float64, generator=torch.Generator()
                        .manual_seed(2)).requires_grad_()
    with torch.no_grad():
        emb.potential.normal_(0, 2.0, generator=torch.Generator().manual_seed(3))
    assert torch.autograd.gradcheck(lambda t: emb(t), (theta,), eps=1e-6, atol=1e-7)

    def of_potential(p):
        return torch.func.functional_call(emb, {"potential": p}, (theta.detach(),))

    p0 = emb.potential.detach().clone().requires_grad_()
    assert torch.autograd.gradcheck(of_potential, (p0,), eps=1e-6, atol=1e-7)


@pytest.mark.parametrize("name", ALL_GROUPS)
def test_reproducing_theta_accepts_in_range_tiles(name):
    """Item 9: tiles made by the project's own weights in (0.05, 0.95) are given back by
    theta (the mean-value weights spread too wide for 14 of the 19 before the LP)."""
    g = ek.get_group(name)
    mesh = ek.make_mesh(g, 7)
    emb = ek.OrbifoldTutte(mesh, g)
    directed = ek.OrbifoldTutte(mesh, g, laplacian="directed")
    worst = 0.0
    for seed in range(3):
        with torch.no_grad():
            V = emb(ek.random_theta(mesh, 4.0, seed)).numpy()
        w, groups = reproducing_weights(directed.system, V)
        worst = max(worst, max(w[i].max() / w[i].min() for i in groups))
        theta = torch.from_numpy(reproducing_theta(directed.system, V))
        np.testing.assert_allclose(directed(theta).detach().numpy(), V, atol=1e-9)
    assert worst > 1.0


def test_reproducing_theta_refuses_only_what_the_range_cannot_reach():
    """A tile of weights spread 1e4 is out of reach for (0.05, 0.95); the error says so."""
    mesh = ek.make_mesh("442", 7)
    system = ek.TutteSystem(mesh, "442")
    w = 10.0 ** np.random.default_rng(0).uniform(-2, 2, mesh.n_edges)
    V = system.solve(w)
    assert ek.check_tile(mesh, "442", V).ok
    with pytest.raises(ValueError, match="beyond the range.*linear program"):
        reproducing_theta(system, V)
    M = harmonic_matrix(system, V)
    assert np.abs(M @ w).max() < 1e-9  # the matrix of the LP: V solves for w


def test_optimiser_trains_checkpoints_and_saves_the_potential(tmp_path):
    from escherkit.fit.optimize import OptimizeConfig, TileOptimizer, optimize

    cfg = OptimizeConfig(group="o", guidance={"kind": "image", "target": "fish"},
                         mesh_resolution=5, render_size=32, batch_size=1, steps=3,
                         texture_size=16, checkpoint_every=3, seed=1)
    opt = TileOptimizer(cfg)
    for _ in range(3):
        opt.step()
    assert opt.embedding.potential.detach().abs().max() > 0  # Adam moved it
    again = TileOptimizer(cfg)
    again.load_state_dict(opt.state_dict())
    torch.testing.assert_close(again.vertices(), opt.vertices(), rtol=0, atol=0)
    res = optimize(cfg, out_dir=tmp_path / "run", progress=False)
    params = torch.load(tmp_path / "run" / "params.pt", weights_only=True)
    assert params["potential"].shape == (len(res.mesh.faces),)
    np.testing.assert_array_equal(res.potential, params["potential"].numpy())
    assert res.report.ok


@pytest.mark.parametrize("backend", ["highspy", "scipy"])
@pytest.mark.parametrize("name", ["o", "xx", "*x"])
def test_the_balanced_inverse_gives_the_tile_back_on_either_solver(name, backend, monkeypatch):
    """tile_parameters of a balanced tile: (theta, potential) that give the tile again, by
    HiGHS through highspy or (where highspy is not installed) through scipy.optimize; the
    two solvers find programs of the same optimum, and an infeasible one is None."""
    from escherkit.tile import inverse

    if backend == "scipy":
        monkeypatch.setitem(sys.modules, "highspy", None)   # `import highspy` fails
    else:
        pytest.importorskip("highspy")
    g = ek.get_group(name)
    mesh = ek.make_mesh(g, 5)
    emb = ek.OrbifoldTutte(mesh, g, weight_range=(0.005, 0.995))
    V = draw(emb, np.random.default_rng(3), 1.0, 2.0)
    theta, potential = inverse.tile_parameters(emb, V)
    with torch.no_grad():
        emb.theta.copy_(torch.as_tensor(theta))
        emb.potential.copy_(torch.as_tensor(potential))
        again = emb().numpy()
    np.testing.assert_allclose(again, V, atol=1e-9)
    # the optimum of a small program, and an infeasible one
    A = np.array([[1.0, 1.0, -1.0]])
    x, _ = inverse.solve_lp([1.0, 2.0, 0.0], A, [0.0, 0.0, 3.0], [np.inf, np.inf, 3.0])
    np.testing.assert_allclose(x, [3.0, 0.0, 3.0], atol=1e-9)
    x, message = inverse.solve_lp(np.zeros(2), np.array([[1.0, 1.0]]), 1.0, np.inf)
    assert x is None and "nfeasible" in message


def test_linear_programs_fall_back_to_scipy_where_highspy_is_of_another_shape(monkeypatch):
    """highspy bindings without the calls the inverse makes (another version's): the
    programs go to scipy.optimize, with the same optimum."""
    import types

    from escherkit.tile import inverse

    monkeypatch.setitem(sys.modules, "highspy", types.ModuleType("highspy"))  # empty
    A = np.array([[1.0, 1.0, -1.0]])
    x, message = inverse.solve_lp([1.0, 2.0, 0.0], A, [0.0, 0.0, 3.0], [np.inf, np.inf, 3.0])
    np.testing.assert_allclose(x, [3.0, 0.0, 3.0], atol=1e-9)
    assert "HiGHS" in message or "success" in message.lower()
