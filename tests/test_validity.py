"""Validity in floating point and a checker that GEOS cannot fool (issue 9, items 1, 2)."""

import numpy as np
import pytest
import shapely
import torch

import escherkit as ek
from escherkit.tile.bounds import MIN_AREA_RATIO, min_area_ratio
from escherkit.tile.checks import angle_defect
from escherkit.tile.embedding import safe_step, tile_representable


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


def test_a_long_thin_tile_is_checked_with_only_the_copies_over_its_window(monkeypatch):
    """A tile stretched 1000:1 (a deformed lattice) crosses one lattice cell with thousands
    of copies' bounding boxes: _copies_over gathers exactly the copies that meet the window
    (not a square of rings of side reach / shortest vector, which would be millions);
    check_tile measures the tiling's image under a map that makes the tile round (a few
    copies) and still finds it valid; a moved copy among them is still caught; and over
    the cap of copies it measures a smaller window instead of refusing (issue 18)."""
    import escherkit.tile.checks as checks

    A = np.diag([np.exp(3.5), np.exp(-3.5)])
    g = ek.get_group("xx").deformed(A)
    mesh = ek.make_mesh("xx", 8)
    V = ek.OrbifoldTutte(mesh, "xx")(ek.random_theta(mesh, 1.0, 3)).detach().numpy() @ A.T
    r = ek.check_tile(mesh, g, V)
    assert r.ok and 0 < r.n_copies < 100 and not r.copies_capped, r
    P = checks.tile_outline(mesh, V)
    lo, hi = np.split(np.array(box_around(V, g)), 2)
    maps = checks._copies_over(g, V, P, lo, hi)
    assert 100 < len(maps) < 20_000
    assert np.allclose(maps[0], np.concatenate([np.eye(2), np.zeros((2, 1))], axis=1))
    # exactly the copies whose outline meets the window: each one does, and together they
    # cover it, once
    Q = np.matmul(P[None], maps[:, :, :2].transpose(0, 2, 1)) + maps[:, None, :, 2]
    assert shapely.intersects(shapely.polygons(Q), shapely.box(*lo, *hi)).all()
    overlap, gap = checks.tiling_overlap_gap(list(Q), (*lo, *hi))
    assert overlap < 1e-9 and gap < 1e-9
    moved = maps.copy()
    moved[1, :, 2] += 0.05
    assert not ek.check_tile(mesh, g, V, maps=moved).ok
    monkeypatch.setattr(checks, "MAX_CHECK_COPIES", 4)
    r = ek.check_tile(mesh, g, V)
    assert r.ok and r.copies_capped and 0 < r.n_copies <= 4 and "window" in r.note, r


def box_around(V, g):
    c = V.mean(axis=0)
    half = 0.5 * float(np.max(np.abs(g.lattice).sum(axis=0)))
    return [c[0] - half, c[1] - half, c[0] + half, c[1] + half]


def test_a_tile_stretched_into_a_thread_is_not_called_valid():
    """Beyond MAX_EXTENT_RATIO (a tile 10^3 times its size) float64 cannot hold its
    thickness and no check can cover a cell: refused, quickly, with the reason; and
    random_theta keeps a saturated field of a general tile within the bound."""
    import time

    from escherkit.tile.bounds import MAX_EXTENT_RATIO, extent_ratio, representable_margin

    A = np.diag([np.exp(7.5), np.exp(-7.5)])
    g = ek.get_group("xx").deformed(A)
    mesh = ek.make_mesh("xx", 8)
    V = ek.OrbifoldTutte(mesh, "xx")().detach().numpy() @ A.T
    assert extent_ratio(g, V) > MAX_EXTENT_RATIO and representable_margin(mesh, V @ np.linalg.inv(
        A).T) > 0
    t0 = time.perf_counter()
    r = ek.check_tile(mesh, g, V)
    assert not r.ok and r.n_copies == 0 and "stretched" in str(r)
    assert time.perf_counter() - t0 < 5
    # the same tile undeformed is fine
    assert ek.check_tile(mesh, "xx", V @ np.linalg.inv(A).T).ok
    # a smooth field (from the stress benchmark) whose full-strength tile is a thread
    # about 3700 times its size: scaled down until it is within the bound
    m = ek.make_mesh("22x/hexagon", 18)
    emb = ek.OrbifoldTutte(m, "22x/hexagon")
    theta = ek.random_theta(m, 4.0227225489618395, 48905784, smooth=True)
    with torch.no_grad():
        W = emb(theta).numpy()
        full = emb(theta * 4.0227225489618395 / float(theta.std())).numpy()
    assert extent_ratio("22x/hexagon", full) > 3 * MAX_EXTENT_RATIO
    assert float(theta.std()) < 3.5
    assert extent_ratio("22x/hexagon", W) <= MAX_EXTENT_RATIO
    assert ek.check_tile(m, "22x/hexagon", W).ok


