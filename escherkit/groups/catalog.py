"""The 17 wallpaper groups (plus variants) as data.  See ``shared/design/GROUPS.md``."""

from __future__ import annotations

import numpy as np

from .isometry import glide, rotation, translation
from .spec import GroupSpec, SidePairing

S3 = np.sqrt(3.0)
# Square [-1,1]^2, counter-clockwise from the bottom-left corner.
BL, BR, TR, TL = (-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)
SQUARE = [BL, BR, TR, TL]  # sides: 0 bottom, 1 right, 2 top, 3 left


def _hexagon():
    return [(np.cos(np.pi * k / 3), np.sin(np.pi * k / 3)) for k in range(6)]


#: Pentagons (counter-clockwise) with their midpoint corner on the last side, for the
#: general tiles of 442 (corners 1 and 3 quarter-turn centres) and of 632 (corner 1 a
#: sixth-turn, corner 3 a third-turn centre); the other corners meet at 360 degrees.
P4_PENTAGON = np.array([(-(S3 - 1) / 2, (S3 + 1) / 2), (-S3 / 2, 0.5), (0.0, 0.0),
                        (S3 / 2, 0.5), ((S3 - 1) / 2, (S3 + 1) / 2), (0.0, (S3 + 1) / 2)])
P6_PENTAGON = np.array([(0.0, 2.0), (-S3, 1.0), (0.0, 0.0), (S3 / 2, 0.5), (S3 / 2, 1.5),
                        (S3 / 4, 1.75)])


def _pentagon_pairings(Q: np.ndarray, angle1: float, angle3: float) -> tuple:
    """The pairings of a pentagon ``Q`` (with its midpoint corner 5): the two sides at
    corner 1 turned onto each other by ``angle1`` about it, those at corner 3 by
    ``angle3``, and the halves of the last side swapped about its midpoint."""
    return (SidePairing(1, 0, rotation(angle1, Q[1])), SidePairing(3, 2, rotation(angle3, Q[3])),
            SidePairing(4, 5, rotation(180, Q[5])))


def _split_hexagon(hexa: np.ndarray, split) -> np.ndarray:
    """Corners of the hexagon ``hexa`` with the midpoints of the sides ``split`` added."""
    out = []
    for k in range(6):
        out.append(hexa[k])
        if k in split:
            out.append(0.5 * (hexa[k] + hexa[(k + 1) % 6]))
    return np.array(out)


