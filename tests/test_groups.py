import numpy as np
import pytest

import escherkit as ek
from escherkit.groups import isometry as iso

ORBIFOLD = ["o", "**", "xx", "*x", "442", "333", "632", "2222", "22x", "2*22", "4*2", "3*3",
            "22*", "*333", "*442", "*632", "*2222"]
IUC = ["p1", "pm", "pg", "cm", "p4", "p3", "p6", "p2", "pgg", "cmm", "p4g", "p31m", "pmg",
       "p3m1", "p4m", "p6m", "pmm"]


def test_all_seventeen_groups_by_both_names():
    names = ek.group_names()
    assert set(ORBIFOLD) <= set(names)
    assert {"o/hexagon", "333/hexagon"} <= set(names)
    assert len(ek.group_names(variants=False)) == 17
    for orb, iuc in zip(ORBIFOLD, IUC):
        assert ek.get_group(orb).iuc == iuc
        assert ek.get_group(iuc).name == orb
        assert ek.get_group(iuc.upper()).name == orb


def test_unknown_group_lists_valid_names():
    with pytest.raises(ValueError) as err:
        ek.get_group("p7")
    msg = str(err.value)
    assert "p7" in msg and "632 (p6)" in msg and "*2222 (pmm)" in msg
    with pytest.raises(ValueError, match="str"):
        ek.get_group(632)


def test_lattice_cell_holds_copies_per_cell_tiles(group_name):
    """A fundamental domain: |det lattice| = (copies per cell) x (tile area)."""
    g = ek.get_group(group_name)
    assert len(g.cell_isometries) == g.copies_per_cell
    assert abs(np.linalg.det(g.lattice)) == pytest.approx(g.copies_per_cell * g.area, rel=1e-9)


def test_pairings_map_sides_onto_sides(group_name):
    g = ek.get_group(group_name)
    for p in g.pairings:
        a0, a1 = g.side_endpoints(p.a)
        b0, b1 = g.side_endpoints(p.b)
        img = iso.apply(p.g, np.stack([a0, a1]))
        want = [b0, b1] if p.reverses_orientation else [b1, b0]
        np.testing.assert_allclose(img, want, atol=1e-12)
        A = p.g[:, :2]
        np.testing.assert_allclose(A @ A.T, np.eye(2), atol=1e-12)


def test_cell_isometries_form_a_group_modulo_lattice(group_name):
    """Composing two copies of a cell gives a copy of the cell up to a lattice vector."""
    g = ek.get_group(group_name)
    cells = g.cell_isometries
    L = g.lattice
    for a in cells:
        for b in cells:
            ab = iso.compose(a, b)
            found = False
            for c in cells:
                if np.allclose(ab[:, :2], c[:, :2], atol=1e-9):
                    n = np.linalg.solve(L.T, ab[:, 2] - c[:, 2])
                    if np.allclose(n, np.round(n), atol=1e-7):
                        found = True
            assert found


def test_mirror_only_groups_are_rigid():
    assert sorted(n for n in ek.group_names() if ek.get_group(n).is_rigid) == sorted(
        ["*2222", "*333", "*442", "*632"])


def test_orbifold_name_read_back_from_the_tile(group_name):
    """Digits before * are the cone orders, digits after it the mirror-corner orders, x a
    glide and * a mirror: all read off the basic tile's corner angles and sides."""
    g = ek.get_group(group_name)
    head, star, tail = g.orbifold.partition("*")
    assert sorted(n for _, n in g.cones) == sorted(int(c) for c in head if c.isdigit())
    assert sorted(n for _, n in g.mirror_corners) == sorted(int(c) for c in tail if c.isdigit())
    assert bool(g.mirrors) == bool(star)
    assert any(p.reverses_orientation for p in g.pairings) == ("x" in g.orbifold)
