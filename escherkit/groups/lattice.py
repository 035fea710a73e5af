"""The lattice as a parameter: the area-preserving linear maps that keep a wallpaper group.

A wallpaper group conjugated by a linear map ``A`` is the same group (same orbifold, same
boundary conditions on the same sides) exactly when every generator ``A g A^-1`` is again
an isometry.  Up to a rotation (which only turns the picture) and a scale (fixed by the
tile's area), that leaves:

- ``"similarity"`` - o, o/hexagon, 2222, 2222/hexagon: translations and half-turns
  commute with every linear map, so every ``A`` of determinant 1 keeps the group.  Up to
  a rotation every such map is upper triangular (QR): ``[[exp(s), h], [0, exp(-s)]]``,
  two parameters ``(s, h)`` (log-stretch, shear).
- ``"stretch"`` - xx, xx/hexagon, \\*\\*, \\*x, 22x, 22x/hexagon, 22\\*, 2\\*22, \\*2222:
  rectangular and rhombic lattices whose mirrors and glides run along the canonical x and
  y axes; only a stretch along those axes keeps them: ``diag(exp(s), exp(-s))``, one
  parameter ``s``.
- ``"none"`` - 333, 442, 632 and their mirror relatives (and variants): the lattice is
  square or hexagonal and rigid; the identity, no parameter.

Key fact: the orbifold Tutte embedding is affine-covariant.  If ``V`` solves the canonical
system for weights ``w``, then ``V @ A.T`` is a valid tile of ``group.deformed(A)`` for
the same weights, so a deformed tile costs no new solve: ``emb(theta) @ A.T``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from .registry import get_group
from .spec import GroupSpec

if TYPE_CHECKING:  # torch is imported where a lattice map is made, not with the groups
    import torch

KINDS = ("similarity", "stretch", "none")

_KIND = {
    "o": "similarity", "o/hexagon": "similarity", "2222": "similarity",
    "2222/hexagon": "similarity",
    "xx": "stretch", "xx/hexagon": "stretch", "**": "stretch", "*x": "stretch",
    "22x": "stretch", "22x/hexagon": "stretch", "22*": "stretch", "2*22": "stretch",
    "*2222": "stretch",
    "333": "none", "333/hexagon": "none", "442": "none", "442/pentagon": "none",
    "632": "none", "632/pentagon": "none", "3*3": "none", "4*2": "none", "*333": "none",
    "*442": "none", "*632": "none",
}
_N_PARAMS = {"similarity": 2, "stretch": 1, "none": 0}


def lattice_kind(group: GroupSpec | str) -> str:
    """``"similarity"``, ``"stretch"`` or ``"none"``: which lattice maps keep ``group``.

    A deformed group answers for its canonical base group.
    """
    return _KIND[get_group(group).base.name]


def n_lattice_params(group: GroupSpec | str) -> int:
    """Number of lattice parameters of ``group``: 2 (similarity), 1 (stretch) or 0."""
    return _N_PARAMS[lattice_kind(group)]


def lattice_matrix(group: GroupSpec | str, params=None) -> torch.Tensor:
    """The area-preserving map ``A`` (2,2) of ``group``'s lattice for ``params``.

    Parameters
    ----------
    group : GroupSpec or str
    params : (n_lattice_params(group),) tensor or array-like, optional
        Unconstrained.  similarity: ``(s, h)`` -> ``[[exp(s), h], [0, exp(-s)]]``;
        stretch: ``(s,)`` -> ``diag(exp(s), exp(-s))``; none: ``()`` -> identity.
        ``None`` or zeros give the identity.

    Returns
    -------
    (2, 2) tensor of ``params``' dtype and device (float64 on the CPU for ``None`` or a
    non-tensor), ``det = 1``, differentiable in ``params``.

    Raises
    ------
    ValueError
        For ``params`` of the wrong length (the message gives the expected one).
    """
    import torch  # (here, not at the top: the groups import without torch)

    kind = lattice_kind(group)
    n = _N_PARAMS[kind]
    if params is None:
        params = torch.zeros(n, dtype=torch.float64)
    elif not isinstance(params, torch.Tensor):
        params = torch.as_tensor(params, dtype=torch.float64)
    if params.dim() != 1 or params.shape[0] != n:
        raise ValueError(f"lattice params of group {get_group(group).name} ({kind}): expected "
                         f"shape ({n},), got {tuple(params.shape)}")
    if not params.is_floating_point():
        params = params.to(torch.float64)
    eye = torch.eye(2, dtype=params.dtype, device=params.device)
    if kind == "none":
        return eye
    e = torch.exp(params[0])
    zero = torch.zeros((), dtype=params.dtype, device=params.device)
    h = params[1] if kind == "similarity" else zero
    return torch.stack([torch.stack([e, h]), torch.stack([zero, 1.0 / e])])


def lattice_params_from_matrix(group: GroupSpec | str, A) -> torch.Tensor:
    """Inverse of :func:`lattice_matrix`: the (n_lattice_params(group),) float64 params of
    ``A`` (2,2).

    Raises
    ------
    ValueError
        When ``A`` is not of the group's form (upper triangular with det 1, diagonal with
        det 1, or the identity).
    """
    import torch

    A = (A.detach().cpu().to(torch.float64) if hasattr(A, "detach")
         else torch.tensor(np.array(A, dtype=np.float64)))
    kind = lattice_kind(group)
    if A.shape != (2, 2) or A[0, 0] <= 0:
        raise ValueError(f"A: expected a (2, 2) map with A[0, 0] > 0, got {A.tolist()}")
    s = torch.log(A[0, 0])
    params = {"similarity": torch.stack([s, A[0, 1]]), "stretch": s[None],
              "none": torch.zeros(0, dtype=torch.float64)}[kind]
    if not torch.allclose(lattice_matrix(group, params), A, rtol=0, atol=1e-12):
        raise ValueError(f"A = {A.tolist()} is not a lattice map of group "
                         f"{get_group(group).name} ({kind}; see lattice_matrix)")
    return params


def deform_group(group: GroupSpec | str, A) -> GroupSpec:
    """``group`` conjugated by ``A`` (2,2); see :meth:`GroupSpec.deformed`."""
    return get_group(group).deformed(A)
