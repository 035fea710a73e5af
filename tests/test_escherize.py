"""Escherization by outline fitting: the tileable subspace, the closed-form global start,
the refined fit, the group search and the escherize command."""

import json
import math
import os

import numpy as np
import pytest
import torch

import escherkit as ek
from escherkit.cli import main
from escherkit.fit.escherize import (
    FitConfig,
    boundary_space,
    escherize_groups,
    fit_group,
    global_starts,
    shape_groups,
)
from escherkit.fit.outline import load_outline, procrustes_distance, simplify_outline

TINY = dict(mesh_resolution=6, offsets=8, rotations=4, refine_corners=2, starts=1,
            fit_steps=10, steps=10, explore_steps=5)


def _rot(a):
    return np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])


def test_shape_groups_are_all_that_move():
    names = shape_groups()
    assert len(names) == len(ek.group_names()) - 4 and "2222" in names
    assert {"333/hexagon", "2222/hexagon", "442/pentagon", "632/pentagon",
            "xx/hexagon", "22x/hexagon"} <= set(names)
    assert not set(names) & {"*2222", "*333", "*442", "*632"}


@pytest.mark.parametrize("group", ["2222", "xx", "632", "22*", "o/hexagon"])
def test_every_embedded_boundary_lies_in_the_tileable_space(group):
    mesh = ek.make_mesh(group, 7)
    space = boundary_space(mesh, group)
    emb = ek.OrbifoldTutte(mesh, group)
    for seed in range(3):
        V = emb(ek.random_theta(mesh, 1.5, seed)).detach().numpy()
        x = V[space.loop].ravel()
        assert np.abs(space.project_out(x - space.x0)).max() < 1e-9
    # and the space is not trivial: the boundary can move
    assert space.N.shape[1] > 0


def test_global_start_recovers_a_sheared_tile_and_its_lattice():
    # the target IS a tileable outline: the canonical 2222 tile sheared and stretched by
    # A, then turned, scaled and shifted; the closed-form start must find it exactly
    A = ek.lattice_matrix("2222", torch.tensor([0.3, 0.4])).numpy()
    mesh = ek.make_mesh("2222", 7)
    space = boundary_space(mesh, "2222")
    tile = mesh.vertices[space.loop] @ A.T
    target = 2.5 * tile @ _rot(0.6).T + np.array([3.0, -1.0])
    # (uniform placements miss the corners of the unequal sides; the coordinate descent
    # on the corners finds them)
    start = global_starts(space, "similarity", target, offsets=8, refine=40, keep=1)[0]
    assert start.score < 1e-6  # (the target is read at 1024 points: corners cut)
    r = fit_group(target, "2222", FitConfig(**{**TINY, "mesh_resolution": 7,
                                              "refine_corners": 40}))
    assert r.valid and r.distance < 1e-3
    # (A itself is found up to the tile's symmetries); with the lattice held the fit is
    # much worse: the shear is the lattice's, not the tile's
    fixed = fit_group(target, "2222", FitConfig(**{**TINY, "mesh_resolution": 7,
                                                  "lattice": False}))
    assert fixed.valid and fixed.distance > 10 * r.distance


def test_stretch_lattice_found_for_a_rectangle():
    # xx may only stretch along its axes: a 3:1 rectangle, turned, is reachable exactly
    rect = np.array([[-3.0, -1.0], [3.0, -1.0], [3.0, 1.0], [-3.0, 1.0]]) @ _rot(1.1).T
    r = fit_group(rect, "xx", FitConfig(**{**TINY, "refine_corners": 40}))
    assert r.valid and r.distance < 2e-3
    s = float(r.lattice_params[0])
    assert abs(abs(s) - 0.5 * math.log(3.0)) < 0.05


def test_fit_is_valid_better_than_the_rest_tile_and_reports_its_distance():
    target = simplify_outline(load_outline("fish"), 60)
    r = fit_group(target, "442", FitConfig(**TINY))
    assert r.valid and ek.check_tile(r.mesh, r.deformed_group, r.tile).ok
    rest = procrustes_distance(r.mesh.vertices[r.mesh.boundary_loop], target)
    assert r.distance < 0.5 * rest
    # the distance reported is that of the tile returned, measured at a finer sampling
    assert r.distance == pytest.approx(
        procrustes_distance(r.tile[r.mesh.boundary_loop], target, n=480), abs=2e-3)
    assert r.distance <= r.start_distance + 1e-9 or r.distance < 0.05


