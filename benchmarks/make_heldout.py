"""Rebuild the held-out outlines of ``benchmarks/heldout`` and the tuning outlines of
``benchmarks/tuning`` (see their READMEs for licences).

    python benchmarks/make_heldout.py    # needs fontawesomefree and scikit-image

Each outline is the outer contour of a silhouette nobody on the project drew, simplified
(Douglas-Peucker) to at most 60 points and written as ``x y`` lines.  These outlines are
for measuring only: nothing in escherkit is tuned on them.  The tuning outlines are other
icons of the same package, disjoint from the held-out ones: settings are chosen on them.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from escherkit.fit.outline import _mask_outline, load_outline, simplify_outline
from escherkit.io.atomic import atomic_write_text

HERE = Path(__file__).resolve().parent / "heldout"
TUNING = Path(__file__).resolve().parent / "tuning"
#: Font Awesome Free 6.6.0 solid icons (CC BY 4.0), one closed outline each.
ICONS = ("crow", "cow", "fish", "frog", "hippo", "horse", "kiwi-bird", "locust", "otter",
         "spider", "worm")
#: Icons of the same set for choosing settings (never in ICONS).
TUNING_ICONS = ("cat", "dog", "dragon", "shrimp", "chess-knight", "person-running", "hand-lizard",
                "jet-fighter",
                # 17 more (issue 20): figures of other kinds, whose first path is simple
                "feather", "fish-fins", "paw", "bug", "mosquito", "hand", "person-swimming",
                "ghost", "chess-rook", "chess-queen", "chess-bishop", "plane", "key",
                "umbrella", "bell", "user-astronaut", "mitten")
POINTS = 60


def icon_dir() -> Path:
    import fontawesomefree

    return Path(fontawesomefree.__file__).parent / "static" / "fontawesomefree" / "svgs" / \
        "solid"


def write(name: str, P: np.ndarray, source: str, folder: Path = HERE) -> None:
    P = simplify_outline(P, POINTS)
    P = (P - P.mean(0)) / np.ptp(P, axis=0).max()  # centred, unit size
    lines = [f"# {name}: {source}; {len(P)} points, counter-clockwise"]
    lines += [f"{x:.6f} {y:.6f}" for x, y in P]
    atomic_write_text(folder / f"{name}.txt", "\n".join(lines) + "\n")


def main() -> None:
    from skimage import data

    HERE.mkdir(exist_ok=True)
    for name in ICONS:
        write(f"fa-{name}", load_outline(icon_dir() / f"{name}.svg"),
              f"Font Awesome Free 6.6.0 solid/{name}.svg, CC BY 4.0")
    write("skimage-horse", _mask_outline(~data.horse(), "skimage horse"),
          "scikit-image data.horse() (openclipart, CC0)")
    print(f"wrote {len(ICONS) + 1} outlines to {HERE}")
    TUNING.mkdir(exist_ok=True)
    assert not set(TUNING_ICONS) & set(ICONS)
    for name in TUNING_ICONS:
        write(f"fa-{name}", load_outline(icon_dir() / f"{name}.svg"),
              f"Font Awesome Free 6.6.0 solid/{name}.svg, CC BY 4.0", TUNING)
    print(f"wrote {len(TUNING_ICONS)} outlines to {TUNING}")


if __name__ == "__main__":
    main()
