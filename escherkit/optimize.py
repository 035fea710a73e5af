"""The generation loop: a guidance, a group, and Adam on theta, phi and the texture.

Paper, Sec. 3.4 and Implementation details.  One step:

1. ``V = OrbifoldTutte(theta)`` - a valid tile in the group's canonical frame (float64).
2. Cameras: the tile framed with its global rotation ``phi`` (SDS: the bounding box fills
   the image, plus a random similarity per batch item; image targets: a fixed window in
   which the target's mask has the tile's area).
3. Render a batch over random background colours; in a fraction of the steps the texture
   is replaced by a flat colour (the shape must carry the likeness alone).
4. ``loss = guidance(images, alpha)``, backward, Adam.

Results go to a run folder; checkpoints are written atomically and a run can be resumed
exactly (the same numbers as an uninterrupted run with the same seed).
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from .atomic import atomic_torch_save, atomic_write_text
from .checks import TileReport, check_tile, tile_copies
from .embedding import OrbifoldTutte, safe_step
from .groups import get_group
from .groups import isometry as iso
from .mesh import make_mesh
from .render import Camera, frame_tile, random_similarity, render_tiles

CHECKPOINT = "checkpoint.pt"
#: Guidance kinds with a target picture: rendered in a fixed window scaled to its mask.
TARGET_KINDS = ("image", "composite")


@dataclass
class OptimizeConfig:
    """Everything a run depends on (saved as ``config.json``; JSON-serialisable).

    The defaults are the paper's for SDS (batch 8, 6000 steps, learning rates 0.1 for
    theta and 0.01 for the texture, greyscale, random backgrounds, texture dropped in half
    of the steps).  ``guidance`` describes how to rebuild the guidance on resume, e.g.
    ``{"kind": "image", "target": "bird"}``, ``{"kind": "composite", "target": "bird"}``
    (the picture alone must match the target on a plain background) or
    ``{"kind": "sds", "prompt": "A dolphin"}``.
    """

    group: str = "632"
    guidance: dict = field(default_factory=lambda: {"kind": "image", "target": "bird"})
    mesh_resolution: int = 40
    render_size: int = 512
    batch_size: int = 8
    steps: int = 6000
    lr_theta: float = 0.1
    lr_texture: float = 0.01
    lr_phi: float = 0.01
    texture_size: int = 512
    rgb: bool = False
    random_background: bool = True
    texture_drop: float = 0.5
    equal_learning_rates: bool = False
    augment: bool = True
    optimize_geometry: bool = True
    split: int = 1
    internal_symmetry: bool = False
    laplacian: str = "auto"
    seed: int = 0
    checkpoint_every: int = 200
    device: str = "cpu"

    def __post_init__(self):
        get_group(self.group)  # raises for an unknown name
        for name in ("mesh_resolution", "render_size", "batch_size", "texture_size", "split"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ValueError(f"{name} must be a positive int, got {v!r}")
        if not isinstance(self.steps, int) or self.steps < 0:
            raise ValueError(f"steps must be a non-negative int, got {self.steps!r}")
        if not 0.0 <= self.texture_drop <= 1.0:
            raise ValueError(f"texture_drop must lie in [0, 1], got {self.texture_drop}")
        if not isinstance(self.guidance, dict) or "kind" not in self.guidance:
            raise ValueError(f"guidance must be a dict with a 'kind', got {self.guidance!r}")

    @property
    def channels(self) -> int:
        return 3 if self.rgb else 1

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> OptimizeConfig:
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise ValueError(f"unknown config keys {sorted(unknown)}; expected {sorted(names)}")
        return cls(**d)

    def differences(self, other: OptimizeConfig, ignore=("steps", "checkpoint_every",
                                                          "device")) -> dict:
        a, b = self.to_dict(), other.to_dict()
        return {k: (a[k], b[k]) for k in a if k not in ignore and a[k] != b[k]}


def make_guidance(spec: dict, device="cpu", generator: torch.Generator | None = None):
    """Build the guidance that ``spec`` (``OptimizeConfig.guidance``) describes."""
    from .guidance import CompositeTargetGuidance, ImageTargetGuidance, SDSGuidance

    spec = dict(spec)
    kind = spec.pop("kind")
    if kind == "image":
        return ImageTargetGuidance(spec.pop("target"), **spec)
    if kind == "composite":
        return CompositeTargetGuidance(spec.pop("target"), **spec)
    if kind == "sds":
        prompt = spec.pop("prompt")
        prompts = prompt if isinstance(prompt, list) else [prompt]
        first = SDSGuidance(prompts[0], device=device, generator=generator, **spec)
        return [first] + [first.with_prompt(p) for p in prompts[1:]] if len(prompts) > 1 \
            else first
    raise ValueError(f"unknown guidance kind {kind!r}; expected 'image', 'composite' or 'sds' "
                     "(or pass a guidance object)")


def split_faces(mesh, k: int) -> list[np.ndarray]:
    """Cut the mesh's faces into ``k`` sub-tiles: angular sectors about the centroid."""
    if k == 1:
        return [np.arange(len(mesh.faces))]
    c = mesh.vertices.mean(axis=0)
    fc = mesh.vertices[mesh.faces].mean(axis=1) - c
    ang = np.mod(np.arctan2(fc[:, 1], fc[:, 0]) + np.pi / 2, 2 * np.pi)
    part = np.minimum((ang / (2 * np.pi) * k).astype(int), k - 1)
    return [np.nonzero(part == j)[0] for j in range(k)]


