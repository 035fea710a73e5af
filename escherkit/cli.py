"""``escherkit`` command line: generate, escherize, render-tiling, groups, sweep."""

from __future__ import annotations

import argparse
import atexit
import contextlib
import gc
import json
import os
import signal
import sys
import threading
from pathlib import Path

import escherkit as ek

# numpy and SciPy only here: the escherize command, groups, --help and every check of the
# arguments run without torch (its import takes about 2 s).  The commands that need it
# (generate, the render loop, render-tiling, sweep) call the package's public names
# (ek.optimize, ek.load_run, ek.sweep), which bind their module on first use.  _startup
# first: numpy's unused submodules deferred before SciPy's import asks for them.
from . import _startup  # noqa: F401
from .data.picture import load_picture
from .experiments import RESULTS
from .fit.configs import OptimizeConfig, legacy_config, resolve_device
from .fit.escherize import FitConfig, escherize_groups, is_picture, save_fit, shape_groups
from .fit.outline import load_outline, picture_outline
from .groups import get_group, group_names
from .io.runfolder import claim_run_dir, refuse_existing_run
from .pictures.export import save_png
from .pictures.tiling import COLOURINGS, tiling_image


def _common(p: argparse.ArgumentParser, steps: int, size: int, batch: int, mesh: int):
    p.add_argument("--group", default="632",
                   help="wallpaper group, orbifold (632) or IUC (p6) name; "
                        "`escherkit groups` lists them (default: %(default)s)")
    p.add_argument("--out", required=True, help="run folder for checkpoints and results")
    p.add_argument("--steps", type=int, default=steps, help="optimisation steps "
                   "(default: %(default)s)")
    p.add_argument("--resolution", type=int, default=size,
                   help="render size in pixels, square (default: %(default)s)")
    p.add_argument("--mesh-resolution", type=int, default=mesh,
                   help="vertices per side of the tile mesh (default: %(default)s)")
    p.add_argument("--batch-size", type=int, default=batch,
                   help="renders per step (default: %(default)s)")
    p.add_argument("--texture-size", type=int, default=512,
                   help="texture pixels per side (default: %(default)s)")
    p.add_argument("--rgb", action="store_true", help="colour texture instead of greyscale")
    p.add_argument("--seed", type=int, default=0, help="random seed (default: %(default)s)")
    p.add_argument("--device", default="auto",
                   help="torch device: auto (CUDA when available, else the CPU), cpu, cuda "
                        "or cuda:N (default: %(default)s)")
    p.add_argument("--checkpoint-every", type=int, default=200,
                   help="steps between checkpoints (default: %(default)s)")
    p.add_argument("--resume", action="store_true",
                   help="continue the run in --out from its checkpoint")
    p.add_argument("--weight-range", type=float, nargs=2, metavar=("LO", "HI"),
                   default=[0.05, 0.95],
                   help="bounds of the Laplacian's edge weights, 0 < LO < HI; HI/LO caps "
                        "how thin a feature can get (default: %(default)s, the paper's)")
    p.add_argument("--overwrite", action="store_true",
                   help="start afresh in an --out that holds a run (its results are replaced)")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="escherkit",
        description="Escher-like tilings: a textured mesh whose copies tile the plane, "
                    "optimised for a text prompt (SDS) or a target picture.")
    sub = ap.add_subparsers(dest="command", required=True)

    _add_generate(sub)
    _add_escherize(sub)
    _add_render_tiling(sub)
    sub.add_parser("groups", help="list the wallpaper groups")
    _add_sweep(sub)
    return ap


