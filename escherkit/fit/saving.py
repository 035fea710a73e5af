"""The fitted tile made clean, carried back into the always-valid space, textured with the
target picture, and written as a run folder.

After the outline fit (:mod:`escherkit.fit.escherize`) the tile's boundary is fitted but
its interior is whatever the boundary's weights left (fans of slivers).  Saving it:

1. **A clean mesh** (:func:`escherkit.tile.remesh.remesh_tile`): the tile re-triangulated
   inside its fitted outline (constrained Delaunay refinement; boundary edges split only
   in pairs with their twins, so the boundary conditions still hold), at least
   :data:`SAVED_FACES` triangles; the run folder carries the new faces and rest positions
   (``mesh_faces``, ``mesh_rest`` in params.pt); the settings of :data:`REMESH_TRIES`
   in turn, until one is within :data:`SLIVER_GOAL` (the splits inside thin spikes come
   second).  Where that fails (never expected) the
   regular mesh with its interior re-placed
   (:func:`escherkit.tile.quality.clean_interior`).  No triangle folds and the outline is
   the fitted one, so the tile is valid for the whole tiling.
2. **Back to parameters** (:func:`escherkit.tile.inverse.tile_parameters`): theta (and,
   for the translation groups, the potential of the balanced form) that give exactly
   that tile, so the run folder is a point of the always-valid space: ``load_run`` gives
   it back, the raster loop or SDS goes on from it
   (:func:`escherkit.fit.runs.optimizer_from_run`).
3. **The picture carried** (:func:`carry_picture`, picture targets only): the tile's
   outline is put onto the picture's by the best similarity (procrustes), every boundary
   vertex is pulled to its point of the picture's outline and the whole mesh mapped into
   the picture by a fold-free minimisation of the symmetric Dirichlet energy (as rigid
   as possible) from the aligned tile, the pull the strongest that keeps the map within
   :data:`STRETCH_GOAL` (:data:`PULL`); the texture is the picture itself, cropped to
   what the map covers and padded to a square (outside the figure its nearest colour),
   at its own resolution, colour or grey; ``mesh.obj``'s ``vt`` index it.  Outline
   targets (SVG, text, arrays) keep a flat texture, on texture coordinates that are the
   tile laid on the target by that similarity (:func:`carry_outline`: no stretch, and a
   texture drawn over the target lands on the tile).
4. **Measured** (:mod:`escherkit.tile.quality`): slivers, texture stretch, the share of
   area stretched beyond 4:1, the colour error; in result.json and returned.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..data import target_path
from ..data.picture import Picture, load_picture
from ..groups import GroupSpec, get_group
from ..io.runfolder import RunLock, refuse_existing_run
from ..pictures.export import prepare_png
from ..tile.checks import TileReport, check_tile
from ..tile.inverse import tile_parameters
from ..tile.mesh import TileMesh, mesh_arrays
from ..tile.quality import (
    clean_interior,
    colour_error,
    fit_map,
    mesh_quality,
    sliver_share,
    texture_stretch,
)
from ..tile.remesh import BOUNDARY_FLOORS, remesh_outline, remesh_tile
from ..tile.tutte import TutteMap
from . import results
from .configs import OptimizeConfig, legacy_config
from .outline import (
    PICTURE_SUFFIXES,
    canonical_start,
    picture_outline,
    procrustes_align,
    resample_closed,
)
from .results import OptimizeResult, write_run
from .workers import beside, check_mode

__all__ = ["SavedTile", "carry_outline", "carry_picture", "is_picture", "prepare_tile", "save_fit"]


def is_picture(target) -> bool:
    """Whether ``target`` names a picture: a shipped target or a PNG, JPEG or WebP file."""
    if isinstance(target, Picture):
        return True
    if not isinstance(target, (str, Path)):
        return False
    return target_path(target) is not None or Path(target).suffix.lower() in PICTURE_SUFFIXES


@dataclass
class SavedTile:
    """What :func:`save_fit` writes: the tile of the (deformed) ``group``, its parameters,
    texture coordinates, texture and numbers."""

    mesh: TileMesh               # with the tile's own uv
    V: np.ndarray                # (n, 2) the tile (lattice map applied)
    group: GroupSpec             # the deformed group
    theta: np.ndarray
    potential: np.ndarray | None
    lattice_params: np.ndarray
    phi: float
    texture: np.ndarray          # (C, H, W) float32 in [0, 1]
    picture: bool                # the texture is the target picture (uint8 in params.pt)
    report: TileReport
    quality: dict = field(default_factory=dict)
    seconds: dict = field(default_factory=dict)
    notes: list = field(default_factory=list)


# ---------------------------------------------------------------------- the picture map
def _outline_at(W: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Points of the closed outline W (m, 2), densely resampled, at arc-length fractions
    t (any reals, taken mod 1)."""
    M = len(W)
    u = np.mod(t, 1.0) * M
    i = np.floor(u).astype(np.int64) % M
    f = (u - np.floor(u))[:, None]
    return (1 - f) * W[i] + f * W[(i + 1) % M]


