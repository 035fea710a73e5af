"""The differentiable orbifold Tutte embedding (paper, Sec. 3.3): :class:`OrbifoldTutte`.

Vertex positions ``V(theta)`` solve one sparse linear system: the boundary conditions of
the group (paper, Eq. 1) and the harmonic equations of a Laplacian whose directed edge
weights are ``w = 0.05 + 0.9 * sigmoid(theta)`` (Eq. 2; the range (0.05, 0.95) is a
parameter, ``weight_range``).  The forward pass factorises ``A(w)`` once (sparse LU) and
keeps the factors for the adjoint solve ``A^T lambda = dL/dx`` of the backward pass:
``dL/dw_e = -lambda^T A_e x``.

The system itself, its factorisation and adjoint are numpy and SciPy
(:mod:`escherkit.tile.tutte`, which imports without torch); this module adds torch's
side - the module, the autograd function, random and safe steps of theta - and gives
every public name of :mod:`~escherkit.tile.tutte` as well.
"""

from __future__ import annotations

import math
import weakref

import numpy as np
import torch

from ..groups import GroupSpec
from ..groups.lattice import lattice_matrix
from .bounds import MIN_AREA_RATIO, representable_margin
from .mesh import TileMesh
from .tutte import (  # noqa: F401  (the system's public names, read here as before)
    MAX_WEIGHT_RATIO,
    METIS_GAIN,
    ORDERINGS,
    SERIAL_BLAS_MIN,
    SMOOTH_ABS,
    W_MIN,
    W_SPAN,
    WEIGHT_RANGE,
    Factorization,
    TutteSystem,
    VertexRoles,
    circulation_matrix,
    embedding_args,
    one_blas_thread,
    smooth_abs_width,
    theta_from_weights,
    tutte_system,
    vertex_roles,
    weight_range_bounds,
)


def weights_from_theta(theta: torch.Tensor, weight_range=WEIGHT_RANGE) -> torch.Tensor:
    """Edge weights ``lo + (hi - lo) * sigmoid(theta)`` in ``weight_range = (lo, hi)``
    (default the paper's (0.05, 0.95))."""
    lo, span = weight_range_bounds(weight_range)
    return lo + span * torch.sigmoid(theta)


