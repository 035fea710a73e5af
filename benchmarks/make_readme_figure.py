"""The README's escherization figure: three held-out outlines (the best, a middle and the
worst of the benchmark), each fitted with ``--group auto``: target, tile, tiling.

    .venv/bin/python benchmarks/make_readme_figure.py [OUT.png]
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from PIL import Image  # noqa: E402

from escherkit.fit.escherize import FitConfig, escherize_groups, save_fit, shape_groups  # noqa: E402
from escherkit.fit.outline import load_outline, procrustes_align  # noqa: E402

HELDOUT = Path(__file__).resolve().parent / "heldout"
TARGETS = ("fa-fish", "fa-hippo", "fa-otter")


def main(out="reports/figures/readme_escherize.png") -> None:
    fig, axs = plt.subplots(len(TARGETS), 3, figsize=(9, 3 * len(TARGETS)))
    with tempfile.TemporaryDirectory() as tmp:
        for name, ax in zip(TARGETS, axs):
            P = load_outline(HELDOUT / f"{name}.txt")
            best, table = escherize_groups(P, shape_groups(), FitConfig())
            run = save_fit(best, Path(tmp) / name, None, table)
            ax[0].fill(*np.vstack([P, P[:1]]).T, color="0.25")
            ax[0].set_aspect("equal")
            ax[0].set_title(f"held-out target: {name}", fontsize=9)
            ax[0].set_xlim(ax[0].get_xlim())
            # the tile (with its lattice map) moved onto the target by the best similarity,
            # over the target in light grey
            loop = run.V[run.mesh.boundary_loop]
            a = procrustes_align(loop, P)
            c, s_ = np.cos(a["rotation"]), np.sin(a["rotation"])
            T = loop @ (a["scale"] * np.array([[c, -s_], [s_, c]])).T + a["translation"]
            ax[1].fill(*np.vstack([P, P[:1]]).T, color="0.85")
            ax[1].fill(*np.vstack([T, T[:1]]).T, facecolor="#c8775a", alpha=0.85,
                       edgecolor="0.15", linewidth=0.8)
            ax[1].set_aspect("equal")
            ax[1].set_title(f"tile · {best.group} · procrustes {best.distance:.3f}", fontsize=9)
            ax[2].imshow(Image.open(run.run_dir / "tiling.png"))
            ax[2].set_title("tiling (proper colouring)", fontsize=9)
            for a in ax:
                a.axis("off")
            print(f"{name}: {best.group} {best.distance:.4f} {run.report}")
    fig.tight_layout()
    fig.savefig(out, dpi=80)
    print("wrote", out)


if __name__ == "__main__":
    main(*sys.argv[1:])
