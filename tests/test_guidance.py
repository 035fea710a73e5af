"""Tests of escherkit.guidance: the protocol, SDS on a tiny random model, image targets."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from escherkit.guidance import (
    GuidanceOutput,
    ImageTargetGuidance,
    LossGuidance,
    SDSGuidance,
    WeightsNotFoundError,
    build_tiny_sd,
    load_target,
    target_names,
)
from escherkit.guidance.sds import load_textual_inversion

REPO = Path(__file__).resolve().parents[1]


# --------------------------------------------------------------------------- protocol
def test_loss_guidance_wraps_a_function():
    g = LossGuidance(lambda x: (x - 0.25).square().mean())
    x = torch.rand(2, 1, 8, 8, requires_grad=True)
    out = g(x)
    assert isinstance(out, GuidanceOutput) and out.loss.ndim == 0
    out.loss.backward()
    assert torch.allclose(x.grad, 2 * (x.detach() - 0.25) / x.numel())
    assert out.diagnostics["loss"] == pytest.approx(float(out.loss.detach()))


def test_loss_guidance_alpha_and_bad_input():
    g = LossGuidance(lambda x, a: (x * a).mean(), uses_alpha=True)
    x, a = torch.rand(1, 3, 4, 4), torch.ones(1, 1, 4, 4)
    assert float(g(x, a).loss) == pytest.approx(float(x.mean()))
    with pytest.raises(ValueError, match="alpha"):
        g(x)
    with pytest.raises(ValueError, match="one-element"):
        LossGuidance(lambda x: x.mean(dim=0))(x)
    with pytest.raises(ValueError, match=r"\(B, C, H, W\).*got \(3, 4, 4\)"):
        LossGuidance(lambda x: x.mean())(x[0])


# --------------------------------------------------------------------------- SDS
@pytest.fixture(scope="module")
def tiny_sd(tmp_path_factory):
    return build_tiny_sd(tmp_path_factory.mktemp("tiny_sd"), seed=0)


@pytest.fixture(scope="module")
def sds(tiny_sd):
    return SDSGuidance("a photo of a bird", model=tiny_sd, guidance_scale=7.5, seed=0)


def _alphas_cumprod(g):
    betas = torch.linspace(0.00085**0.5, 0.012**0.5, 1000, dtype=torch.float32) ** 2
    return torch.cumprod(1.0 - betas, dim=0)


def test_tiny_model_layout(tiny_sd, sds):
    for sub in ("unet", "vae", "text_encoder", "tokenizer", "scheduler"):
        assert (tiny_sd / sub).is_dir()
    assert (tiny_sd / "tokenizer" / "vocab.json").is_file()
    assert (tiny_sd / "tokenizer" / "merges.txt").is_file()
    assert sds.image_size == 32 and sds.dtype == torch.float32
    assert sds.text_embeddings.shape == (2, 77, 32)
    ids = sds.tokenizer("a photo of a bird").input_ids
    assert len(ids) == 7  # bos + 5 whole-word tokens + eos


@pytest.mark.parametrize("convention", ["paper", "diffusers"])
def test_sds_latent_gradient_matches_formula(sds, tiny_sd, convention):
    if convention != "paper":  # the fixture is the default: the paper's convention
        sds = SDSGuidance("a photo of a bird", model=tiny_sd, guidance_scale=7.5, seed=0,
                          guidance_convention=convention)
    torch.manual_seed(1)
    z = torch.randn(2, 4, 16, 16, requires_grad=True)
    t = torch.tensor([100, 700])
    eps = torch.randn(2, 4, 16, 16)
    out = sds.latent_loss(z, t=t, noise=eps)
    out.loss.backward()

    # By hand: forward diffusion, two separate UNet calls, CFG, w(t) = 1 - abar_t.
    abar = _alphas_cumprod(sds)[t].view(2, 1, 1, 1)
    z_t = abar.sqrt() * z.detach() + (1 - abar).sqrt() * eps
    uncond, cond = sds.text_embeddings.chunk(2)
    with torch.no_grad():
        eps_u = sds.unet(z_t, t, encoder_hidden_states=uncond.expand(2, -1, -1)).sample
        eps_c = sds.unet(z_t, t, encoder_hidden_states=cond.expand(2, -1, -1)).sample
    # the paper's e = e_p + s (e_p - e_n); diffusers' e = e_n + s (e_p - e_n)
    base = eps_c if convention == "paper" else eps_u
    eps_hat = base + 7.5 * (eps_c - eps_u)
    grad = (1 - abar) * (eps_hat - eps)

    assert torch.allclose(z.grad, grad / 2, rtol=1e-4, atol=1e-5)
    assert float(out.loss.detach()) == pytest.approx(0.5 * float(grad.square().sum()) / 2, rel=1e-4)
    assert out.diagnostics["t"] == pytest.approx(400.0)
    assert out.diagnostics["grad_norm"] == pytest.approx(float(grad.norm()), rel=1e-4)


def test_sds_seeded_draws_are_reproducible(tiny_sd):
    g1 = SDSGuidance("a bird", model=tiny_sd, seed=3)
    g2 = SDSGuidance("a bird", model=tiny_sd, seed=3)
    x = torch.rand(3, 1, 32, 32)
    o1, o2 = g1(x), g2(x)
    assert float(o1.loss) == float(o2.loss) and o1.diagnostics == o2.diagnostics
    ts = g1.sample_timesteps(500)
    assert int(ts.min()) >= g1.t_min == 20 and int(ts.max()) <= g1.t_max == 980
    assert set(o1.diagnostics) >= {"t", "grad_norm", "w"}


@pytest.mark.parametrize("channels", [1, 3])
def test_sds_gradient_reaches_images(sds, channels):
    x = torch.rand(2, channels, 24, 20, requires_grad=True)  # not the model's size: resized
    out = sds(x, alpha=torch.ones(2, 1, 24, 20))
    out.loss.backward()
    assert out.loss.ndim == 0 and torch.isfinite(out.loss)
    assert torch.isfinite(x.grad).all() and x.grad.abs().sum() > 0


def test_sds_half_precision_model(tiny_sd):
    g = SDSGuidance("a bird", model=tiny_sd, seed=0, dtype=torch.bfloat16)
    x = torch.rand(1, 1, 32, 32, requires_grad=True)
    out = g(x)
    out.loss.backward()
    assert out.loss.dtype == torch.float32 and g.unet.dtype == torch.bfloat16
    assert x.grad.dtype == torch.float32 and torch.isfinite(x.grad).all()


def test_sds_casts_text_embeddings_to_the_unet_dtype(tiny_sd):
    # some transformers versions ignore the dtype asked for: an fp32 text encoder next
    # to a bf16 UNet must still work (the context is cast to the UNet's dtype)
    g = SDSGuidance("a bird", model=tiny_sd, seed=0, dtype=torch.bfloat16)
    g.text_encoder.float()
    g.set_prompt("a fish")
    assert g.text_embeddings.dtype == torch.bfloat16
    g.text_embeddings = g.text_embeddings.float()  # set by hand: cast at the UNet call
    out = g(torch.rand(1, 1, 32, 32))
    assert torch.isfinite(out.loss)


def test_sds_guidance_convention_is_checked(tiny_sd):
    with pytest.raises(ValueError, match="guidance_convention: expected one of"):
        SDSGuidance("a bird", model=tiny_sd, guidance_convention="threestudio")


def test_sds_greyscale_equals_repeated_rgb(tiny_sd):
    grey = torch.rand(2, 1, 32, 32)
    a = SDSGuidance("a fish", model=tiny_sd, seed=5, sample_latents=False)(grey)
    b = SDSGuidance("a fish", model=tiny_sd, seed=5, sample_latents=False)(grey.repeat(1, 3, 1, 1))
    assert float(a.loss) == pytest.approx(float(b.loss), rel=1e-5)


def test_sds_grad_clip_clips(tiny_sd, sds):
    clipped = SDSGuidance("a photo of a bird", model=tiny_sd, guidance_scale=7.5, grad_clip=0.05)
    torch.manual_seed(2)
    z0, eps, t = torch.randn(1, 4, 16, 16), torch.randn(1, 4, 16, 16), torch.tensor([900])
    grads = []
    for g in (sds, clipped):
        z = z0.clone().requires_grad_(True)
        out = g.latent_loss(z, t=t, noise=eps)
        out.loss.backward()
        grads.append((z.grad, out.diagnostics))
    (free, d_free), (clip, d_clip) = grads
    assert free.abs().max() > 0.05
    assert clip.abs().max() <= 0.05 + 1e-7
    assert torch.allclose(clip, free.clamp(-0.05, 0.05))
    assert d_clip["grad_norm_clipped"] < d_clip["grad_norm"] == pytest.approx(d_free["grad_norm"])
    with pytest.raises(ValueError, match="grad_clip"):
        SDSGuidance("x", model=tiny_sd, grad_clip=-1.0)


def test_with_prompt_shares_models(sds):
    other = sds.with_prompt("a lizard")
    assert other.unet is sds.unet and other.prompt == "a lizard" and sds.prompt != "a lizard"
    assert not torch.allclose(other.text_embeddings[1], sds.text_embeddings[1])
    assert torch.allclose(other.text_embeddings[0], sds.text_embeddings[0])


def test_missing_folder_is_a_fast_clear_error(tmp_path):
    start = time.perf_counter()
    missing = tmp_path / "no_such_model"
    with pytest.raises(FileNotFoundError) as info:
        SDSGuidance("a bird", model=missing)
    assert time.perf_counter() - start < 2.0
    assert isinstance(info.value, WeightsNotFoundError)
    msg = str(info.value)
    assert str(missing) in msg and "huggingface-cli download" in msg and "HF_HOME" in msg
    (tmp_path / "half" / "unet").mkdir(parents=True)
    with pytest.raises(WeightsNotFoundError, match="lacks subfolders.*'vae'"):
        SDSGuidance("a bird", model=tmp_path / "half")


def test_fake_hub_id_offline_is_a_fast_clear_error(tmp_path):
    code = (
        "from escherkit.guidance.sds import resolve_model_folder\n"
        "resolve_model_folder('escherkit-tests/no-such-model')\n"
    )
    env = dict(os.environ, HF_HUB_OFFLINE="1", HF_HOME=str(tmp_path / "hf"))
    start = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, "-c", code], env=env, cwd=REPO, capture_output=True, text=True, timeout=60
    )
    assert time.perf_counter() - start < 30
    assert proc.returncode != 0
    err = proc.stderr
    assert "WeightsNotFoundError" in err
    assert "huggingface-cli download escherkit-tests/no-such-model" in err
    assert str(tmp_path / "hf") in err  # the cache that was searched
    assert err.count('File "') <= 4, err  # a short traceback, no chained exceptions


def test_textual_inversion_token(tmp_path, tiny_sd):
    from safetensors.torch import save_file

    gen = torch.Generator().manual_seed(0)
    paths = []
    for k in range(2):
        p = tmp_path / f"cat{k}.safetensors"
        save_file({"<my-cat>": torch.randn(32, generator=gen)}, str(p))
        paths.append(p)
    prompt = "a photo of <my-cat>"
    g0 = SDSGuidance(prompt, model=tiny_sd, textual_inversion=paths[0])
    g1 = SDSGuidance(prompt, model=tiny_sd, textual_inversion=paths[1])

    ids = g0.tokenizer("<my-cat>", add_special_tokens=False).input_ids
    assert len(ids) == 1 and ids[0] == len(g0.tokenizer) - 1
    row = g0.text_encoder.get_input_embeddings().weight[ids[0]]
    from safetensors.torch import load_file

    assert torch.allclose(row, load_file(str(paths[0]))["<my-cat>"])
    # The learned vector enters the prompt's embedding; the empty prompt is untouched.
    assert not torch.allclose(g0.text_embeddings[1], g1.text_embeddings[1])
    assert torch.allclose(g0.text_embeddings[0], g1.text_embeddings[0])
    assert not torch.allclose(g0.encode_prompt("a photo of <my-cat>"), g0.encode_prompt("a photo"))


def test_textual_inversion_multi_vector_and_bad_width(tmp_path, tiny_sd):
    p = tmp_path / "tiger.pt"
    torch.save({"string_to_param": {"*": torch.randn(2, 32)}, "name": "<tiger>"}, p)
    g = SDSGuidance("a <tiger> tile", model=tiny_sd, textual_inversion=[p])
    assert g.concepts == {"<tiger>": ["<tiger>", "<tiger>_1"]}
    ids = g.tokenizer(g._expand("a <tiger>")).input_ids
    assert g.tokenizer.convert_tokens_to_ids(["<tiger>", "<tiger>_1"]) == ids[2:4]
    bad = tmp_path / "bad.pt"
    torch.save({"<bad>": torch.randn(7)}, bad)
    with pytest.raises(ValueError, match=r"expected embeddings of shape \(n, 32\), got \(1, 7\)"):
        load_textual_inversion(bad, g.tokenizer, g.text_encoder)


# --------------------------------------------------------------------------- image target
@pytest.fixture(scope="module")
def bird():
    return ImageTargetGuidance("bird")


def test_shipped_targets():
    from scipy import ndimage

    assert target_names() == ["bird", "fish", "lizard"]
    for name in target_names():
        image, mask = load_target(name)
        # the drawings are grey: read as one channel (the same pixels)
        assert image.shape == (1, 256, 256) and mask.shape == (1, 256, 256)
        hard = mask[0].numpy() > 0.5
        assert 0.35 < hard.mean() < 0.65
        assert ndimage.label(hard)[1] == 1
        inside = image[0][mask[0] > 0.99]
        assert inside.std() > 0.05  # an interior drawing for the texture term


def test_exact_render_gives_zero_loss(bird):
    target, mask = bird.resized((64, 64), 3)
    out = bird(target.clone(), mask.clone())
    assert float(out.loss) == pytest.approx(0.0, abs=1e-6)
    assert out.diagnostics["iou"] == 1.0
    grey, _ = bird.resized((64, 64), 1)
    assert float(bird(grey, mask).loss) == pytest.approx(0.0, abs=1e-6)


def test_shifted_mask_costs_more(bird):
    target, mask = bird.resized((64, 64), 1)
    losses, ious = [], []
    for shift in (0, 3, 10):
        alpha = torch.roll(mask, shifts=shift, dims=-1)
        out = bird(target, alpha)
        losses.append(out.diagnostics["silhouette"])
        ious.append(out.diagnostics["iou"])
    assert losses[0] < losses[1] < losses[2]
    assert ious[0] == 1.0 > ious[1] > ious[2]


def test_background_colour_does_not_matter(bird):
    target, mask = bird.resized((64, 64), 3)
    alpha = (torch.roll(mask, 2, dims=-2) > 0.5).float()  # a hard, slightly wrong silhouette
    texture = torch.rand(1, 3, 64, 64, generator=torch.Generator().manual_seed(0))
    losses = []
    for background in (torch.zeros(1, 3, 1, 1), torch.ones(1, 3, 1, 1), torch.rand(1, 3, 64, 64)):
        render = alpha * texture + (1 - alpha) * background
        losses.append(float(bird(render, alpha).loss))
    assert losses[0] == pytest.approx(losses[1], abs=1e-7)
    assert losses[0] == pytest.approx(losses[2], abs=1e-7)


def test_gradient_on_alpha_points_inward(bird):
    target, mask = bird.resized((48, 48), 1)
    alpha = torch.full((1, 1, 48, 48), 0.3, requires_grad=True)
    out = bird(target, alpha)
    out.loss.backward()
    g = alpha.grad
    assert torch.isfinite(g).all()
    assert g[mask > 0.99].mean() < 0 < g[mask < 0.01].mean()
    with torch.no_grad():
        grown = (alpha + 0.2 * (mask > 0.5)).clamp(0, 1)
        assert float(bird(target, grown).loss) < float(out.loss)


def test_gradcheck_float64():
    gen = torch.Generator().manual_seed(0)
    target = torch.rand(1, 10, 10, generator=gen, dtype=torch.float64)
    mask = torch.zeros(10, 10, dtype=torch.float64)
    mask[2:8, 3:9] = 1.0
    x = torch.rand(1, 1, 10, 10, generator=gen, dtype=torch.float64, requires_grad=True)
    a = torch.rand(1, 1, 10, 10, generator=gen, dtype=torch.float64, requires_grad=True)
    g = ImageTargetGuidance(target, mask=mask, blur_sigmas=(0.1,))
    assert torch.autograd.gradcheck(lambda x: g(x, a.detach()).loss, (x,), fast_mode=True)
    g_sil = ImageTargetGuidance(target, mask=mask, texture_weight=0.0, blur_sigmas=(0.1,))
    assert torch.autograd.gradcheck(lambda a: g_sil(x.detach(), a).loss, (a,), fast_mode=True)


def test_mask_from_png_without_alpha(tmp_path):
    im = Image.new("L", (40, 40), 255)
    im.paste(30, (10, 10, 30, 25))
    path = tmp_path / "drawing.png"
    im.save(path)
    image, mask = load_target(path)
    assert image.shape == (1, 40, 40)
    assert mask.sum() == 20 * 15 and mask[0, 10:25, 10:30].all()
    g = ImageTargetGuidance(str(path))
    rgba = torch.cat([torch.rand(3, 40, 40), torch.from_numpy(np.asarray(mask))], dim=0)
    assert torch.equal(ImageTargetGuidance(rgba).mask, mask)
    assert torch.equal(g.mask, mask)


def test_bad_input_raises(bird):
    x, a = torch.rand(1, 3, 16, 16), torch.rand(1, 1, 16, 16)
    with pytest.raises(
        ValueError, match=r"expected images of shape \(B, C, H, W\).*got \(3, 16, 16\)"
    ):
        bird(x[0], a)
    with pytest.raises(
        ValueError, match=r"expected alpha of shape \(1, 1, 16, 16\), got \(1, 1, 8, 8\)"
    ):
        bird(x, a[..., :8, :8])
    with pytest.raises(ValueError, match="needs alpha"):
        bird(x)
    with pytest.raises(ValueError, match=r"\(H, W\) or \(C, H, W\).*got \(1, 1, 8, 8\)"):
        ImageTargetGuidance(torch.rand(1, 1, 8, 8))
    with pytest.raises(ValueError, match="mask is empty"):
        ImageTargetGuidance(torch.rand(8, 8), mask=torch.zeros(8, 8))
    with pytest.raises(ValueError, match=r"expected mask of shape \(1, 8, 8\)"):
        ImageTargetGuidance(torch.rand(8, 8), mask=torch.ones(9, 9))
    with pytest.raises(ValueError, match="bird"):
        load_target("no-such-target")
