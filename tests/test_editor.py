"""The tile editor's fit (escherkit.studio): a dragged handle moves toward its target, the
tile is valid at every step, its partner side follows, undo is exact, run folders
round-trip, bad input stops at the closest valid tile."""

import json

import numpy as np
import pytest

import escherkit as ek
from escherkit.groups import isometry as iso
from escherkit.io.runfolder import RunFolderError
from escherkit.studio.shaping import TileShaper

GROUPS = ["442", "2222", "o", "632/pentagon", "22x/hexagon", "xx"]


def _side_handle(shaper, paired=True):
    """A handle on a side whose pairing moves it (a paired side, not a mirror)."""
    for k, h in enumerate(shaper.handle_info):
        if h.kind == "side" and (h.freedom == "free") == paired and len(h.orbit) == 2:
            return k
    raise AssertionError("no such handle")


def _outward(shaper, k, amount):
    H = shaper.handles
    d = H[k] - shaper.state.V.mean(axis=0)
    return H[k] + amount * np.sqrt(abs(shaper.base.area)) * d / np.linalg.norm(d)


@pytest.mark.parametrize("group", ["442", "*442", "o", "2222", "22x/hexagon"])
def test_the_handle_jacobian_matches_finite_differences(group):
    s = TileShaper(group, 6)
    rng = np.random.default_rng(1)
    th = 0.5 * rng.normal(size=s.mesh.n_edges)
    pot = None if s.embedding.potential is None else 0.05 * rng.normal(size=len(s.mesh.faces))
    lat = 0.2 * rng.normal(size=s.n_lattice)
    st = s.make_state(th, pot, lat)
    u, verts = s._pack(st), s.handle_vertices
    f, x, Vc, _ = s._solve(th, pot, lat)
    J = s._jacobian(f, x, Vc, lat, th, pot, verts)
    cols = list(rng.choice(len(u), 5, replace=False)) + list(range(len(u) - len(lat), len(u)))
    for i in cols:
        d = np.zeros(len(u))
        d[i] = 1e-6
        fd = (s._solve(*s._unpack(u + d, st))[3][verts] - s._solve(*s._unpack(u - d, st))[3][
            verts]).ravel() / 2e-6
        assert np.abs(fd - J[:, i]).max() <= 1e-5 * (np.abs(fd).max() + 1e-9), (group, i)


@pytest.mark.parametrize("group", GROUPS)
def test_a_dragged_handle_moves_toward_its_target_and_every_step_is_a_valid_tile(group):
    s = TileShaper(group, 8)
    k = _side_handle(s)
    target = _outward(s, k, 0.12)
    v = s.handle_info[k].vertex
    dist = [np.linalg.norm(s.state.V[v] - target)]
    anchor = s.state
    for _ in range(6):  # one Levenberg-Marquardt step at a time, each state checked
        s.drag(k, target, steps=1, anchor=anchor)
        assert s.check().ok
        dist.append(np.linalg.norm(s.state.V[v] - target))
    assert all(b <= a + 1e-12 for a, b in zip(dist, dist[1:]))
    assert dist[-1] < 1e-2 * dist[0]


def test_a_point_on_a_mirror_slides_along_it_and_no_further():
    s = TileShaper("*442", 8)
    k = next(j for j, h in enumerate(s.handle_info) if h.freedom == "line" and h.kind == "side")
    side = s.handle_info[k].side
    p0, p1 = s.base.side_endpoints(side)
    along = (p1 - p0) / np.linalg.norm(p1 - p0)
    start = s.handles[k].copy()
    res = s.drag(k, start + 0.1 * along)  # along the mirror: reached
    assert res.reached and s.check().ok
    res = s.drag(k, s.handles[k] + 0.2 * np.array([-along[1], along[0]]))  # off it: not
    assert not res.reached and "slides along its mirror" in res.status
    q = s.handles[k] - p0
    off = along[0] * q[1] - along[1] * q[0]
    assert abs(off) < 1e-12 and s.check().ok


@pytest.mark.parametrize("group", ["442", "2222", "o", "632/pentagon", "22x/hexagon", "333"])
def test_the_partner_side_moves_with_a_dragged_side(group):
    s = TileShaper(group, 8)
    k = _side_handle(s)
    v, twin = s.handle_info[k].orbit
    before = s.state.V[twin].copy()
    res = s.drag(k, _outward(s, k, 0.15))
    V, g = s.state.V, s.group
    assert s.check().ok and res.steps > 0
    assert np.linalg.norm(V[twin] - before) > 0.05 * np.sqrt(abs(s.base.area))
    # the twin is the image of the dragged point by a side pairing of the (deformed) group
    maps = [p.g for p in g.pairings] + [iso.inverse(p.g) for p in g.pairings]
    err = min(np.linalg.norm(iso.apply(m, V[[v]])[0] - V[twin]) for m in maps)
    assert err < 1e-9


def test_undo_restores_the_exact_state():
    e = ek.TileEditor("2222", resolution=8)
    k = _side_handle(e.shaper)
    rest = e.state
    e.drag(k, _outward(e.shaper, k, 0.1))
    one, V1, H1 = e.state, e.V.copy(), e.handles.copy()
    e.drag(0, e.handles[0] + [0.2, -0.1])  # a cone point: only the lattice moves it
    assert e.group.is_deformed and not np.array_equal(e.V, V1)
    assert e.undo()
    assert e.state is one and e.state.same_as(one)
    assert np.array_equal(e.V, V1) and np.array_equal(e.handles, H1)
    assert e.undo() and e.state.same_as(rest)
    assert not e.undo() and e.status == "nothing to undo"


