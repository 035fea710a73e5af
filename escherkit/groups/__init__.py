"""The wallpaper groups as data: the lowest wing of escherkit.

Owns the 17 groups and their general tiles (``catalog``: corners and side pairings, plain
data), the isometries they are made of (``isometry``), orbifold facts derived from the data
(``orbifold``: corner classes, translation symmetries), name look-up (``registry``) and the
lattice maps that keep a group (``lattice``). Imports nothing else of escherkit.
"""

from __future__ import annotations

from . import isometry
from .catalog import GROUPS
from .lattice import (
    deform_group,
    lattice_kind,
    lattice_matrix,
    lattice_params_from_matrix,
    n_lattice_params,
)
from .registry import get_group, group_names
from .spec import GroupSpec, SidePairing

__all__ = ["GROUPS", "GroupSpec", "SidePairing", "deform_group", "get_group", "group_names",
           "isometry", "lattice_kind", "lattice_matrix", "lattice_params_from_matrix",
           "n_lattice_params"]