def _build() -> list[GroupSpec]:
    P = SidePairing
    hexa = np.array(_hexagon())
    groups = [
        GroupSpec(
            "o", "p1", SQUARE,
            pairings=(P(3, 1, translation((2, 0))), P(0, 2, translation((0, 2)))),
            copies_per_cell=1,
            description="two independent translations only (a torus)",
        ),
        GroupSpec(
            "o/hexagon", "p1", hexa,
            pairings=tuple(P(k, k + 3, translation(-(hexa[k] + hexa[(k + 1) % 6])))
                           for k in range(3)),
            copies_per_cell=1,
            description="translations only, hexagonal basic tile (three pairs of sides)",
        ),
        GroupSpec(
            "2222", "p2", [BL, (0, -1), BR, TR, (0, 1), TL],
            pairings=(P(5, 2, translation((2, 0))), P(3, 4, rotation(180, (0, 1))),
                      P(0, 1, rotation(180, (0, -1)))),
            copies_per_cell=2,
            description="four kinds of half-turn centres",
        ),
        GroupSpec(
            "2222/hexagon", "p2", _split_hexagon(hexa, (1, 2, 4, 5)),
            pairings=(P(0, 5, translation(-(hexa[0] + hexa[1]))),
                      *(P(s, s + 1, rotation(180, 0.5 * (hexa[k] + hexa[(k + 1) % 6])))
                        for s, k in ((1, 1), (3, 2), (6, 4), (8, 5)))),
            copies_per_cell=2,
            description="four kinds of half-turn centres (hexagonal tile: one pair of "
                        "opposite sides, four sides turned about their midpoints)",
        ),
        GroupSpec(
            "442", "p4", SQUARE,
            pairings=(P(3, 2, rotation(90, TL)), P(1, 0, rotation(90, BR))),
            copies_per_cell=4,
            description="quarter-turn centres of two kinds and half-turn centres",
        ),
        GroupSpec(
            "442/pentagon", "p4", P4_PENTAGON,
            pairings=_pentagon_pairings(P4_PENTAGON, 90, 90),
            copies_per_cell=4,
            description="quarter-turn centres of two kinds and half-turn centres "
                        "(pentagonal tile: two pairs about the quarter-turn corners, one "
                        "side turned about its midpoint)",
        ),
        GroupSpec(
            "333", "p3", [(0, -1), (S3, 0), (0, 1), (-S3, 0)],
            pairings=(P(2, 1, rotation(120, (0, 1))), P(0, 3, rotation(120, (0, -1)))),
            copies_per_cell=3,
            description="three kinds of third-turn centres (rhombus tile)",
        ),
        GroupSpec(
            "333/hexagon", "p3", hexa,
            pairings=tuple(P(k, (k - 1) % 6, rotation(120, hexa[k])) for k in (0, 2, 4)),
            copies_per_cell=3,
            description="three kinds of third-turn centres (hexagonal tile, three pairs)",
        ),
        GroupSpec(
            "632", "p6", [(-1, 0), (0, 0), (1, 0), (0, S3)],
            pairings=(P(3, 2, rotation(60, (0, S3))), P(0, 1, rotation(180, (0, 0)))),
            copies_per_cell=6,
            description="sixth-, third- and half-turn centres",
        ),
        GroupSpec(
            "632/pentagon", "p6", P6_PENTAGON,
            pairings=_pentagon_pairings(P6_PENTAGON, 60, 120),
            copies_per_cell=6,
            description="sixth-, third- and half-turn centres (pentagonal tile: a pair "
                        "about the sixth-turn corner, a pair about the third-turn corner, "
                        "one side turned about its midpoint)",
        ),
        GroupSpec(
            "xx", "pg", SQUARE,
            pairings=(P(3, 1, translation((2, 0))), P(0, 2, glide((0, 0), (0, 1), (0, 2)))),
            copies_per_cell=2,
            description="parallel glide reflections, no mirrors (a Klein bottle)",
        ),
        GroupSpec(
            "xx/hexagon", "pg", hexa,
            pairings=(P(1, 4, translation(hexa[5] - hexa[1])),
                      P(2, 3, glide((0, 0), (0, 1), hexa[3] + hexa[2] * (1, -1))),
                      P(5, 0, glide((0, 0), (0, 1), hexa[0] - hexa[5] * (-1, 1)))),
            copies_per_cell=2,
            description="parallel glide reflections, no mirrors (hexagonal tile: a pair "
                        "of opposite sides, two pairs of neighbouring sides glided)",
        ),
        GroupSpec(
            "**", "pm", SQUARE,
            pairings=(P(0, 2, translation((0, 2))),),
            mirrors=(1, 3),
            copies_per_cell=2,
            description="parallel mirrors",
        ),
        GroupSpec(
            "*x", "cm", SQUARE,
            pairings=(P(0, 2, glide((0, 0), (0, 1), (0, 2))),),
            mirrors=(1, 3),
            copies_per_cell=2,
            description="parallel mirrors with glides between them",
        ),
        GroupSpec(
            "22x", "pgg", SQUARE,
            pairings=(P(0, 2, glide((0, 0), (0, 1), (0, 2))),
                      P(3, 1, glide((0, 0), (1, 0), (2, 0)))),
            copies_per_cell=4,
            description="perpendicular glides and half-turns, no mirrors",
        ),
        GroupSpec(
            "22x/hexagon", "pgg", _split_hexagon(hexa, (0, 2)),
            pairings=(P(0, 1, rotation(180, 0.5 * (hexa[0] + hexa[1]))),
                      P(3, 4, rotation(180, 0.5 * (hexa[2] + hexa[3]))),
                      P(2, 6, glide((0, 0), (0, 1), hexa[4] - hexa[1] * (-1, 1))),
                      P(5, 7, glide((0, 0), (1, 0), hexa[5] - hexa[3] * (1, -1)))),
            copies_per_cell=4,
            description="perpendicular glides and half-turns, no mirrors (hexagonal tile: "
                        "two sides turned about their midpoints, two pairs glided)",
        ),
        GroupSpec(
            "2*22", "cmm", [(0, 0), (2, 0), (1, 1), (0, 2)],
            pairings=(P(1, 2, rotation(180, (1, 1))),),
            mirrors=(0, 3),
            copies_per_cell=4,
            description="perpendicular mirrors and half-turns off the mirrors",
        ),
        GroupSpec(
            "4*2", "p4g", SQUARE,
            pairings=(P(3, 2, rotation(90, TL)),),
            mirrors=(0, 1),
            copies_per_cell=8,
            description="quarter-turns off the mirrors, mirror corners of angle 90 degrees",
        ),
        GroupSpec(
            "3*3", "p31m", [(-1, 0), (1, 0), (0, 1 / S3)],
            pairings=(P(2, 1, rotation(120, (0, 1 / S3))),),
            mirrors=(0,),
            copies_per_cell=6,
            description="third-turns off the mirrors, mirror corners of angle 60 degrees",
        ),
        GroupSpec(
            "22*", "pmg", [BL, BR, (1, 0), TR, TL, (-1, 0)],
            pairings=(P(1, 2, rotation(180, (1, 0))), P(4, 5, rotation(180, (-1, 0)))),
            mirrors=(0, 3),
            copies_per_cell=4,
            description="parallel mirrors and half-turns between them",
        ),
        GroupSpec(
            "*2222", "pmm", SQUARE, pairings=(), mirrors=(0, 1, 2, 3),
            copies_per_cell=4, description="mirrors in a rectangular grid",
        ),
        GroupSpec(
            "*333", "p3m1", [(-1, 0), (1, 0), (0, S3)], pairings=(), mirrors=(0, 1, 2),
            copies_per_cell=6, description="mirrors in an equilateral triangle grid",
        ),
        GroupSpec(
            "*442", "p4m", [(0, 0), (2, 0), (0, 2)], pairings=(), mirrors=(0, 1, 2),
            copies_per_cell=8, description="mirrors of a square grid with its diagonals",
        ),
        GroupSpec(
            "*632", "p6m", [(0, 0), (S3, 0), (0, 1)], pairings=(), mirrors=(0, 1, 2),
            copies_per_cell=12, description="mirrors of the 30-60-90 triangle grid",
        ),
    ]
    return groups


GROUPS: dict[str, GroupSpec] = {g.name: g for g in _build()}