def test_save_then_load_run_gives_a_valid_tile_and_the_editor_reads_it_back(tmp_path):
    e = ek.TileEditor("2222", resolution=8)
    e.drag(_side_handle(e.shaper), _outward(e.shaper, _side_handle(e.shaper), 0.15))
    e.drag(0, e.handles[0] + [0.15, 0.05])
    e.save(tmp_path / "run", tiling_size=128)
    run = ek.load_run(tmp_path / "run")
    assert ek.check_tile(run.mesh, run.group, run.V).ok
    assert run.group.is_deformed and np.abs(run.V - e.V).max() < 1e-12
    assert run.config.guidance == {"kind": "editor"} and run.result["editor"]["handles"]
    with pytest.raises(FileExistsError, match="holds a run already"):
        e.save(tmp_path / "run", tiling_size=128)
    other = ek.TileEditor("o", resolution=6)
    other.load(tmp_path / "run")
    assert other.group.name == "2222" and np.abs(other.V - e.V).max() < 1e-12
    assert other.undo() and other.shaper.base.name == "o"


def test_a_run_folder_of_another_format_is_refused_with_the_reason(tmp_path):
    e = ek.TileEditor("442", resolution=6)
    (tmp_path / "foreign").mkdir()
    (tmp_path / "foreign" / "config.json").write_text(json.dumps({"model": "resnet"}))
    with pytest.raises(RunFolderError, match="not written by escherkit"):
        e.load(tmp_path / "foreign")
    with pytest.raises(FileNotFoundError, match="expected a finished run folder"):
        e.load(tmp_path)
    (tmp_path / "v2").mkdir()
    (tmp_path / "v2" / "config.json").write_text(json.dumps({"format": "escherkit-run/2"}))
    with pytest.raises(RunFolderError, match="expected format 'escherkit-run/1'"):
        e.load(tmp_path / "v2")
    assert e.shaper.base.name == "442" and not e._undo  # nothing changed


def test_bad_drags_stop_at_the_closest_valid_tile_and_say_so():
    e = ek.TileEditor("442", resolution=8)
    k = _side_handle(e.shaper)
    far = e.drag(k, (1e6, -1e6))
    assert not far.reached and "closest valid tile" in e.status and e.report.ok
    assert "far outside" in e.status
    # onto another handle that the drag holds in place (a corner of the same side)
    e.reset()
    side = e.shaper.handle_info[k].side
    corner = next(j for j, h in enumerate(e.shaper.handle_info)
                  if h.kind == "corner" and h.vertex in e.mesh.sides[side][[0, -1]])
    onto = e.drag(k, e.handles[corner])
    assert e.report.ok and onto.distance > 1e-3
    assert np.linalg.norm(e.handles[k] - e.handles[corner]) > 1e-3
    # a side pushed across the tile, through its opposite side (it would cross itself)
    e.reset()
    across = e.drag(k, 2 * e.V.mean(axis=0) - e.handles[k])
    assert e.report.ok and ek.check_tile(e.mesh, e.group, e.V).ok
    assert across.reached or "closest valid tile" in e.status
    # a fixed cone point of a rigid lattice does not move, and the status says why
    cone = e.drag(0, e.handles[0] + [0.3, 0.3])
    assert not cone.reached and "the group fixes it" in e.status
    for bad, match in (((np.nan, 0.0), "target: expected two finite numbers"),
                       ((1.0,), "target: expected two finite numbers")):
        with pytest.raises(ValueError, match=match):
            e.drag(k, bad)
    with pytest.raises(ValueError, match=r"k: expected a handle index in \[0, "):
        e.drag(99, (0.0, 0.0))


def test_the_widget_follows_the_front_ends_messages_and_keeps_a_picture():
    pytest.importorskip("anywidget")
    e = ek.TileEditor("632", resolution=6)
    box = e.widget
    canvas = e._w["canvas"]
    sent = []

    class View:
        def send(self, msg):
            sent.append(msg)

    v0 = canvas.geometry["version"]
    k = _side_handle(e.shaper)
    target = _outward(e.shaper, k, 0.1)
    e._on_msg(View(), {"type": "start", "k": k}, [])
    for i, f in enumerate((0.3, 0.6)):
        p = e.handles[k] + f * (target - e.handles[k])
        e._on_msg(View(), {"type": "drag", "k": k, "x": p[0], "y": p[1], "seq": i + 1}, [])
    e._on_msg(View(), {"type": "end", "k": k, "x": target[0], "y": target[1], "seq": 3}, [])
    assert [m["seq"] for m in sent] == [1, 2, 3] and all(m["type"] == "ack" for m in sent)
    assert canvas.geometry["version"] > v0 and e.report.ok
    assert np.linalg.norm(e.handles[k] - target) < 1e-3
    assert len(e._undo) == 1  # one gesture, one undo
    e._on_msg(View(), {"type": "drag", "k": 999, "x": 0, "y": 0, "seq": 4}, [])
    assert "ignored" in e.status and sent[-1]["seq"] == 4
    png = e._w["snapshot"].value
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    bundle = e._repr_mimebundle_()
    assert "application/vnd.jupyter.widget-view+json" in bundle and "image/png" in bundle
    e._w["group"].value = "2222"
    assert e.shaper.base.name == "2222" and canvas.mesh["group"] == "2222"
    assert box.children[2] is canvas
