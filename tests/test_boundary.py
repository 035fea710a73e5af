"""The refinement in boundary space: its barrier, its steps (in the tileable space, never
crossing), the tile made of its outline, and the fit that uses it."""

import math

import numpy as np
import pytest
from conftest import central_difference

import escherkit as ek
from escherkit.fit import escherize as E
from escherkit.fit.boundary import (
    barrier,
    lattice_gradient,
    lattice_map,
    refine_boundary,
)
from escherkit.fit.outline import load_outline, procrustes_distance, simplify_outline
from escherkit.tile.embedding import tutte_system


def _flower(b=40, squash=0.3):
    t = np.linspace(0, 2 * np.pi, b, endpoint=False)
    r = 1 + 0.3 * np.cos(3 * t)
    return np.stack([r * np.cos(t), squash * r * np.sin(t)], 1)


def test_barrier_gradient_is_its_finite_difference_and_it_is_zero_far_and_infinite_at_contact():
    P = _flower()
    h = 0.4
    value, g = barrier(P, h)
    assert value > 0
    num = central_difference(lambda Q: barrier(Q, h)[0], P, 1e-6)
    assert np.abs(num - g).max() <= 1e-6 * np.abs(g).max()
    # a round outline whose parts are all farther apart than h: no barrier at all
    assert barrier(_flower(squash=1.0), 0.05) == (0.0, pytest.approx(np.zeros_like(P)))
    # a vertex on a far edge: infinite
    Q = _flower(squash=1.0)
    Q[10] = Q[30]
    assert barrier(Q, 0.4)[0] == math.inf


@pytest.mark.parametrize("kind,n", [("similarity", 2), ("stretch", 1)])
def test_lattice_gradient_is_the_finite_difference(kind, n):
    rng = np.random.default_rng(3)
    p = rng.normal(size=n) * 0.3
    G = rng.normal(size=(2, 2))

    def f(q):
        return float(np.sum(G * lattice_map(kind, q)))

    num = np.array([(f(p + e) - f(p - e)) / 2e-7 for e in np.eye(n) * 1e-7])
    assert np.allclose(lattice_gradient(kind, lattice_map(kind, p), G, n), num, atol=1e-6)


def _stage(group, target, cfg):
    return E._global_stage(target, group, cfg)


@pytest.mark.parametrize("group", ["2222", "632", "xx", "o"])
def test_refined_boundary_meets_the_boundary_conditions_stays_simple_and_gets_closer(group):
    target = simplify_outline(load_outline("bird"), 60)
    cfg = E.FitConfig(boundary_steps=40)
    st = _stage(group, target, cfg)
    n_lat = ek.n_lattice_params(group)
    tried = 0
    for s in st.starts:
        lat = E._lattice_params_from(st.kind, s.L) if n_lat else np.zeros(0)
        fit = refine_boundary(st.space, st.kind, s.x, lat, st.samples, 40, st.group.area)
        if fit is None:   # the start crosses itself (the fit follows it by a tile first)
            assert not E._is_simple(s.x @ lattice_map(st.kind, lat).T)
            continue
        tried += 1
        assert E._is_simple(fit.outline)
        assert fit.distance <= s.score + 1e-12
        assert fit.distance == pytest.approx(procrustes_distance(fit.outline, target), abs=1e-9)
        # the boundary conditions hold: the loop of a tile whose interior is anything
        V = st.mesh.vertices.copy()
        V[st.mesh.boundary_loop] = fit.x
        assert tutte_system(st.mesh, st.group).boundary_residual(V) < 1e-9
        assert np.allclose(fit.outline, fit.x @ lattice_map(st.kind, fit.lattice).T)
    assert tried


def _reproduces(r, weight_range):
    """The tile of the result's weights is the result's tile."""
    import torch

    emb = ek.OrbifoldTutte(r.mesh, r.group, weight_range=weight_range)
    emb.requires_grad_(False)
    with torch.no_grad():
        if r.potential is not None:
            emb.potential.copy_(torch.from_numpy(r.potential))
        V = emb(torch.from_numpy(r.theta)).numpy()
    return np.abs(V - r.V).max() < 1e-9


CFG = dict(method="boundary", offsets=8, rotations=4, refine_corners=2, starts=2,
           boundary_steps=30, fit_steps=10, steps=20)


@pytest.mark.parametrize("group", ["2222", "632"])
def test_the_closest_outline_becomes_a_valid_tile_of_its_own_mesh(group):
    target = simplify_outline(load_outline("fish"), 60)
    cfg = E.FitConfig(**CFG)
    r = E.fit_group(target, group, cfg)
    assert r.valid and r.clean and r.mesh.remeshed and len(r.mesh.faces) >= 900  # ~1000
    # the tile's outline is a refined outline, exactly (the closest that makes a tile)
    assert any(abs(r.distance - h["distance"]) < 1e-9 for h in r.history)
    assert _reproduces(r, cfg.weight_range)
    assert ek.check_tile(r.mesh, r.deformed_group, r.tile).ok


def test_an_outline_that_makes_no_tile_is_refined_as_a_tutte_tile_instead(monkeypatch):
    target = simplify_outline(load_outline("fish"), 60)

    def refuse(*args, **kw):
        raise ValueError("no weights in the range (forced)")

    monkeypatch.setattr(E, "tile_from_outline", refuse)
    cfg = E.FitConfig(**CFG)
    r = E.fit_group(target, "2222", cfg)
    assert r.valid and not r.clean and not r.mesh.remeshed   # of the regular mesh
    explored = [h for h in r.history if "followed" in h]
    assert explored and r.history[-1]["steps"] == cfg.steps
    assert r.distance == pytest.approx(procrustes_distance(r.tile[r.mesh.boundary_loop],
                                                           target), abs=1e-12)
    assert _reproduces(r, cfg.weight_range)


def test_without_a_simple_candidate_the_fit_falls_back_to_the_tutte_refinement(monkeypatch):
    target = simplify_outline(load_outline("bird"), 60)
    monkeypatch.setattr(E, "refine_boundary", lambda *a, **k: None)
    cfg = E.FitConfig(method="boundary", mesh_resolution=6, offsets=8, rotations=4,
                      refine_corners=2, starts=1, fit_steps=5, steps=5, explore_steps=2)
    best, table = E.escherize_groups(target, ["2222", "632"], cfg)
    assert best.valid and all("followed" not in h for h in best.history)   # Tutte's runs
    r = E.fit_group(target, "632", cfg)
    assert r.valid and all("followed" not in h for h in r.history)
    with pytest.raises(ValueError, match="method"):
        E.FitConfig(method="newton")


def test_a_group_with_no_simple_outline_is_a_json_row_without_infinities(monkeypatch):
    import json

    target = simplify_outline(load_outline("bird"), 60)
    real = E.refine_boundary

    def none_for_632(space, kind, *args, **kw):
        return None if kind == "none" else real(space, kind, *args, **kw)

    monkeypatch.setattr(E, "refine_boundary", none_for_632)   # 632's lattice is rigid
    cfg = E.FitConfig(**{**CFG, "starts": 1, "refine_groups": 0})
    best, table = E.escherize_groups(target, ["2222", "632"], cfg)
    row = {r["group"]: r for r in table}["632"]
    assert row["refined"] and row["distance"] is None and row["valid"] is None
    assert best.group == "2222" and best.valid
    json.dumps(table, allow_nan=False)   # (other programs read result.json)
