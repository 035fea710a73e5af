"""Generate the target silhouettes in ``escherkit/data/targets/`` (bird, fish, lizard).

Each target is a 256x256 RGBA PNG: the alpha channel is the silhouette (one
connected blob covering roughly half of the image) and the grey RGB values are
a simple interior drawing (body tone, darker stripes or feathers, a white eye
with a black pupil) for texture guidance. Shapes are unions of ellipses and
polygons drawn with PIL at 4x resolution and downsampled for antialiased edges.

Run ``python -m escherkit.data.make_targets`` to rewrite the files; the output
is deterministic.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

SIZE = 256
SUPER = 4
BODY, DARK, LIGHT, EYE, PUPIL = 150, 80, 205, 245, 15
TARGETS_DIR = Path(__file__).resolve().parent / "targets"


class _Canvas:
    """A silhouette mask and a grey drawing at ``SUPER`` times the target size."""

    def __init__(self):
        n = SIZE * SUPER
        self.mask = Image.new("L", (n, n), 0)
        self.grey = Image.new("L", (n, n), 255)
        self._m = ImageDraw.Draw(self.mask)
        self._g = ImageDraw.Draw(self.grey)

    @staticmethod
    def _pts(points):
        return [(x * SUPER, y * SUPER) for x, y in points]

    def ellipse(self, cx, cy, rx, ry, tone=BODY, shape=True):
        box = [(cx - rx) * SUPER, (cy - ry) * SUPER, (cx + rx) * SUPER, (cy + ry) * SUPER]
        if shape:
            self._m.ellipse(box, fill=255)
        self._g.ellipse(box, fill=tone)

    def polygon(self, points, tone=BODY, shape=True):
        if shape:
            self._m.polygon(self._pts(points), fill=255)
        self._g.polygon(self._pts(points), fill=tone)

    def line(self, points, width, tone=DARK):
        self._g.line(self._pts(points), fill=tone, width=int(width * SUPER), joint="curve")

    def eye(self, cx, cy, r):
        self.ellipse(cx, cy, r, r, EYE, shape=False)
        self.ellipse(cx + 0.2 * r, cy, 0.5 * r, 0.5 * r, PUPIL, shape=False)

    def to_rgba(self) -> Image.Image:
        mask = self.mask.resize((SIZE, SIZE), Image.LANCZOS)
        grey = np.asarray(self.grey.resize((SIZE, SIZE), Image.LANCZOS)).astype(np.float32)
        a = np.asarray(mask).astype(np.float32) / 255.0
        grey = a * grey + (1.0 - a) * 255.0
        g = np.clip(np.round(grey), 0, 255).astype(np.uint8)
        rgba = np.stack([g, g, g, np.asarray(mask)], axis=-1)
        return Image.fromarray(rgba, "RGBA")


def _arc(cx, cy, rx, ry, a0, a1, n=24):
    return [
        (cx + rx * math.cos(a0 + (a1 - a0) * i / n), cy + ry * math.sin(a0 + (a1 - a0) * i / n))
        for i in range(n + 1)
    ]


def draw_fish() -> Image.Image:
    """A fish swimming right: oval body, forked tail, dorsal and belly fins, stripes."""
    c = _Canvas()
    c.polygon([(70, 128), (12, 62), (34, 128), (12, 194)])
    c.polygon([(104, 58), (150, 22), (176, 62)])
    c.polygon([(118, 196), (150, 230), (164, 194)])
    c.ellipse(140, 128, 104, 74)
    for x in (100, 130, 160):
        c.line(_arc(x, 128, 16, 66, -1.25, 1.25), width=9)
    c.line(_arc(206, 128, 12, 46, -1.2, 1.2), width=5)
    c.line([(222, 150), (238, 146)], width=4)
    c.eye(212, 108, 12)
    return c.to_rgba()


def draw_bird() -> Image.Image:
    """A plump bird standing left-facing: round body, head, beak, raised wing, tail."""
    c = _Canvas()
    c.polygon([(190, 146), (244, 106), (246, 146), (200, 190)])
    c.ellipse(140, 144, 92, 76)
    c.ellipse(84, 80, 52, 50)
    c.polygon([(40, 66), (8, 88), (42, 100)], tone=DARK)
    c.polygon([(110, 204), (104, 240), (130, 240), (132, 208)])
    c.polygon([(150, 208), (150, 240), (176, 240), (170, 204)])
    c.polygon([(120, 124), (236, 92), (214, 154), (150, 170)], tone=LIGHT)
    for k in range(3):
        y = 118 + 16 * k
        c.line([(140 + 10 * k, y + 18), (226 - 8 * k, y - 14 + 6 * k)], width=5)
    c.eye(74, 70, 12)
    return c.to_rgba()


def _tapered(centre, widths):
    """Polygon around a polyline ``centre`` whose width varies as ``widths``."""
    left, right = [], []
    for i, ((x, y), w) in enumerate(zip(centre, widths)):
        x0, y0 = centre[max(i - 1, 0)]
        x1, y1 = centre[min(i + 1, len(centre) - 1)]
        dx, dy = x1 - x0, y1 - y0
        n = math.hypot(dx, dy) or 1.0
        nx, ny = -dy / n * w / 2, dx / n * w / 2
        left.append((x + nx, y + ny))
        right.append((x - nx, y - ny))
    return left + right[::-1]


def draw_lizard() -> Image.Image:
    """A gecko seen from above: head, fat body, four bent legs with toes, a curled tail."""
    c = _Canvas()
    tail = [(128, 170), (126, 200), (132, 222), (150, 238), (176, 244), (200, 238), (214, 222)]
    c.polygon(_tapered(tail, np.linspace(40, 10, len(tail))))
    c.ellipse(214, 222, 5, 5)
    for side in (-1, 1):
        for hip, knee, foot in (
            ((128 + 30 * side, 84), (128 + 74 * side, 76), (128 + 84 * side, 34)),
            ((128 + 30 * side, 150), (128 + 70 * side, 160), (128 + 80 * side, 196)),
        ):
            c.polygon(_tapered([hip, knee, foot], [30, 26, 22]))
            c.ellipse(*knee, 13, 13)
            fx, fy = foot
            for a in (-0.9, 0.0, 0.9):
                up = -1 if fy < 128 else 1
                tx = fx + 20 * math.sin(a) * side
                ty = fy + 20 * math.cos(a) * up
                c.ellipse(tx, ty, 9, 9)
            c.ellipse(fx, fy, 15, 15)
    c.ellipse(128, 122, 50, 70)
    c.ellipse(128, 44, 36, 36)
    c.polygon([(100, 36), (128, 2), (156, 36)])
    for y in (96, 120, 144):
        c.line(_arc(128, y, 46, 14, 0.25, math.pi - 0.25), width=8)
    c.eye(112, 34, 8)
    c.eye(144, 34, 8)
    return c.to_rgba()


DRAWERS = {"bird": draw_bird, "fish": draw_fish, "lizard": draw_lizard}


def coverage(image: Image.Image) -> float:
    """Fraction of pixels with alpha above one half."""
    return float((np.asarray(image)[..., 3] > 127).mean())


def main(out_dir: Path = TARGETS_DIR) -> None:
    """Write every target PNG into ``out_dir`` and print its coverage."""
    out_dir.mkdir(parents=True, exist_ok=True)
    for name, draw in DRAWERS.items():
        image = draw()
        path = out_dir / f"{name}.png"
        image.save(path, optimize=True)
        print(f"{path}: coverage {coverage(image):.2f}, {path.stat().st_size} bytes")


if __name__ == "__main__":
    main()
