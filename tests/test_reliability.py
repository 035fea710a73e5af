"""Reliability: thousands of random tiles through the public API, judged by check_tile."""

import numpy as np
import torch
from conftest import ALL_GROUPS

import escherkit as ek
from escherkit.tile.bounds import MIN_AREA_RATIO

RESOLUTIONS = (3, 4, 5, 7)
PER_SETTING = 27  # 19 variants x 4 resolutions x 27 = 2052 tiles


def test_two_thousand_random_tiles_are_all_valid():
    """Every variant, resolutions 3-7, theta of std 0.5-8 (smooth fields and i.i.d.
    noise, scaled by random_theta where float64 needs it), and random face potentials up
    to 20 on the translation groups: not one invalid tile."""
    trials, bad = 0, []
    for gi, name in enumerate(ALL_GROUPS):
        g = ek.get_group(name)
        for res in RESOLUTIONS:
            mesh = ek.make_mesh(g, res)
            emb = ek.OrbifoldTutte(mesh, g)
            rng = np.random.default_rng(1000 * gi + res)
            for k in range(PER_SETTING):
                std = float(rng.uniform(0.5, 8.0))
                theta = ek.random_theta(mesh, std, int(rng.integers(1 << 30)), smooth=k % 3 != 0)
                with torch.no_grad():
                    if emb.potential is not None:
                        emb.potential.copy_(torch.as_tensor(
                            rng.uniform(0, 20) * rng.standard_normal(len(mesh.faces))))
                    V = emb(theta)
                r = ek.check_tile(mesh, g, V)
                trials += 1
                if not r.ok:
                    bad.append((name, res, k, str(r)))
    assert trials >= 2000
    assert not bad, f"{len(bad)} of {trials} invalid, first: {bad[0]}"


def _saturated(mesh, a, level=30.0):
    X = mesh.vertices
    d = X[mesh.edges[:, 1]] - X[mesh.edges[:, 0]]
    return torch.as_tensor(np.where(d @ [np.cos(a), np.sin(a)] > 0, level, -level))


def _lattice_map(g, rng):
    from escherkit.groups.lattice import lattice_kind, lattice_matrix

    kind = lattice_kind(g)
    if kind == "similarity":
        a = rng.uniform(0, np.pi)
        R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
        p = torch.tensor([rng.uniform(-3, 3), rng.uniform(-3, 3)])
        return R @ lattice_matrix(g, p).numpy() @ R.T
    if kind == "stretch":
        return lattice_matrix(g, torch.tensor([rng.uniform(-3, 3)])).numpy()
    return None


def test_hostile_tiles_are_judged_and_no_valid_one_refused():
    """Issue 18: every variant, resolutions 3-7, four hostile kinds - a random tile under a
    random legal lattice map (stretch up to e^3, shear up to 3, any angle), face potentials
    of scale 1-1000, saturated +-30 fields set directly (no guard) and reached by a guarded
    step, and a tile moved along the group's gauge (a translation commuting with the
    group: o, xx, **, ...).  check_tile never raises; every tile within the float64
    bounds (each triangle above MIN_AREA_RATIO of the mean, the tile within
    MAX_EXTENT_RATIO) is valid - the theorem says it is - and every tile outside them is
    refused for that reason."""
    from escherkit.groups.orbifold import translation_symmetries
    from escherkit.tile.bounds import MAX_EXTENT_RATIO, extent_ratio, min_area_ratio
    from escherkit.tile.embedding import safe_step

    trials, bad, refused = 0, [], 0
    for gi, name in enumerate(ALL_GROUPS):
        g = ek.get_group(name)
        for res in RESOLUTIONS:
            mesh = ek.make_mesh(g, res)
            emb = ek.OrbifoldTutte(mesh, g)
            rng = np.random.default_rng(7000 + 100 * gi + res)
            gauge = translation_symmetries(g)
            for k in range(10):
                kind = ("lattice", "potential", "saturated", "guarded", "gauge")[k % 5]
                group = g
                with torch.no_grad():
                    emb.theta.zero_()
                    if emb.potential is not None:
                        emb.potential.zero_()
                if kind == "lattice":
                    theta = ek.random_theta(mesh, float(rng.uniform(0.5, 8)),
                                            int(rng.integers(1 << 30)))
                    with torch.no_grad():
                        V = emb(theta).numpy()
                    A = _lattice_map(g, rng)
                    if A is not None:
                        group, V = g.deformed(A), V @ A.T
                elif kind == "potential":
                    with torch.no_grad():
                        if emb.potential is not None:
                            emb.potential.copy_(torch.as_tensor(10 ** rng.uniform(0, 3) * (
                                rng.standard_normal(len(mesh.faces)))))
                        V = emb(ek.random_theta(mesh, 1.0, int(rng.integers(1 << 30)))
                                ).numpy()
                elif kind == "gauge":
                    with torch.no_grad():
                        V = emb(ek.random_theta(mesh, 2.0, int(rng.integers(1 << 30)))).numpy()
                    V = V + rng.normal(size=len(gauge)) @ gauge if len(gauge) else V
                elif kind == "saturated":
                    with torch.no_grad():
                        V = emb(_saturated(mesh, rng.uniform(0, 2 * np.pi))).numpy()
                else:
                    opt = torch.optim.SGD([emb.theta], lr=1.0)
                    emb.theta.grad = -_saturated(mesh, rng.uniform(0, 2 * np.pi))
                    safe_step(emb, opt.step)
                    with torch.no_grad():
                        V = emb().numpy()
                r = ek.check_tile(mesh, group, V)  # never raises
                trials += 1
                within = (min_area_ratio(mesh, V) >= MIN_AREA_RATIO
                          and extent_ratio(group, V) <= MAX_EXTENT_RATIO)
                if within != r.ok:
                    bad.append((name, res, kind, str(r)))
                refused += not within
    assert trials >= 900
    assert not bad, f"{len(bad)} of {trials} misjudged, first: {bad[0]}"
    assert 0 < refused < trials // 3  # the raw saturated fields are the ones refused