_CHECK_EMBEDDINGS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def random_theta(mesh: TileMesh, std: float, seed: int, smooth: bool = True,
                 modes: int = 3, laplacian: str = "auto") -> torch.Tensor:
    """Random edge parameters (E,) float64 of standard deviation ``std`` (at most).

    ``smooth=False``: i.i.d. normal per directed edge (such noise averages out: the tile
    barely moves).  ``smooth=True``: a smooth random field over the tile - a few random
    plane waves of a pull along the edge direction, an anisotropic stretch and a level -
    which bends the tile into Escher-like shapes.  Reproducible from ``seed``.
    ``std`` must be finite and >= 0, ``modes`` (plane waves per field) a positive int.

    The tile of the result is representable in float64: where the embedding of ``mesh``
    (with ``laplacian``) would put a triangle below :data:`~escherkit.tile.checks.MIN_AREA_RATIO`
    of the mean (a directed Laplacian squeezes a strip of the mesh geometrically, by up
    to the weight ratio per edge: 19^30 over 30 edges) or stretch the tile beyond
    :data:`~escherkit.tile.checks.MAX_EXTENT_RATIO` times its size, the field is scaled down,
    close to the largest scale that keeps the tile within both bounds (its smallest
    triangle ends within a factor 1000 of the bound, or the scale within 1e-3; a few
    solves); the
    standard deviation returned may then be below ``std``.
    """
    if not isinstance(mesh, TileMesh):
        raise ValueError(f"mesh: expected a TileMesh (escherkit.make_mesh), got "
                         f"{type(mesh).__name__}")
    if isinstance(std, bool) or not isinstance(std, (int, float, np.integer, np.floating)) \
            or not (math.isfinite(std) and std >= 0):
        raise ValueError(f"std: expected a finite number >= 0, got {std!r}")
    if isinstance(modes, bool) or not isinstance(modes, (int, np.integer)) or modes < 1:
        raise ValueError(f"modes: expected a positive int, got {modes!r}")
    rng = np.random.default_rng(seed)
    if not smooth:
        th = rng.standard_normal(mesh.n_edges)
    else:
        X, (src, dst) = mesh.vertices, mesh.edges.T
        mid, d = 0.5 * (X[src] + X[dst]), X[dst] - X[src]
        d = d / np.linalg.norm(d, axis=1, keepdims=True)
        size = float(np.ptp(X, axis=0).max())

        def waves(dim):
            out = np.zeros((len(mid), dim))
            for _ in range(modes):
                k = rng.normal(size=2) * 2 * np.pi / size
                out += np.cos(mid @ k + rng.uniform(0, 2 * np.pi))[:, None] * rng.normal(size=dim)
            return out

        pull, stretch, level = waves(2), waves(2), waves(1)[:, 0]
        th = (pull * d).sum(1) + (stretch * d).sum(1) ** 2 + level
        th = (th - th.mean()) / th.std()
    theta = torch.as_tensor(std * th)
    per_mesh = _CHECK_EMBEDDINGS.setdefault(mesh, {})
    if laplacian not in per_mesh:
        per_mesh[laplacian] = OrbifoldTutte(mesh, mesh.group, laplacian=laplacian)
    emb = per_mesh[laplacian]  # its own parameters are never changed: theta is passed in
    def ratio(scale):
        with torch.no_grad():
            return representable_margin(mesh, emb(scale * theta))

    r_hi = ratio(1.0)
    if r_hi >= MIN_AREA_RATIO:
        return theta
    # the largest scale in (0, 1) that keeps every triangle above the bound: the smallest
    # area falls about geometrically with the scale, so interpolate log(area) in the
    # bracket [lo (passes), hi (fails)], with bisection while the area is not positive
    lo, hi, r_lo = 0.0, 1.0, ratio(0.0)
    goal = np.log(10 * MIN_AREA_RATIO)
    for _ in range(12):
        if r_hi > 0:
            t = (np.log(r_lo) - goal) / (np.log(r_lo) - np.log(r_hi))
            mid = lo + (hi - lo) * float(np.clip(t, 0.05, 0.95))
        else:
            mid = 0.5 * (lo + hi)
        r = ratio(mid)
        if r >= MIN_AREA_RATIO:
            lo, r_lo = mid, r
            if r < 1e3 * MIN_AREA_RATIO or hi - lo < 1e-3:
                break
        else:
            hi, r_hi = mid, r
    return lo * theta


def tile_representable(embedding, theta: torch.Tensor | None = None,
                       lattice_params: torch.Tensor | None = None) -> bool:
    """True when the tile of ``embedding`` (at ``theta``, default its own parameters) has
    no triangle below :data:`~escherkit.tile.checks.MIN_AREA_RATIO` of the mean triangle and
    is no more than :data:`~escherkit.tile.checks.MAX_EXTENT_RATIO` times its size.

    ``lattice_params``: judge the deformed tile ``V @ A.T`` instead, ``A =
    lattice_matrix(group, lattice_params)`` (a lattice map keeps the areas but can stretch
    a tile past the extent bound)."""
    with torch.no_grad():
        V = embedding(theta)
        if lattice_params is not None and len(lattice_params):
            A = lattice_matrix(embedding.group, lattice_params.detach().to(V.dtype))
            V = V @ A.to(V.device).T
    return representable_margin(embedding.mesh, V) >= MIN_AREA_RATIO


