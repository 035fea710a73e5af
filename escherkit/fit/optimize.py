"""The generation loop: a guidance, a group, and Adam on theta, phi and the texture.

Paper, Sec. 3.4 and Implementation details.  One step:

1. ``V = OrbifoldTutte(theta) @ A.T`` - a valid tile (float64): the embedding in the
   group's canonical frame, mapped by the lattice map ``A = lattice_matrix(group, p)``
   (the identity unless ``config.lattice``; see :mod:`escherkit.groups.lattice`).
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

import contextlib
import math
import signal
import threading
import time
import warnings
from pathlib import Path

import numpy as np
import torch

from ..groups import GroupSpec, get_group
from ..groups import isometry as iso
from ..groups.lattice import lattice_matrix, n_lattice_params
from ..guidance import CompositeTargetGuidance, ImageTargetGuidance, SDSGuidance
from ..io.atomic import atomic_torch_save, atomic_write_text
from ..io.runfolder import (
    RunExistsError,
    RunFolderError,
    claim_run_dir,
    config_json,
    holds_run,
    load_pt,
    mark_incomplete,
    read_config_dict,
)
from ..pictures.export import png_bytes
from ..pictures.tiling import tiling_image
from ..render import Camera, frame_tile, random_similarity, render_tiles
from ..tile.checks import check_tile, tile_copies
from ..tile.embedding import OrbifoldTutte, safe_step
from ..tile.mesh import (
    TileMesh,
    make_mesh,
    mesh_arrays,
    mesh_from_saved,
)
from .configs import (  # noqa: F401  (the run's config lives in configs; read here as before)
    LAPLACIANS,
    LIMITS,
    OUTLINE_KEYS,
    TARGET_KINDS,
    OptimizeConfig,
    check_device,
    legacy_config,
    resolve_device,
)
from .outline import load_outline, procrustes_loss, target_samples
from .results import OptimizeResult, tile_picture, write_run

CHECKPOINT = "checkpoint.pt"
#: What a checkpoint holds (plain types and tensors only: it loads with weights_only=True).
CHECKPOINT_KEYS = ("step", "theta", "phi", "texture_logits", "optimizer", "generator",
                   "history", "config")
def make_guidance(spec: dict, device="cpu", generator: torch.Generator | None = None):
    """Build the guidance that ``spec`` (``OptimizeConfig.guidance``) describes."""

    spec = {k: v for k, v in spec.items() if k not in OUTLINE_KEYS}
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


def split_faces(mesh: TileMesh, k: int) -> list[np.ndarray]:
    """Cut the mesh's faces into ``k`` sub-tiles: angular sectors about the centroid."""
    if k == 1:
        return [np.arange(len(mesh.faces))]
    c = mesh.vertices.mean(axis=0)
    fc = mesh.vertices[mesh.faces].mean(axis=1) - c
    ang = np.mod(np.arctan2(fc[:, 1], fc[:, 0]) + np.pi / 2, 2 * np.pi)
    part = np.minimum((ang / (2 * np.pi) * k).astype(int), k - 1)
    return [np.nonzero(part == j)[0] for j in range(k)]


def symmetry_maps(group: GroupSpec | str) -> np.ndarray:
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


