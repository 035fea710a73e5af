"""The generation loop: gradients reach every parameter, runs resume exactly, results
are valid and complete, bad configs are refused."""

import json
import shutil

import numpy as np
import pytest
import torch

import escherkit as ek
from escherkit.fit.optimize import OptimizeConfig, TileOptimizer, optimize, symmetry_maps


def small(**kw):
    base = dict(group="442", guidance={"kind": "image", "target": "fish"}, mesh_resolution=6,
                render_size=32, batch_size=2, steps=4, texture_size=16, checkpoint_every=2,
                seed=3)
    base.update(kw)
    return OptimizeConfig(**base)


def test_image_guidance_gradient_reaches_theta_phi_texture():
    opt = TileOptimizer(small(texture_drop=0.0))
    V = opt.vertices()
    out = opt.render(V, textured=True)
    loss = opt.guidances[0](out.image, out.alpha).loss
    loss.backward()
    for name, p in [("theta", opt.embedding.theta), ("phi", opt.phi),
                    ("texture", opt.texture_logits)]:
        assert p.grad is not None and torch.isfinite(p.grad).all(), name
        assert p.grad.abs().max() > 0, name


def test_sds_gradient_reaches_theta_phi_texture(tmp_path):
    from escherkit.guidance import SDSGuidance, build_tiny_sd

    model = build_tiny_sd(tmp_path / "tiny")
    sds = SDSGuidance("a bird", model=model, device="cpu", seed=0)
    opt = TileOptimizer(small(guidance={"kind": "sds", "prompt": "a bird"}, render_size=32),
                        guidance=sds)
    out = opt.render(opt.vertices(), textured=True)
    sds(out.image, out.alpha).loss.backward()
    for p in (opt.embedding.theta, opt.phi, opt.texture_logits):
        assert p.grad is not None and p.grad.abs().max() > 0


def test_loss_decreases_on_the_image_target():
    cfg = small(steps=40, batch_size=1, augment=False, texture_drop=0.0, render_size=48,
                mesh_resolution=8, lr_theta=0.05)
    res = optimize(cfg, progress=False)
    first = np.mean([r["loss"] for r in res.history[:5]])
    last = np.mean([r["loss"] for r in res.history[-5:]])
    assert last < first
    assert res.report.ok


def interrupted_and_resumed(cfg, run_dir, at_step=3):
    """The run of ``cfg`` stopped by Ctrl-C after step ``at_step``, then resumed."""

    def interrupt(opt, row):
        if opt.step_count == at_step:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        optimize(cfg, out_dir=run_dir, callback=interrupt, progress=False)
    return optimize(cfg, out_dir=run_dir, resume=True, progress=False)


def test_resume_continues_exactly(tmp_path):
    cfg = small(steps=6)
    straight = optimize(cfg, out_dir=tmp_path / "a", progress=False)
    resumed = interrupted_and_resumed(cfg, tmp_path / "b")
    assert [r["loss"] for r in resumed.history] == [r["loss"] for r in straight.history]
    np.testing.assert_array_equal(resumed.theta, straight.theta)
    np.testing.assert_array_equal(resumed.texture, straight.texture)
    assert resumed.phi == straight.phi


def test_interrupt_inside_a_step_resumes_exactly(tmp_path):
    """Ctrl-C in the middle of a step (here: inside the guidance, after the step's random
    draws) saves the state before that step, so the resumed run is the uninterrupted one."""
    from escherkit.fit.optimize import make_guidance

    cfg = small(steps=6)
    straight = optimize(cfg, progress=False)
    class Flaky:  # the run's own guidance, interrupted at its 4th call
        def __init__(self):
            self.inner, self.calls = make_guidance(cfg.guidance), 0

        def __getattr__(self, name):
            return getattr(self.inner, name)

        def __call__(self, images, alpha=None):
            self.calls += 1
            if self.calls == 4:  # step 4, after its texture/background draws
                raise KeyboardInterrupt
            return self.inner(images, alpha)

    with pytest.raises(KeyboardInterrupt):
        optimize(cfg, guidance=Flaky(), out_dir=tmp_path / "b", progress=False)
    resumed = optimize(cfg, out_dir=tmp_path / "b", resume=True, progress=False)
    assert [r["loss"] for r in resumed.history] == [r["loss"] for r in straight.history]
    np.testing.assert_array_equal(resumed.theta, straight.theta)


