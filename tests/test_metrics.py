"""Tile metrics on constructed cases with known answers; the baselines run."""

import math

import numpy as np
import pytest
import torch

import escherkit as ek
from escherkit import metrics
from escherkit.experiments.baselines import (
    PROMPT_ENGINEERING,
    best_circular_shift,
    ote_config,
    prompt_only,
    prompts_for,
    tiled_image_baseline,
    tiled_image_metrics,
)
from escherkit.guidance import CompositeTargetGuidance, ImageTargetGuidance


def _disk(n=2000, r=1.0):
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return r * np.stack([np.cos(t), np.sin(t)], axis=1)


SQUARE = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])


# --------------------------------------------------------------------------- intricacy
def test_isoperimetric_quotient_disk_and_square():
    assert metrics.isoperimetric_quotient(_disk()) == pytest.approx(1.0, abs=1e-5)
    assert metrics.isoperimetric_quotient(3.0 * SQUARE) == pytest.approx(math.pi / 4)


def test_outline_distance_zero_for_same_shape_and_known_for_shifted_half():
    assert metrics.outline_distance(SQUARE + 5.0, SQUARE) == pytest.approx(0.0, abs=1e-12)
    rect = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 0.5], [0.0, 0.5]])  # same area, centred
    # centred unit square vs centred 2 x 0.5 rectangle: overlap 1 x 0.5, sym. diff. 1
    assert metrics.outline_distance(rect, SQUARE) == pytest.approx(1.0)


def test_rest_mesh_metrics_are_trivial():
    g = ek.get_group("442")
    mesh = ek.make_mesh(g, 6)
    V = mesh.vertices
    P = V[mesh.boundary_loop]
    assert metrics.outline_distance(P, P) == 0.0
    d = metrics.distortion(V, V, mesh.faces)
    assert d["log_area_std"] == pytest.approx(0.0, abs=1e-12)
    assert d["log_area_min"] == pytest.approx(0.0, abs=1e-12)
    assert metrics.validity(mesh, g, V)["valid"]


# -------------------------------------------------------------------------- distortion
def test_distortion_of_a_similarity():
    mesh = ek.make_mesh(ek.get_group("632"), 6)
    V0 = mesh.vertices
    c, s = math.cos(0.7), math.sin(0.7)
    V = 2.5 * V0 @ np.array([[c, -s], [s, c]]).T + np.array([3.0, -1.0])
    d, d0 = metrics.distortion(V, V0, mesh.faces), metrics.distortion(V0, V0, mesh.faces)
    assert d["log_area_min"] == pytest.approx(2 * math.log(2.5))
    assert d["log_area_max"] == pytest.approx(2 * math.log(2.5))
    assert d["log_area_std"] == pytest.approx(0.0, abs=1e-9)
    assert d["angle_min"] == pytest.approx(d0["angle_min"])
    assert d["angle_max"] == pytest.approx(d0["angle_max"])


def test_triangle_angles_sum_to_pi():
    V = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    a = metrics.triangle_angles(V, np.array([[0, 1, 2]]))
    assert np.degrees(a[0]) == pytest.approx([90.0, 45.0, 45.0])


# -------------------------------------------------------------------------- background
def test_background_fraction_half_flat_and_fully_textured():
    g = torch.Generator().manual_seed(0)
    noise = torch.rand(1, 128, 128, generator=g)
    alpha = torch.ones(1, 128, 128)
    half = noise.clone()
    half[:, :, :64] = 0.4
    assert metrics.background_fraction(half, alpha) == pytest.approx(0.5, abs=0.03)
    assert metrics.background_fraction(noise, alpha) == pytest.approx(0.0, abs=0.01)
    # only the tile's area counts: a flat half outside the tile does not
    inside = torch.zeros(1, 128, 128)
    inside[:, :, 64:] = 1.0
    assert metrics.background_fraction(half, inside) == pytest.approx(0.0, abs=0.01)


def test_background_fraction_counts_the_fixed_background_colour():
    g = torch.Generator().manual_seed(1)
    x = torch.rand(1, 64, 64, generator=g) * 0.5
    x[:, :32] = 0.96 + 0.04 * torch.rand(1, 32, 64, generator=g)  # textured but ~white
    alpha = torch.ones(1, 64, 64)
    assert metrics.background_fraction(x, alpha, background=None) < 0.05
    assert metrics.background_fraction(x, alpha, background=1.0) == pytest.approx(0.5, abs=0.02)


def test_background_fraction_of_a_rendered_half_flat_tile():
    mesh = ek.make_mesh(ek.get_group("o"), 8)
    g = torch.Generator().manual_seed(0)
    tex = torch.rand(1, 64, 64, generator=g)
    tex[:, :, :32] = 0.5  # uv u < 0.5 is flat (row-major texture: columns are u)
    colour, alpha = metrics.tile_render(mesh, mesh.vertices, tex, size=128)
    assert metrics.background_fraction(colour, alpha) == pytest.approx(0.5, abs=0.05)


def test_local_std_rejects_bad_input():
    with pytest.raises(ValueError, match="odd"):
        metrics.local_std(torch.rand(1, 8, 8), torch.ones(1, 8, 8), window=4)
    with pytest.raises(ValueError, match="weight"):
        metrics.local_std(torch.rand(1, 8, 8), torch.ones(1, 4, 8))