def _add_generate(sub) -> None:
    """``escherkit generate``: text prompt -> tiling (SDS)."""
    g = sub.add_parser("generate", help="text prompt -> tiling, with Stable Diffusion (SDS); "
                       "needs the model weights (a GPU is advised)")
    g.add_argument("--prompt", required=True, action="append",
                   help="text prompt; give it k times with --split k for split tiles")
    g.add_argument("--model", default="stabilityai/stable-diffusion-2-1-base",
                   help="Stable Diffusion hub id (in the local cache) or a local folder "
                        "(default: %(default)s)")
    g.add_argument("--guidance-scale", type=float, default=100.0,
                   help="classifier-free guidance scale (default: %(default)s)")
    g.add_argument("--guidance-convention", default="paper", choices=["paper", "diffusers"],
                   help="classifier-free guidance: paper = eps_c + s (eps_c - eps_u) (the "
                        "paper's), diffusers = eps_u + s (eps_c - eps_u) (default: "
                        "%(default)s)")
    g.add_argument("--negative-prompt", default="", help="negative prompt (default: empty)")
    g.add_argument("--textual-inversion", help="learned embedding file for a new concept")
    g.add_argument("--allow-download", action="store_true",
                   help="download the model weights from the Hugging Face hub when they are "
                        "not in the local cache (needs internet; default: never download)")
    g.add_argument("--split", type=int, default=1, help="k sub-tiles, one prompt each")
    g.add_argument("--internal-symmetry", action="store_true",
                   help="optimise the look of the copies around a cone point together")
    g.add_argument("--lattice", action="store_true",
                   help="also optimise the lattice (an area-preserving shear/stretch that "
                        "keeps the group; the paper keeps it fixed)")
    _common(g, steps=6000, size=512, batch=8, mesh=40)


def _add_escherize(sub) -> None:
    """``escherkit escherize``: target outline or picture -> tiling."""
    e = sub.add_parser("escherize", help="target outline or picture -> tiling (offline, "
                       "seconds to a minute on a CPU)")
    e.add_argument("--target", required=True,
                   help="a picture: PNG, JPEG or WebP (the figure: its opaque part, else "
                        "what differs from the plain background around it; the tile's "
                        "texture is the picture), an SVG (its first closed path), a polygon "
                        "text file (x y per line) or a shipped target name")
    e.add_argument("--groups", help="comma-separated groups to try (overrides --group); "
                   "the best by procrustes distance is kept")
    e.add_argument("--method", choices=["fit", "render"], default="fit",
                   help="fit: the outline fitted directly (global start + refinement, no "
                        "rendering), the tile's interior cleaned and a picture target "
                        "carried onto it as its texture; render: the paper's raster "
                        "loop on the picture (default: %(default)s)")
    e.add_argument("--fixed-lattice", action="store_true",
                   help="keep the group's canonical lattice (by default its area-preserving "
                        "shear/stretch is optimised with the tile)")
    e.add_argument("--mesh-faces", type=int, default=FitConfig.mesh_faces,
                   help="fit: triangles of the graded mesh's interior inside the fine "
                        "boundary, 0 for the group's regular mesh (default: %(default)s)")
    e.add_argument("--starts", type=int, default=FitConfig.starts,
                   help="fit: global starts explored per group (default: %(default)s)")
    e.add_argument("--finish", type=int, default=FitConfig.finish,
                   help="fit: runs refined to the end, the closest after the exploration "
                        "over all groups; 0 for the best of each group. More starts and "
                        "runs find closer tiles, slower: --starts 6 --finish 8 takes about "
                        "1.4x the fit's time (default: %(default)s)")
    _common(e, steps=400, size=128, batch=1, mesh=24)
    e.set_defaults(group="auto", steps=None, mesh_resolution=None,
                   weight_range=[0.005, 0.995], texture_size=128)
    for action in e._actions:
        if action.dest == "group":
            action.help = ("wallpaper group, orbifold (2222) or IUC (p2) name, or 'auto': "
                           "every group whose tile can change shape (default: auto)")
        elif action.dest == "steps":
            action.help = "optimisation steps (default: fit 150 per group, render 400)"
        elif action.dest == "mesh_resolution":
            action.help = ("vertices per side of the tile mesh (default: fit about 64 "
                           "boundary vertices, render 24)")