def safe_step(embedding, step, max_halvings: int = 10,
              lattice_params: torch.Tensor | None = None) -> float:
    """Run ``step()`` (e.g. ``optimizer.step``) and keep the tile representable.

    The parameters of ``embedding`` (``theta`` and, for the balanced Laplacian, the
    potential) are remembered before the step; if the tile after it has a triangle below
    :data:`~escherkit.tile.checks.MIN_AREA_RATIO` of the mean, or is stretched past
    :data:`~escherkit.tile.checks.MAX_EXTENT_RATIO`, the step of these parameters is
    halved, up to ``max_halvings`` times, then undone.  The exact theorem keeps every
    tile valid; this keeps the float64 tile valid too (a run cannot end on a tile that
    saving refuses).

    ``lattice_params`` (the optimised lattice map's parameters, when there are any): the
    tile judged is the deformed one, ``V @ A.T``, and the lattice step is shortened with
    the others (a legal lattice map can stretch a valid tile past the extent bound).
    Other parameters of the optimiser (texture) keep their full step.  Costs one extra
    solve per call.  Returns the fraction of the step kept (1, 1/2, ..., or 0).
    """
    params = list(embedding.parameters())
    if lattice_params is not None and len(lattice_params):
        params.append(lattice_params)
    else:
        lattice_params = None
    before = [p.detach().clone() for p in params]
    step()
    if all(torch.equal(p, b) for p, b in zip(params, before)):
        return 1.0  # the tile did not move (e.g. texture-only steps): no solve needed
    frac = 1.0
    for k in range(max_halvings + 1):
        if tile_representable(embedding, lattice_params=lattice_params):
            return frac
        if k == max_halvings:
            break
        frac *= 0.5
        with torch.no_grad():
            for p, b in zip(params, before):
                p.copy_(0.5 * (p + b))
    with torch.no_grad():
        for p, b in zip(params, before):
            p.copy_(b)
    return 0.0

class _TutteSolve(torch.autograd.Function):
    """x = A(w)^{-1} b with the adjoint backward; one factorisation per forward."""

    @staticmethod
    def forward(ctx, w, system):
        factors = system.factorize(w.detach().cpu().numpy())
        x = factors.solve()
        ctx.factors, ctx.x = factors, x
        return torch.from_numpy(x)

    @staticmethod
    def backward(ctx, grad_x):
        g = grad_x.detach().cpu().numpy().astype(np.float64)
        return torch.from_numpy(ctx.factors.gradient(ctx.x, g)), None


def solve_tutte(system: TutteSystem, w: torch.Tensor) -> torch.Tensor:
    """Differentiable solve: weights (E,) or (B,E) float64 -> positions (n,2) or (B,n,2)."""
    if w.dim() == 1:
        return _TutteSolve.apply(w, system).reshape(system.n, 2)
    return torch.stack([_TutteSolve.apply(wi, system) for wi in w]).reshape(-1, system.n, 2)


