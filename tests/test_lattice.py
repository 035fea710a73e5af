import numpy as np
import pytest
import torch

import escherkit as ek
from escherkit.groups import isometry as iso
from escherkit.lattice import deform_group, lattice_kind, lattice_matrix, n_lattice_params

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
        "o", "o/hexagon", "2222"}
    assert {n for n in ek.group_names() if lattice_kind(n) == "stretch"} == {
        "xx", "**", "*x", "22x", "22*", "2*22", "*2222"}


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