def test_ctrl_c_during_the_update_is_held_until_it_ends(default_sigint):
    """A SIGINT that arrives while Adam updates the parameters is delivered after the
    update: the step is complete (counted, in the history) when KeyboardInterrupt comes."""
    import signal

    opt = TileOptimizer(small())
    real_step = opt.optimizer.step

    def step_with_a_signal(*a, **kw):
        signal.raise_signal(signal.SIGINT)  # Ctrl-C in the middle of the update
        return real_step(*a, **kw)

    opt.optimizer.step = step_with_a_signal
    before = opt.embedding.theta.detach().clone()
    with pytest.raises(KeyboardInterrupt):
        opt.step()
    assert opt.step_count == 1 and len(opt.history) == 1
    assert not torch.equal(before, opt.embedding.theta.detach())


def test_resume_refuses_a_different_config(tmp_path):
    optimize(small(steps=2), out_dir=tmp_path / "r", progress=False)
    with pytest.raises(ValueError, match="lr_theta: saved 0.1, given 0.5"):
        optimize(small(steps=4, lr_theta=0.5), out_dir=tmp_path / "r", resume=True,
                 progress=False)
    with pytest.raises(FileExistsError, match="resume=True"):
        optimize(small(steps=2), out_dir=tmp_path / "r", progress=False)
    with pytest.raises(FileNotFoundError, match="no checkpoint"):
        optimize(small(), out_dir=tmp_path / "empty", resume=True, progress=False)


def test_run_folder_holds_valid_results(tmp_path):
    res = optimize(small(steps=3, rgb=True), out_dir=tmp_path / "run", progress=False)
    run = tmp_path / "run"
    for name in ["config.json", "params.pt", "history.csv", "mesh.obj", "texture.png",
                 "tile.png", "tiling.png", "tiling.svg", "result.json", "checkpoint.pt"]:
        assert (run / name).exists(), name
    assert not list(run.glob(".*tmp*"))  # nothing half-written left behind
    saved = json.loads((run / "result.json").read_text())
    assert saved["valid"] and saved["steps"] == 3
    # the saved mesh is in the canonical frame: it checks out against the group as is
    lines = [ln.split() for ln in (run / "mesh.obj").read_text().splitlines()]
    V = np.array([[float(x) for x in ln[1:3]] for ln in lines if ln and ln[0] == "v"])
    assert ek.check_tile(res.mesh, res.group, V).ok
    np.testing.assert_allclose(V, res.V, atol=1e-6)
    assert res.texture.shape == (3, 16, 16)
    from PIL import Image
    assert Image.open(run / "tile.png").mode == "RGBA"  # the tile picture, with its alpha
    assert len((run / "history.csv").read_text().splitlines()) == 4


def test_split_and_internal_symmetry_run():
    res = optimize(small(steps=2, split=2, group="632", internal_symmetry=True),
                   progress=False)
    assert res.report.ok
    assert len(symmetry_maps("632")) == 6  # the six copies about the 6-fold centre
    assert len(symmetry_maps("**")) == 2   # a copy and its mirror image
    assert len(symmetry_maps("*632")) == 12  # the dihedral group of the 6-fold corner
    with pytest.raises(ValueError, match="no cone point or mirror"):
        symmetry_maps("o")


