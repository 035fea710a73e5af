"""A tiny, randomly initialised Stable Diffusion folder for tests and notebooks.

The folder has the layout of a real Stable Diffusion checkpoint on the Hugging
Face hub (``model_index.json``, ``unet/``, ``vae/``, ``text_encoder/``,
``tokenizer/``, ``scheduler/``), so ``SDSGuidance(model=path)`` runs the same
loading code as for ``stabilityai/stable-diffusion-2-1-base``. Its outputs are
meaningless; it exists so that the SDS maths and plumbing can be tested on a
CPU in seconds and without internet.
"""

from __future__ import annotations

import json
from pathlib import Path

import torch

from .._optional import require

__all__ = ["build_tiny_sd", "bytes_to_unicode"]

_BOS = "<|startoftext|>"
_EOS = "<|endoftext|>"
_WORDS = (
    "a photo of an the tile bird fish lizard cat dog escher tiling drawing "
    "black white grey greyscale pattern"
).split()


def bytes_to_unicode() -> dict[int, str]:
    """Byte-level BPE alphabet: a reversible map from the 256 bytes to printable characters.

    Printable Latin-1 bytes map to themselves; the others (control characters,
    space, ...) are shifted to code points from 256 on, as in GPT-2 and CLIP.

    Returns
    -------
    dict[int, str]
        byte value (0..255) -> one unicode character.
    """
    keep = (
        list(range(ord("!"), ord("~") + 1))
        + list(range(ord("\xa1"), ord("\xac") + 1))
        + list(range(ord("\xae"), ord("\xff") + 1))
    )
    table = {}
    shift = 0
    for b in range(256):
        if b in keep:
            table[b] = chr(b)
        else:
            table[b] = chr(256 + shift)
            shift += 1
    return table


def _tiny_vocab(words=_WORDS) -> tuple[dict[str, int], list[str]]:
    """Build a CLIP-style vocabulary and merge list that spell out ``words`` in whole tokens.

    Each byte has two tokens (``"a"`` inside a word, ``"a</w>"`` at its end);
    the merges join characters left to right, so every word of ``words``
    becomes one token.

    Returns
    -------
    vocab : dict[str, int]
        token -> id; ids are contiguous from 0, the two special tokens last.
    merges : list[str]
        ``"left right"`` pairs in priority order.
    """
    alphabet = list(bytes_to_unicode().values())
    tokens = alphabet + [c + "</w>" for c in alphabet]
    merges: list[str] = []
    for word in words:
        symbols = list(word[:-1]) + [word[-1] + "</w>"]
        while len(symbols) > 1:
            pair = f"{symbols[0]} {symbols[1]}"
            merged = symbols[0] + symbols[1]
            if pair not in merges:
                merges.append(pair)
                tokens.append(merged)
            symbols = [merged] + symbols[2:]
    tokens = list(dict.fromkeys(tokens)) + [_BOS, _EOS]
    return {tok: i for i, tok in enumerate(tokens)}, merges


