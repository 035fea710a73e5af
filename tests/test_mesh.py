import numpy as np
import pytest

import escherkit as ek


@pytest.mark.parametrize("res", [3, 8, 15])
def test_mesh_is_a_ccw_disk_with_matching_sides(group_name, res):
    g = ek.get_group(group_name)
    m = ek.make_mesh(g, res)
    assert m.vertices.dtype == np.float64 and m.faces.dtype == np.int64
    assert np.all(ek.signed_areas(m.vertices, m.faces) > 0)
    V, E2, F = m.n_vertices, m.n_edges, len(m.faces)
    assert V - E2 // 2 + F == 1  # Euler characteristic of a disk
    # triangle areas add up to the polygon
    assert ek.signed_areas(m.vertices, m.faces).sum() == pytest.approx(g.area, rel=1e-12)
    for p in g.pairings:
        assert len(m.sides[p.a]) == len(m.sides[p.b])
    # the boundary loop is the whole boundary, CCW, each vertex once
    loop = m.boundary_loop
    assert len(set(loop.tolist())) == len(loop)
    P = m.vertices[loop]
    shoelace = 0.5 * np.sum(P[:, 0] * np.roll(P[:, 1], -1) - np.roll(P[:, 0], -1) * P[:, 1])
    assert shoelace == pytest.approx(g.area, rel=1e-12)
    assert m.uv.min() >= 0 and m.uv.max() <= 1 and np.isclose(np.ptp(m.uv, axis=0).max(), 1)


def test_halved_sides_get_a_midpoint_vertex():
    m = ek.make_mesh("632", 10)  # the base's halves swap: an odd count is needed
    assert m.resolution % 2 == 1
    assert np.any(np.all(np.isclose(m.vertices, [0.0, 0.0]), axis=1))


def test_too_small_resolution_names_the_minimum():
    with pytest.raises(ValueError, match="at least 3"):
        ek.make_mesh("442", 2)
    with pytest.raises(ValueError, match="int"):
        ek.make_mesh("442", 4.5)


def test_paper_resolution_vertex_count():
    assert ek.make_mesh("o", 40).n_vertices == 1600