def test_bad_config_is_refused():
    with pytest.raises(ValueError, match="unknown wallpaper group"):
        OptimizeConfig(group="p7")
    with pytest.raises(ValueError, match="batch_size: expected a positive int, got 0"):
        small(batch_size=0)
    with pytest.raises(ValueError, match="texture_drop"):
        small(texture_drop=2.0)
    with pytest.raises(ValueError, match="unknown config keys"):
        OptimizeConfig.from_dict({"group": "442", "colour": 1})
    with pytest.raises(ValueError, match="unknown guidance kind"):
        TileOptimizer(small(guidance={"kind": "clip"}))


def test_lattice_is_a_parameter_with_a_gradient():
    opt = TileOptimizer(small(group="2222", lattice=True, texture_drop=0.0))
    assert opt.lattice_params.shape == (2,) and opt.lattice_active
    assert any(opt.lattice_params is p for grp in opt.optimizer.param_groups
               for p in grp["params"])
    out = opt.render(opt.vertices(), textured=True)
    opt.guidances[0](out.image, out.alpha).loss.backward()
    assert opt.lattice_params.grad is not None and opt.lattice_params.grad.abs().max() > 0
    # off by default, and nothing to optimise for a rigid lattice
    assert not TileOptimizer(small(group="2222")).lattice_active
    assert not TileOptimizer(small(group="442", lattice=True)).lattice_active


def test_resume_continues_exactly_with_lattice(tmp_path):
    cfg = small(group="2222", steps=6, lattice=True, lr_lattice=0.05)
    straight = optimize(cfg, progress=False)
    resumed = interrupted_and_resumed(cfg, tmp_path / "b")
    assert [r["loss"] for r in resumed.history] == [r["loss"] for r in straight.history]
    np.testing.assert_array_equal(resumed.V, straight.V)
    np.testing.assert_array_equal(resumed.group.linear, straight.group.linear)
    assert not np.allclose(straight.group.linear, np.eye(2))  # the lattice did move


def test_load_run_gives_the_saved_deformed_tile(tmp_path):
    cfg = small(group="2222", steps=5, lattice=True, lr_lattice=0.1, rgb=True)
    res = optimize(cfg, out_dir=tmp_path / "run", progress=False)
    run = ek.load_run(tmp_path / "run")
    lines = [ln.split() for ln in (tmp_path / "run" / "mesh.obj").read_text().splitlines()]
    V_obj = np.array([[float(x) for x in ln[1:3]] for ln in lines if ln and ln[0] == "v"])
    assert run.V.dtype == np.float64 and run.V.shape == (run.mesh.n_vertices, 2)
    np.testing.assert_allclose(run.V, V_obj, rtol=0, atol=1e-12)
    np.testing.assert_allclose(run.V, res.V, rtol=0, atol=1e-12)
    assert run.group.name == "2222" and run.group.is_deformed
    assert not np.allclose(run.lattice, np.eye(2))
    np.testing.assert_allclose(run.lattice, run.group.linear)
    np.testing.assert_allclose(json.loads((tmp_path / "run" / "result.json").read_text())[
        "lattice"], run.lattice, atol=1e-15)
    assert np.linalg.det(run.lattice) == pytest.approx(1.0)
    assert ek.check_tile(run.mesh, run.group, run.V).ok
    assert not ek.check_tile(run.mesh, "2222", run.V).ok  # the canonical lattice is left
    maps = ek.tile_copies(run.group, run.V, rings=1)
    assert maps.shape == (18, 2, 3)
    assert run.phi == res.phi and run.config == cfg
    assert run.texture.shape == (3, 16, 16)
    np.testing.assert_allclose(run.texture, res.texture)
    np.testing.assert_array_equal(run.theta, res.theta)
    from escherkit.metrics import tile_metrics
    assert tile_metrics(run, size=32)["valid"]  # the metrics see the deformed tile
    # files that do not belong together are refused
    shutil.copytree(tmp_path / "run", tmp_path / "moved")
    corrupt_vertex(tmp_path / "moved" / "mesh.obj", lambda x: repr(x + 1e-6))
    with pytest.raises(ValueError, match="not the tile of params.pt"):
        ek.load_run(tmp_path / "moved")
    corrupt_vertex(tmp_path / "moved" / "mesh.obj", lambda x: "zero")
    with pytest.raises(ValueError, match="mesh.obj.*line"):
        ek.load_run(tmp_path / "moved")