# ------------------------------------------------------------------ issue 18, items 1-2, 7
def test_a_stretched_valid_tile_is_judged_not_refused():
    """Item 1: a plain random_theta tile within the extent bound (740) once raised "483024
    copies (at most 200000)"; it is valid, judged in seconds, the measure over the copies
    that fit said so; and a valid 2222 tile under a legal map turned 45 degrees and
    stretched 200 times is valid, quickly."""
    import time

    g = ek.get_group("2222/hexagon")
    m = ek.make_mesh(g, 18)
    V = ek.OrbifoldTutte(m, g)(ek.random_theta(m, 3.1241159029078545, 124453167)).detach()
    t0 = time.perf_counter()
    r = ek.check_tile(m, g, V)
    assert r.ok, str(r)
    assert time.perf_counter() - t0 < 15  # (22.8 s for a milder tile before; ~2 s here)
    assert r.copies_capped and "window" in r.note and 0 < r.n_copies

    c, s = np.cos(np.pi / 4), np.sin(np.pi / 4)
    A = np.array([[c, -s], [s, c]]) @ np.diag([200.0, 1 / 200.0])
    m2 = ek.make_mesh("2222", 10)
    V2 = ek.OrbifoldTutte(m2, "2222")(ek.random_theta(m2, 2.0, 5)).detach().numpy() @ A.T
    t0 = time.perf_counter()
    r2 = ek.check_tile(m2, ek.get_group("2222").deformed(A), V2)
    assert r2.ok and r2.extent_ratio > 200, str(r2)
    assert time.perf_counter() - t0 < 5


def test_a_saturated_tile_under_a_lattice_map_is_not_a_false_alarm():
    """Item 2(a): group o, resolution 4, a saturated +-30 field under the lattice map of
    parameters (1.3958, -1.0681): GEOS's clip_by_rect threw on a valid copy and the tile
    was called INVALID with overlap = gap = inf."""
    from escherkit.groups.lattice import lattice_matrix

    g = ek.get_group("o")
    m = ek.make_mesh(g, 4)
    A = lattice_matrix(g, torch.tensor([1.3958, -1.0681])).numpy()
    X = m.vertices
    d = X[m.edges[:, 1]] - X[m.edges[:, 0]]
    a = 5 * np.pi / 180
    theta = torch.as_tensor(np.where(d @ [np.cos(a), np.sin(a)] > 0, 30.0, -30.0))
    V = ek.OrbifoldTutte(m, g)(theta).detach().numpy() @ A.T
    r = ek.check_tile(m, g.deformed(A), V)
    assert r.ok and r.overlap < 1e-9 and r.gap < 1e-9, str(r)


def test_the_angle_tolerance_follows_what_float64_can_hold():
    """Item 2(b): *x at resolution 28 with a face potential x1000: the tile is valid
    (overlap and gap at round-off) but its angle defect is 2.9e-6 by round-off alone
    (triangles 4e-6 of the mean), past the old fixed 1e-6; the tolerance grows with
    1/edge and the residual.  A round tile keeps a tight tolerance."""
    from escherkit.tile.checks import ANGLE_TOL_MIN

    g = ek.get_group("*x")
    m = ek.make_mesh(g, 28)
    emb = ek.OrbifoldTutte(m, g)
    rng = np.random.default_rng(128)
    with torch.no_grad():
        emb.potential.copy_(torch.as_tensor(1000 * rng.standard_normal(len(m.faces))))
        V = emb().numpy()
    r = ek.check_tile(m, g, V)
    assert r.angle_defect > 2 * ANGLE_TOL_MIN  # past the old fixed tolerance
    assert r.ok and r.angle_ratio < 0.1 and r.overlap < 1e-9 and r.gap < 1e-9, str(r)
    # a round tile: its defect is at round-off, far below its tolerance
    m2 = ek.make_mesh("442", 6)
    W = ek.OrbifoldTutte(m2, "442")().detach().numpy()
    assert ek.check_tile(m2, "442", W).angle_ratio < 1e-6


