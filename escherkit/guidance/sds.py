"""Score Distillation Sampling (SDS) with Stable Diffusion through diffusers.

Score Distillation Sampling (Poole et al., "DreamFusion", 2022) turns a frozen
text-to-image diffusion model into a loss on images. For a render ``x`` with
latents ``z = E(x)``, a timestep ``t`` and noise ``eps``, the SDS gradient on the
latents is (DreamFusion Eq. 3)::

    grad_z = w(t) * (eps_hat(z_t; y, t) - eps),   z_t = sqrt(abar_t) z + sqrt(1 - abar_t) eps

and no gradient through the UNet. Classifier-free guidance has two conventions:

- ``"paper"`` (default): ``eps_hat = eps_c + s (eps_c - eps_u)``, the paper's
  ``e = e_p + alpha (e_p - e_n)`` (Generative Escher Meshes, Sec. 4, ``alpha = 100``)
  and threestudio's stable-diffusion guidance;
- ``"diffusers"``: ``eps_hat = eps_u + s (eps_c - eps_u)``, the convention of the
  diffusers pipelines and of DreamFusion's paper.

They differ only in the scale: ``"diffusers"`` with ``s + 1`` is ``"paper"`` with ``s``.
The paper uses ``s = 100``, an empty negative prompt and greyscale renders.
"""

from __future__ import annotations

import copy
import os
from collections.abc import Sequence
from pathlib import Path

import torch
import torch.nn.functional as F

from .._optional import require
from .base import Guidance, GuidanceOutput, check_images

__all__ = [
    "SDSGuidance",
    "WeightsNotFoundError",
    "load_textual_inversion",
    "resolve_model_folder",
]

DEFAULT_MODEL = "stabilityai/stable-diffusion-2-1-base"
COMPONENTS = ("unet", "vae", "text_encoder", "tokenizer", "scheduler")
#: Forms of classifier-free guidance (see the module docstring).
GUIDANCE_CONVENTIONS = ("paper", "diffusers")


class WeightsNotFoundError(FileNotFoundError):
    """Stable Diffusion weights are not on this machine (and were not to be downloaded).

    ``cli_message`` says the same in the command line's terms (``--model``,
    ``--allow-download``)."""

    def __init__(self, model: str, detail: str):
        super().__init__(_missing_message(model, detail))
        self.cli_message = _missing_message(model, detail, cli=True)


def _hf_cache() -> str:
    from huggingface_hub import constants

    return str(constants.HF_HUB_CACHE)


def _missing_message(model: str, detail: str, cli: bool = False) -> str:
    hub_id = model if _looks_like_hub_id(model) else DEFAULT_MODEL
    name, never, folder, download = (
        ("--model", "without --allow-download nothing is downloaded", "give --model <folder>",
         "add --allow-download to download now (needs internet)") if cli else
        ("model=", "local_files_only=True never downloads", "pass model=<folder>",
         "pass local_files_only=False to download now (needs internet)"))
    return (
        f"Stable Diffusion weights for {name}{' ' if cli else ''}{model!r} were not found: "
        f"{detail}.\n"
        f"Looked for a local folder with subfolders {', '.join(COMPONENTS)} and for the "
        f"Hugging Face cache at {_hf_cache()} ({never}).\n"
        "To provide them, do one of:\n"
        f"  - on a machine with internet run `huggingface-cli download {hub_id}` "
        f"(or `hf download {hub_id}`), then copy its cache folder (HF_HOME, by default "
        "~/.cache/huggingface) here, or point HF_HOME at a copy;\n"
        f"  - {folder} holding a diffusers Stable Diffusion checkpoint "
        "(e.g. written by StableDiffusionPipeline.save_pretrained(folder));\n"
        f"  - {download};\n"
        "  - for tests, escherkit.guidance.build_tiny_sd(folder) writes a tiny random model."
    )


