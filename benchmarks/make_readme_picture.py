"""The README's picture figure: a colour picture escherized with ``--group auto`` - the
target, its texture with the mesh's vt, the tile, the tiling - with the procrustes
distance, colour error, texture stretch, slivers and seconds.

    .venv/bin/python benchmarks/make_readme_picture.py [OUT.png]
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from PIL import Image  # noqa: E402

import escherkit as ek  # noqa: E402
from escherkit.data import PICTURES_DIR  # noqa: E402
from escherkit.fit.escherize import FitConfig, escherize_groups, save_fit  # noqa: E402
from escherkit.fit.outline import picture_outline  # noqa: E402
from escherkit.guidance.image_target import load_picture  # noqa: E402


def main(out="reports/figures/readme_picture.png", picture=PICTURES_DIR / "tropical_fish.png"):
    t0 = time.perf_counter()
    pic = load_picture(picture)
    outline = picture_outline(pic)
    best, table = escherize_groups(outline, None, FitConfig())
    t_fit = time.perf_counter() - t0
    with tempfile.TemporaryDirectory() as tmp:
        res = save_fit(best, Path(tmp) / "run", str(picture), table, picture=pic,
                       outline=outline)
        t_all = time.perf_counter() - t0
        run = ek.load_run(res.run_dir)
        q = json.loads((res.run_dir / "result.json").read_text())["quality"]
        fig, ax = plt.subplots(1, 4, figsize=(16, 4.8))
        rgb = np.moveaxis(pic.image(), 0, -1)
        a = pic.coverage[..., None]
        ax[0].imshow(rgb * a + (1 - a), interpolation="nearest")  # on white
        ax[0].set_title(f"target: {Path(picture).name} (CC BY 4.0)", fontsize=9)
        ax[1].imshow(np.moveaxis(run.texture, 0, -1), extent=(0, 1, 0, 1))
        ax[1].triplot(*run.mesh.uv.T, run.mesh.faces, lw=0.25, color="k")
        ax[1].set_title(f"texture.png = the picture, and the mesh's vt\ntexture stretch "
                        f"{q['stretch']:.2f} ({100 * q['stretch_above_4']:.1f}% of the area "
                        f"beyond 4:1)", fontsize=9)
        ax[2].imshow(Image.open(res.run_dir / "tile.png"))
        ax[2].set_title(f"tile · {best.group} · procrustes {best.distance:.3f}\ncolour error "
                        f"{q['colour_error']:.3f} · slivers {100 * q['slivers']:.1f}%",
                        fontsize=9)
        ax[3].imshow(Image.open(res.run_dir / "tiling.png"))
        ax[3].set_title(f"tiling · fit {t_fit:.0f} s, remesh + map + save {t_all - t_fit:.1f} s\n"
                        f"(a shared 2-core CPU, load {os.getloadavg()[0]:.0f})", fontsize=9)
        for a in ax:
            a.axis("off")
        fig.tight_layout()
        fig.subplots_adjust(top=0.86)  # room for the two-line titles
        fig.savefig(out, dpi=80)
    print(f"{best.group} {best.distance:.4f} {q} fit {t_fit:.1f} s, all {t_all:.1f} s; "
          f"wrote {out}")


if __name__ == "__main__":
    main(*sys.argv[1:])