def _add_render_tiling(sub) -> None:
    """``escherkit render-tiling``: a finished run's tiling drawn again."""
    r = sub.add_parser(
        "render-tiling", help="draw the tiling of a finished run again",
        description="Draw the tiling of a run as a PNG that copies of the tile cover edge "
                    "to edge (clipped at the frame). A larger --size shows more detail "
                    "(the same copies, rendered at the larger scale; --cells sets how many "
                    "lattice cells span the shorter side) or, with --cell-size, more copies "
                    "at the same scale. Detail is bounded by the run's texture and mesh: "
                    "past one texture pixel per picture pixel the texture is magnified.")
    r.add_argument("run_dir", help="a run folder written by generate or escherize")
    r.add_argument("--size", default="2048", metavar="N|WxH",
                   help="picture size in pixels: N (square) or WxH, e.g. 3000x2000 "
                        "(default: 2048)")
    scale = r.add_mutually_exclusive_group()
    scale.add_argument("--cells", type=float, default=None,
                       help="lattice cells across the shorter side (default 3): a larger "
                            "--size gives more detail")
    scale.add_argument("--cell-size", type=float, default=None, metavar="PX",
                       help="pixels per lattice cell: a larger --size gives more copies "
                            "(the run's texture size shows it at full resolution)")
    r.add_argument("--colouring", default="proper",
                   choices=["proper", "orientation", "random", "none"],
                   help="proper: neighbours differ, as few colours as the tiling allows "
                        "(default: %(default)s)")
    r.add_argument("--out", help="PNG path (default: RUN_DIR/tiling_<W>x<H>.png, or "
                                 "tiling_<N>.png for a square)")


def _add_sweep(sub) -> None:
    """``escherkit sweep``: a grid of configs on Ray."""
    w = sub.add_parser("sweep", help="run a grid of configs, one run folder each, on Ray (this "
                       "machine or a cluster); again, it only does what is missing")
    w.add_argument("spec", help="JSON file: a list of configs, or {\"base\": {...}, \"grid\": "
                   "{field: [values]}, \"configs\": [...]}")
    w.add_argument("--out", required=True, help="sweep root: run folders, results.csv")
    w.add_argument("--address", help="Ray cluster to join, e.g. auto (default: a new local one)")
    w.add_argument("--workers", type=int, help="at most N runs at a time (default: as the "
                   "CPUs and GPUs allow)")
    w.add_argument("--return-files", action="store_true", help="cluster without shared "
                   "storage: runs work on their node and send their files back to --out")


def _config_from(args, guidance: dict, check_files: bool = True):

    # the raster loop fits one group; escherize's "auto" (outline fit only) stands for the
    # loop's usual group there
    return OptimizeConfig(
        group=args.group if args.group != "auto" else "632", guidance=guidance,
        mesh_resolution=24 if args.mesh_resolution is None else args.mesh_resolution,
        render_size=args.resolution, batch_size=args.batch_size,
        steps=400 if args.steps is None else args.steps,
        texture_size=args.texture_size, rgb=args.rgb, seed=args.seed, device=args.device,
        checkpoint_every=args.checkpoint_every,
        split=getattr(args, "split", 1),
        internal_symmetry=getattr(args, "internal_symmetry", False),
        augment=guidance["kind"] != "image",
        lattice=(not args.fixed_lattice) if args.command == "escherize" else args.lattice,
        weight_range=list(args.weight_range), check_files=check_files,
    )


def _error(err: BaseException) -> int:
    """Print a one-line ``error: ...`` for bad input (no traceback); exit status 2."""
    msg = getattr(err, "cli_message", None)
    if msg is None:
        if isinstance(err, PermissionError):
            msg = f"cannot write {err.filename or 'the output'}: permission denied"
        elif isinstance(err, OSError) and err.strerror and err.filename:
            msg = f"{err.filename}: {err.strerror}"
        else:
            msg = str(err) or type(err).__name__
    print(f"error: {msg}", file=sys.stderr)
    return 2