def test_the_gauge_translation_is_no_boundary_violation():
    """Item 2(c): a valid tile moved along a translation that commutes with the group
    (o: any; xx, **: along the mirror or glide axis) keeps every boundary condition; the
    pin of the solve is not one of them.  A move the group does not allow still fails."""
    m = ek.make_mesh("o", 8)
    V = ek.OrbifoldTutte(m, "o")().detach().numpy()
    r = ek.check_tile(m, "o", V + [0, 0.3])
    assert r.ok and r.boundary_residual < 1e-12, str(r)
    for name in ("xx", "**"):
        mesh = ek.make_mesh(name, 8)
        W = ek.OrbifoldTutte(mesh, name)(ek.random_theta(mesh, 1.0, 1)).detach().numpy()
        from escherkit.groups.orbifold import translation_symmetries

        (d,) = translation_symmetries(ek.get_group(name))
        assert ek.check_tile(mesh, name, W + 0.37 * d).ok
        normal = np.array([-d[1], d[0]])
        bad = ek.check_tile(mesh, name, W + 0.37 * normal)
        assert not bad.ok and bad.boundary_residual > 0.1


def test_check_tile_input_errors_are_one_line():
    """Item 7: an empty ``maps`` raised IndexError; complex V was silently cut to its real
    part."""
    m = ek.make_mesh("442", 4)
    V = ek.OrbifoldTutte(m, "442")().detach().numpy()
    with pytest.raises(ValueError, match=r"maps: expected a \(K, 2, 3\) array .*K >= 1.*"
                                         r"shape \(0, 2, 3\)"):
        ek.check_tile(m, "442", V, maps=np.zeros((0, 2, 3)))
    with pytest.raises(ValueError, match="maps: expected"):
        ek.check_tile(m, "442", V, maps=np.zeros((3, 2, 2)))
    with pytest.raises(ValueError, match="V: expected real positions, got a complex"):
        ek.check_tile(m, "442", V + 1e-3j)
    with pytest.raises(ValueError, match="V: expected real positions"):
        ek.check_tile(m, "442", torch.as_tensor(V + 0j))


def test_a_tile_with_collapsed_triangles_is_judged_not_raised():
    """Found by the stress benchmark: saturated +-30 fields on 2*22 at resolution 18 collapse
    triangles to single points; the window's centre came out 0/0 and check_tile raised.
    It reports such a tile invalid (below the float64 bound) and measures it."""
    g = ek.get_group("2*22")
    m = ek.make_mesh(g, 18)
    emb = ek.OrbifoldTutte(m, g)
    X = m.vertices
    d = X[m.edges[:, 1]] - X[m.edges[:, 0]]
    for a in np.linspace(3.2, 4.7, 6):
        theta = torch.as_tensor(np.where(d @ [np.cos(a), np.sin(a)] > 0, 30.0, -30.0))
        r = ek.check_tile(m, g, emb(theta).detach())
        assert not r.ok and r.min_area_ratio < MIN_AREA_RATIO and r.measured, str(r)


def test_old_outline_name_warns_and_gives_the_tile_outline():
    """``checks.outline`` (it hid the module ``escherkit.fit.outline``) is now
    ``tile_outline``; the old name still works for one release, with a warning."""
    import escherkit.tile.checks as checks

    mesh = ek.make_mesh("442", 6)
    V = ek.OrbifoldTutte(mesh, "442")(ek.random_theta(mesh, 1.0, 1)).detach().numpy()
    P = checks.tile_outline(mesh, V)
    area = 0.5 * np.sum(P[:, 0] * np.roll(P[:, 1], -1) - np.roll(P[:, 0], -1) * P[:, 1])
    assert P.shape == (len(mesh.boundary_loop), 2)
    assert area == pytest.approx(ek.get_group("442").area, rel=1e-9)  # counter-clockwise
    with pytest.warns(DeprecationWarning, match="use tile_outline"):
        assert np.array_equal(checks.outline(mesh, V), P)
