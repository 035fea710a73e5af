"""``escherkit`` command line: generate, escherize, render-tiling, groups."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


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
    p.add_argument("--device", default="cpu", help="torch device, e.g. cuda (default: cpu)")
    p.add_argument("--checkpoint-every", type=int, default=200,
                   help="steps between checkpoints (default: %(default)s)")
    p.add_argument("--resume", action="store_true",
                   help="continue the run in --out from its checkpoint")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="escherkit",
        description="Escher-like tilings: a textured mesh whose copies tile the plane, "
                    "optimised for a text prompt (SDS) or a target picture.")
    sub = ap.add_subparsers(dest="command", required=True)

    g = sub.add_parser("generate", help="text prompt -> tiling, with Stable Diffusion (SDS); "
                       "needs the model weights (a GPU is advised)")
    g.add_argument("--prompt", required=True, action="append",
                   help="text prompt; give it k times with --split k for split tiles")
    g.add_argument("--model", default="stabilityai/stable-diffusion-2-1-base",
                   help="Stable Diffusion hub id (in the local cache) or a local folder "
                        "(default: %(default)s)")
    g.add_argument("--guidance-scale", type=float, default=100.0,
                   help="classifier-free guidance scale (default: %(default)s)")
    g.add_argument("--negative-prompt", default="", help="negative prompt (default: empty)")
    g.add_argument("--textual-inversion", help="learned embedding file for a new concept")
    g.add_argument("--split", type=int, default=1, help="k sub-tiles, one prompt each")
    g.add_argument("--internal-symmetry", action="store_true",
                   help="optimise the look of the copies around a cone point together")
    _common(g, steps=6000, size=512, batch=8, mesh=40)

    e = sub.add_parser("escherize", help="target picture or silhouette -> tiling (offline, "
                       "runs on a CPU in minutes)")
    e.add_argument("--target", required=True,
                   help="a PNG (RGBA: alpha is the mask; else non-white is the shape) or a "
                        "shipped target name: bird, fish, lizard")
    _common(e, steps=400, size=128, batch=1, mesh=24)

    r = sub.add_parser("render-tiling", help="draw the tiling of a finished run again")
    r.add_argument("run_dir", help="a run folder written by generate or escherize")
    r.add_argument("--size", type=int, default=2048, help="pixels (default: %(default)s)")
    r.add_argument("--colouring", default="orientation",
                   choices=["orientation", "random", "none"])
    r.add_argument("--out", help="PNG path (default: RUN_DIR/tiling_<size>.png)")

    sub.add_parser("groups", help="list the wallpaper groups")
    return ap


def _config_from(args, guidance: dict):
    from .optimize import OptimizeConfig

    return OptimizeConfig(
        group=args.group, guidance=guidance, mesh_resolution=args.mesh_resolution,
        render_size=args.resolution, batch_size=args.batch_size, steps=args.steps,
        texture_size=args.texture_size, rgb=args.rgb, seed=args.seed, device=args.device,
        checkpoint_every=args.checkpoint_every,
        split=getattr(args, "split", 1),
        internal_symmetry=getattr(args, "internal_symmetry", False),
        augment=guidance["kind"] != "image",
    )


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    if args.command == "groups":
        from . import get_group, group_names

        for name in group_names():
            g = get_group(name)
            print(f"{name:12s} {g.iuc:5s} {g.copies_per_cell:2d} copies/cell  {g.description}")
        return 0
    if args.command == "render-tiling":
        return _render_tiling(args)
    from .optimize import optimize

    if args.command == "generate":
        spec = {"kind": "sds", "prompt": args.prompt if len(args.prompt) > 1 else
                args.prompt[0], "model": args.model, "guidance_scale": args.guidance_scale,
                "negative_prompt": args.negative_prompt}
        if args.textual_inversion:
            spec["textual_inversion"] = args.textual_inversion
        if len(args.prompt) not in (1, args.split):
            print(f"error: expected 1 or --split={args.split} prompts, got "
                  f"{len(args.prompt)}", file=sys.stderr)
            return 2
    else:
        spec = {"kind": "image", "target": args.target}
    try:
        config = _config_from(args, spec)
        result = optimize(config, out_dir=args.out, resume=args.resume)
    except (ValueError, FileNotFoundError, FileExistsError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    print(f"{result.report}\nresults in {result.run_dir}")
    return 0


def _render_tiling(args) -> int:
    import torch

    from .export import save_png
    from .optimize import OptimizeConfig, TileOptimizer
    from .tiling import tiling_image

    run = Path(args.run_dir)
    if not (run / "config.json").exists() or not (run / "params.pt").exists():
        print(f"error: {run} is not a finished run (expected config.json and params.pt)",
              file=sys.stderr)
        return 2
    config = OptimizeConfig.from_dict(json.loads((run / "config.json").read_text()))
    config.device = "cpu"
    opt = TileOptimizer(config, guidance=[_NoGuidance()])
    params = torch.load(run / "params.pt", weights_only=False)
    with torch.no_grad():
        opt.embedding.theta.copy_(params["theta"])
        if opt.embedding.potential is not None and "potential" in params:
            opt.embedding.potential.copy_(params["potential"])
        opt.phi.copy_(params["phi"])
        opt.texture_logits.copy_(params["texture_logits"])
        V = opt.vertices().numpy()
        tex = opt.texture()
    img = tiling_image(opt.mesh, V, tex, opt.group, phi=float(opt.phi.detach()), size=args.size,
                       colouring=args.colouring)
    out = Path(args.out) if args.out else run / f"tiling_{args.size}.png"
    save_png(out, img)
    print(f"wrote {out}")
    return 0


class _NoGuidance:
    """Placeholder guidance for redrawing a finished run (never called)."""

    def __call__(self, images, alpha=None):
        raise RuntimeError("no guidance: this optimiser only redraws a saved run")


if __name__ == "__main__":
    sys.exit(main())