@contextlib.contextmanager
def _interrupts_deferred():
    """Hold SIGINT (Ctrl-C) back while the block runs and deliver it after it to the handler
    that was there (by default: KeyboardInterrupt).  Main thread only; elsewhere signals do
    not reach Python code anyway."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    hit = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: hit.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
    if hit:
        signal.raise_signal(signal.SIGINT)


class TileOptimizer:
    """The state of one run: embedding, rotation, texture, Adam, random generator.

    Parameters
    ----------
    config : OptimizeConfig
    guidance : Guidance, list of Guidance, or None
        ``None`` builds it from ``config.guidance``.  A list gives one guidance per
        sub-tile (``config.split``).
    mesh : TileMesh, optional
        The tile's triangulation (e.g. a saved run's re-triangulated mesh); by default
        :func:`~escherkit.make_mesh` of the config's group at ``mesh_resolution``.
    """

    def __init__(self, config: OptimizeConfig, guidance=None, mesh: TileMesh | None = None):
        if not isinstance(config, OptimizeConfig):
            raise ValueError(f"config: expected an OptimizeConfig, got {type(config).__name__}")
        self.config = cfg = config
        self.device = resolve_device(cfg.device)
        self.generator = torch.Generator().manual_seed(cfg.seed)
        self.group = get_group(cfg.group)
        if mesh is None:
            mesh = make_mesh(self.group, cfg.mesh_resolution)
        elif not isinstance(mesh, TileMesh) or mesh.group != self.group.base.name:
            raise ValueError(f"mesh: expected a TileMesh of group {self.group.base.name}, got "
                             f"{getattr(mesh, 'group', type(mesh).__name__)!r}")
        self.mesh = mesh
        self.embedding = OrbifoldTutte(self.mesh, self.group, laplacian=cfg.laplacian,
                                       weight_range=cfg.weight_range)
        self.phi = torch.nn.Parameter(torch.zeros((), dtype=torch.float64))
        self.lattice_params = torch.nn.Parameter(
            torch.zeros(n_lattice_params(self.group), dtype=torch.float64))
        g = torch.Generator().manual_seed(cfg.seed + 1)
        tex0 = 0.02 * torch.randn(cfg.channels, cfg.texture_size, cfg.texture_size, generator=g)
        self.texture_logits = torch.nn.Parameter(tex0.to(self.device))
        lr_theta = cfg.lr_texture if cfg.equal_learning_rates else cfg.lr_theta
        groups = [{"params": [self.texture_logits], "lr": cfg.lr_texture}]
        if cfg.optimize_geometry:
            groups += [{"params": list(self.embedding.parameters()), "lr": lr_theta},
                       {"params": [self.phi], "lr": cfg.lr_phi}]
            if self.lattice_active:
                groups.append({"params": [self.lattice_params], "lr": cfg.lr_lattice})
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
        self.outline_target = None
        if cfg.guidance.get("outline") is not None:

            # sampled as procrustes_distance samples it (from a start fixed by the shape)
            self.outline_target = torch.from_numpy(
                target_samples(load_outline(cfg.guidance["outline"]), 120))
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

    @property
    def lattice_active(self) -> bool:
        """The lattice map is a parameter of this run (``config.lattice`` and a group whose
        lattice can change)."""
        return self.config.lattice and len(self.lattice_params) > 0

    def lattice_matrix(self) -> torch.Tensor:
        """(2, 2) float64 lattice map ``A`` (det 1; the identity when not optimised)."""
        return lattice_matrix(self.group, self.lattice_params)

    def deformed_group(self):
        """The group deformed by the current lattice map (the canonical group if off)."""
        if not self.lattice_active:
            return self.group
        return self.group.deformed(self.lattice_matrix().detach().cpu().numpy())

    def vertices(self) -> torch.Tensor:
        """(n, 2) float64 tile of :meth:`deformed_group`: the embedding mapped by the
        lattice map, ``V @ A.T`` (the embedding is affine-covariant: no other solve)."""
        V = self.embedding()
        if not self.lattice_active:
            return V
        return V @ self.lattice_matrix().T

    def _shown(self, V: torch.Tensor):
        """Vertices, faces and uv of what is rendered (several copies for symmetry)."""
        if self.sym_maps is None:
            return V, self.faces, self.uv
        maps = torch.as_tensor(self.sym_maps, dtype=V.dtype, device=V.device)
        if self.lattice_active:  # the same symmetries of the deformed group: A g A^-1
            A = self.lattice_matrix().to(dtype=V.dtype, device=V.device)
            M = A @ maps[:, :, :2] @ torch.linalg.inv(A)
            maps = torch.cat([M, (maps[:, :, 2] @ A.T)[:, :, None]], dim=2)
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

    def cameras(self, V: torch.Tensor, faces: torch.Tensor | None = None) -> Camera:
        """Cameras of one batch.  ``faces`` (a sub-tile of ``split``): frame those faces'
        vertices alone (the part fills the picture as the whole tile does)."""
        cfg = self.config
        B, S = cfg.batch_size, cfg.render_size
        phi = self.phi.to(device=self.device, dtype=torch.float32).expand(B)
        Vs = self._shown(V.detach())[0]
        if faces is not None:
            Vs = Vs[torch.unique(faces.to(Vs.device))]
        if self._window is not None:
            # a fixed window: the target's mask covers the tile's area, centred on the tile
            scale = torch.full((B,), 2.0 / self._window, dtype=torch.float32,
                               device=self.device)
            centre = Vs.to(torch.float32).mean(dim=0)
            R = torch.stack([torch.stack([torch.cos(phi), -torch.sin(phi)], -1),
                             torch.stack([torch.sin(phi), torch.cos(phi)], -1)], -2)
            t = -scale[:, None] * (R @ centre.to(self.device))
            cam = Camera(phi=phi, scale=scale, translation=t)
        else:
            cam = frame_tile(Vs.to(torch.float32), S, S, margin=0.02, phi=phi)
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
        cam = self.cameras(V, faces)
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
        t0 = time.perf_counter()
        # random states at the start of the step: an interrupt before the update puts them
        # back, so a checkpoint saved then resumes exactly (the step is simply redone)
        states = self._random_states()
        try:
            loss, textured, diag = self._loss_and_gradients()
        except KeyboardInterrupt:
            self._set_random_states(states)
            self.optimizer.zero_grad(set_to_none=True)
            raise
        return self._finish_step(loss, textured, diag, t0)

    def _loss_and_gradients(self):
        """Render, score and backpropagate one step (no update yet)."""
        cfg = self.config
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
        if self.outline_target is not None:

            d, _ = procrustes_loss(V.cpu()[torch.from_numpy(self.mesh.boundary_loop)],
                                   self.outline_target)
            losses.append(float(self.config.guidance.get("outline_weight", 1.0)) * d)
            diag["outline"] = float(d.detach())
        loss = torch.stack([x.float() for x in losses]).sum()
        loss.backward()
        return loss, textured, diag

    def _random_states(self) -> list:
        gens = [self.generator] + [g.generator for g in self.guidances if isinstance(
            getattr(g, "generator", None), torch.Generator)]
        return [(g, g.get_state()) for g in gens]

    @staticmethod
    def _set_random_states(states) -> None:
        for g, st in states:
            g.set_state(st)

    def _finish_step(self, loss, textured, diag, t0) -> dict:
        # the update runs to its end with Ctrl-C held back (a half-applied Adam step could
        # not be resumed exactly); the interrupt is raised right after it
        with _interrupts_deferred():
            # a step that would squeeze a triangle below float64's reach is shortened
            safe_step(self.embedding, self.optimizer.step,
                      lattice_params=self.lattice_params if self.lattice_active else None)
            self.step_count += 1
            row = {"step": self.step_count, "loss": float(loss.detach()),
                   "textured": int(textured), "phi": float(self.phi.detach()),
                   "seconds": time.perf_counter() - t0}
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
            "lattice": self.lattice_params.detach().clone(),
            "texture_logits": self.texture_logits.detach().cpu().clone(),
            "optimizer": self.optimizer.state_dict(),
            "generator": self.generator.get_state(),
            "history": list(self.history),
            "config": self.config.to_dict(),
            **{k: torch.from_numpy(v) for k, v in mesh_arrays(self.mesh).items()},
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
            if "lattice" in state:  # (absent in runs saved before the lattice existed)
                self.lattice_params.copy_(state["lattice"])
            self.texture_logits.copy_(state["texture_logits"].to(self.device))
        self.optimizer.load_state_dict(state["optimizer"])
        self.generator.set_state(state["generator"])
        self.history = list(state["history"])
        self.step_count = int(state["step"])
        gens = [g for g in self.guidances
                if isinstance(getattr(g, "generator", None), torch.Generator)]
        for g, s in zip(gens, state.get("guidance_generators", [])):
            try:
                g.generator.set_state(s)
            except (RuntimeError, TypeError, ValueError):
                # saved on another kind of device (a CUDA generator's state does not fit a
                # CPU one): the run goes on with a fresh stream, no longer bit-exact
                warnings.warn(f"the guidance's random state in the checkpoint does not fit "
                              f"a {g.generator.device} generator (saved on another device); "
                              "resuming with a fresh random stream", stacklevel=2)


def _potential(embedding) -> dict:
    """``{"potential": ...}`` for an embedding with a balanced Laplacian, else ``{}``."""
    p = embedding.potential
    return {} if p is None else {"potential": p.detach().clone()}


def save_result(opt: TileOptimizer, run_dir: Path, tiling_size: int = 1024,
                extra: dict | None = None) -> OptimizeResult:
    """Write the run's results into ``run_dir`` and return them (``extra``: more entries
    for result.json)."""

    with torch.no_grad():
        V = opt.vertices().detach().cpu().numpy()
        tex = opt.texture().detach().cpu().numpy()
    group = opt.deformed_group()
    params = {"theta": opt.embedding.theta.detach().clone(), **_potential(opt.embedding),
              "phi": opt.phi.detach().clone(), "lattice": opt.lattice_params.detach().clone(),
              "texture_logits": opt.texture_logits.detach().cpu().clone(),
              **{k: torch.from_numpy(v) for k, v in mesh_arrays(opt.mesh).items()}}
    summary = {"steps": opt.step_count,
               "lattice_params": opt.lattice_params.detach().tolist(),
               "final_loss": opt.history[-1]["loss"] if opt.history else None,
               **(extra or {})}
    report = write_run(run_dir, opt.config, opt.mesh, V, group, float(opt.phi.detach()),
                       tex, params, opt.history, summary, tiling_size=tiling_size,
                       note=f"saving the results of step {opt.step_count}")
    return OptimizeResult(opt.mesh, group, V, float(opt.phi.detach()),
                          opt.embedding.theta.detach().numpy(), tex, list(opt.history),
                          report, Path(run_dir), opt.config,
                          _potential(opt.embedding).get("potential"))


def optimize(config: OptimizeConfig, guidance=None, out_dir=None, resume: bool = False,
             callback=None, progress: bool = True, preview_every: int = 0,
             overwrite: bool = False, mesh: TileMesh | None = None) -> OptimizeResult:
    """Run (or resume) an optimisation and save its results.

    Parameters
    ----------
    config : OptimizeConfig
    guidance : Guidance or list, optional
        Built from ``config.guidance`` when left out.
    mesh : TileMesh, optional
        The tile's triangulation (:class:`TileOptimizer`); a resumed run whose checkpoint
        carries its own mesh (a re-triangulated tile) takes that one.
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

    Run folders are data (:mod:`escherkit.io.runfolder`): the checkpoint loads with
    ``torch.load(weights_only=True)`` (a crafted or corrupt file is refused with
    RunFolderError), a second run writing into the same ``out_dir`` at the same time is
    refused (the lock ``.escherkit.lock``; one left by a dead process is taken over),
    the folder holds ``INCOMPLETE`` until every result is written, and a ``config.json``
    that escherkit did not write is refused, never overwritten (even with
    ``overwrite=True``).
    """
    if out_dir is None:
        opt = TileOptimizer(config, guidance, mesh)
        _run_steps(opt, None, callback, progress, preview_every)
    else:
        run_dir = Path(out_dir)
        # the folder is taken and judged before any work (building the guidance can take
        # a minute); a run refused or stopped before it wrote anything leaves no folder
        with claim_run_dir(run_dir):
            _check_run_dir(run_dir, resume, overwrite)
            state = _resume_state(run_dir, config) if resume else None
            if state is not None and mesh is None:  # a re-triangulated tile's own mesh
                mesh = mesh_from_saved(state, config.group, config.mesh_resolution,
                                       f"checkpoint {run_dir / CHECKPOINT}")
            opt = TileOptimizer(config, guidance, mesh)
            _prepare_run_dir(opt, run_dir, state)
            _run_steps(opt, run_dir, callback, progress, preview_every)
            atomic_torch_save(opt.state_dict(), run_dir / CHECKPOINT)
            return save_result(opt, run_dir)
    with torch.no_grad():
        V = opt.vertices().detach().cpu().numpy()
        tex = opt.texture().detach().cpu().numpy()
    group = opt.deformed_group()
    return OptimizeResult(opt.mesh, group, V, float(opt.phi.detach()),
                          opt.embedding.theta.detach().numpy(), tex, list(opt.history),
                          check_tile(opt.mesh, group, V), None, opt.config,
                          _potential(opt.embedding).get("potential"))


def load_checkpoint(path) -> dict:
    """The state dict saved in a checkpoint.pt, read safely (see
    :func:`escherkit.io.runfolder.load_pt`: no code runs; RunFolderError for a corrupt,
    truncated or crafted file)."""
    state = load_pt(path, "checkpoint", required=CHECKPOINT_KEYS)
    if not isinstance(state["config"], dict):
        raise RunFolderError(f"checkpoint {path}: expected a config dict, got "
                             f"{type(state['config']).__name__}")
    return state


def _check_run_dir(run_dir: Path, resume: bool, overwrite: bool) -> None:
    """Refuse ``run_dir`` (held under its lock) before any work: a ``config.json`` that
    escherkit did not write; resuming without a checkpoint; a new run where one is
    (finished, half-saved or stopped: :func:`~escherkit.io.runfolder.holds_run`) unless
    ``overwrite``."""
    read_config_dict(run_dir, legacy_config)  # refuses a config.json that escherkit did not write
    ckpt = run_dir / CHECKPOINT
    if resume:
        if not ckpt.exists():
            finished = " (it holds a finished run without one)" if holds_run(run_dir) else ""
            raise FileNotFoundError(f"cannot resume: no {CHECKPOINT} in {run_dir}{finished}")
    elif holds_run(run_dir) and not overwrite:
        if ckpt.exists():
            raise RunExistsError(
                f"{run_dir} holds a run already; pass resume=True to continue it, "
                "overwrite=True to start afresh, or choose another out_dir",
                cli_message=f"{run_dir} holds a run already; add --resume to continue it, "
                            "--overwrite to start afresh, or choose another --out")
        raise RunExistsError(
            f"{run_dir} holds a run already; pass overwrite=True to replace it, or choose "
            "another out_dir",
            cli_message=f"{run_dir} holds a run already; add --overwrite to replace it, or "
                        "choose another --out")


def _resume_state(run_dir: Path, config: OptimizeConfig) -> dict:
    """The checkpoint of ``run_dir`` (held under its lock, checked by
    :func:`_check_run_dir`), refused unless it was saved with ``config`` (but for
    ``steps``, ``checkpoint_every`` and ``device``)."""
    ckpt = run_dir / CHECKPOINT
    state = load_checkpoint(ckpt)
    try:
        saved = OptimizeConfig.from_dict(state["config"], check_files=False)
    except (TypeError, ValueError) as exc:
        raise RunFolderError(f"checkpoint {ckpt}: its config is not valid ({exc})") \
            from None
    diff = config.differences(saved)
    if diff:
        listing = ", ".join(f"{k}: saved {b!r}, given {a!r}" for k, (a, b) in
                            diff.items())
        raise RunFolderError(
            f"refusing to resume {run_dir} with a different config ({listing}); use a "
            "new out_dir or the saved config",
            cli_message=f"refusing to resume {run_dir} with different settings "
                        f"({listing}); choose another --out or give the saved settings")
    return state


def _prepare_run_dir(opt: TileOptimizer, run_dir: Path, state: dict | None):
    """Resume from the checkpoint ``state`` (:func:`_resume_state`), or start afresh
    (None), in ``run_dir``."""
    if state is not None:
        try:
            opt.load_state_dict(state)
        except (RuntimeError, KeyError, TypeError, ValueError, IndexError) as exc:
            raise RunFolderError(f"checkpoint {run_dir / CHECKPOINT} does not fit this run "
                                 f"({type(exc).__name__}: {str(exc)[:200]})") from None
    mark_incomplete(run_dir, f"run in progress (started at step {opt.step_count})")
    atomic_write_text(run_dir / "config.json", config_json(opt.config.to_dict()))


def _run_steps(opt: TileOptimizer, run_dir, callback, progress, preview_every) -> None:
    """Step until ``config.steps``, checkpointing into ``run_dir`` (None: nowhere)."""
    from tqdm.auto import tqdm

    config = opt.config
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
            print(f"interrupted at step {opt.step_count}; checkpoint saved in {run_dir}: "
                  "resuming it continues the run exactly")
        raise
    finally:
        bar.close()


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

        opt = self.opt
        with torch.no_grad():
            V = opt.vertices().detach().cpu().numpy()
            tex = opt.texture().detach().cpu()
        self.tile.value = png_bytes(tile_picture(opt.mesh, V, tex.numpy(), float(
            opt.phi.detach()), self.size))
        self.tiling.value = png_bytes(tiling_image(opt.mesh, V, tex, opt.deformed_group(),
                                                   phi=float(opt.phi.detach()),
                                                   size=self.size))
        last = opt.history[-1]
        self.label.value = f"step {last['step']}  loss {last['loss']:.4f}"
