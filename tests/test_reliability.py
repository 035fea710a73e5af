"""Reliability: thousands of random tiles through the public API, judged by check_tile."""

import numpy as np
import torch
from conftest import ALL_GROUPS

import escherkit as ek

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