def _boundary_goals(P: np.ndarray, outline: np.ndarray, align: dict, n: int) -> np.ndarray:
    """The point of ``outline`` matched to each boundary vertex P (b, 2): the aligned
    outlines paired by arc length, the phase refined from procrustes' whole-sample shift
    to a continuous one (golden-section search)."""
    seg = np.linalg.norm(np.roll(P, -1, axis=0) - P, axis=1)
    f = np.concatenate([[0.0], np.cumsum(seg)[:-1]]) / seg.sum()
    R = _rotation(align["rotation"]) * align["scale"]
    TP = P @ R.T + align["translation"]
    Wd = resample_closed(canonical_start(outline), 2048)  # where procrustes starts it

    def cost(phase):
        return float(((TP - _outline_at(Wd, f - phase)) ** 2).sum())

    lo, hi = (align["shift"] - 1.0) / n, (align["shift"] + 1.0) / n
    g = (math.sqrt(5) - 1) / 2
    a, b = hi - g * (hi - lo), lo + g * (hi - lo)
    ca, cb = cost(a), cost(b)
    for _ in range(40):
        if ca < cb:
            hi, b, cb = b, a, ca
            a = hi - g * (hi - lo)
            ca = cost(a)
        else:
            lo, a, ca = a, b, cb
            b = lo + g * (hi - lo)
            cb = cost(b)
    return _outline_at(Wd, f - 0.5 * (lo + hi))


def _rotation(a: float) -> np.ndarray:
    return np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])