def test_load_run_refuses_what_is_not_a_finished_run(tmp_path):
    with pytest.raises(FileNotFoundError, match="no such folder"):
        ek.load_run(tmp_path / "nowhere")

    def interrupt(opt, row):
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        optimize(small(steps=3), out_dir=tmp_path / "half", callback=interrupt,
                 progress=False)
    with pytest.raises(FileNotFoundError,
                       match="expected a finished run folder.*missing.*has not finished"):
        ek.load_run(tmp_path / "half")


def corrupt_vertex(obj, text_of_x):
    lines = obj.read_text().splitlines()
    k = next(i for i, ln in enumerate(lines) if ln.startswith("v "))
    _, x, y, z = lines[k].split()
    lines[k] = f"v {text_of_x(float(x))} {y} {z}"
    obj.write_text("\n".join(lines) + "\n")


def test_config_weight_range_and_lattice():
    cfg = small(weight_range=(0.01, 0.99))
    assert cfg.weight_range == (0.01, 0.99)  # a tuple, as FitConfig's and the embedding's
    assert cfg.to_dict()["weight_range"] == [0.01, 0.99]  # a list: config.json stays JSON
    assert OptimizeConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg
    assert small(weight_range=[0.01, 0.99]) == cfg  # a JSON list is taken as the pair
    opt = TileOptimizer(cfg)
    assert opt.embedding.weight_range == (0.01, 0.99)
    w = opt.embedding.weights(torch.full((opt.mesh.n_edges,), 30.0, dtype=torch.float64))
    assert float(w.max()) == pytest.approx(0.99)
    assert small().weight_range == (0.05, 0.95) and small().lattice is False
    with pytest.raises(ValueError, match="0 < lo < hi"):
        small(weight_range=[0.5, 0.2])
    with pytest.raises(ValueError, match=r"weight_range: expected two numbers \(lo, hi\), got 0.5"):
        small(weight_range=0.5)
    with pytest.raises(ValueError, match="lattice: expected True or False, got 'yes'"):
        small(lattice="yes")


def test_internal_symmetry_follows_the_deformed_lattice():
    """The copies shown around the cone point are copies of the deformed tiling."""
    opt = TileOptimizer(small(group="2222", lattice=True, internal_symmetry=True))
    with torch.no_grad():
        opt.lattice_params.copy_(torch.tensor([0.4, 0.5]))
        V = opt.vertices()
        Vs = opt._shown(V)[0].numpy()
    V = V.numpy()
    n = len(V)
    maps = ek.tile_copies(opt.deformed_group(), V, rings=1)
    for k in range(1, len(Vs) // n):
        shown = Vs[k * n:(k + 1) * n]
        assert min(np.abs(V @ m[:, :2].T + m[:, 2] - shown).max() for m in maps) < 1e-9


def test_split_frames_each_part_on_its_own_vertices():
    from escherkit.guidance.base import GuidanceOutput

    seen = []

    def record(images, alpha=None):
        seen.append(alpha.detach())
        return GuidanceOutput(loss=alpha.mean(), diagnostics={})

    cfg = small(steps=1, split=2, group="632", augment=False, render_size=48,
                guidance={"kind": "sds", "prompt": "x"}, batch_size=1)
    opt = TileOptimizer(cfg, guidance=[record, record])
    opt.step()
    assert len(seen) == 2
    for alpha in seen:
        ys, xs = torch.nonzero(alpha[0, 0] > 0.5, as_tuple=True)
        extent = max(int(xs.max() - xs.min()), int(ys.max() - ys.min())) + 1
        # framed like the whole tile (margin 0.02): the part spans the picture
        assert extent >= 0.9 * 48, extent
