"""Validity in floating point and a checker that GEOS cannot fool (issue 9, items 1, 2)."""

import numpy as np
import pytest
import torch

import escherkit as ek
from escherkit.checks import MIN_AREA_RATIO, angle_defect, min_area_ratio
from escherkit.embedding import safe_step, tile_representable


def saturated(mesh, level=30.0):
    """The issue's pattern: theta = +-level by the edge's direction (weights at the bounds)."""
    X = mesh.vertices
    d = X[mesh.edges[:, 1]] - X[mesh.edges[:, 0]]
    return torch.as_tensor(np.where(d @ np.array([1.0, 0.3]) > 0, level, -level))


def test_issue_false_alarm_case_is_valid():
    """4*2, resolution 3, theta ~ 4 N(0,1): the union-based checker called 10 of 300 valid
    tiles invalid; every one of them is valid (and the checker says so)."""
    g = ek.get_group("4*2")
    mesh = ek.make_mesh(g, 3)
    emb = ek.OrbifoldTutte(mesh, g)
    rng = np.random.default_rng(0)
    with torch.no_grad():
        Vs = emb(torch.as_tensor(4 * rng.standard_normal((300, mesh.n_edges))))
    reports = [ek.check_tile(mesh, g, V) for V in Vs]
    assert all(r.ok for r in reports), next(str(r) for r in reports if not r.ok)
    assert max(r.overlap for r in reports) < 1e-12 and max(r.gap for r in reports) < 1e-12


def test_union_of_copies_was_fooled():
    """The failure mode itself: GEOS's floating overlay of copies that share edges up to the
    last bit can lose area, the snap-rounded pairwise measure does not."""
    import shapely
    from shapely.geometry import Polygon, box

    g = ek.get_group("4*2")
    mesh = ek.make_mesh(g, 3)
    emb = ek.OrbifoldTutte(mesh, g)
    draws = 4 * np.random.default_rng(0).standard_normal((300, mesh.n_edges))
    fooled = 0
    for k in (97, 203):  # the draws among the issue's 300 where a union of copies is wrong
        V = emb(torch.as_tensor(draws[k])).detach().numpy()
        P = V[mesh.boundary_loop]
        c = V.mean(axis=0)
        W = box(c[0] - 2, c[1] - 2, c[0] + 2, c[1] + 2)
        copies = [P @ h[:, :2].T + h[:, 2] for h in ek.tile_copies(g, V, rings=2)]
        union = shapely.union_all([Polygon(q).intersection(W) for q in copies]).area
        fooled += abs(union - W.area) > 1e-9
        overlap, gap = ek.tiling_overlap_gap(copies, W)
        assert overlap < 1e-12 and gap < 1e-12
        assert ek.check_tile(mesh, g, V).ok
    assert fooled  # if GEOS ever gets robust here, this test has nothing left to show


def test_moved_copy_and_double_cover_are_caught():
    mesh = ek.make_mesh("2222", 8)
    V = ek.OrbifoldTutte(mesh, "2222")(ek.random_theta(mesh, 2.0, 1)).detach().numpy()
    maps = ek.tile_copies("2222", V, rings=2)
    assert ek.check_tile(mesh, "2222", V, maps=maps).ok
    for shift in (1e-2, 1e-6):
        bad = maps.copy()
        bad[1, :, 2] += shift * np.array([0.6, 0.8])
        r = ek.check_tile(mesh, "2222", V, maps=bad)
        assert not r.ok and r.overlap > 1e-3 * shift and r.gap > 1e-3 * shift, (shift, r)
    # a copy listed twice: covered twice, caught by the pairwise overlap
    r = ek.check_tile(mesh, "2222", V, maps=np.concatenate([maps, maps[1:2]]))
    assert not r.ok and r.overlap > 0.01


def test_negative_weights_and_wrong_angles_are_caught():
    mesh = ek.make_mesh("442", 8)
    system = ek.TutteSystem(mesh, "442")
    w = np.full(mesh.n_edges, 0.5)
    X, (src, dst) = mesh.vertices, mesh.edges.T
    w[np.linalg.norm(0.5 * (X[src] + X[dst]) - [0.2, -0.1], axis=1) < 0.6] = -0.08
    V = system.solve(w)
    r = ek.check_tile(mesh, "442", V)
    assert system.boundary_residual(V) < 1e-9 and r.flipped > 0 and not r.ok
    # a vertex dragged across its neighbours: triangles fold and its angle sum is wrong
    good = system.solve(np.full(mesh.n_edges, 0.5))
    i = int(np.nonzero(mesh.interior)[0][0])
    j = int(dst[src == i][0])
    bad = good.copy()
    bad[i] = good[j] + 1.5 * (good[j] - good[i])
    assert angle_defect(mesh, "442", good) < 1e-12
    assert angle_defect(mesh, "442", bad) > 1.0 and not ek.check_tile(mesh, "442", bad).ok


@pytest.mark.parametrize("name", ["2222", "*442", "22*", "4*2"])
def test_saturated_patterns_are_invalid_in_float_and_the_step_guard_avoids_them(name):
    """Issue 9, item 1: theta = +-30 by direction at resolution 30 on directed groups
    squeezes triangles to 1e-18..1e-35 (some round to zero or fold): check_tile reports
    it; an optimiser step towards it is shortened and the tile stays valid."""
    g = ek.get_group(name)
    mesh = ek.make_mesh(g, 30)
    emb = ek.OrbifoldTutte(mesh, g)
    assert emb.laplacian == "directed"
    target = saturated(mesh)
    r = ek.check_tile(mesh, g, emb(target).detach())
    assert not r.ok and r.min_area_ratio < MIN_AREA_RATIO
    assert not tile_representable(emb, target)
    opt = torch.optim.SGD(emb.parameters(), lr=1.0)
    emb.theta.grad = -target.clone()  # one plain step lands on the pattern
    frac = safe_step(emb, opt.step)
    assert 0 < frac < 1
    torch.testing.assert_close(emb.theta.detach(), frac * target)
    r = ek.check_tile(mesh, g, emb().detach())
    assert r.ok and r.min_area_ratio >= MIN_AREA_RATIO, str(r)


def test_random_theta_stays_representable():
    """The issue's case random_theta(mesh, 8, 23) on *442, resolution 30, folded in float."""
    g = ek.get_group("*442")
    mesh = ek.make_mesh(g, 30)
    emb = ek.OrbifoldTutte(mesh, g)
    theta = ek.random_theta(mesh, 8, 23)
    assert 0.5 < float(theta.std()) < 8.0  # scaled down, not to nothing
    r = ek.check_tile(mesh, g, emb(theta).detach())
    assert r.ok and r.min_area_ratio >= MIN_AREA_RATIO, str(r)
    # a field that needs no scaling is returned as drawn
    small = ek.random_theta(mesh, 0.5, 23)
    assert float(small.numpy().std()) == pytest.approx(0.5, rel=1e-9)
    assert min_area_ratio(mesh, emb(small).detach()) > MIN_AREA_RATIO