def _looks_like_hub_id(model: str) -> bool:
    parts = model.split("/")
    return (
        len(parts) <= 2
        and all(parts)
        and not model.startswith((".", "~"))
        and not os.path.isabs(model)
        and "\\" not in model
    )


def resolve_model_folder(model: str | os.PathLike, local_files_only: bool = True) -> str:
    """Find the folder of a Stable Diffusion checkpoint, or fail at once with advice.

    Parameters
    ----------
    model : str or os.PathLike
        A local folder in the diffusers layout, or a hub id such as
        ``"stabilityai/stable-diffusion-2-1-base"``.
    local_files_only : bool, default True
        If True a hub id must already be in the Hugging Face cache. If False a
        hub id is returned unchanged and diffusers downloads what is missing.

    Returns
    -------
    str
        A folder with the subfolders ``unet``, ``vae``, ``text_encoder``,
        ``tokenizer`` and ``scheduler`` (or the hub id, when downloading).

    Raises
    ------
    WeightsNotFoundError
        A ``FileNotFoundError`` whose message says what was looked for and how to
        provide the weights.
    """
    name = os.fspath(model)
    path = Path(name).expanduser()
    if path.is_dir():
        missing = [c for c in COMPONENTS if not (path / c).is_dir()]
        if missing:
            raise WeightsNotFoundError(name, f"folder {path} lacks subfolders {missing}")
        return str(path)
    if not _looks_like_hub_id(name):
        raise WeightsNotFoundError(name, f"no folder {path}")
    if not local_files_only:
        return name
    require("huggingface_hub", extra="sds", purpose="finding Stable Diffusion weights")
    from huggingface_hub import snapshot_download
    from huggingface_hub.errors import HFValidationError

    try:
        folder = snapshot_download(name, local_files_only=True)
    except (OSError, HFValidationError) as exc:
        detail = f"no folder {path}, and the hub id is not in the cache ({type(exc).__name__})"
        raise WeightsNotFoundError(name, detail) from None
    return resolve_model_folder(folder, local_files_only=True)


def _read_embedding_file(path: Path) -> dict:
    if path.suffix == ".safetensors":
        from safetensors.torch import load_file

        return load_file(str(path))
    return torch.load(str(path), map_location="cpu", weights_only=True)


def load_textual_inversion(
    path: str | os.PathLike,
    tokenizer,
    text_encoder,
    token: str | None = None,
) -> list[str]:
    """Add a learned textual-inversion concept to a tokenizer and a text encoder.

    Parameters
    ----------
    path : str or os.PathLike
        ``.safetensors``, ``.bin`` or ``.pt`` file in one of the common layouts:
        ``{token: (D,) or (n, D) tensor}`` (diffusers' ``learned_embeds``),
        ``{"string_to_param": {"*": (n, D)}, "name": ...}`` (Automatic1111), or
        ``{"emb_params": (n, D)}``.
    tokenizer : transformers.CLIPTokenizer
        Gains the new token(s).
    text_encoder : transformers.CLIPTextModel
        Its input embedding table grows by ``n`` rows holding the vectors.
    token : str, optional
        Token to use in prompts; by default the file's own key, its ``name``, or
        the file name without suffix in angle brackets (``<stem>``).

    Returns
    -------
    list[str]
        The tokens added: ``[token]`` for one vector, ``[token, token_1, ...]``
        for ``n`` vectors (a prompt naming ``token`` must then name all of them;
        :class:`SDSGuidance` expands it).

    Raises
    ------
    ValueError
        Unknown layout, an embedding width that differs from the text encoder's
        (expected vs got), or a token the tokenizer already has.
    """
    require("tokenizers", extra="sds", purpose="textual inversion")
    from tokenizers import AddedToken

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"textual inversion file not found: {path}")
    data = _read_embedding_file(path)
    if "string_to_param" in data:
        vectors = data["string_to_param"]["*"]
        file_token = data.get("name")
    elif "emb_params" in data:
        vectors, file_token = data["emb_params"], None
    elif len(data) == 1:
        file_token, vectors = next(iter(data.items()))
    else:
        raise ValueError(
            f"{path}: expected {{token: tensor}}, {{'string_to_param': ...}} or "
            f"{{'emb_params': ...}}, got keys {sorted(data)[:5]}"
        )
    token = token or (file_token if isinstance(file_token, str) else None) or f"<{path.stem}>"
    vectors = torch.as_tensor(vectors).detach()
    if vectors.ndim == 1:
        vectors = vectors[None]
    table = text_encoder.get_input_embeddings()
    if vectors.ndim != 2 or vectors.shape[1] != table.weight.shape[1]:
        raise ValueError(
            f"{path}: expected embeddings of shape (n, {table.weight.shape[1]}), "
            f"got {tuple(vectors.shape)}"
        )
    tokens = [token] + [f"{token}_{i}" for i in range(1, vectors.shape[0])]
    known = [t for t in tokens if t in tokenizer.get_vocab()]
    if known:
        raise ValueError(f"the tokenizer already has tokens {known}; pass another token=")
    tokenizer.add_tokens([AddedToken(t, normalized=False) for t in tokens])
    ids = tokenizer.convert_tokens_to_ids(tokens)
    text_encoder.resize_token_embeddings(len(tokenizer), mean_resizing=False)
    table = text_encoder.get_input_embeddings()
    with torch.no_grad():
        table.weight[ids] = vectors.to(table.weight)
    return tokens