def _bleed(pixels: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """``pixels`` (C, h, w) with every pixel outside ``mask`` given the colour of the
    nearest pixel inside it (the figure's own pixels unchanged)."""
    from scipy import ndimage

    if mask.all() or not mask.any():
        return pixels
    _, (ri, ci) = ndimage.distance_transform_edt(~mask, return_indices=True)
    return pixels[:, ri, ci]


#: The saved tile's mesh has about this many triangles at least (the fit's own if more):
#: fine enough for a picture's texture, and an outline's sharp corners (each holds a
#: thin triangle whatever the mesh) weigh little in it.
SAVED_FACES = 1000
#: The picture map's pull (the boundary drawn onto the picture's outline, against the
#: map's distortion): tried first, then stronger ones while the goals hold (else weaker
#: ones until they do; 0, the similarity alone, always does).
PULL, STRONGER, WEAKER = 1.0, (3.0, 10.0), (0.3, 0.1, 0.03, 0.0)
#: Goals of the picture map: area-weighted mean stretch, share of area stretched beyond 4:1.
STRETCH_GOAL = (1.3, 0.01)


def _picture_map(mesh, tile, start, goal, scale, pull=None):
    """The map into the picture (pixel frame) with the strongest pull that meets
    :data:`STRETCH_GOAL` (see :data:`PULL`), or with ``pull`` alone."""
    def fit(p):
        if p == 0:
            return start
        return fit_map(mesh.faces, tile, start, mesh.boundary_loop, goal, pull=p,
                       scale=scale)

    def ok(px):
        s = texture_stretch(tile, mesh.faces, px, (1, 1))
        return s["mean"] <= STRETCH_GOAL[0] and s["above_4"] <= STRETCH_GOAL[1]

    if pull is not None:
        return fit(pull)
    px = fit(PULL)
    if ok(px):
        for p in STRONGER:
            more = fit(p)
            if not ok(more):
                break
            px = more
        return px
    for p in WEAKER:
        px = fit(p)
        if p == 0 or ok(px):
            return px


def carry_outline(mesh, tile: np.ndarray, outline: np.ndarray, n: int = 120,
                  margin: float = 0.02):
    """Texture coordinates for an outline target: returns ``(uv (n, 2), align)``.

    The tile is put into the target's own frame by the similarity that lays its outline
    best onto the target's (:func:`~escherkit.fit.outline.procrustes_align`), and ``uv``
    is the tile there, in the square around the target outline ``outline`` (m, 2) with
    ``margin`` of its side on every edge (grown where the tile runs past it): no stretch
    at all (a similarity), and a texture drawn over the target (the square's lower-left
    corner at uv (0, 0)) lands on the tile, off by no more than the fit's distance.
    ``align["square"]`` is ``(x0, y0, side)``: uv = (p - (x0, y0)) / side."""
    align = procrustes_align(tile[mesh.boundary_loop], outline, n)
    pts = tile @ (_rotation(align["rotation"]) * align["scale"]).T + align["translation"]
    lo = np.minimum(outline.min(axis=0), pts.min(axis=0))
    hi = np.maximum(outline.max(axis=0), pts.max(axis=0))
    side = float((hi - lo).max()) * (1 + 2 * margin)
    corner = 0.5 * (lo + hi) - 0.5 * side
    uv = np.clip((pts - corner) / side, 0.0, 1.0)   # (the clip: rounding only)
    return uv, {**align, "square": (float(corner[0]), float(corner[1]), side)}


def carry_picture(mesh, tile: np.ndarray, outline: np.ndarray, picture: Picture,
                  n: int = 120, margin: int = 2, pull: float | None = None):
    """Map the tile into the picture: returns ``(uv (n, 2), texture (C, T, T) uint8,
    align)``.

    ``outline`` is the picture's outline in its pixel frame
    (:func:`escherkit.fit.outline.picture_outline`), ``tile`` (n, 2) the tile with
    every triangle counter-clockwise.  ``align`` is the similarity ``p -> scale R p +
    translation`` that puts the tile's outline best onto the picture's
    (:func:`~escherkit.fit.outline.procrustes_align`).  The map starts from the aligned
    tile and pulls every boundary vertex onto its point of the picture's outline while
    keeping the triangles as rigid as it can (no triangle folds); the texture is the
    square of side ``T`` around what the map covers, cut from the picture (padded where
    it runs past the picture's edge), the pixels outside the figure taking their
    nearest figure colour; ``uv`` is in [0, 1].  ``align["crop"]`` is ``(column, row,
    T)``: the texture's top-left pixel is the picture's pixel (row, column).  ``pull``:
    one fixed pull of the boundary onto the picture's outline (default: the strongest
    that meets :data:`STRETCH_GOAL`).
    """
    loop = mesh.boundary_loop
    align = procrustes_align(tile[loop], outline, n)
    R = _rotation(align["rotation"]) * align["scale"]
    start = tile @ R.T + align["translation"]
    goal = _boundary_goals(tile[loop], outline, align, n)
    px = _picture_map(mesh, tile, start, goal, align["scale"], pull)
    # the square crop around the map, in pixel rows/columns (y up -> row = -y)
    cols, rows = px[:, 0], -px[:, 1]
    c0, c1 = math.floor(cols.min()) - margin, math.ceil(cols.max()) + margin
    r0, r1 = math.floor(rows.min()) - margin, math.ceil(rows.max()) + margin
    T = max(c1 - c0, r1 - r0)
    c0 -= (T - (c1 - c0)) // 2
    r0 -= (T - (r1 - r0)) // 2
    W, H = picture.size
    pad = max(0, -c0, -r0, c0 + T - W, r0 + T - H)
    pix = np.pad(picture.pixels, ((0, 0), (pad, pad), (pad, pad)), mode="edge")
    mask = np.pad(picture.mask, pad)
    sl = (slice(r0 + pad, r0 + pad + T), slice(c0 + pad, c0 + pad + T))
    texture = _bleed(pix[:, sl[0], sl[1]], mask[sl])
    uv = np.stack([(cols - c0) / T, 1.0 - (rows - r0) / T], axis=1)
    return uv, np.ascontiguousarray(texture), {**align, "crop": (c0, r0, T)}


# ----------------------------------------------------------------------- the saved tile
#: The grey of a saved outline tile's flat texture.
FLAT_GREY = 0.9


def prepare_tile(fit, picture: Picture | None = None, outline: np.ndarray | None = None,
                 clean: bool = True, texture_size: int = 128, grey: float = FLAT_GREY,
                 remesh: bool = True) -> SavedTile:
    """The tile :func:`save_fit` writes (steps 1-4 of the module docs), without writing.

    ``picture``: the target picture (its outline ``outline`` in the picture's pixel frame,
    by default :func:`~escherkit.fit.outline.picture_outline`); None: a flat ``grey``
    texture of ``texture_size`` pixels a side on the mesh's rest uv.  ``remesh=False``
    keeps the fit's regular mesh (its interior re-placed: the method before the
    re-triangulation, a baseline); ``clean=False`` keeps the fit's tile as it is.
    """
    seconds, notes = {}, []
    g, deformed, tile = _fit_tile(fit)
    A = fit.A
    found = None
    ways = ("remesh", "clean") if remesh else ("clean",)
    if fit.clean:   # a clean mesh of its tile already (tile_from_outline)
        ways = ()
    for how in ways if clean else ():
        try:
            found = _clean_tile(fit, how, tile, g, deformed, seconds)
        except ValueError as err:  # beyond the weight range, never expected otherwise
            notes.append(f"{how}: not representable ({err})")
            continue
        if found[-1].ok:
            break
        notes.append(f"{how}: refused by check_tile ({found[-1]})")
        found = None
    if found is None:  # no clean tile: the fit's own, valid by its own check
        V = TutteMap(fit.mesh, g, weight_range=fit.config.weight_range)(
            fit.theta, fit.potential) @ A.T
        found = (fit.mesh, fit.theta, fit.potential, V, check_tile(fit.mesh, deformed, V))
    mesh, theta, potential, V, report = found
    t2 = time.perf_counter()
    phi = float(fit.phi)
    quality = {}
    if picture is not None:
        outline = picture_outline(picture) if outline is None else outline
        uv, pixels, align = carry_picture(mesh, V, outline, picture)
        texture = pixels.astype(np.float32) / 255.0
        phi = float(align["rotation"])
        R = _rotation(align["rotation"]) * align["scale"]
        img = np.concatenate([picture.image(), picture.coverage[None]], axis=0)
        quality["colour_error"] = colour_error(
            mesh.faces, V, uv, texture, img, lambda p: p @ R.T + align["translation"])
        mesh = _with_uv(mesh, uv)
    else:
        texture = np.full((1, texture_size, texture_size), grey, dtype=np.float32)
        if outline is not None:  # an outline target: its frame's uv (a texture drawn on it)
            uv, _ = carry_outline(mesh, V, np.asarray(outline, dtype=np.float64))
            mesh = _with_uv(mesh, uv)
    seconds["map"] = time.perf_counter() - t2
    quality.update(mesh_quality(mesh, V, mesh.uv, texture.shape[1:]))
    return SavedTile(mesh, V, deformed, np.asarray(theta), potential,
                     np.asarray(fit.lattice_params), phi, texture, picture is not None,
                     report, quality, seconds, notes)


def _fit_tile(fit) -> tuple:
    """``(group, deformed group, tile)`` of a fit: the tile ``V @ A.T`` of the group under
    the fit's lattice map (the canonical group where the lattice is fixed)."""
    g = get_group(fit.group)
    A = fit.A
    deformed = g.deformed(A) if fit.config.lattice and len(fit.lattice_params) else g
    return g, deformed, fit.V @ A.T


#: The re-triangulations :func:`prepare_tile` tries in turn (:func:`remesh_tile`'s
#: settings): the first whose weights the inverse finds in the range and whose slivers
#: are within :data:`SLIVER_GOAL` is kept, else the one of those with the fewest slivers.
#: The plain refinement first; then with the splits inside thin spikes, at the coarser
#: boundary floor (at the finer one a spike's rest positions crowd until they fold, and
#: it costs seconds to find that out).
REMESH_TRIES = ({"floors": BOUNDARY_FLOORS},
                {"floors": BOUNDARY_FLOORS[1:], "spike_splits": True})
#: The share of slivers a saved tile's re-triangulation should stay within (issue 20).
SLIVER_GOAL = 0.01


def _clean_tile(fit, how: str, tile: np.ndarray, g: GroupSpec, deformed: GroupSpec,
                seconds: dict):
    """``(mesh, theta, potential, V, report)`` of the fit's ``tile`` made clean: ``how``
    "remesh" (:func:`~escherkit.tile.remesh.remesh_tile`) or "clean" (the regular mesh,
    its interior re-placed), turned back into parameters and checked.  ValueError where
    the inverse finds no parameters in the weight range."""
    tries = REMESH_TRIES if how == "remesh" else (None,)
    best, error = None, None
    for settings in tries:
        t0 = time.perf_counter()
        try:
            if how == "remesh":
                mesh, W = remesh_tile(fit.mesh, tile, deformed, **settings,
                                      faces=max(len(fit.mesh.faces), SAVED_FACES))
            else:
                mesh, W = fit.mesh, clean_interior(fit.mesh, tile)
        except ValueError as err:   # (a later setting may still make one)
            error = error or err
            continue
        finally:
            seconds[how] = seconds.get(how, 0.0) + time.perf_counter() - t0
        t1 = time.perf_counter()
        tile_map = TutteMap(mesh, g, weight_range=fit.config.weight_range)
        try:
            theta, potential = tile_parameters(tile_map, W @ np.linalg.inv(fit.A).T)
        except ValueError as err:
            error = error or err
            continue
        finally:
            seconds["inverse"] = seconds.get("inverse", 0.0) + time.perf_counter() - t1
        share = sliver_share(W, mesh.faces)
        if best is None or share < best[0]:
            best = (share, mesh, tile_map, theta, potential)
        if share <= SLIVER_GOAL:
            break
    if best is None:
        raise error
    _, mesh, tile_map, theta, potential = best
    V = tile_map(theta, potential) @ fit.A.T
    return mesh, theta, potential, V, check_tile(mesh, deformed, V)


def tile_from_outline(mesh: TileMesh, outline: np.ndarray, group: GroupSpec | str,
                      A: np.ndarray, weight_range, deformed: GroupSpec | None = None,
                      max_vertices: int = 4 * SAVED_FACES) -> tuple:
    """The valid tile whose outline is ``outline`` (b, 2): the positions of
    ``mesh.boundary_loop`` under the lattice map ``A`` (a fitted boundary of ``group``'s
    tileable space, simple).  Returns ``(mesh, theta, potential, V, report)``: the outline
    triangulated anew (:func:`~escherkit.tile.remesh.remesh_outline`, at least
    :data:`SAVED_FACES` triangles, at most ``max_vertices`` vertices), its parameters in
    ``weight_range`` (the inverse), the canonical tile they give (``V @ A.T`` the tile)
    and its :func:`check_tile` report.  ValueError where the outline cannot be
    triangulated or no parameters in the range give it.  ``deformed``: the group under
    ``A`` (default ``group.deformed(A)``)."""
    g = get_group(group)
    deformed = g.deformed(A) if deformed is None else deformed
    new, W = remesh_outline(mesh, outline, deformed, faces=max(len(mesh.faces), SAVED_FACES),
                            max_vertices=max_vertices)
    tile_map = TutteMap(new, g, weight_range=weight_range)
    theta, potential = tile_parameters(tile_map, W @ np.linalg.inv(A).T)
    V = tile_map(theta, potential)
    return new, theta, potential, V, check_tile(new, deformed, V @ A.T)


def _with_uv(mesh, uv):
    return dataclasses.replace(mesh, uv=np.asarray(uv, dtype=np.float64))


def _remove_new(folder: Path, before: set) -> None:
    """Remove the files of ``folder`` whose names are not in ``before``."""
    for p in folder.iterdir():
        if p.name not in before and p.is_file():
            p.unlink(missing_ok=True)


def save_fit(fit, out_dir, target=None, table=None, picture: Picture | None = None,
             outline: np.ndarray | None = None, tiling_size: int = 1024,
             render_size: int = 128, texture_size: int = 128, extra: dict | None = None,
             overwrite: bool = False, clean: bool = True, parallel: str = "auto"
             ) -> OptimizeResult:
    """Write ``fit`` (a :class:`~escherkit.fit.escherize.FitResult`) as a run folder that
    :func:`escherkit.load_run` reads: the clean tile, its parameters, the target picture
    as its texture (see the module docs), the fit's numbers, the quality numbers
    (``quality``: slivers, stretch, stretch_above_4, colour_error) and the table of every
    group tried in result.json.

    ``picture``: the target picture already read (a picture target is read once); by
    default read from ``target`` when that names a picture (a shipped name, PNG, JPEG,
    WebP).  Like :func:`escherkit.fit.optimize` it holds the folder's lock, refuses a
    folder that holds a run unless ``overwrite``, and never overwrites a ``config.json``
    that escherkit did not write.  ``parallel``: where the tiling picture is drawn while
    the rest is written (``write_run``'s; "auto": a forked process on Linux, as the fit's
    workers are; "threads" in a process that must not fork).
    """
    t0 = time.perf_counter()
    check_mode(parallel)
    out_dir = Path(out_dir)
    refuse_existing_run(out_dir, overwrite, legacy_config)
    if picture is None and is_picture(target):
        picture = load_picture(target)
    with contextlib.ExitStack() as stack:
        tiling = None   # (None: write_run draws it)
        if picture is None:
            # a flat texture: the tiling picture shows only the outline, the same for the
            # fit's mesh as for the clean one, so it is drawn beside the re-triangulation
            _, deformed, tile = _fit_tile(fit)
            flat = np.full((1, texture_size, texture_size), FLAT_GREY, dtype=np.float32)
            prepare_png()   # (this process writes PNGs too: the forked one need not)
            tiling = stack.enter_context(beside(
                results._tiling_png, (fit.mesh, tile, flat, deformed, float(fit.phi),
                                      tiling_size, "proper"), parallel))
        saved = prepare_tile(fit, picture, outline, clean, texture_size)
        shown = None if not isinstance(target, (str, Path)) else str(target)
        spec = {"kind": "image", "target": picture.source} if saved.picture else \
            {"kind": "outline", "target": shown}
        T = saved.texture.shape[-1]
        config = OptimizeConfig(
            group=fit.group, guidance=spec, mesh_resolution=fit.mesh.resolution,
            render_size=render_size, batch_size=1, steps=0, texture_size=min(T, 4096),
            rgb=saved.texture.shape[0] == 3, random_background=False, texture_drop=0.0,
            augment=False, lattice=fit.config.lattice,
            weight_range=list(fit.config.weight_range), seed=fit.config.seed, lr_texture=0.05,
            check_files=False)
        params = {"theta": np.array(saved.theta, dtype=np.float64),
                  "phi": np.array(saved.phi, dtype=np.float64),
                  "lattice": np.array(saved.lattice_params, dtype=np.float64)}
        if saved.potential is not None:
            params["potential"] = np.array(saved.potential, dtype=np.float64)
        params.update(mesh_arrays(saved.mesh))
        params["uv"] = np.ascontiguousarray(saved.mesh.uv, dtype=np.float64)
        if saved.picture:
            params["texture"] = np.round(saved.texture * 255).astype(np.uint8)
        else:
            grey = float(saved.texture.flat[0])
            params["texture_logits"] = np.full(saved.texture.shape, math.log(
                grey - 0.05) - math.log(0.95 - grey), dtype=np.float32)
        fields = {"procrustes_distance": fit.distance, "group": fit.group,
                  "fit_seconds": fit.seconds, "fit_config": fit.config.to_dict(),
                  "target": shown, "texture": "picture" if saved.picture else "flat",
                  "quality": saved.quality, "notes": saved.notes,
                  "lattice_params": saved.lattice_params.tolist(),
                  "groups_tried": table or [], **(extra or {})}
        out_dir.mkdir(parents=True, exist_ok=True)
        with RunLock(out_dir):
            refuse_existing_run(out_dir, overwrite, legacy_config)  # again, now that it is ours
            t1 = time.perf_counter()
            fields["save_seconds"] = {**saved.seconds, "prepare": t1 - t0}
            before = {p.name for p in out_dir.iterdir()}
            try:
                report = write_run(out_dir, config, saved.mesh, saved.V, saved.group, saved.phi,
                                   saved.texture, params, [], fields, tiling_size=tiling_size,
                                   report=saved.report, note="saving the fitted tile",
                                   colouring="none" if saved.texture.shape[0] == 3 else "proper",
                                   parallel=parallel, tiling=tiling)
            except BaseException:
                # nothing to resume from (the fit is in memory): what this save began goes,
                # a folder it found empty is left empty (a run it overwrote stays marked)
                _remove_new(out_dir, before)
                raise
        return OptimizeResult(saved.mesh, saved.group, saved.V, saved.phi, saved.theta,
                              saved.texture, [], report, out_dir, config, saved.potential)