def symmetry_maps(group) -> np.ndarray:
    """(c,2,3) the group elements that fix the group's most symmetric point (the copies
    shown together for internal symmetry): the cone point or mirror corner with the most
    copies around it (n, or 2n for a mirror corner), else a point of a mirror side."""
    g = get_group(group)
    points = [(n, c) for c, n in g.cones] + [(2 * n, c) for c, n in g.mirror_corners]
    if points:
        point = g.corners[max(points)[1]]
    elif g.mirrors:
        p0, p1 = g.side_endpoints(g.mirrors[0])
        point = 0.5 * (p0 + p1)
    else:
        raise ValueError(f"group {g.name} has no cone point or mirror: no internal symmetry")
    maps = tile_copies(g, None, rings=1)
    keep = [m for m in maps if np.allclose(iso.apply(m, point), point, atol=1e-9)]
    return np.stack(keep)


class TileOptimizer:
    """The state of one run: embedding, rotation, texture, Adam, random generator.

    Parameters
    ----------
    config : OptimizeConfig
    guidance : Guidance, list of Guidance, or None
        ``None`` builds it from ``config.guidance``.  A list gives one guidance per
        sub-tile (``config.split``).
    """

    def __init__(self, config: OptimizeConfig, guidance=None):
        self.config = cfg = config
        self.device = torch.device(cfg.device)
        self.generator = torch.Generator().manual_seed(cfg.seed)
        self.group = get_group(cfg.group)
        self.mesh = make_mesh(self.group, cfg.mesh_resolution)
        self.embedding = OrbifoldTutte(self.mesh, self.group, laplacian=cfg.laplacian)
        self.phi = torch.nn.Parameter(torch.zeros((), dtype=torch.float64))
        g = torch.Generator().manual_seed(cfg.seed + 1)
        tex0 = 0.02 * torch.randn(cfg.channels, cfg.texture_size, cfg.texture_size, generator=g)
        self.texture_logits = torch.nn.Parameter(tex0.to(self.device))
        lr_theta = cfg.lr_texture if cfg.equal_learning_rates else cfg.lr_theta
        groups = [{"params": [self.texture_logits], "lr": cfg.lr_texture}]
        if cfg.optimize_geometry:
            groups += [{"params": list(self.embedding.parameters()), "lr": lr_theta},
                       {"params": [self.phi], "lr": cfg.lr_phi}]
        self.optimizer = torch.optim.Adam(groups)
        if guidance is None:
            guidance = make_guidance(cfg.guidance, self.device, self._guidance_generator())
        self.guidances = list(guidance) if isinstance(guidance, (list, tuple)) else [guidance]
        self.parts = split_faces(self.mesh, cfg.split)
        if len(self.guidances) not in (1, cfg.split):
            raise ValueError(f"expected 1 or split={cfg.split} guidances, got "
                             f"{len(self.guidances)}")
        self.faces = torch.as_tensor(self.mesh.faces, device=self.device)
        self.uv = torch.as_tensor(self.mesh.uv, dtype=torch.float32, device=self.device)
        self.sym_maps = symmetry_maps(self.group) if cfg.internal_symmetry else None
        self._window = self._image_window() if cfg.guidance.get("kind") in TARGET_KINDS \
            else None
        self.step_count = 0
        self.history: list[dict] = []

    def _guidance_generator(self):
        if self.config.guidance.get("kind") != "sds":
            return None
        gen = torch.Generator(self.device)
        gen.manual_seed(self.config.seed + 2)
        return gen

    # ----------------------------------------------------------------- pieces
    def texture(self) -> torch.Tensor:
        """(C, T, T) texture in [0.05, 0.95] (paper: a sigmoid, affinely rescaled)."""
        return 0.05 + 0.9 * torch.sigmoid(self.texture_logits)

    def vertices(self) -> torch.Tensor:
        """(n, 2) float64 tile in the canonical frame."""
        return self.embedding()

    def _shown(self, V: torch.Tensor):
        """Vertices, faces and uv of what is rendered (several copies for symmetry)."""
        if self.sym_maps is None:
            return V, self.faces, self.uv
        maps = torch.as_tensor(self.sym_maps, dtype=V.dtype, device=V.device)
        Vs = torch.einsum("kij,nj->kni", maps[:, :, :2], V) + maps[:, None, :, 2]
        n = V.shape[0]
        faces = torch.cat([self.faces + k * n for k in range(len(maps))])
        # mirrored copies are clockwise: flip them back to counter-clockwise
        flip = torch.as_tensor([np.linalg.det(m[:, :2]) < 0 for m in self.sym_maps])
        m = len(self.faces)
        for k in torch.nonzero(flip).ravel().tolist():
            faces[k * m:(k + 1) * m] = faces[k * m:(k + 1) * m][:, [0, 2, 1]]
        return Vs.reshape(-1, 2), faces, self.uv.repeat(len(maps), 1)

    def _image_window(self) -> float:
        """Side (world units) of the square window in which the target's mask has the
        area of what is rendered (the tile's area is fixed by the group)."""
        S, g = self.config.render_size, self.guidances[0]
        frac = float(g.resized((S, S), self.config.channels)[1].mean()) if hasattr(
            g, "resized") else 0.4
        copies = len(self.sym_maps) if self.sym_maps is not None else 1
        return math.sqrt(self.group.area * copies / max(frac, 1e-3))

    def cameras(self, V: torch.Tensor) -> Camera:
        cfg = self.config
        B, S = cfg.batch_size, cfg.render_size
        phi = self.phi.to(device=self.device, dtype=torch.float32).expand(B)
        if self._window is not None:
            # a fixed window: the target's mask covers the tile's area, centred on the tile
            scale = torch.full((B,), 2.0 / self._window, dtype=torch.float32,
                               device=self.device)
            Vs = self._shown(V.detach())[0]
            centre = Vs.to(torch.float32).mean(dim=0)
            R = torch.stack([torch.stack([torch.cos(phi), -torch.sin(phi)], -1),
                             torch.stack([torch.sin(phi), torch.cos(phi)], -1)], -2)
            t = -scale[:, None] * (R @ centre.to(self.device))
            cam = Camera(phi=phi, scale=scale, translation=t)
        else:
            cam = frame_tile(self._shown(V.detach())[0].to(torch.float32), S, S, margin=0.02,
                             phi=phi)
        if cfg.augment:
            cam = random_similarity(cam, self.generator, max_rotation=0.0 if
                                    cfg.guidance.get("kind") in TARGET_KINDS else math.pi / 8,
                                    scale_range=(0.9, 1.1), max_translation=0.05)
        return cam

    def render(self, V: torch.Tensor, textured: bool = True, background=None, faces=None):
        cfg = self.config
        Vs, F, uv = self._shown(V)
        if faces is not None:
            F = faces
        cam = self.cameras(V)
        B, C = cfg.batch_size, cfg.channels
        if background is None:
            if cfg.random_background:
                background = torch.rand(B, C, generator=self.generator)
            else:
                background = torch.full((B, C), 1.0)
        tex = self.texture()
        if not textured:
            flat = torch.rand(C, generator=self.generator)
            tex = flat.to(self.device).view(C, 1, 1)
        out = render_tiles(Vs.to(torch.float32), F, uv, tex, cam, cfg.render_size,
                           cfg.render_size, background.to(self.device))
        return out

    # ------------------------------------------------------------------- step
    def step(self) -> dict:
        """One optimisation step; returns its row of the history."""
        cfg = self.config
        t0 = time.perf_counter()
        self.optimizer.zero_grad(set_to_none=True)
        V = self.vertices().to(self.device)
        textured = bool(torch.rand((), generator=self.generator) >= cfg.texture_drop)
        losses, diag = [], {}
        if cfg.split > 1:
            for j, part in enumerate(self.parts):
                F = self.faces[torch.as_tensor(part, device=self.device)]
                out = self.render(V, textured, faces=F)
                g = self.guidances[j % len(self.guidances)]
                o = g(out.image, out.alpha)
                losses.append(o.loss)
                diag.update({f"{k}_{j}": v for k, v in o.diagnostics.items()})
        else:
            out = self.render(V, textured)
            o = self.guidances[0](out.image, out.alpha)
            losses.append(o.loss)
            diag.update(o.diagnostics)
        loss = torch.stack([x.float() for x in losses]).sum()
        loss.backward()
        try:  # a step that would squeeze a triangle below float64's reach is shortened
            safe_step(self.embedding, self.optimizer.step)
        except KeyboardInterrupt:  # finish the update so the state stays consistent
            safe_step(self.embedding, self.optimizer.step)
            raise
        self.step_count += 1
        row = {"step": self.step_count, "loss": float(loss.detach()), "textured": int(textured),
               "phi": float(self.phi.detach()), "seconds": time.perf_counter() - t0}
        row.update({k: float(v) for k, v in diag.items() if isinstance(v, (int, float))})
        self.history.append(row)
        return row

    # ------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict:
        state = {
            "step": self.step_count,
            "theta": self.embedding.theta.detach().clone(),
            **_potential(self.embedding),
            "phi": self.phi.detach().clone(),
            "texture_logits": self.texture_logits.detach().cpu().clone(),
            "optimizer": self.optimizer.state_dict(),
            "generator": self.generator.get_state(),
            "history": list(self.history),
            "config": self.config.to_dict(),
        }
        gens = [g.generator.get_state() for g in self.guidances
                if isinstance(getattr(g, "generator", None), torch.Generator)]
        state["guidance_generators"] = gens
        return state

    def load_state_dict(self, state: dict) -> None:
        with torch.no_grad():
            self.embedding.theta.copy_(state["theta"])
            if self.embedding.potential is not None and "potential" in state:
                self.embedding.potential.copy_(state["potential"])
            self.phi.copy_(state["phi"])
            self.texture_logits.copy_(state["texture_logits"].to(self.device))
        self.optimizer.load_state_dict(state["optimizer"])
        self.generator.set_state(state["generator"])
        self.history = list(state["history"])
        self.step_count = int(state["step"])
        gens = [g for g in self.guidances
                if isinstance(getattr(g, "generator", None), torch.Generator)]
        for g, s in zip(gens, state.get("guidance_generators", [])):
            g.generator.set_state(s)