# ------------------------------------------------------------------------- whole tile
def test_tile_metrics_of_an_optimiser_and_a_result():
    cfg = ek.OptimizeConfig(group="442", guidance={"kind": "image", "target": "bird"},
                            steps=3, mesh_resolution=6, render_size=32, batch_size=1,
                            texture_size=16, augment=False)
    opt = ek.TileOptimizer(cfg)
    m0 = metrics.tile_metrics(opt)
    assert m0["valid"] and m0["rest_distance"] == pytest.approx(0.0, abs=1e-9)
    assert 0.5 < m0["isoperimetric"] <= 1.0
    assert m0["background_fraction"] > 0.95  # the initial texture is flat
    assert 0 <= m0["iou"] <= 1 and 0 <= m0["outside_target"] <= 1
    res = ek.optimize(cfg, progress=False)
    m = metrics.tile_metrics(res)
    assert m["valid"] and np.isfinite(m["loss"]) and m["rest_distance"] > 0


# ------------------------------------------------------------------------------- CLIP
def test_clip_not_available_message():
    msg = metrics.clip_available("/nonexistent/clip-folder")
    assert msg.startswith("skipped: no CLIP weights found")
    with pytest.raises(metrics.ClipUnavailableError):
        metrics.load_clip("/nonexistent/clip-folder")


def test_clip_score_with_a_tiny_random_clip(tmp_path):
    import json

    from transformers import CLIPConfig, CLIPModel, CLIPTokenizer

    from escherkit.guidance.tiny import _tiny_vocab

    vocab, merges = _tiny_vocab()
    (tmp_path / "vocab.json").write_text(json.dumps(vocab, ensure_ascii=False))
    (tmp_path / "merges.txt").write_text("#version: 0.2\n" + "\n".join(merges) + "\n")
    tok = CLIPTokenizer(str(tmp_path / "vocab.json"), str(tmp_path / "merges.txt"))
    torch.manual_seed(0)
    cfg = CLIPConfig(
        text_config={"vocab_size": len(vocab), "hidden_size": 16, "intermediate_size": 32,
                     "num_hidden_layers": 1, "num_attention_heads": 2, "projection_dim": 8,
                     "max_position_embeddings": 77, "eos_token_id": vocab["<|endoftext|>"],
                     "bos_token_id": vocab["<|startoftext|>"]},
        vision_config={"hidden_size": 16, "intermediate_size": 32, "num_hidden_layers": 1,
                       "num_attention_heads": 2, "image_size": 32, "patch_size": 8,
                       "projection_dim": 8},
        projection_dim=8)
    model = CLIPModel(cfg).eval()
    s = metrics.clip_score(torch.rand(2, 1, 40, 40), "a bird tile", model, tok)
    assert isinstance(s, float) and math.isfinite(s) and -100 <= s <= 100


# ------------------------------------------------------------------------- guidance
def test_composite_guidance_zero_at_target_on_any_plain_background():
    g = CompositeTargetGuidance("fish")
    t, m = g.resized((48, 48), 1)
    for c in (0.0, 0.3, 1.0):
        x = (m * t + (1 - m) * c).clone().requires_grad_(True)
        out = g(x)
        assert float(out.loss.detach()) < 1e-10
        assert out.diagnostics["background"] == pytest.approx(c, abs=1e-5)
    x = torch.rand(1, 1, 48, 48, requires_grad=True)
    out = g(x, torch.ones(1, 1, 48, 48))
    out.loss.backward()
    assert float(out.loss.detach()) > 1e-3 and x.grad.abs().sum() > 0
    assert 0 < out.diagnostics["iou"] < 1


# ------------------------------------------------------------------------- baselines
def test_best_circular_shift_finds_a_rolled_target():
    t, m = ImageTargetGuidance("bird").resized((32, 32), 1)
    x = torch.roll(m[0] * t[0] + (1 - m[0]) * 0.8, (3, -5), (-2, -1))
    assert best_circular_shift(x, t[0], m[0]) == (3, 27)


def test_tiled_image_runs_and_the_loss_decreases():
    res = tiled_image_baseline("bird", size=16, steps=40, lr=0.1, grid=5)
    first, last = res.history[0]["loss"], res.history[-1]["loss"]
    assert last < 0.5 * first
    assert res.tiling().shape == (80, 80, 3)
    m = tiled_image_metrics(res, size=64)
    assert m["isoperimetric"] == pytest.approx(math.pi / 4) and 0 <= m["iou"] <= 1
    assert 0 < m["outside_target"] < 1


def test_ote_config_freezes_the_geometry():
    cfg = ote_config(ek.OptimizeConfig(steps=2, mesh_resolution=6, render_size=32,
                                       batch_size=1, texture_size=16))
    opt = ek.TileOptimizer(cfg)
    theta0 = opt.embedding.theta.detach().clone()
    opt.step()
    opt.step()
    assert not cfg.optimize_geometry and torch.equal(opt.embedding.theta.detach(), theta0)


def test_prompt_only_skips_without_weights():
    res = prompt_only("penguin", model="/nonexistent/sd-folder", prompts=["a penguin"])
    assert res.skipped.startswith("skipped: no Stable Diffusion weights found (")
    assert res.images == []
    assert len(prompts_for("penguin")) == len(PROMPT_ENGINEERING) == 40
    assert all("{x}" not in p and "penguin" in p for p in prompts_for("penguin"))