#: Exceptions that mean bad input or an unusable folder: a message, not a traceback.
BAD_INPUT = (ValueError, OSError, ImportError)


def _check_args(args) -> None:
    """Checks of options that no config object makes, before any work (ValueError)."""
    steps = getattr(args, "texture_steps", None)
    if steps is not None and steps < 0:
        raise ValueError(f"--texture-steps: expected a number of steps >= 0, got {steps}")


@contextlib.contextmanager
def _terminate_as_interrupt():
    """SIGTERM (a kill, a scheduler's stop) is handled as Ctrl-C: the run stops the way
    it does on Ctrl-C (a checkpoint, the lock released, no empty folder left), through the
    SIGINT handler of the moment (which holds it back during an optimiser update)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        current = signal.getsignal(signal.SIGINT)
        if callable(current):
            current(signal.SIGINT, frame)
        else:
            raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def run() -> None:
    """The ``escherkit`` command (and ``python -m escherkit``, ``python -m
    escherkit.cli``): :func:`main`, with the garbage collector told that what is loaded
    by then stays (``gc.freeze``): its full collections during the run then skip the
    objects the imports made (half a million where torch is imported; tens of thousands
    without it); no object is kept that would otherwise be freed before the process ends.
    The end is :func:`_exit`'s."""
    gc.freeze()
    _exit(main())


def _exit(code: int) -> None:
    """End the command with ``code``: the exit handlers (``atexit``) run and the standard
    streams are flushed, as at a normal exit, and then the process ends (``os._exit``)
    without the interpreter's teardown, which frees the hundreds of modules one by one:
    0.07-0.1 s of an escherize command here, for nothing (by then every file is closed
    and every worker joined).  ``sys.exit`` where a thread that is not a daemon still runs
    (a normal exit waits for it) or the interpreter has no way to run the handlers
    first."""
    run_handlers = getattr(atexit, "_run_exitfuncs", None)
    waiting = [t for t in threading.enumerate()
               if t is not threading.main_thread() and not t.daemon and t.is_alive()]
    if run_handlers is None or waiting:
        sys.exit(code)
    run_handlers()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError, AttributeError):   # a closed pipe, a closed stream
            pass
    os._exit(code)


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        _check_args(args)
    except ValueError as err:
        return _error(err)
    with _terminate_as_interrupt():
        return _main(args)