@dataclass
class OptimizeResult:
    """A finished (or interrupted) run.

    ``V`` (n,2) float64 is in the group's canonical frame (the frame of tile_copies);
    pictures apply the global rotation ``phi`` (radians).
    """

    mesh: object
    group: object
    V: np.ndarray
    phi: float
    theta: np.ndarray
    texture: np.ndarray
    history: list
    report: TileReport
    run_dir: Path | None
    config: OptimizeConfig | None = None
    potential: np.ndarray | None = None  # per face, for the balanced Laplacian


def _potential(embedding) -> dict:
    """``{"potential": ...}`` for an embedding with a balanced Laplacian, else ``{}``."""
    p = embedding.potential
    return {} if p is None else {"potential": p.detach().clone()}


def _write_history(path: Path, history: list[dict]) -> None:
    keys: list[str] = []
    for row in history:
        keys += [k for k in row if k not in keys]
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=keys)
    w.writeheader()
    w.writerows(history)
    atomic_write_text(path, buf.getvalue())


def save_result(opt: TileOptimizer, run_dir: Path, tiling_size: int = 1024) -> OptimizeResult:
    """Write the run's results into ``run_dir`` and return them."""
    from .export import save_obj, save_png, save_tiling_svg
    from .tiling import render_tile_image, tiling_image

    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    with torch.no_grad():
        V = opt.vertices().detach().cpu().numpy()
        tex = opt.texture().detach().cpu().numpy()
    phi = float(opt.phi.detach())
    report = check_tile(opt.mesh, opt.group, V)
    if not report.ok:
        raise RuntimeError(f"refusing to save an invalid tile: {report}")
    atomic_write_text(run_dir / "config.json", json.dumps(opt.config.to_dict(), indent=2))
    atomic_torch_save({"theta": opt.embedding.theta.detach().clone(), **_potential(opt.embedding),
                        "phi": opt.phi.detach().clone(),
                        "texture_logits": opt.texture_logits.detach().cpu().clone()},
                       run_dir / "params.pt")
    _write_history(run_dir / "history.csv", opt.history)
    save_png(run_dir / "texture.png", np.moveaxis(tex, 0, -1))
    tile = tile_picture(opt, size=512)
    save_png(run_dir / "tile.png", tile)
    save_obj(run_dir / "mesh.obj", opt.mesh, V, texture=tex)
    img = tiling_image(opt.mesh, V, torch.from_numpy(tex), opt.group, phi=phi,
                       size=tiling_size)
    save_png(run_dir / "tiling.png", img)
    ppu = 512 / float(np.max(np.ptp(V, axis=0)))
    picture = render_tile_image(opt.mesh, V, torch.from_numpy(tex), pixels_per_unit=ppu)
    save_tiling_svg(run_dir / "tiling.svg", opt.mesh, V, opt.group, tile_png=picture, phi=phi)
    summary = {"steps": opt.step_count, "phi": phi, "valid": report.ok,
               "flipped": report.flipped, "boundary_residual": report.boundary_residual,
               "overlap": report.overlap, "gap": report.gap,
               "final_loss": opt.history[-1]["loss"] if opt.history else None}
    atomic_write_text(run_dir / "result.json", json.dumps(summary, indent=2))
    return OptimizeResult(opt.mesh, opt.group, V, phi, opt.embedding.theta.detach().numpy(),
                          tex, list(opt.history), report, run_dir, opt.config,
                          _potential(opt.embedding).get("potential"))