def test_the_fit_does_not_depend_on_the_target_s_units_or_place():
    """A target in other units or far from the origin is fitted as the same figure: scaled
    by a power of two it gives the same fit bit for bit, in micrometres (1e-6) or survey
    coordinates (1e6 wide, 3e7 from the origin) the same distance up to rounding (before
    the target was put in its own frame, 1e6 units wide lost every start to a fixed
    determinant threshold: 12x farther)."""
    from escherkit.fit.escherize import _in_unit_frame

    P = simplify_outline(load_outline("fish"), 60)
    P = (P - P.mean(axis=0)) / np.ptp(P, axis=0).max()
    assert _in_unit_frame(P) is P     # a target in its own frame is not touched
    groups = ["2222", "xx"]
    best, table = escherize_groups(P, groups, FitConfig(**TINY))
    same, _ = escherize_groups(P * 2.0 ** 20, groups, FitConfig(**TINY))
    assert same.distance == best.distance and np.array_equal(same.V, best.V)
    for Q in (P * 1e-6, P * 1e6 + [3e7, -1e7]):
        other, rows = escherize_groups(Q, groups, FitConfig(**TINY))
        assert other.valid and other.group == best.group
        assert other.distance == pytest.approx(best.distance, rel=0.05, abs=1e-4)
        for a, b in zip(rows, table):
            assert a["start_score"] == pytest.approx(b["start_score"], rel=0.05)


def test_group_search_keeps_the_best_and_rigid_groups_are_refused():
    target = simplify_outline(load_outline("bird"), 60)
    best, table = escherize_groups(target, ["632", "2222"], FitConfig(**TINY))
    assert [row["group"] for row in table] == ["632", "2222"]
    assert best.distance == min(row["distance"] for row in table)
    with pytest.raises(ValueError, match="only mirrors"):
        fit_group(target, "*442", FitConfig(**TINY))
    with pytest.raises(ValueError, match="weight_range"):
        FitConfig(weight_range=(0.5, 0.1))