class OrbifoldTutte(torch.nn.Module):
    """Vertex positions of a valid tile as a differentiable function of edge parameters.

    Parameters
    ----------
    mesh : TileMesh
        From :func:`escherkit.make_mesh`.
    group : GroupSpec or str
        The wallpaper group whose boundary conditions the tile satisfies.

    Attributes
    ----------
    theta : torch.nn.Parameter, (E,) float64
        One parameter per directed edge; zero (uniform weights 0.5) at start.

    weight_range : (lo, hi), optional
        Bounds of the edge weights, ``0 < lo < hi`` (default the paper's (0.05, 0.95);
        ``hi / lo`` caps how thin a feature can get).

    laplacian : {"auto", "directed", "symmetric", "balanced"}
        ``"directed"``: one weight per directed edge, the Laplacian need not be symmetric
        (paper, Sec. 3.3).  ``"symmetric"``: the weights of an edge's two directions are
        averaged.  ``"balanced"``: directed weights ``w = S + |c| + c`` with ``S`` the
        symmetric weights of ``theta`` and ``c = C @ potential`` the co-boundary of a
        potential on the faces (:func:`circulation_matrix`; ``|c|`` smoothed).  ``"auto"``
        (default) is directed, except for the groups whose boundary conditions are kept
        by a translation (o, o/hexagon, xx, **, *x): there a directed Laplacian has no
        harmonic solution with the group's fixed lattice unless the random walk has no
        drift (the pinned gauge vertex absorbs the defect and the tile can fold), and
        "auto" is "balanced".  Balanced weights are exactly the positive directed weights
        whose in-weight equals the out-weight at every vertex (``c`` a circulation) with
        no drift (``c`` without flux around the lattice, i.e. a co-boundary): the
        continuous-time walk with these rates (generator ``L``) has the uniform law as
        its stationary law (the discrete walk ``P = D^-1 W`` has the law proportional to
        the out-weights), the drift is ``sum_ij c_ij k_ij = 0``, so the glued
        harmonic equations, the pinned vertex's included, all hold: every tile is valid.
        Conversely, for any valid tile and positive barycentric weights ``P`` of it, the
        stationary ``pi_i P_ij`` are balanced and drift-free and reproduce the tile:
        every valid tile is reached (up to the range of ``S``), which the symmetric
        weights do not do; :func:`escherkit.tile.inverse.balanced_theta` gives
        ``(theta, potential)`` for a tile.
    potential : torch.nn.Parameter (F,) float64 or None
        For ``"balanced"``: one value per face, zero at start; ``None`` otherwise.

    Calling ``emb(theta=None)`` returns (n,2) float64 positions in the group's canonical
    frame (or (B,n,2) for ``theta`` of shape (B,E)), on ``theta``'s device.  The solve
    runs on the CPU in float64; CUDA tensors are moved there and back.
    """

    def __init__(self, mesh: TileMesh, group: GroupSpec | str, laplacian: str = "auto",
                 weight_range=WEIGHT_RANGE):
        super().__init__()
        self.mesh, self.group, self.system, self.laplacian, self.weight_range = \
            embedding_args(mesh, group, laplacian, weight_range, "OrbifoldTutte")
        group, laplacian = self.group, self.laplacian
        self.theta = torch.nn.Parameter(torch.zeros(mesh.n_edges, dtype=torch.float64))
        if laplacian == "balanced":
            C = circulation_matrix(mesh, group).tocoo()
            self._circulation = (torch.as_tensor(C.row, dtype=torch.int64),
                                 torch.as_tensor(C.col, dtype=torch.int64),
                                 torch.as_tensor(C.data, dtype=torch.float64))
            self.potential = torch.nn.Parameter(
                torch.zeros(len(mesh.faces), dtype=torch.float64))
        else:
            self.register_parameter("potential", None)

    @property
    def n_edges(self) -> int:
        return self.mesh.n_edges

    def weights(self, theta: torch.Tensor | None = None) -> torch.Tensor:
        """Weights (E,) or (B,E) actually used in the Laplacian for ``theta`` (and, for
        ``"balanced"``, the module's ``potential``)."""
        w = weights_from_theta(self.theta if theta is None else theta, self.weight_range)
        if self.laplacian in ("symmetric", "balanced"):
            w = 0.5 * (w + w[..., torch.from_numpy(self.system.reverse).to(w.device)])
        if self.laplacian == "balanced":
            row, col, val = (t.to(w.device) for t in self._circulation)
            phi = self.potential.to(device=w.device, dtype=torch.float64)
            c = torch.zeros(self.n_edges, dtype=torch.float64, device=w.device).index_add(
                0, row, val * phi[col])
            d = smooth_abs_width(self.weight_range)
            w = w + (torch.sqrt(c * c + d * d) - d) + c
        return w

    def forward(self, theta: torch.Tensor | None = None) -> torch.Tensor:
        theta = self.theta if theta is None else theta
        E = self.n_edges
        if not isinstance(theta, torch.Tensor):
            raise ValueError(f"theta: expected a torch.Tensor of shape ({E},) or (B, {E}), "
                             f"got {type(theta).__name__}")
        if not theta.dtype.is_floating_point or theta.is_complex():
            raise ValueError(f"theta: expected a real floating tensor, got dtype {theta.dtype}")
        if theta.dim() not in (1, 2) or theta.shape[-1] != E:
            raise ValueError(f"theta: expected shape ({E},) or (B, {E}), "
                             f"got {tuple(theta.shape)}")
        if theta.dim() == 2 and theta.shape[0] == 0:
            raise ValueError(f"theta: expected a batch of at least one row, got shape "
                             f"{tuple(theta.shape)}")
        if not torch.isfinite(theta).all():
            raise ValueError("theta: expected finite values, got NaN or inf entries")
        device = theta.device
        w = self.weights(theta.to(device="cpu", dtype=torch.float64))
        return solve_tutte(self.system, w).to(device)
