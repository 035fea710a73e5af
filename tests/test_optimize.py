"""The generation loop: gradients reach every parameter, runs resume exactly, results
are valid and complete, bad configs are refused."""

import json

import numpy as np
import pytest
import torch

import escherkit as ek
from escherkit.optimize import OptimizeConfig, TileOptimizer, optimize, symmetry_maps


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


def test_resume_continues_exactly(tmp_path):
    cfg = small(steps=6)
    straight = optimize(cfg, out_dir=tmp_path / "a", progress=False)

    def interrupt(opt, row):
        if opt.step_count == 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        optimize(cfg, out_dir=tmp_path / "b", callback=interrupt, progress=False)
    resumed = optimize(cfg, out_dir=tmp_path / "b", resume=True, progress=False)
    assert [r["loss"] for r in resumed.history] == [r["loss"] for r in straight.history]
    np.testing.assert_array_equal(resumed.theta, straight.theta)
    np.testing.assert_array_equal(resumed.texture, straight.texture)
    assert resumed.phi == straight.phi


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
    with pytest.raises(ValueError, match="batch_size must be a positive int, got 0"):
        small(batch_size=0)
    with pytest.raises(ValueError, match="texture_drop"):
        small(texture_drop=2.0)
    with pytest.raises(ValueError, match="unknown config keys"):
        OptimizeConfig.from_dict({"group": "442", "colour": 1})
    with pytest.raises(ValueError, match="unknown guidance kind"):
        TileOptimizer(small(guidance={"kind": "clip"}))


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