def _main(args) -> int:
    if args.command == "groups":

        for name in group_names():
            g = get_group(name)
            print(f"{name:12s} {g.iuc:5s} {g.copies_per_cell:2d} copies/cell  {g.description}")
        return 0
    if args.command == "render-tiling":
        try:
            return _render_tiling(args)
        except BAD_INPUT as err:
            return _error(err)
    if args.command == "sweep":
        return _sweep(args)

    if args.command == "generate":
        spec = {"kind": "sds", "prompt": args.prompt if len(args.prompt) > 1 else
                args.prompt[0], "model": args.model, "guidance_scale": args.guidance_scale,
                "negative_prompt": args.negative_prompt}
        if args.guidance_convention != "paper":
            spec["guidance_convention"] = args.guidance_convention
        if args.textual_inversion:
            spec["textual_inversion"] = args.textual_inversion
        if args.allow_download:
            spec["local_files_only"] = False
        if len(args.prompt) not in (1, args.split):
            print(f"error: expected 1 or --split={args.split} prompts, got "
                  f"{len(args.prompt)}", file=sys.stderr)
            return 2
    else:
        if args.method == "fit" and args.resume:
            print("error: --resume continues a --method render run; the outline fit "
                  "(--method fit, the default) takes seconds: run it again", file=sys.stderr)
            return 2
        if args.method == "fit":
            # the options shared with the raster loop are checked as for it, before any work
            shared = argparse.Namespace(**vars(args))
            shared.steps = 0 if args.steps is None else args.steps
            shared.mesh_resolution = (24 if args.mesh_resolution is None
                                      else args.mesh_resolution)
            try:
                # (the target itself is read by the fit, which takes outlines too)
                device = _config_from(shared, {"kind": "image", "target": args.target},
                                      check_files=False).device
                if device not in ("auto", "cpu"):  # the fit runs on the CPU; a named
                    resolve_device(device)         # device must still exist
            except BAD_INPUT as err:
                return _error(err)
            return _escherize_claimed(args)
        if args.group == "auto" or args.groups:
            print("error: --method render fits one group; give --group NAME",
                  file=sys.stderr)
            return 2
        args.steps = 400 if args.steps is None else args.steps
        args.mesh_resolution = 24 if args.mesh_resolution is None else args.mesh_resolution
        spec = {"kind": "image", "target": args.target}
    if args.resume and args.overwrite:
        print("error: --resume and --overwrite exclude each other: give one", file=sys.stderr)
        return 2
    try:
        config = _config_from(args, spec)
        result = ek.optimize(config, out_dir=args.out, resume=args.resume,
                             overwrite=args.overwrite)
    except BAD_INPUT as err:
        return _error(err)
    except KeyboardInterrupt:
        print(f"stopped; run the same command with --resume to continue the run in "
              f"{args.out}", file=sys.stderr)
        return 130
    print(f"{result.report}\nresults in {result.run_dir}")
    return 0


def _escherize_claimed(args) -> int:
    """:func:`_escherize` with ``--out`` locked first (a busy folder is refused before the
    fit, in a moment) and created only for the run: a refused, failed or stopped run leaves
    no empty folder and no lock."""
    try:
        with claim_run_dir(args.out) as lock, lock.lent():
            return _escherize(args)
    except BAD_INPUT as err:
        return _error(err)
    except KeyboardInterrupt:
        return 130


def _escherize(args) -> int:
    import time
    import warnings


    t0 = time.perf_counter()
    try:
        if args.groups:
            groups = [get_group(g.strip()).name for g in args.groups.split(",") if g.strip()]
        elif args.group == "auto":
            groups = shape_groups()
        else:
            groups = [get_group(args.group).name]
        out = Path(args.out)
        # before the fit's seconds, not after
        refuse_existing_run(out, args.overwrite, legacy_config)
        picture = None
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                if is_picture(args.target):  # read once: its outline, then its texture
                    picture = load_picture(args.target)
                    target = picture_outline(picture)
                else:
                    target = load_outline(args.target)
            except (OverflowError, FloatingPointError) as err:  # e.g. 1e300 coordinates
                raise ValueError(f"--target: expected an outline of coordinates float64 "
                                 f"can square (below about 1e150), got {args.target} "
                                 f"({type(err).__name__})") from None
        notes = [str(w.message) for w in caught] + list(getattr(picture, "notes", ()))
        for note in notes:
            print(f"warning: {note}", file=sys.stderr)
        kw = {"steps": args.steps} if args.steps is not None else {}
        config = FitConfig(mesh_resolution=args.mesh_resolution, seed=args.seed,
                           weight_range=tuple(args.weight_range),
                           lattice=not args.fixed_lattice, mesh_faces=args.mesh_faces,
                           starts=args.starts, finish=args.finish, **kw)

        def progress(row):
            if not row["refined"]:
                score = row["start_score"]
                print(f"  {row['group']:12s} start "
                      f"{'none' if score is None else f'{score:.4f}'}: not refined "
                      "(farther than the best starts)", flush=True)
                return
            if row["distance"] is None:
                print(f"  {row['group']:12s} no simple outline came of its starts", flush=True)
                return
            print(f"  {row['group']:12s} procrustes distance {row['distance']:.4f}  "
                  f"{_validity(row['valid'])}  {row['seconds']:.1f} s",
                  flush=True)

        print(f"escherize {args.target}: {len(target)}-point outline, groups "
              f"{', '.join(groups)}")
        best, table = escherize_groups(target, groups, config, progress=progress)
        t_fit = time.perf_counter()
        result = save_fit(best, out, args.target, table, picture=picture, outline=target,
                          render_size=args.resolution, texture_size=args.texture_size,
                          extra={"seconds": t_fit - t0}, overwrite=args.overwrite)
    except (RuntimeError, *BAD_INPUT) as err:
        return _error(err)
    except KeyboardInterrupt:
        return 130
    q = json.loads((result.run_dir / "result.json").read_text())["quality"]
    colour = f", colour error {q['colour_error']:.3f}" if "colour_error" in q else ""
    print(f"best: {best.group}, procrustes distance {best.distance:.4f}\n{result.report}\n"
          f"mesh: slivers {100 * q['slivers']:.1f}% (angle < 5 deg), texture stretch "
          f"{q['stretch']:.2f} ({100 * q['stretch_above_4']:.1f}% of the area beyond 4:1)"
          f"{colour}\nresults in {result.run_dir} ({time.perf_counter() - t0:.1f} s: fit "
          f"{t_fit - t0:.1f} s, remesh + map + save {time.perf_counter() - t_fit:.2f} s)")
    return 0


