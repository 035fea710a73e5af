"""The picture side of escherize on the held-out colour pictures (benchmarks/
heldout_pictures, never tuned on): per picture the fit's procrustes distance, then the
saved tile's colour error, texture stretch, share of area stretched beyond 4:1, slivers
and the seconds of each step after the fit (re-triangulation, inverse, picture map, the
whole save with its pictures); beside them, in the same process, the baseline: the same
fit saved on its regular mesh with the interior re-placed (``prepare_tile(...,
remesh=False)``, the method before the re-triangulation).

    python benchmarks/bench_pictures.py            # every shape group (escherize auto)
    python benchmarks/bench_pictures.py --quick    # two groups, a light fit
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

from escherkit.fit.escherize import FitConfig, escherize_groups
from escherkit.fit.outline import picture_outline
from escherkit.fit.saving import prepare_tile, save_fit
from escherkit.guidance.image_target import load_picture

HERE = Path(__file__).resolve().parent


def pictures() -> list[Path]:
    return sorted((HERE / "heldout_pictures").glob("*.png"))


def main(argv=None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--json", help="write the rows here")
    args = ap.parse_args(argv)
    cfg = FitConfig(offsets=8, rotations=4, refine_corners=2, starts=1, steps=40,
                    explore_steps=10) if args.quick else FitConfig()
    groups = ["442", "2222"] if args.quick else None
    rows = []
    print(f"{'picture':22s} {'group':>8s} {'dist':>7s} {'colour':>7s} {'stretch':>7s} "
          f"{'>4:1':>6s} {'slivers':>7s} {'fit s':>6s} {'remesh':>6s} {'inverse':>7s} "
          f"{'map':>6s} {'save s':>6s}   baseline: slivers, stretch, >4:1")
    for path in pictures():
        pic = load_picture(path)
        outline = picture_outline(pic)
        t0 = time.perf_counter()
        best, table = escherize_groups(outline, groups, cfg)
        t_fit = time.perf_counter() - t0
        saved = prepare_tile(best, pic, outline)
        base = prepare_tile(best, pic, outline, remesh=False).quality  # the baseline
        with tempfile.TemporaryDirectory() as tmp:
            t1 = time.perf_counter()
            save_fit(best, Path(tmp) / "run", str(path), table, picture=pic, outline=outline)
            t_save = time.perf_counter() - t1
        q, s = saved.quality, saved.seconds
        row = {"picture": path.stem, "group": best.group, "distance": best.distance,
               **q, **{f"base_{k}": v for k, v in base.items()}, "fit_s": t_fit,
               **{f"{k}_s": v for k, v in s.items()}, "save_s": t_save}
        rows.append(row)
        print(f"{path.stem:22s} {best.group:>8s} {best.distance:7.4f} {q['colour_error']:7.3f} "
              f"{q['stretch']:7.2f} {100 * q['stretch_above_4']:5.1f}% "
              f"{100 * q['slivers']:6.1f}% {t_fit:6.1f} {s.get('remesh', s.get('clean', 0)):6.2f} "
              f"{s.get('inverse', 0):7.2f} {s['map']:6.2f} {t_save:6.2f}   "
              f"{100 * base['slivers']:5.1f}% {base['stretch']:6.2f} "
              f"{100 * base['stretch_above_4']:5.1f}%", flush=True)
    for key in ("distance", "colour_error", "stretch", "stretch_above_4", "slivers",
                "base_slivers", "base_stretch", "base_stretch_above_4", "remesh_s",
                "inverse_s", "map_s", "save_s"):
        values = [r[key] for r in rows if key in r]  # (a fallback has no remesh time)
        if values:
            print(f"median {key}: {statistics.median(values):.4f} ({len(values)} pictures)")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2))
    return rows


if __name__ == "__main__":
    main()
