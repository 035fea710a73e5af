"""Looking groups up by name: orbifold notation or IUC."""

from __future__ import annotations

from .catalog import GROUPS
from .spec import GroupSpec

_IUC = {}
for _g in GROUPS.values():
    _IUC.setdefault(_g.iuc.lower(), _g.name)
def group_names(variants: bool = True) -> list[str]:
    """Orbifold names of all 17 groups, plus the variants (``"o/hexagon"``, ...)."""
    return [n for n in GROUPS if variants or "/" not in n]


def get_group(name: str | GroupSpec) -> GroupSpec:
    """The group called ``name`` in orbifold notation (``"632"``) or IUC (``"p6"``).

    Raises
    ------
    ValueError
        For an unknown name; the message lists every valid name in both notations.
    """
    if isinstance(name, GroupSpec):
        return name
    if not isinstance(name, str):
        raise ValueError(f"group name: expected a str, got {type(name).__name__}")
    key = name.strip()
    if key in GROUPS:
        return GROUPS[key]
    if key.lower() in _IUC:
        return GROUPS[_IUC[key.lower()]]
    listing = ", ".join(f"{g.name} ({g.iuc})" for g in GROUPS.values())
    raise ValueError(f"unknown wallpaper group {name!r}; expected one of: {listing}")