def _validity(valid) -> str:
    """A table row's ``valid`` in words (None: not checked, farther than a valid tile)."""
    return "not checked" if valid is None else ("valid" if valid else "INVALID")


def _picture_size(text: str) -> tuple[int, int]:
    """``N`` or ``WxH`` -> (H, W) pixels."""
    parts = str(text).lower().split("x")
    try:
        values = [int(p) for p in parts]
    except ValueError:
        values = []
    if len(values) not in (1, 2) or min(values) < 1:
        raise ValueError(f"--size: expected a positive number of pixels, N or WxH, got "
                         f"{text!r}")
    W, H = (values[0], values[0]) if len(values) == 1 else values
    return H, W


def _render_tiling(args) -> int:
    H, W = _picture_size(args.size)
    if args.colouring not in COLOURINGS:
        raise ValueError(f"--colouring: expected one of {COLOURINGS}, got {args.colouring!r}")
    for name, value in (("--cells", args.cells), ("--cell-size", args.cell_size)):
        if value is not None and not value > 0:
            raise ValueError(f"{name}: expected a positive number, got {value}")
    run = ek.load_run(args.run_dir)
    name = f"tiling_{W}.png" if W == H else f"tiling_{W}x{H}.png"
    out = Path(args.out) if args.out else run.run_dir / name
    if not out.parent.is_dir():
        raise ValueError(f"--out: expected a file in an existing folder, got {str(out)!r}")
    img = tiling_image(run.mesh, run.V, run.texture, run.group, phi=run.phi,
                       size=(H, W), colouring=args.colouring, cells=args.cells,
                       cell_size=args.cell_size)
    save_png(out, img)
    print(f"wrote {out} ({W} x {H} px)")
    return 0


def _sweep(args) -> int:
    try:
        df = ek.sweep(args.spec, args.out, address=args.address, workers=args.workers,
                      return_files=args.return_files)
    except (TypeError, *BAD_INPUT) as err:
        return _error(err)
    except KeyboardInterrupt:
        print("interrupted; run the same command again to go on", file=sys.stderr)
        return 130
    failed = df[df["status"] == "failed"]
    print(f"{len(df)} runs: {int((df['status'] == 'done').sum())} done "
          f"({int(df['reused'].sum())} reused), {len(failed)} failed; table in "
          f"{Path(args.out) / RESULTS}")
    for run_dir, error in zip(failed["run_dir"], failed["error"]):
        print(f"failed: {run_dir}: {error}", file=sys.stderr)
    return 1 if len(failed) else 0


if __name__ == "__main__":
    run()