def tile_picture(opt: TileOptimizer, size: int = 512) -> np.ndarray:
    """(size, size, 4) RGBA float image of the textured tile, rotated by phi."""
    with torch.no_grad():
        V = opt.vertices().to(torch.float32)
        cam = frame_tile(V, size, size, margin=0.04, phi=opt.phi.detach().to(torch.float32))
        out = render_tiles(V, opt.faces.cpu(), opt.uv.cpu(), opt.texture().cpu(), cam, size,
                           size, background=1.0)
    img = out.image[0].cpu()
    if img.shape[0] == 1:
        img = img.expand(3, -1, -1)
    rgba = torch.cat([img, out.alpha[0].cpu()], dim=0)
    return rgba.permute(1, 2, 0).numpy()


def optimize(config: OptimizeConfig, guidance=None, out_dir=None, resume: bool = False,
             callback=None, progress: bool = True, preview_every: int = 0,
             overwrite: bool = False) -> OptimizeResult:
    """Run (or resume) an optimisation and save its results.

    Parameters
    ----------
    config : OptimizeConfig
    guidance : Guidance or list, optional
        Built from ``config.guidance`` when left out.
    out_dir : path, optional
        Run folder: config.json, checkpoint.pt (every ``config.checkpoint_every`` steps,
        written atomically), and at the end params.pt, history.csv, mesh.obj (+ .mtl, .png),
        texture.png,
        tile.png, tiling.png, tiling.svg, result.json.  ``None``: nothing is written.
    resume : bool
        Continue from ``out_dir/checkpoint.pt``; refused when the saved config differs
        (other than ``steps``, ``checkpoint_every`` and ``device``).
    overwrite : bool
        Start afresh in an ``out_dir`` that holds a run (otherwise that is refused).
    callback : callable(optimizer, row), optional
        Called after every step (e.g. a live view).
    preview_every : int
        In Jupyter, redraw a live view of the tile and its tiling every N steps (0: off).

    A KeyboardInterrupt saves a checkpoint (when ``out_dir`` is set) before it stops.
    """
    from tqdm.auto import tqdm

    opt = TileOptimizer(config, guidance)
    run_dir = Path(out_dir) if out_dir is not None else None
    if run_dir is not None:
        run_dir.mkdir(parents=True, exist_ok=True)
        ckpt = run_dir / CHECKPOINT
        if resume:
            if not ckpt.exists():
                raise FileNotFoundError(f"cannot resume: no {CHECKPOINT} in {run_dir}")
            state = torch.load(ckpt, weights_only=False)
            diff = config.differences(OptimizeConfig.from_dict(state["config"]))
            if diff:
                listing = ", ".join(f"{k}: saved {b!r}, given {a!r}" for k, (a, b) in
                                    diff.items())
                raise ValueError(f"refusing to resume {run_dir} with a different config "
                                 f"({listing}); use a new out_dir or the saved config")
            opt.load_state_dict(state)
        elif ckpt.exists() and not overwrite:
            raise FileExistsError(f"{run_dir} holds a run already; pass resume=True to "
                                  "continue it, overwrite=True to start afresh, or choose another "
                                  "out_dir")
        atomic_write_text(run_dir / "config.json", json.dumps(config.to_dict(), indent=2))
    view = LiveView(opt) if preview_every else None
    bar = tqdm(total=config.steps, initial=opt.step_count, disable=not progress,
               desc=f"{config.group}")
    try:
        while opt.step_count < config.steps:
            row = opt.step()
            bar.update(1)
            bar.set_postfix(loss=f"{row['loss']:.4f}")
            if callback is not None:
                callback(opt, row)
            if view is not None and opt.step_count % preview_every == 0:
                view.update()
            if run_dir is not None and opt.step_count % config.checkpoint_every == 0:
                atomic_torch_save(opt.state_dict(), run_dir / CHECKPOINT)
    except KeyboardInterrupt:
        if run_dir is not None:
            atomic_torch_save(opt.state_dict(), run_dir / CHECKPOINT)
            print(f"interrupted at step {opt.step_count}; checkpoint saved, resume with "
                  f"optimize(..., out_dir={str(run_dir)!r}, resume=True)")
        raise
    finally:
        bar.close()
    if run_dir is not None:
        atomic_torch_save(opt.state_dict(), run_dir / CHECKPOINT)
        return save_result(opt, run_dir)
    with torch.no_grad():
        V = opt.vertices().detach().cpu().numpy()
        tex = opt.texture().detach().cpu().numpy()
    return OptimizeResult(opt.mesh, opt.group, V, float(opt.phi.detach()),
                          opt.embedding.theta.detach().numpy(), tex, list(opt.history),
                          check_tile(opt.mesh, opt.group, V), None, opt.config,
                          _potential(opt.embedding).get("potential"))


