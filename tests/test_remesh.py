"""Re-triangulating a valid tile (issue 20 item 2): the same outline and boundary
conditions, no fold, no sliver where the outline allows none, a mesh the embedding and
the inverse accept, carried by run folders."""

import math
from pathlib import Path

import numpy as np
import pytest
import torch

import escherkit as ek
from escherkit.groups import group_names
from escherkit.tile.bounds import signed_areas, triangle_angles
from escherkit.tile.embedding import OrbifoldTutte, random_theta
from escherkit.tile.inverse import tile_parameters
from escherkit.tile.mesh import mesh_arrays, mesh_from_arrays, mesh_from_saved, shape_lines
from escherkit.tile.quality import sliver_share
from escherkit.tile.remesh import remesh_tile


def random_tile(name, resolution=9, std=2.5, seed=0):
    """A valid tile of group ``name``: the embedding at smooth random weights (the
    theorem: any positive weights give one)."""
    g = ek.get_group(name)
    mesh = ek.make_mesh(g, resolution)
    emb = OrbifoldTutte(mesh, g)
    with torch.no_grad():
        V = emb(random_theta(mesh, std, seed)).numpy()
    return g, mesh, V


def outline_angles(P):
    """Interior angle at each vertex of the ccw polygon P (k, 2), radians."""
    a, c = np.roll(P, 1, axis=0) - P, np.roll(P, -1, axis=0) - P
    cross = c[:, 0] * a[:, 1] - c[:, 1] * a[:, 0]
    return np.mod(np.arctan2(cross, (a * c).sum(1)), 2 * np.pi)


@pytest.mark.parametrize("name", group_names())
def test_remeshed_tile_keeps_its_outline_and_conditions_and_has_no_slivers(name):
    g, mesh, V = random_tile(name)
    new, W = remesh_tile(mesh, V, g)
    # no fold, at the tile and at rest
    assert np.all(signed_areas(W, new.faces) > 0)
    assert np.all(signed_areas(new.vertices, new.faces) > 0)
    # the old outline's vertices, in order, are the first of the new boundary loop, and
    # the new outline is the same polygon (new boundary vertices lie on its edges)
    loop = new.boundary_loop
    old = V[mesh.boundary_loop]
    keep = [k for k, v in enumerate(loop) if v < len(old)]
    assert np.array_equal(loop[keep], np.arange(len(old)))
    np.testing.assert_array_equal(W[:len(old)], old)
    for k, v in enumerate(loop):
        if v >= len(old):  # on the segment between its old neighbours
            a = max(i for i in keep if i < k) if any(i < k for i in keep) else keep[-1]
            b = min((i for i in keep if i > k), default=keep[0])
            p, q = W[loop[a]], W[loop[b]]
            d = q - p
            off = abs(d[0] * (W[v] - p)[1] - d[1] * (W[v] - p)[0]) / np.linalg.norm(d)
            assert off < 1e-12 * (1 + np.abs(W).max())
    # no interior edge along one straight side of the basic shape (degenerate at rest)
    lines = shape_lines(new, g)
    outline = {frozenset(e) for e in zip(loop, np.roll(loop, -1))}
    inner = [(i, j) for i, j in new.edges if i < j and frozenset((i, j)) not in outline]
    assert not [(i, j) for i, j in inner if lines[i] & lines[j]]
    # the embedding takes it (the pairing of every boundary vertex still holds at rest)
    # and the inverse gives weights that reproduce it
    emb = OrbifoldTutte(new, g)
    theta, potential = tile_parameters(emb, W)
    with torch.no_grad():
        if potential is not None:
            emb.potential.copy_(torch.from_numpy(potential))
        again = emb(torch.from_numpy(theta)).numpy()
    assert np.abs(again - W).max() < 1e-9 * (1 + np.abs(W).max())
    assert ek.check_tile(new, g, again).ok
    # no sliver but at the outline's own sharp corners (a corner of angle a holds a
    # triangle with an angle <= a)
    ang = np.degrees(triangle_angles(W, new.faces).min(axis=1))
    sharp = np.degrees(outline_angles(old)).min()
    assert ang.min() >= min(5.0, 0.5 * sharp)
    assert sliver_share(W, new.faces) <= 0.01


@pytest.mark.parametrize("name,std,seed", [("442", 3.5, 2), ("22x", 3.5, 2), ("2222", 2.5, 2)])
def test_a_spiky_outline_gets_a_clean_mesh(name, std, seed):
    """Tiles with spikes, where the regular mesh has fans of slivers, remeshed: none."""
    g, mesh, V = random_tile(name, resolution=11, std=std, seed=seed)
    before = sliver_share(V, mesh.faces)
    new, W = remesh_tile(mesh, V, g)
    assert before > 0.05, "the test tile should be spiky"
    assert sliver_share(W, new.faces) <= 0.01
    assert np.all(signed_areas(W, new.faces) > 0)