class SDSGuidance(Guidance):
    """Score Distillation Sampling loss from a Stable Diffusion checkpoint.

    Parameters
    ----------
    prompt : str
        Text the renders should match.
    model : str or os.PathLike, default "stabilityai/stable-diffusion-2-1-base"
        Hub id or local folder in the diffusers layout (see :func:`build_tiny_sd`).
    negative_prompt : str, default ""
        Prompt of the unconditional branch of classifier-free guidance.
    guidance_scale : float, default 100.0
        ``s`` of classifier-free guidance; the paper uses 100.
    guidance_convention : {"paper", "diffusers"}, default "paper"
        ``"paper"``: ``eps_hat = eps_c + s (eps_c - eps_u)`` (the paper, threestudio);
        ``"diffusers"``: ``eps_hat = eps_u + s (eps_c - eps_u)`` (diffusers' pipelines).
    t_range : (float, float), default (0.02, 0.98)
        Timesteps are drawn uniformly among the integers in
        ``[t_range[0] * T, t_range[1] * T]``, ``T`` the number of training steps.
    grad_clip : float, optional
        If set, the SDS gradient is clamped elementwise to ``[-grad_clip, grad_clip]``.
    device : str or torch.device, optional
        Defaults to CUDA when available, else CPU.
    dtype : torch.dtype, optional
        Model dtype; defaults to float16 on CUDA and float32 elsewhere.
    local_files_only : bool, default True
        Never download; missing weights raise :class:`WeightsNotFoundError` at once.
    textual_inversion : path or sequence of paths, optional
        Learned concept embeddings (see :func:`load_textual_inversion`); their
        tokens (e.g. ``"<my-cat>"``) may then appear in the prompts.
    seed : int, optional
        Seed of the generator that draws ``t``, the noise and the VAE sample.
    generator : torch.Generator, optional
        Use this generator instead (its device must be ``device``).
    sample_latents : bool, default True
        Encode with a sample of the VAE posterior (True) or with its mean.

    Notes
    -----
    Call contract: ``images`` (B, C, H, W) float in [0, 1], C in {1, 3}; ``alpha``
    is ignored. The returned loss is a surrogate whose gradient with respect to
    the latents of sample ``b`` is ``grad_b / B``, i.e. the batch mean of the
    SDS gradients; it flows to ``images`` through the VAE encoder. Its value is
    ``0.5 * ||grad||^2 / B`` and is not meaningful as an objective.
    """

    def __init__(
        self,
        prompt: str,
        model: str | os.PathLike = DEFAULT_MODEL,
        negative_prompt: str = "",
        guidance_scale: float = 100.0,
        t_range: tuple[float, float] = (0.02, 0.98),
        grad_clip: float | None = None,
        device: str | torch.device | None = None,
        dtype: torch.dtype | None = None,
        local_files_only: bool = True,
        textual_inversion: str | os.PathLike | Sequence[str | os.PathLike] | None = None,
        seed: int | None = None,
        generator: torch.Generator | None = None,
        sample_latents: bool = True,
        guidance_convention: str = "paper",
    ):
        if guidance_convention not in GUIDANCE_CONVENTIONS:
            raise ValueError(f"guidance_convention: expected one of {GUIDANCE_CONVENTIONS}, "
                             f"got {guidance_convention!r}")
        self.guidance_convention = guidance_convention
        if not 0.0 <= t_range[0] <= t_range[1] <= 1.0:
            raise ValueError(f"expected 0 <= t_range[0] <= t_range[1] <= 1, got {t_range}")
        if grad_clip is not None and grad_clip <= 0:
            raise ValueError(f"expected grad_clip > 0 or None, got {grad_clip}")
        self.device = torch.device(
            device if device is not None else ("cuda" if torch.cuda.is_available() else "cpu")
        )
        self.dtype = dtype or (torch.float16 if self.device.type == "cuda" else torch.float32)
        self.guidance_scale = float(guidance_scale)
        self.grad_clip = grad_clip
        self.sample_latents = sample_latents
        self.model = os.fspath(model)

        # 1. Weights: resolve the folder first so that missing weights fail fast.
        folder = resolve_model_folder(model, local_files_only=local_files_only)
        self._load(folder, local_files_only)

        # 2. Optional learned concepts, before any prompt is encoded.
        self.concepts: dict[str, list[str]] = {}
        if textual_inversion is not None:
            paths = (
                [textual_inversion]
                if isinstance(textual_inversion, (str, os.PathLike))
                else list(textual_inversion)
            )
            for p in paths:
                tokens = load_textual_inversion(p, self.tokenizer, self.text_encoder)
                self.concepts[tokens[0]] = tokens

        # 3. Timestep range, noise schedule, randomness.
        T = self.scheduler.config.num_train_timesteps
        self.t_max = min(int(round(t_range[1] * T)), T - 1)
        self.t_min = min(int(round(t_range[0] * T)), self.t_max)
        self.alphas_cumprod = self.scheduler.alphas_cumprod.to(self.device, torch.float32)
        if generator is None:
            generator = torch.Generator(self.device)
            if seed is None:
                generator.seed()
            else:
                generator.manual_seed(seed)
        self.generator = generator

        # 4. Text embeddings, rows (uncond, cond), each (1, L, D).
        self.set_prompt(prompt, negative_prompt)

    # ------------------------------------------------------------------ loading
    def _load(self, folder: str, local_files_only: bool) -> None:
        require("diffusers", extra="sds", purpose="SDS guidance")
        require("transformers", extra="sds", purpose="SDS guidance")
        from diffusers import AutoencoderKL, DDPMScheduler, UNet2DConditionModel
        from transformers import CLIPTextModel, CLIPTokenizer

        common = {"local_files_only": local_files_only}
        try:
            self.tokenizer = CLIPTokenizer.from_pretrained(folder, subfolder="tokenizer", **common)
            self.text_encoder = CLIPTextModel.from_pretrained(
                folder, subfolder="text_encoder", dtype=self.dtype, **common
            )
            self.unet = UNet2DConditionModel.from_pretrained(
                folder, subfolder="unet", torch_dtype=self.dtype, low_cpu_mem_usage=False, **common
            )
            self.vae = AutoencoderKL.from_pretrained(
                folder, subfolder="vae", torch_dtype=self.dtype, low_cpu_mem_usage=False, **common
            )
            self.scheduler = DDPMScheduler.from_pretrained(folder, subfolder="scheduler", **common)
        except OSError as exc:
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise WeightsNotFoundError(self.model, first) from None
        for module in (self.text_encoder, self.unet, self.vae):
            module.to(self.device).eval().requires_grad_(False)
        self.vae_scale_factor = 2 ** (len(self.vae.config.block_out_channels) - 1)
        self.image_size = int(self.unet.config.sample_size) * self.vae_scale_factor
        self.latent_scale = float(self.vae.config.scaling_factor)

    # ------------------------------------------------------------------ prompts
    def _expand(self, prompt: str) -> str:
        for token, tokens in self.concepts.items():
            prompt = prompt.replace(token, " ".join(tokens))
        return prompt

    @torch.no_grad()
    def encode_prompt(self, prompt: str) -> torch.Tensor:
        """Text embedding of one prompt.

        Returns
        -------
        torch.Tensor
            (1, L, D) in the model dtype, ``L = tokenizer.model_max_length``.
        """
        ids = self.tokenizer(
            self._expand(prompt),
            padding="max_length",
            max_length=self.tokenizer.model_max_length,
            truncation=True,
            return_tensors="pt",
        ).input_ids.to(self.device)
        return self.text_encoder(ids)[0]

    def set_prompt(self, prompt: str, negative_prompt: str = "") -> None:
        """Encode new prompts; sets ``text_embeddings`` (2, L, D) = (uncond, cond), in the
        UNet's dtype (the text encoder's output dtype may differ: some transformers
        versions ignore the requested dtype)."""
        self.prompt, self.negative_prompt = prompt, negative_prompt
        self.text_embeddings = torch.cat(
            [self.encode_prompt(negative_prompt), self.encode_prompt(prompt)]
        ).to(self.unet.dtype)

    def with_prompt(self, prompt: str, negative_prompt: str | None = None) -> SDSGuidance:
        """A guidance for another prompt that shares this one's models and generator."""
        other = copy.copy(self)
        negative = self.negative_prompt if negative_prompt is None else negative_prompt
        other.set_prompt(prompt, negative)
        return other

    # ------------------------------------------------------------------ steps
    def encode_images(self, images: torch.Tensor) -> torch.Tensor:
        """Latents ``z`` of renders, differentiable with respect to ``images``.

        Parameters
        ----------
        images : torch.Tensor
            (B, C, H, W) float in [0, 1], C in {1, 3}.

        Returns
        -------
        torch.Tensor
            (B, 4, h, w) in the model dtype, ``h = w = image_size / vae_scale_factor``.
        """
        check_images(images)
        x = images.to(self.device, torch.float32)
        # 1. Greyscale renders become RGB by repeating the channel.
        if x.shape[1] == 1:
            x = x.expand(-1, 3, -1, -1)
        # 2. Resize to the model's resolution (512 for SD 2.1 base), in float32.
        s = self.image_size
        if x.shape[-2:] != (s, s):
            x = F.interpolate(x, size=(s, s), mode="bilinear", align_corners=False, antialias=True)
        # 3. [0, 1] -> [-1, 1], then z = scaling_factor * E(x).
        posterior = self.vae.encode((2.0 * x - 1.0).to(self.dtype)).latent_dist
        z = posterior.sample(self.generator) if self.sample_latents else posterior.mean
        return z * self.latent_scale

    def sample_timesteps(self, batch: int) -> torch.Tensor:
        """Integer timesteps ``t ~ U{t_min, ..., t_max}``, shape (B,), int64."""
        return torch.randint(
            self.t_min, self.t_max + 1, (batch,), generator=self.generator, device=self.device
        )

    @torch.no_grad()
    def predict_noise(self, z_t: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """Classifier-free guided noise prediction: ``eps_c + s (eps_c - eps_u)``
        (``guidance_convention="paper"``) or ``eps_u + s (eps_c - eps_u)`` ("diffusers").

        Parameters
        ----------
        z_t : torch.Tensor
            (B, 4, h, w) noisy latents.
        t : torch.Tensor
            (B,) int64 timesteps.

        Returns
        -------
        torch.Tensor
            (B, 4, h, w) float32. For a v-prediction model the velocity is turned
            into noise, ``eps = sqrt(abar) v + sqrt(1 - abar) z_t``.
        """
        b = z_t.shape[0]
        uncond, cond = self.text_embeddings.chunk(2)
        context = torch.cat([uncond.expand(b, -1, -1), cond.expand(b, -1, -1)])
        context = context.to(self.device, self.unet.dtype)
        out = self.unet(
            torch.cat([z_t, z_t]).to(self.dtype),
            torch.cat([t, t]),
            encoder_hidden_states=context,
        ).sample.float()
        if self.scheduler.config.prediction_type == "v_prediction":
            abar = self.alphas_cumprod[torch.cat([t, t])].view(-1, 1, 1, 1)
            out = abar.sqrt() * out + (1 - abar).sqrt() * torch.cat([z_t, z_t]).float()
        eps_u, eps_c = out.chunk(2)
        base = eps_c if self.guidance_convention == "paper" else eps_u
        return base + self.guidance_scale * (eps_c - eps_u)

    def latent_loss(
        self,
        z: torch.Tensor,
        t: torch.Tensor | None = None,
        noise: torch.Tensor | None = None,
    ) -> GuidanceOutput:
        """SDS surrogate loss on latents.

        Parameters
        ----------
        z : torch.Tensor
            (B, 4, h, w) latents, typically from :meth:`encode_images`.
        t : torch.Tensor, optional
            (B,) int64 timesteps; drawn with :meth:`sample_timesteps` if omitted.
        noise : torch.Tensor, optional
            (B, 4, h, w) noise ``eps``; drawn from N(0, I) if omitted.

        Returns
        -------
        GuidanceOutput
            ``loss = 0.5 * ||z - stopgrad(z - grad)||^2 / B`` and diagnostics
            ``t`` (mean timestep), ``w`` (mean weight), ``grad_norm`` (before
            clipping) and ``grad_norm_clipped``.
        """
        b = z.shape[0]
        # 4. t ~ U[t_min, t_max], eps ~ N(0, I).
        if t is None:
            t = self.sample_timesteps(b)
        t = torch.as_tensor(t, device=self.device).long().reshape(b)
        if noise is None:
            noise = torch.randn(z.shape, generator=self.generator, device=self.device)
        noise = noise.to(self.device, torch.float32)
        # 5. z_t = sqrt(abar_t) z + sqrt(1 - abar_t) eps (forward diffusion, no grad).
        z_t = self.scheduler.add_noise(z.detach().float(), noise, t)
        # 6. eps_hat with classifier-free guidance, no grad through the UNet.
        eps_hat = self.predict_noise(z_t, t)
        # 7. grad = w(t) (eps_hat - eps), w(t) = 1 - abar_t.
        w = (1.0 - self.alphas_cumprod[t]).view(b, 1, 1, 1)
        grad = torch.nan_to_num(w * (eps_hat - noise))
        grad_norm = float(grad.norm())
        # 8. Optional elementwise clipping of the gradient.
        if self.grad_clip is not None:
            grad = grad.clamp(-self.grad_clip, self.grad_clip)
        # 9. Surrogate whose gradient on z is grad / B.
        target = (z.detach().float() - grad).detach()
        loss = 0.5 * F.mse_loss(z.float(), target, reduction="sum") / b
        return GuidanceOutput(
            loss=loss,
            diagnostics={
                "t": float(t.float().mean()),
                "w": float(w.mean()),
                "grad_norm": grad_norm,
                "grad_norm_clipped": float(grad.norm()),
            },
        )

    def __call__(self, images: torch.Tensor, alpha: torch.Tensor | None = None) -> GuidanceOutput:
        """SDS loss of renders ``images`` (B, C, H, W) in [0, 1]; ``alpha`` is ignored."""
        return self.latent_loss(self.encode_images(images))