class LiveView:
    """An ipywidgets view of the current tile and tiling (Jupyter); silent elsewhere."""

    def __init__(self, opt: TileOptimizer, size: int = 320):
        self.opt, self.size = opt, size
        self.widget = None
        try:
            from IPython import get_ipython

            if get_ipython() is None or "ZMQ" not in type(get_ipython()).__name__:
                return
            import ipywidgets as widgets
            from IPython.display import display

            self.tile = widgets.Image(format="png", width=size)
            self.tiling = widgets.Image(format="png", width=size)
            self.label = widgets.Label("")
            self.widget = widgets.VBox([widgets.HBox([self.tile, self.tiling]), self.label])
            display(self.widget)
        except ImportError:
            self.widget = None

    def update(self) -> None:
        if self.widget is None:
            return
        from .export import png_bytes
        from .tiling import tiling_image

        opt = self.opt
        with torch.no_grad():
            V = opt.vertices().detach().cpu().numpy()
            tex = opt.texture().detach().cpu()
        self.tile.value = png_bytes(tile_picture(opt, self.size))
        self.tiling.value = png_bytes(tiling_image(opt.mesh, V, tex, opt.group,
                                                   phi=float(opt.phi.detach()),
                                                   size=self.size))
        last = opt.history[-1]
        self.label.value = f"step {last['step']}  loss {last['loss']:.4f}"