def test_a_tile_pinched_into_a_thread_is_much_better_and_still_valid():
    """Where the outline's two sides nearly touch over a long stretch (a thread thinner
    than any triangle of the target size), slivers remain there, but far fewer, and the
    rest positions still fold nothing (uniform weights where mean-value ones are too thin
    for float64)."""
    g, mesh, V = random_tile("2222", resolution=11, std=4.0, seed=3)
    before = sliver_share(V, mesh.faces)
    new, W = remesh_tile(mesh, V, g)
    assert before > 0.5
    assert sliver_share(W, new.faces) < before / 5
    assert np.all(signed_areas(W, new.faces) > 0)
    assert np.all(signed_areas(new.vertices, new.faces) > 0)


def test_min_angle_is_met_inside_and_the_size_follows_faces():
    g, mesh, V = random_tile("442", resolution=9, std=1.0)
    coarse, Wc = remesh_tile(mesh, V, g, faces=100)
    fine, Wf = remesh_tile(mesh, V, g, faces=800)
    assert len(coarse.faces) < len(fine.faces)
    assert 400 <= len(fine.faces) <= 3000
    ang = np.degrees(triangle_angles(Wf, fine.faces).min(axis=1))
    # Delaunay refinement: nearly every triangle has all angles above ~28 degrees
    assert np.mean(ang >= 25.0) >= 0.9


def test_bad_input_is_refused_with_what_was_expected():
    g, mesh, V = random_tile("333")
    with pytest.raises(ValueError, match=r"V: expected \(\d+, 2\) positions"):
        remesh_tile(mesh, V[:-1], g)
    folded = V.copy()
    folded[mesh.interior] = folded[mesh.interior][::-1]
    with pytest.raises(ValueError, match="V: expected a valid tile"):
        remesh_tile(mesh, folded, g)
    with pytest.raises(ValueError, match="min_angle: expected degrees"):
        remesh_tile(mesh, V, g, min_angle=40)


def test_a_saved_mesh_round_trips_and_a_broken_one_is_named():
    g, mesh, V = random_tile("632")
    new, _ = remesh_tile(mesh, V, g)
    arrays = {k: torch.from_numpy(v) for k, v in mesh_arrays(new).items()}
    again = mesh_from_saved(arrays, g, new.resolution, "params.pt")
    assert again.remeshed and np.array_equal(again.faces, new.faces)
    assert [list(s) for s in again.sides] == [list(s) for s in new.sides]
    assert mesh_arrays(mesh) == {}  # a regular mesh is rebuilt, not carried
    # faces that are not a disk
    holed = dict(arrays, mesh_faces=arrays["mesh_faces"][1:])
    with pytest.raises(ValueError, match="params.pt: its mesh is not a tile of 632"):
        mesh_from_saved(holed, g, new.resolution, "params.pt")
    with pytest.raises(ValueError, match="expected both"):
        mesh_from_saved({"mesh_faces": arrays["mesh_faces"]}, g, 9, "params.pt")
    with pytest.raises(ValueError, match="mesh_rest \\(n, 2\\) finite reals"):
        mesh_from_saved(dict(arrays, mesh_rest=arrays["mesh_rest"] * math.inf), g, 9, "x")
    # a rest outline off the basic tile
    moved = new.vertices.copy()
    moved[new.corners[0]] += 0.1
    with pytest.raises(ValueError, match="corner of the basic tile"):
        mesh_from_arrays(g, moved, new.faces)


def test_a_fitted_tile_with_threads_remeshes_without_folding_at_rest():
    """A tile escherize fitted to the shipped tropical fish (2222/hexagon): two spikes of
    near-zero width on paired sides.  Splitting a boundary edge splits its twin, and the
    two spikes' triangles used to drive each other's splits down to round-off, until the
    rest positions folded; now the splits stop at a share of the target size, the mesh is
    valid at rest and on the tile, and the slivers are those of the threads alone."""
    data = np.load(Path(__file__).parent / "data" / "fitted_tile_with_threads.npz")
    g = ek.get_group("2222/hexagon")
    mesh = ek.make_mesh(g, int(data["res"]))
    before = sliver_share(data["tile"], mesh.faces)
    new, W = remesh_tile(mesh, data["tile"], g.deformed(data["A"]), faces=1000)
    assert np.all(signed_areas(new.vertices, new.faces) > 0)
    assert np.all(signed_areas(W, new.faces) > 0)
    assert max(len(s) for s in new.sides) <= 8 * max(len(s) for s in mesh.sides) + 1
    assert sliver_share(W, new.faces) < before / 2
    # its rest positions put interior vertices within round-off of a side: the sides are
    # read back from the faces, not from the rest positions
    again = mesh_from_saved(mesh_arrays(new), g, new.resolution, "params.pt")
    assert [list(s) for s in again.sides] == [list(s) for s in new.sides]