def build_tiny_sd(path, seed: int = 0, sample_size: int = 16) -> Path:
    """Write a tiny, randomly initialised Stable Diffusion model folder.

    Parameters
    ----------
    path : str or os.PathLike
        Folder to write (created if missing; existing files are overwritten).
    seed : int, default 0
        Seed of the random initialisation; the same seed gives the same weights.
    sample_size : int, default 16
        Latent side of the UNet. The VAE halves the resolution once, so the
        model works on images of ``2 * sample_size`` pixels a side.

    Returns
    -------
    pathlib.Path
        The folder, loadable with ``SDSGuidance(prompt, model=path)``.

    Notes
    -----
    Components: ``UNet2DConditionModel`` with ``block_out_channels=(32, 64)``,
    one layer per block and ``cross_attention_dim=32``; a two-level
    ``AutoencoderKL`` with 4 latent channels; a 2-layer ``CLIPTextModel`` of
    width 32 with 77 positions; a ``CLIPTokenizer`` from a byte-level BPE
    vocabulary made here (``vocab.json`` + ``merges.txt``); a ``DDPMScheduler``
    with Stable Diffusion's ``scaled_linear`` betas.
    """
    require("diffusers", extra="sds", purpose="build_tiny_sd")
    require("transformers", extra="sds", purpose="build_tiny_sd")
    root = Path(path)
    root.mkdir(parents=True, exist_ok=True)
    vocab = _write_tokenizer(root / "tokenizer")  # 1. the tokenizer
    with torch.random.fork_rng(devices=[]):  # 2. models, from one seed in a fixed order
        torch.manual_seed(seed)
        models = _tiny_models(vocab, sample_size)
    for name, model in models.items():  # 3. saved in the hub layout
        model.save_pretrained(root / name)
    index = {
        "_class_name": "StableDiffusionPipeline",
        "_diffusers_version": _diffusers_version(),
        "feature_extractor": [None, None],
        "requires_safety_checker": False,
        "safety_checker": [None, None],
        "scheduler": ["diffusers", "DDPMScheduler"],
        "text_encoder": ["transformers", "CLIPTextModel"],
        "tokenizer": ["transformers", "CLIPTokenizer"],
        "unet": ["diffusers", "UNet2DConditionModel"],
        "vae": ["diffusers", "AutoencoderKL"],
    }
    (root / "model_index.json").write_text(json.dumps(index, indent=2), encoding="utf-8")
    return root


def _write_tokenizer(tok_dir: Path) -> dict:
    """vocab.json + merges.txt written here, then loaded and saved back so that the folder
    also holds the tokenizer's own config files; returns the vocabulary."""
    from transformers import CLIPTokenizer

    vocab, merges = _tiny_vocab()
    tok_dir.mkdir(exist_ok=True)
    (tok_dir / "vocab.json").write_text(json.dumps(vocab, ensure_ascii=False), encoding="utf-8")
    (tok_dir / "merges.txt").write_text(
        "#version: 0.2\n" + "\n".join(merges) + "\n", encoding="utf-8"
    )
    tokenizer = CLIPTokenizer.from_pretrained(tok_dir, model_max_length=77)
    tokenizer.save_pretrained(tok_dir)
    return vocab


def _tiny_models(vocab: dict, sample_size: int) -> dict:
    """The text encoder, UNet, VAE and scheduler, by their folder names (the order of
    initialisation is fixed: the weights depend on it)."""
    from diffusers import AutoencoderKL, DDPMScheduler, UNet2DConditionModel
    from transformers import CLIPTextConfig, CLIPTextModel

    text_encoder = CLIPTextModel(CLIPTextConfig(
        vocab_size=len(vocab), hidden_size=32, intermediate_size=37, num_hidden_layers=2,
        num_attention_heads=4, max_position_embeddings=77, projection_dim=32,
        bos_token_id=vocab[_BOS], eos_token_id=vocab[_EOS], pad_token_id=vocab[_EOS]))
    unet = UNet2DConditionModel(
        sample_size=sample_size, in_channels=4, out_channels=4, block_out_channels=(32, 64),
        layers_per_block=1, down_block_types=("DownBlock2D", "CrossAttnDownBlock2D"),
        up_block_types=("CrossAttnUpBlock2D", "UpBlock2D"), cross_attention_dim=32,
        attention_head_dim=8, norm_num_groups=32)
    vae = AutoencoderKL(
        in_channels=3, out_channels=3,
        down_block_types=("DownEncoderBlock2D", "DownEncoderBlock2D"),
        up_block_types=("UpDecoderBlock2D", "UpDecoderBlock2D"), block_out_channels=(32, 64),
        layers_per_block=1, latent_channels=4, norm_num_groups=32,
        sample_size=2 * sample_size)
    scheduler = DDPMScheduler(
        num_train_timesteps=1000, beta_start=0.00085, beta_end=0.012,
        beta_schedule="scaled_linear", clip_sample=False, prediction_type="epsilon")
    return {"text_encoder": text_encoder, "unet": unet, "vae": vae, "scheduler": scheduler}


def _diffusers_version() -> str:
    return require("diffusers", extra="sds").__version__