def test_escherize_command_writes_a_loadable_run(tmp_path, capsys):
    poly = tmp_path / "shape.txt"
    P = simplify_outline(load_outline("lizard"), 60)
    poly.write_text("\n".join(f"{x} {y}" for x, y in P))
    out = tmp_path / "run"
    rc = main(["escherize", "--target", str(poly), "--groups", "2222,442", "--out", str(out),
               "--steps", "5", "--mesh-resolution", "6", "--texture-size", "16"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "procrustes distance" in text and "valid tile" in text
    result = json.loads((out / "result.json").read_text())
    assert [row["group"] for row in result["groups_tried"]] == ["2222", "442"]
    assert result["group"] in ("2222", "442") and result["valid"] is True
    # the bars of every tile escherize saves, an outline target's included (its uv is
    # the tile laid on the target, not the rest mesh's)
    q = result["quality"]
    assert q["slivers"] <= 0.01 and q["stretch"] <= 2 and q["stretch_above_4"] <= 0.05
    assert "texture stretch" in text
    run = ek.load_run(out)
    assert ek.check_tile(run.mesh, run.group, run.V).ok
    d = procrustes_distance(run.V[run.mesh.boundary_loop], P)
    assert d == pytest.approx(result["procrustes_distance"], abs=1e-9)
    assert d == pytest.approx(min(row["distance"] for row in result["groups_tried"]))
    # a second run into the same folder is refused, nothing is overwritten
    assert main(["escherize", "--target", str(poly), "--group", "2222", "--out",
                 str(out)]) == 2
    assert "holds a run" in capsys.readouterr().err


def test_escherize_command_bad_target_is_a_clear_error(tmp_path, capsys):
    assert main(["escherize", "--target", str(tmp_path / "none.svg"), "--out",
                 str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "none.svg" in err and "no such file" in err and "SVG" in err and "Traceback" not in err
    assert main(["escherize", "--target", "bird", "--group", "*632", "--out",
                 str(tmp_path / "o")]) == 2
    assert "only mirrors" in capsys.readouterr().err


def test_outline_term_beside_the_image_guidance_pulls_the_tile_to_the_outline():
    cfg = ek.OptimizeConfig(
        group="2222", guidance={"kind": "image", "target": "bird", "outline": "fish",
                                "outline_weight": 50.0},
        mesh_resolution=6, render_size=32, batch_size=1, steps=12, texture_size=16,
        augment=False, lattice=True, lr_lattice=0.05)
    opt = ek.TileOptimizer(cfg)
    rows = [opt.step() for _ in range(cfg.steps)]
    first = rows[0]["outline"]
    # the logged term is the procrustes distance of the (deformed) tile before the step
    assert first == pytest.approx(procrustes_distance(
        ek.make_mesh("2222", 6).vertices[opt.mesh.boundary_loop], load_outline("fish")),
        abs=1e-9)
    with torch.no_grad():
        V = opt.vertices().numpy()
    assert procrustes_distance(V[opt.mesh.boundary_loop], load_outline("fish")) < 0.8 * first
    assert ek.check_tile(opt.mesh, opt.deformed_group(), V).ok


def test_benchmark_script_runs_on_the_held_out_set(capsys):
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parent.parent / "benchmarks" / "bench_escherize.py"
    spec = importlib.util.spec_from_file_location("bench_escherize", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert len(mod.heldout_targets()) >= 10
    rows = mod.main(["--quick", "--no-baseline"])
    assert len(rows) == 2 and all(r["valid"] for r in rows)
    assert "median procrustes distance" in capsys.readouterr().out


def test_save_fit_is_a_run_folder_writer_like_optimize(tmp_path):
    """save_fit takes the folder's lock, refuses a folder that holds a run unless asked to
    overwrite, never overwrites a foreign config.json, and leaves no INCOMPLETE marker."""
    from escherkit.fit.escherize import save_fit
    from escherkit.io.runfolder import INCOMPLETE, LOCK, RunFolderError

    r = fit_group(simplify_outline(load_outline("fish"), 60), "442", FitConfig(**TINY))
    out = tmp_path / "run"
    save_fit(r, out, table=[{"group": "442"}])
    result = json.loads((out / "result.json").read_text())
    assert result["groups_tried"] == [{"group": "442"}] and result["valid"] is True
    assert not (out / INCOMPLETE).exists() and not (out / LOCK).exists()
    assert ek.load_run(out).report.ok
    with pytest.raises(FileExistsError, match="holds a run already"):
        save_fit(r, out)
    save_fit(r, out, overwrite=True)
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "config.json").write_text('{"mine": 1}')
    with pytest.raises(RunFolderError, match="not written by escherkit"):
        save_fit(r, foreign, overwrite=True)
    assert (foreign / "config.json").read_text() == '{"mine": 1}'


@pytest.mark.parametrize("fault", [RuntimeError("disk full"), KeyboardInterrupt()])
def test_a_save_that_fails_half_way_leaves_nothing_behind(tmp_path, monkeypatch, capsys,
                                                          fault):
    """A fitted tile whose saving fails after some files are written (a fault in the
    tiling picture, or Ctrl-C there): save_fit removes what it wrote - there is no
    checkpoint to resume a save from - and the command leaves no folder at all."""
    import escherkit.fit.results
    from escherkit.fit.saving import save_fit

    def broken(*args, **kwargs):
        raise fault

    monkeypatch.setattr(escherkit.fit.results, "tiling_image", broken)
    r = fit_group(simplify_outline(load_outline("fish"), 60), "442", FitConfig(**TINY))
    out = tmp_path / "run"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    with pytest.raises(type(fault)):
        save_fit(r, out, tiling_size=64)
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]
    poly = tmp_path / "shape.txt"
    poly.write_text("\n".join(f"{x} {y}" for x, y in simplify_outline(load_outline("fish"),
                                                                       60)))
    cli_out = tmp_path / "deep" / "cli"
    rc = main(["escherize", "--target", str(poly), "--group", "442", "--out", str(cli_out),
               "--steps", "5", "--mesh-resolution", "6"])
    assert rc == (130 if isinstance(fault, KeyboardInterrupt) else 2)
    assert not (tmp_path / "deep").exists()
    capsys.readouterr()


def test_the_tiling_picture_drawn_beside_the_save_is_the_one_drawn_here(tmp_path):
    # save_fit draws tiling.png in a forked process while it writes the rest ("auto") or
    # on a thread: the same bytes either way, and a mode it does not know is refused
    # before anything is written
    from escherkit.fit.saving import save_fit

    r = fit_group(simplify_outline(load_outline("fish"), 60), "442", FitConfig(**TINY))
    made = {}
    for mode in ("auto", "threads"):
        save_fit(r, tmp_path / mode, tiling_size=256, parallel=mode)
        made[mode] = {p.name: p.read_bytes() for p in (tmp_path / mode).iterdir()
                      if p.suffix in (".png", ".svg", ".obj")}
    assert made["auto"] == made["threads"] and "tiling.png" in made["auto"]
    with pytest.raises(ValueError, match="parallel: expected one of 'auto'"):
        save_fit(r, tmp_path / "bad", parallel="fork")
    assert not (tmp_path / "bad").exists()


def test_group_search_refines_only_the_groups_with_the_closest_starts():
    target = simplify_outline(load_outline("bird"), 60)
    groups = ["632", "2222", "xx"]
    cfg = FitConfig(**{**TINY, "refine_groups": 1})
    best, table = escherize_groups(target, groups, cfg)
    assert [row["group"] for row in table] == groups
    refined = [row for row in table if row["refined"]]
    skipped = [row for row in table if not row["refined"]]
    assert len(refined) == 1 and refined[0]["group"] == best.group
    assert all(row["distance"] is None for row in skipped)
    # the one refined is the one whose global start was closest to the target
    assert refined[0]["start_score"] <= min(row["start_score"] for row in skipped)
    # 0 refines every group, and the winner is then the best of all of them
    best_all, table_all = escherize_groups(target, groups, FitConfig(**{**TINY,
                                                                       "refine_groups": 0}))
    assert all(row["refined"] for row in table_all)
    assert best_all.distance == min(row["distance"] for row in table_all)


def test_simple_starts_are_kept_when_the_closest_placements_self_intersect():
    from escherkit.fit.escherize import _is_simple

    square = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], dtype=float)
    bow = np.array([[0, 0], [1, 1], [1, 0], [0, 1]], dtype=float)
    assert _is_simple(square) and not _is_simple(bow)
    target = simplify_outline(load_outline("lizard"), 60)
    mesh = ek.make_mesh("2222/hexagon", 9)
    space = boundary_space(mesh, "2222/hexagon")
    loose = global_starts(space, "similarity", target, offsets=16, refine=2, keep=4,
                          simple=False)
    kept = global_starts(space, "similarity", target, offsets=16, refine=2, keep=4)
    assert len(kept) == 4 and not all(_is_simple(s.x) for s in loose)
    # at least the better half of the starts are simple boundaries, whatever the closest
    # placements are; without the rule the closest ones may self-intersect
    assert sum(_is_simple(s.x) for s in kept) >= 2
    assert sum(_is_simple(s.x) for s in kept) >= sum(_is_simple(s.x) for s in loose)
    assert min(s.score for s in loose) <= min(s.score for s in kept) + 1e-12


def test_cached_null_space_equals_a_fresh_one():
    from escherkit.fit.escherize import _setup

    cfg = FitConfig()
    for group in ("2222", "xx", "632/pentagon", "o"):
        res = cfg.resolution_for(group)
        mesh, cached = _setup(group, res)
        assert _setup(group, res)[1] is cached  # made once
        fresh = boundary_space(ek.make_mesh(group, res), group)
        np.testing.assert_allclose(cached.N @ cached.N.T, fresh.N @ fresh.N.T, atol=1e-12)
        np.testing.assert_allclose(cached.x0, fresh.x0, atol=1e-12)
        np.testing.assert_array_equal(cached.loop, fresh.loop)


@pytest.mark.parametrize("group", ["2222/hexagon", "xx", "632/pentagon", "o", "3*3"])
def test_the_graded_fit_mesh_keeps_the_boundary_and_every_positive_weight_gives_a_tile(
        group):
    """The fit's graded mesh (FitConfig.mesh_faces): the regular mesh's boundary loop,
    vertex for vertex at the same rest positions (so the same boundary space and starts),
    around fewer interior vertices; random positive weights still give valid tiles
    (the theorem on the new connectivity, checked in float64); a count no smaller than
    the regular mesh's, or 0, gives the regular mesh itself."""
    from escherkit.fit.escherize import _setup, fit_mesh
    from escherkit.tile.tutte import TutteMap

    res = FitConfig().resolution_for(group)
    regular = ek.make_mesh(group, res)
    graded = fit_mesh(group, res, 150)
    assert graded.remeshed and graded.n_vertices < 0.6 * regular.n_vertices
    b = len(regular.boundary_loop)
    assert np.array_equal(graded.boundary_loop, np.arange(b))
    np.testing.assert_array_equal(graded.vertices[graded.boundary_loop],
                                  regular.vertices[regular.boundary_loop])
    for k in range(len(regular.sides)):
        assert len(graded.sides[k]) == len(regular.sides[k])
    a, c = boundary_space(regular, group), boundary_space(graded, group)
    np.testing.assert_allclose(a.N @ a.N.T, c.N @ c.N.T, atol=1e-12)
    np.testing.assert_allclose(a.x0, c.x0, atol=1e-12)
    tile_map = TutteMap(graded, group)
    rng = np.random.default_rng(3)
    for _ in range(3):
        theta = rng.normal(0.0, 2.0, graded.n_edges)
        V = tile_map(theta, None)
        report = ek.check_tile(graded, group, V)
        assert report.ok, report
    assert not fit_mesh(group, res, 0).remeshed
    assert not fit_mesh(group, res, len(regular.faces)).remeshed
    mesh, space = _setup(ek.get_group(group).name, res, 150)
    assert mesh.remeshed and np.array_equal(mesh.faces, graded.faces)


def test_a_fit_on_the_graded_mesh_is_saved_as_a_clean_tile(tmp_path):
    """The graded fit mesh is a mesh of the rest tile, not of the fitted one: the save
    triangulates the fitted tile anew (slivers within the 1% bar), as it does for the
    regular mesh, and the saved run gives back the valid tile."""
    from escherkit.fit.saving import save_fit

    target = simplify_outline(load_outline("bird"), 60)
    cfg = FitConfig(offsets=8, rotations=4, refine_corners=2, starts=1, fit_steps=10,
                    steps=20, explore_steps=5)
    fit = fit_group(target, "2222", cfg)
    assert fit.valid and fit.mesh.remeshed and not fit.clean
    assert fit.mesh.n_vertices < ek.make_mesh("2222", cfg.resolution_for("2222")).n_vertices
    save_fit(fit, tmp_path / "run", outline=target)
    result = json.loads((tmp_path / "run" / "result.json").read_text())
    assert "remesh" in result["save_seconds"]
    assert result["quality"]["slivers"] <= 0.01
    run = ek.load_run(tmp_path / "run")
    assert len(run.mesh.faces) >= 900 and ek.check_tile(run.mesh, run.group, run.V).ok
    # the tiling picture, drawn from the fit's own tile while the clean one was made, is
    # the picture of the saved tile (the window centred on the area centroid, the same
    # for both triangulations of the outline)
    from PIL import Image

    drawn = np.asarray(Image.open(tmp_path / "run" / "tiling.png")).astype(int)
    again = ek.tiling_image(run.mesh, run.V, run.texture, run.group, phi=run.phi, size=1024,
                            dtype="uint8").astype(int)
    assert drawn.shape == again.shape and np.mean(np.abs(drawn - again).max(-1) > 1) < 1e-3


def lizard_space(group):
    """The lizard outline (60 points), the boundary space of ``group``'s 7-mesh and the
    target's dense sampling ``(Wd, tw)``."""
    from escherkit.fit.escherize import _target_sampling

    target = simplify_outline(load_outline("lizard"), 60)
    space = boundary_space(ek.make_mesh(group, 7), group)
    return (target, space, *_target_sampling(target))


@pytest.mark.parametrize("group", ["2222", "xx", "632", "o/hexagon"])
def test_batched_start_solves_equal_the_one_by_one_ones(group):
    from escherkit.fit.escherize import (
        _params_from_corners,
        _rotations,
        _solve_start,
        _solve_starts,
        _target_at,
    )

    target, space, Wd, tw = lizard_space(group)
    kind = ek.lattice_kind(group)
    rng = np.random.default_rng(0)
    base = space.rest_param[space.corner_pos]
    tau = base[None] + rng.uniform(0, 1, (12, 1)) + rng.uniform(-0.02, 0.02, (12, len(base)))
    angles = rng.uniform(0, np.pi, 12)
    R = _rotations(angles) if kind == "stretch" else None
    w = _target_at(Wd, _params_from_corners(space, tau))
    scores, x, L = _solve_starts(space, kind, w, R, tw)
    for k in range(12):
        s, xk, Lk, _ = _solve_start(space, kind, w[k], None if R is None else R[k], tw)
        assert scores[k] == pytest.approx(s, abs=1e-9)
        np.testing.assert_allclose(x[k], xk, atol=1e-8)
        np.testing.assert_allclose(L[k], Lk, atol=1e-8)


def test_stretch_starts_are_distinct_modulo_pi():
    # theta and theta + pi give the same least-squares start: the angles are taken in
    # [0, pi) and no two starts kept are the same boundary
    target = simplify_outline(load_outline("fish"), 60)
    mesh = ek.make_mesh("xx", 9)
    space = boundary_space(mesh, "xx")
    starts = global_starts(space, "stretch", target, offsets=16, rotations=6, refine=3,
                           keep=4)
    assert len(starts) == 4
    assert all(0.0 <= s.rotation < np.pi for s in starts)
    for i, a in enumerate(starts):
        for b in starts[i + 1:]:
            assert abs(a.score - b.score) > 1e-7 * a.score or \
                np.abs(a.x - b.x).max() > 1e-6


def test_fit_weights_are_the_embeddings_and_the_potential_moves():
    from escherkit.fit.escherize import _global_stage, _Tile

    target = simplify_outline(load_outline("fish"), 60)
    cfg = FitConfig(**TINY)
    stage = _global_stage(target, "o", cfg)
    tile = _Tile(stage, cfg)
    emb = ek.OrbifoldTutte(stage.mesh, "o", weight_range=cfg.weight_range)
    rng = np.random.default_rng(1)
    theta = rng.normal(0, 3, stage.mesh.n_edges)
    phi = rng.normal(0, 2, len(stage.mesh.faces))
    with torch.no_grad():
        emb.potential.copy_(torch.from_numpy(phi))
        ref = emb.weights(torch.from_numpy(theta)).numpy()
    w, _ = tile.weights(theta, phi)
    np.testing.assert_allclose(w, ref, atol=1e-12)
    # positive for the fit's wide range too (the smoothed |c| is narrower than its lo)
    assert w.min() > 0.8 * cfg.weight_range[0] * (1 - 1e-9)
    r = fit_group(target, "o", cfg)
    assert r.valid and r.potential is not None and np.abs(r.potential).max() > 0
    emb = ek.OrbifoldTutte(r.mesh, "o", weight_range=cfg.weight_range)
    with torch.no_grad():
        emb.potential.copy_(torch.from_numpy(r.potential))
        V = emb(torch.from_numpy(r.theta)).numpy()
    np.testing.assert_allclose(V, r.V, atol=1e-9)


def _descent_one_move_at_a_time(space, kind, Wd, starts, rounds, step, angle_step, tw,
                                simple):
    """The corner descent written plainly: one start, one move, one solve at a time."""
    from escherkit.fit.escherize import (
        _are_simple,
        _params_from_corners,
        _rotations,
        _solve_starts,
        _target_at,
    )

    out = []
    for s, flag in zip(starts, simple):
        tau, ang, score, st, ast = s.tau.copy(), s.rotation, s.score, step, angle_step
        for _ in range(rounds):
            improved = False
            for k in range(len(tau) + (1 if angle_step > 0 else 0)):
                for d in (-1, 1, -2, 2):
                    ct, ca = tau.copy(), ang
                    if k < len(tau):
                        ct[k] += d * st
                    else:
                        ca = (ca + d * ast) % np.pi
                    if not np.all(np.diff(np.r_[ct, ct[0] + 1.0]) > 1e-3):
                        continue
                    w = _target_at(Wd, _params_from_corners(space, ct[None]))
                    cs, cx, _ = _solve_starts(space, kind, w, _rotations(np.array([ca]))
                                              if angle_step > 0 else None, tw)
                    if cs[0] < score and (not flag or _are_simple(cx)[0]):
                        tau, ang, score, improved = ct, ca, float(cs[0]), True
            if not improved:
                st, ast = 0.5 * st, 0.5 * ast
        out.append((score, tau, ang))
    return out


@pytest.mark.parametrize("group,kind", [("2222", "similarity"), ("xx", "stretch")])
def test_batched_corner_descent_is_the_one_move_at_a_time_descent(group, kind):
    # every offset the four moves can reach is solved in one batch and the moves are
    # replayed: the same starts as trying them in turn
    from escherkit.fit.escherize import (
        Start,
        _params_from_corners,
        _refine_corners,
        _rotations,
        _solve_starts,
        _target_at,
    )

    target, space, Wd, tw = lizard_space(group)
    base = space.rest_param[space.corner_pos]
    tau = base[None] + np.array([[0.05], [0.3], [0.55], [0.8]])
    ang = np.array([0.0, 0.4, 1.1, 2.5]) if kind == "stretch" else np.zeros(4)
    w = _target_at(Wd, _params_from_corners(space, tau))
    scores, x, L = _solve_starts(space, kind, w, _rotations(ang) if kind == "stretch"
                                 else None, tw)
    starts = [Start(float(scores[i]), x[i], L[i], tau[i], float(ang[i])) for i in range(4)]
    flags = [True, False, True, False]
    angle_step = np.pi / 24 if kind == "stretch" else 0.0
    got = _refine_corners(space, kind, Wd, starts, rounds=3, step=1 / 64,
                          angle_step=angle_step, tw=tw, simple=flags)
    want = _descent_one_move_at_a_time(space, kind, Wd, starts, 3, 1 / 64, angle_step, tw,
                                       flags)
    for g, (score, t, a) in zip(got, want):
        assert g.score == pytest.approx(score, rel=1e-9)
        np.testing.assert_allclose(g.tau, t, atol=1e-12)
        assert g.rotation == pytest.approx(a, abs=1e-12)
    assert any(g.score < s.score for g, s in zip(got, starts))  # the descent moved


def test_refinement_keeps_the_tile_inside_the_extent_bound_under_its_lattice():
    # a lattice step that stretches a valid tile past MAX_EXTENT_RATIO is halved until
    # the deformed tile is within the bound again (as safe_step does for the optimiser)
    from escherkit.fit.escherize import _global_stage, _Run, _Tile
    from escherkit.tile.bounds import MAX_EXTENT_RATIO, extent_ratio

    target = simplify_outline(load_outline("fish"), 60)
    cfg = FitConfig(**TINY)
    stage = _global_stage(target, "xx", cfg)     # a stretch lattice: A = diag(e^s, e^-s)
    tile = _Tile(stage, cfg)
    run = _Run(start=stage.starts[0], tile=tile, theta=np.zeros(stage.mesh.n_edges),
               phi=None, lat=np.zeros(1))
    V0 = run.solve()[0].reshape(-1, 2)
    assert tile.within_extent(V0.ravel(), run.lat)
    run.before = [(run.lat, run.lat.copy())]
    run.lat[0] = 9.0                            # e^9 = 8103: far past the bound
    assert not tile.within_extent(V0.ravel(), run.lat)
    x = run.solve()[0]
    A = tile.lattice(run.lat)
    assert 0 < run.lat[0] < 9.0 and tile.within_extent(x, run.lat)
    assert extent_ratio(stage.mesh.group, x.reshape(-1, 2) @ A.T) <= MAX_EXTENT_RATIO
    assert run.lat[0] == pytest.approx(9.0 * 2.0 ** -round(np.log2(9.0 / run.lat[0])))
    # a step that stays representable is kept whole
    run.before = [(run.lat, run.lat.copy())]
    run.lat[0] += 0.01
    kept = run.lat[0]
    run.solve()
    assert run.lat[0] == kept


def test_the_disk_cache_gives_the_same_setup_and_fit_and_survives_bad_files(tmp_path,
                                                                           monkeypatch):
    """The meshes, boundary spaces and orderings read back from the disk cache are the
    ones made (array for array), so a fit from a warm cache is the fit from a cold one,
    bit for bit, in fresh processes; a damaged file is ignored and made anew, a folder
    that cannot be written leaves the fit without the cache, and changed code reads no
    old file."""
    import subprocess
    import sys

    from escherkit.fit import escherize as E
    from escherkit.fit import setup_cache

    folder = tmp_path / "cache"
    monkeypatch.setenv("ESCHERKIT_CACHE_DIR", str(folder))
    for name, res, faces in [("632", 7, 0), ("2222/hexagon", 6, 0), ("*x", 6, 0),
                             ("2222/hexagon", 12, 150)]:
        g = ek.get_group(name)
        made = E._setup.__wrapped__(name, res, faces)
        assert len(list(folder.glob("*.npz"))) >= 1
        again = E._from_cache(g, res, setup_cache.load(g.name, res, faces))
        assert again[0].remeshed == made[0].remeshed == bool(faces)
        assert again is not None
        for a, b in zip(made, again):
            for key in ("vertices", "faces", "uv", "corners", "edges", "x0", "N", "Px0",
                        "trans", "seg", "frac"):
                if hasattr(a, key):
                    assert np.array_equal(getattr(a, key), getattr(b, key)), (name, key)
        s0, s1 = E.tutte_system(made[0], g), E.tutte_system(again[0], g)
        for u, v in zip(s0.fill_ordering(), s1.fill_ordering()):
            assert np.array_equal(u, v)
        assert s0.ordering_used == s1.ordering_used
    code = ("import json\n"
            "from escherkit.fit.escherize import FitConfig, escherize_groups\n"
            "from escherkit.fit.outline import load_outline, simplify_outline\n"
            "t = simplify_outline(load_outline('bird'), 60)\n"
            f"b, _ = escherize_groups(t, ['632', 'xx'], FitConfig(**{TINY!r}))\n"
            "print(json.dumps([b.group, b.distance, b.theta.tolist()]))\n")

    def fit(cache):
        env = {**os.environ, "ESCHERKIT_CACHE_DIR": str(cache)}
        return json.loads(subprocess.run([sys.executable, "-c", code], env=env, text=True,
                                         capture_output=True, check=True).stdout)

    fresh = tmp_path / "fresh"
    cold = fit(fresh)
    files = sorted(fresh.glob("*.npz"))
    assert len(files) == 2
    assert fit(fresh) == cold                  # warm: read back, the same fit
    files[0].write_bytes(files[0].read_bytes()[:100])          # truncated
    files[1].write_bytes(b"not an npz at all")
    assert fit(fresh) == cold
    assert all(np.load(f, allow_pickle=False)["N"].ndim == 2 for f in files)  # made anew
    blocked = tmp_path / "a-file"
    blocked.write_text("")
    assert fit(blocked / "cache") == cold      # cannot be written: no cache, same fit
    assert fit("off") == cold
    monkeypatch.setenv("ESCHERKIT_CACHE_DIR", "off")       # off: nothing read or written
    assert setup_cache.cache_dir() is None and setup_cache.load("632", 7) is None
    assert setup_cache.store("632", 7, {"N": np.zeros(2)}) is False
    monkeypatch.setenv("ESCHERKIT_CACHE_DIR", str(tmp_path / "big"))   # too large: not kept
    big = np.zeros(setup_cache.MAX_BYTES // 8 + 1)
    assert setup_cache.store("632", 7, {"N": big}) is False
    assert setup_cache.store("632", 7, {"N": big[:8]}) is True
    # a file whose arrays do not fit the group is not taken
    bad = {**dict(np.load(files[0])), "x0": np.zeros(3)}
    assert E._from_cache(ek.get_group("632"), 7, bad) is None
    # changed code: another key, so another file name; its first file removes the old
    monkeypatch.setenv("ESCHERKIT_CACHE_DIR", str(fresh))
    key = setup_cache.code_key()
    setup_cache.code_key.cache_clear()
    monkeypatch.setattr(setup_cache, "_FORMAT", setup_cache._FORMAT + 1)
    try:
        f = FitConfig().mesh_faces    # (the files the fits above made)
        assert setup_cache.code_key() != key and setup_cache.load("632", 6, f) is None
        E._setup.__wrapped__("632", 6, f)
        names = sorted(f.name for f in fresh.glob("*.npz"))
        assert len(names) == 2 and sum(key in n for n in names) == 1   # xx's old one left
        assert setup_cache.load("632", 6, f) is not None
    finally:
        setup_cache.code_key.cache_clear()


def test_processes_and_threads_give_the_same_fit_as_one_worker_from_cold_caches():
    # a fresh process: the meshes, systems and their orderings are made while the
    # workers start (a shared system's ordering was once chosen by two threads at once);
    # forked worker processes make their own, the parent its own for the groups explored
    import subprocess
    import sys

    modes = [(2, "threads"), (1, "threads")]
    if sys.platform.startswith("linux"):
        modes = [(2, "processes"), (3, "processes")] + modes
    code = (
        "import json, numpy as np\n"
        "from escherkit.fit.escherize import FitConfig, escherize_groups\n"
        "from escherkit.fit.outline import load_outline, simplify_outline\n"
        "t = simplify_outline(load_outline('bird'), 60)\n"
        f"kw = {{**{TINY!r}, 'starts': 2}}\n"
        "out = {}\n"
        f"for w, mode in {modes!r}:\n"
        "    walls = {}\n"
        "    best, table = escherize_groups(t, ['o', '2222', '632', 'xx'],\n"
        "        FitConfig(**kw, workers=w, parallel=mode, refine_groups=3, finish=2),\n"
        "        timings=walls)\n"
        "    out[f'{w} {mode}'] = [best.group, best.distance, best.theta.tolist(),\n"
        "        best.lattice_params.tolist(), [r['distance'] for r in table], sorted(walls)]\n"
        "print(json.dumps(out))\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, env={**os.environ, "ESCHERKIT_CACHE_DIR": "off"})
    out = json.loads(res.stdout)
    one = out["1 threads"]
    for key in out:
        assert out[key][:5] == one[:5], key         # bit for bit
    assert one[5] == ["check", "explore", "finish", "global", "results"]
    with pytest.raises(ValueError, match="workers"):
        FitConfig(workers=-1)


def test_a_global_start_reads_only_the_boundary_space_from_the_disk_cache(tmp_path,
                                                                         monkeypatch):
    """Every group's global start needs only its boundary space: read from the cache
    without the mesh and its Tutte system (which only the groups explored need), the same
    arrays as the full set-up's; a cache file that does not fit is not taken."""
    from escherkit.fit import escherize as E
    from escherkit.fit import setup_cache

    monkeypatch.setenv("ESCHERKIT_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(E, "_SPACES", {})
    f = FitConfig().mesh_faces
    for group in ("632", "xx"):
        made = E.fit_mesh(group, 7, f)
        full = E.boundary_space(made, group)
        E._setup.__wrapped__(group, 7, f)            # (stores the file)
        monkeypatch.setattr(E, "_SPACES", {})
        with monkeypatch.context() as m:             # no mesh, no system made
            m.setattr(E, "_setup", lambda *a: pytest.fail("the full set-up was made"))
            m.setattr(E, "tutte_system", lambda *a: pytest.fail("a system was made"))
            space = E._space(group, 7, f)
            assert E._space(group, 7, f) is space     # once per process
        for name in ("loop", "x0", "N", "corner_pos", "rest_param", "Px0", "trans", "seg",
                     "frac"):
            assert np.array_equal(getattr(space, name), getattr(full, name)), name
    z = setup_cache.load("632", 7, f, keys=E._SPACE_KEYS)
    assert E._space_from_cache(ek.get_group("632"), {**z, "x0": np.zeros(5)}) is None
    other = next(g for g in ek.group_names() if ek.get_group(g).n_sides != 4)
    assert ek.get_group("632").n_sides == 4
    assert E._space_from_cache(ek.get_group(other), z) is None    # another group's
    assert setup_cache.load("632", 7, f, keys=("no such array",)) is None


def test_the_cache_key_reads_pymetis_version_without_importing_it():
    """The disk cache's key holds pymetis's version: from its installed metadata (a worker
    need not import pymetis for it), the same string as the module's own."""
    import subprocess
    import sys

    code = ("import sys\n"
            "from escherkit.fit import setup_cache\n"
            "v = setup_cache._metis_version()\n"
            "print(v, 'pymetis' in sys.modules)\n"
            "import pymetis\n"
            "print(getattr(pymetis, '__version__', None) or str(pymetis.version))\n")
    pytest.importorskip("pymetis")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, timeout=120).stdout.split("\n")
    version, imported = out[0].split()
    assert imported == "False" and version == out[1]