def test_untangle_unfolds_a_folded_interior_and_holds_the_rest():
    """Interior vertices thrown across their neighbours (a map with folded triangles):
    untangle moves only the free vertices, and no triangle is left folded."""
    from escherkit.tile.quality import untangle
    g, mesh, V = random_tile("632", resolution=9, std=1.0)
    start = V.copy()
    rng = np.random.default_rng(3)
    inner = np.flatnonzero(mesh.interior) if mesh.interior.dtype == bool else mesh.interior
    moved = rng.choice(inner, 12, replace=False)
    start[moved] += rng.normal(scale=0.3, size=(12, 2))
    assert np.any(signed_areas(start, mesh.faces) <= 0)
    free = np.zeros(mesh.n_vertices, dtype=bool)
    free[inner] = True
    out = untangle(mesh.faces, V, start, free)
    assert np.all(signed_areas(out, mesh.faces) > 0)
    np.testing.assert_array_equal(out[~free], start[~free])
    # bad input: a folded reference, mismatched shapes
    with pytest.raises(ValueError, match="reference triangle counter-clockwise"):
        untangle(mesh.faces, start, V, free)
    with pytest.raises(ValueError, match="expected start and reference"):
        untangle(mesh.faces, V[:-1], start, free)


def test_spikes_split_inside_get_well_shaped_and_fold_free_at_rest():
    """A tile escherize fitted to skimage's horse (22x/hexagon, kept in tests/data): long
    spikes of its outline, each lying along one straight side of the hexagon at rest.
    The plain refinement leaves fans of slivers in them (no edge may join their two
    sides); split inside (``spike_splits``) they are well shaped, and the rest positions,
    which the Tutte embedding crowds until they fold in float64, are untangled."""
    from escherkit.tile import remesh as rm
    data = np.load(Path(__file__).parent / "data" / "fitted_tile_with_spikes.npz")
    g = ek.get_group(str(data["group"]))
    mesh = ek.make_mesh(g, int(data["res"]))
    deformed = g.deformed(data["A"])
    plain, Wp = remesh_tile(mesh, data["tile"], deformed, faces=1000)
    assert sliver_share(Wp, plain.faces) > 0.02
    new, W = remesh_tile(mesh, data["tile"], deformed, faces=1000, spike_splits=True)
    assert sliver_share(W, new.faces) <= 0.01
    assert np.all(signed_areas(W, new.faces) > 0)
    area = signed_areas(new.vertices, new.faces)
    assert area.min() > 1e-9 * area.mean()
    loop = set(new.boundary_loop.tolist())
    rest = [tuple(r) if k in loop else None for k, r in enumerate(new.vertices)]
    tutte = rm._tutte(W, new.faces, rest, mean_value=True)
    assert signed_areas(tutte, new.faces).min() <= 0   # what untangle was for
    # the inverse takes it: weights in the fit's range give that tile back
    emb = OrbifoldTutte(new, g, weight_range=(0.005, 0.995))
    theta, potential = tile_parameters(emb, W @ np.linalg.inv(data["A"]).T)
    with torch.no_grad():
        again = emb(torch.from_numpy(theta)).numpy() @ data["A"].T
    assert np.abs(again - W).max() < 1e-8 * (1 + np.abs(W).max())
    with pytest.raises(ValueError, match="floors"):
        remesh_tile(mesh, data["tile"], deformed, floors=())


def test_untangle_terms_match_finite_differences():
    """The regularised energy's gradient, and its Hessian (projected onto the positive
    semi-definite cone), against central differences; finite where det J < 0."""
    from escherkit.tile.quality import _untangle_terms
    rng = np.random.default_rng(0)
    j = rng.normal(size=(6, 4))
    j[0] = [1.0, 0.0, 0.0, -2.0]    # folded
    eps, h = 0.3, 1e-6
    e, g, H = _untangle_terms(j, eps, True)
    assert np.all(np.isfinite(e)) and np.all(e > 0)
    step = np.eye(4) * h
    num_g = np.stack([(_untangle_terms(j + step[k], eps, False)[0]
                       - _untangle_terms(j - step[k], eps, False)[0]) / (2 * h)
                      for k in range(4)], axis=1)
    np.testing.assert_allclose(g, num_g, rtol=1e-6, atol=1e-6)
    num_H = np.stack([(_untangle_terms(j + step[k], eps, False)[1]
                       - _untangle_terms(j - step[k], eps, False)[1]) / (2 * h)
                      for k in range(4)], axis=2)
    w, Q = np.linalg.eigh(0.5 * (num_H + num_H.transpose(0, 2, 1)))
    projected = (Q * np.maximum(w, 0.0)[:, None, :]) @ Q.transpose(0, 2, 1)
    np.testing.assert_allclose(H, projected, rtol=1e-5, atol=1e-5 * np.abs(H).max())
