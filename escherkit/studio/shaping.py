"""The fit behind the tile editor: drag a boundary handle, and the tile stays a tile.

A state of the tile is its parameters - the edge parameters ``theta`` of
:class:`~escherkit.OrbifoldTutte` (and the face potential of the balanced Laplacian of
the translation groups) and the lattice map's parameters ``p``
(:func:`~escherkit.lattice_matrix`) - and the tile they give, ``V = Tutte(theta) @ A(p)^T``.
Every such tile is valid by the theorem (positive weights), so the editor never moves a
vertex itself: a drag of handle ``k`` to ``t`` becomes a least-squares fit of the
parameters,

    minimise  |V_k - t|^2 + h * sum_j |V_j - V_j^0|^2     (j: the other handles),

where the handles ``j`` are held where they were when the drag began (``h``: the hold
weight) except the copies of ``k`` itself on the orbifold (a point of a paired side and
its twin, the corners of one class): those follow ``k`` by the side pairing.  The fit is
Levenberg-Marquardt in the minimum-norm form, warm-started from the last state: one
sparse factorisation gives the tile, one solve with the same factors and ``2m`` right-hand
sides (the adjoint of the ``m`` handles' coordinates) gives the Jacobian
``d V_handles / d w`` on the weights, chained to ``theta`` (and the potential) and joined
by the lattice columns; the step ``du = -J^T (J J^T + lambda I)^-1 r`` is a ``2m x 2m``
solve.  A step is taken only when the cost drops and the tile keeps a float64 margin
(every triangle above :data:`EDITOR_MIN_AREA` of the mean); otherwise ``lambda`` grows.
A target that no valid tile reaches (far outside, onto another handle, a side across
itself) is approached as far as valid tiles go: the closest valid tile.
"""

from __future__ import annotations

import contextlib
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from ..fit.optimize import OptimizeConfig, TileOptimizer, legacy_config, save_result
from ..fit.runs import load_run
from ..groups import GroupSpec, get_group
from ..groups.lattice import (
    lattice_kind,
    lattice_params_from_matrix,
    n_lattice_params,
)
from ..groups.orbifold import corner_classes
from ..io.runfolder import RunLock, read_config_dict, refuse_existing_run
from ..tile.bounds import MAX_EXTENT_RATIO, extent_ratio, min_area_ratio
from ..tile.checks import check_tile
from ..tile.embedding import (
    OrbifoldTutte,
    circulation_matrix,
    one_blas_thread,
    smooth_abs_width,
    weight_range_bounds,
)
from ..tile.mesh import MAX_RESOLUTION, TileMesh, make_mesh

__all__ = ["EDITOR_MIN_AREA", "EDITOR_WEIGHT_RANGE", "DragResult", "Handle", "ShapeState",
           "TileShaper", "save_run", "shaper_from_run"]

#: Weights of the editor's tiles: wider than the paper's (0.05, 0.95), so that a drag
#: reaches thin bumps; every tile is still valid (positive weights).
EDITOR_WEIGHT_RANGE = (0.01, 0.99)
#: Smallest triangle (over the mean one) of a tile the editor shows: a thousand times
#: the float64 bound of :func:`~escherkit.check_tile`, so that an edited tile keeps a
#: margin (and its later refinement, which may move it further, starts from a safe tile).
EDITOR_MIN_AREA = 1e-6
#: Default weight of the handles that a drag holds in place (the dragged one has 1).
HOLD_WEIGHT = 0.25
#: Largest |theta| of a fit (the sigmoid of the weights is saturated to 1e-17 there).
THETA_MAX = 40.0
#: Most resolution the editor offers (a live fit wants a small mesh).
MAX_EDITOR_RESOLUTION = 64


def _frozen(a):
    if a is None:
        return None
    a = np.array(a, dtype=np.float64, copy=True)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class ShapeState:
    """One state of the tile (immutable: undo gives back this very object).

    ``theta`` (E,), ``potential`` (F,) or None, ``lattice`` (n_lattice_params,) are the
    parameters; ``V`` (n, 2) the tile with the lattice map applied (the frame of
    :attr:`TileShaper.group`), ``Vc`` (n, 2) the canonical one.
    """

    theta: np.ndarray
    potential: np.ndarray | None
    lattice: np.ndarray
    V: np.ndarray
    Vc: np.ndarray

    def same_as(self, other: ShapeState) -> bool:
        """Bit for bit the same parameters and tile."""
        pot = (self.potential is None and other.potential is None) or (
            self.potential is not None and other.potential is not None
            and np.array_equal(self.potential, other.potential))
        return bool(pot and np.array_equal(self.theta, other.theta)
                    and np.array_equal(self.lattice, other.lattice)
                    and np.array_equal(self.V, other.V))


@dataclass(frozen=True)
class Handle:
    """A handle: a vertex of the tile the user can drag.

    ``kind`` is ``"corner"``, ``"side"`` or ``"interior"``; ``side`` the side it lies on
    (None for corners and interior points); ``orbit`` the vertices that are the same
    point of the orbifold (this one first: a point of a paired side and its twin, the
    corners of one class); ``freedom`` how the group lets it move with the lattice held:
    ``"free"``, ``"line"`` (on a mirror) or ``"fixed"`` (a cone point or a mirror corner);
    ``note`` says so in words.
    """

    vertex: int
    kind: str
    side: int | None
    orbit: tuple
    freedom: str
    note: str


@dataclass
class DragResult:
    """What a drag did: the new state, how far the handle stopped from the target, the
    steps taken, and a status line for the user."""

    state: ShapeState
    distance: float
    steps: int
    reached: bool
    status: str
    valid: bool = True
    seconds: float = 0.0
    history: list = field(default_factory=list)


@contextlib.contextmanager
def serial():
    """Torch and the BLAS on one thread inside: the fit's arrays are small (a 2m x E
    Jacobian), and threads only add synchronisation, which on a busy machine costs many
    times the work (measured: 145 ms instead of 15 ms per drag update)."""
    with one_blas_thread():
        threads = torch.get_num_threads()
        torch.set_num_threads(1)
        try:
            yield
        finally:
            torch.set_num_threads(threads)


def _check_target(target) -> np.ndarray:
    try:
        t = np.asarray(target, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        t = np.zeros(0)
    if t.shape != (2,) or not np.all(np.isfinite(t)):
        raise ValueError(f"target: expected two finite numbers (x, y), got {target!r}")
    return t


class TileShaper:
    """A tile of ``group`` with handles, and the fit that follows a dragged handle.

    Parameters
    ----------
    group : str or GroupSpec
        Any variant (``ek.group_names()``); a deformed group starts from its lattice map.
    resolution : int
        Mesh resolution (:func:`~escherkit.make_mesh`), 3 to 64.
    per_side : int
        Handles along each side besides its corners (0 to 8); a paired side's handles sit
        at the twins of its partner's.
    interior : int
        Handles at interior vertices (0 to 16), spread over the tile.
    lattice : bool
        Fit the lattice map too, where the group has one (o, 2222: any shear and
        stretch; the rectangular and rhombic groups: a stretch along their axes).
    weight_range : (lo, hi)
        Of the Laplacian's weights (default :data:`EDITOR_WEIGHT_RANGE`).
    hold : float
        Weight of the handles that a drag holds in place.
    mesh : TileMesh, optional
        The tile's triangulation (a saved run's own, e.g. an escherized tile's
        re-triangulated mesh); by default :func:`~escherkit.make_mesh` at ``resolution``.
    """

    def __init__(self, group: GroupSpec | str, resolution: int = 16, per_side: int = 2,
                 interior: int = 0, lattice: bool = True, weight_range=EDITOR_WEIGHT_RANGE,
                 hold: float = HOLD_WEIGHT, laplacian: str = "auto",
                 mesh: TileMesh | None = None):
        if not isinstance(group, (str, GroupSpec)):
            raise ValueError(f"group: expected a group name or GroupSpec, got "
                             f"{type(group).__name__}")
        given = get_group(group)
        self.base = base = given.base
        for name, v, lo, hi in (("resolution", resolution, 3, min(MAX_EDITOR_RESOLUTION,
                                                                    MAX_RESOLUTION)),
                                ("per_side", per_side, 0, 8), ("interior", interior, 0, 16)):
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not lo <= v <= hi:
                raise ValueError(f"{name}: expected an int in [{lo}, {hi}], got {v!r}")
        if isinstance(hold, bool) or not isinstance(hold, (int, float)) or not (
                math.isfinite(hold) and hold >= 0):
            raise ValueError(f"hold: expected a finite number >= 0, got {hold!r}")
        if not isinstance(lattice, bool):
            raise ValueError(f"lattice: expected True or False, got {lattice!r}")
        weight_range_bounds(weight_range)
        self.weight_range = tuple(float(x) for x in weight_range)
        self.resolution, self.per_side, self.interior = int(resolution), int(per_side), \
            int(interior)
        self.hold = float(hold)
        self.laplacian = laplacian
        if mesh is None:
            mesh = make_mesh(base, self.resolution)
        elif not isinstance(mesh, TileMesh) or mesh.group != base.name:
            raise ValueError(f"mesh: expected a TileMesh of group {base.name}, got "
                             f"{getattr(mesh, 'group', type(mesh).__name__)!r}")
        self.mesh = mesh
        self.embedding = emb = OrbifoldTutte(mesh, base, laplacian=laplacian,
                                             weight_range=self.weight_range)
        emb.requires_grad_(False)
        self.system = emb.system
        self._circulation = None
        if emb.potential is not None:
            self._circulation = circulation_matrix(mesh, base).tocsr()
        self.lattice_on = bool(lattice and n_lattice_params(base) > 0)
        self.lattice_kind = lattice_kind(base) if self.lattice_on else "none"
        self.n_lattice = n_lattice_params(base)
        self._lo, self._span = weight_range_bounds(self.weight_range)
        self.handle_info = self._make_handles()
        self.handle_vertices = np.array([h.vertex for h in self.handle_info], dtype=np.int64)
        self._lambda = 1e-3
        self._solved = None  # (state, its factorisation and tile): the fit's warm start
        p0 = np.zeros(self.n_lattice)
        if given.is_deformed:
            if not self.lattice_on:
                raise ValueError(f"group: a deformed {base.name} needs lattice=True, got "
                                 "lattice=False")
            p0 = lattice_params_from_matrix(base, given.linear).numpy()
        self.state = self.make_state(np.zeros(mesh.n_edges), None, p0)

    # ------------------------------------------------------------------ handles
    def _make_handles(self) -> list[Handle]:
        mesh, base, roles = self.mesh, self.base, self.system.roles
        twin = {}
        for a, b in zip(roles.pair_a.tolist(), roles.pair_b.tolist()):
            twin.setdefault(a, set()).add(b)
            twin.setdefault(b, set()).add(a)
        classes = corner_classes(base)
        corner_orbit, corner_note = {}, {}
        cones = dict(base.cones)
        mcorners = dict(base.mirror_corners)
        for cc in classes:
            ids = [int(mesh.corners[c]) for c in cc.members]
            for c, v in zip(cc.members, ids):
                corner_orbit[v] = tuple([v] + [u for u in ids if u != v])
                if c in cones:
                    corner_note[v] = f"a cone point of order {cones[c]}"
                elif c in mcorners:
                    corner_note[v] = f"a mirror corner of order {mcorners[c]}"
                elif cc.mirror is not None:
                    corner_note[v] = "a corner on a mirror"
                else:
                    corner_note[v] = "a corner"
        fixed = set(roles.fixed.tolist())
        on_mirror = set(roles.mirror.tolist()) | {
            int(mesh.corners[c]) for cc in classes if not cc.singular and cc.mirror is not None
            for c in cc.members}
        moves_with_lattice = self.lattice_on

        def freedom(v):
            if v in fixed:
                return "fixed"
            return "line" if v in on_mirror else "free"

        def note(v, kind):
            f = freedom(v)
            what = corner_note.get(v, "a point on a mirror" if v in on_mirror else
                                   ("an interior point" if kind == "interior"
                                    else "a point of a paired side"))
            if f == "fixed":
                return what + (": the group fixes it (only the lattice map moves it)"
                               if moves_with_lattice else
                               ": the group fixes it (the lattice is rigid)")
            if f == "line":
                return what + ": it slides along its mirror"
            return what

        out, seen = [], set()
        for v in mesh.corners.tolist():
            if v not in seen:
                seen.add(v)
                out.append(Handle(v, "corner", None, corner_orbit.get(v, (v,)), freedom(v),
                                  note(v, "corner")))
        paired_b = {p.b for p in base.pairings}
        for s, ids in enumerate(mesh.sides):
            inner = ids[1:-1]
            if s in paired_b or len(inner) == 0 or self.per_side == 0:
                continue
            picks = np.unique(np.round(np.linspace(0, len(inner) - 1, self.per_side + 2)[1:-1]
                                       ).astype(np.int64)) if len(inner) > 1 else [0]
            for j in picks:
                v = int(inner[j])
                for u in [v] + sorted(twin.get(v, ())):
                    if u in seen:
                        continue
                    seen.add(u)
                    orbit = tuple([u] + sorted(({v} | twin.get(v, set())) - {u}))
                    side = next(k for k, si in enumerate(mesh.sides) if u in si[1:-1])
                    out.append(Handle(u, "side", side, orbit, freedom(u), note(u, "side")))
        if self.interior:
            inner = np.nonzero(mesh.interior)[0]
            X = mesh.vertices[inner]
            c = X.mean(axis=0)
            picks = [int(inner[np.argmin(np.linalg.norm(X - c, axis=1))])]
            while len(picks) < min(self.interior, len(inner)):  # farthest-point spread
                d = np.min(np.linalg.norm(X[:, None] - mesh.vertices[picks][None], axis=2),
                           axis=1)
                picks.append(int(inner[np.argmax(d)]))
            for v in picks:
                out.append(Handle(v, "interior", None, (v,), "free", note(v, "interior")))
        return out

    @property
    def handles(self) -> np.ndarray:
        """(K, 2) positions of the handles on the current tile."""
        return self.state.V[self.handle_vertices].copy()

    @property
    def group(self) -> GroupSpec:
        """The group deformed by the current lattice map (the canonical one without)."""
        return self.group_of(self.state)

    def group_of(self, state: ShapeState) -> GroupSpec:
        if not self.lattice_on or not np.any(state.lattice):
            return self.base
        return self.base.deformed(self._A(state.lattice))

    def _A(self, p) -> np.ndarray:
        """The lattice map of parameters ``p`` (as :func:`~escherkit.lattice_matrix`, in
        numpy: the fit asks for it at every trial step)."""
        kind = lattice_kind(self.base)
        if kind == "none" or len(p) == 0:
            return np.eye(2)
        e = math.exp(float(p[0]))
        return np.array([[e, float(p[1]) if kind == "similarity" else 0.0], [0.0, 1.0 / e]])

    def _dA(self, p) -> np.ndarray:
        """(2, 2, n_lattice) derivative of :meth:`_A` by the parameters."""
        e = math.exp(float(p[0]))
        out = np.zeros((2, 2, len(p)))
        out[0, 0, 0], out[1, 1, 0] = e, -1.0 / e
        if len(p) > 1:
            out[0, 1, 1] = 1.0
        return out

    # ------------------------------------------------------------------ states
    def _set_potential(self, potential):
        if self.embedding.potential is not None:
            with torch.no_grad():
                self.embedding.potential.copy_(torch.tensor(np.array(
                    np.zeros(len(self.mesh.faces)) if potential is None else potential)))

    def _weights(self, theta, potential) -> np.ndarray:
        self._set_potential(potential)
        with torch.no_grad():
            return self.embedding.weights(torch.tensor(np.array(theta, dtype=np.float64))).numpy()

    def _solve(self, theta, potential, lattice):
        factors = self.system.factorize(self._weights(theta, potential))
        x = factors.solve()
        Vc = x.reshape(-1, 2)
        return factors, x, Vc, Vc @ self._A(lattice).T

    def make_state(self, theta, potential=None, lattice=None) -> ShapeState:
        """The state of these parameters (the tile solved from them)."""
        theta = np.asarray(theta, dtype=np.float64)
        if theta.shape != (self.mesh.n_edges,) or not np.all(np.isfinite(theta)):
            raise ValueError(f"theta: expected {self.mesh.n_edges} finite numbers, got shape "
                             f"{theta.shape}")
        if self.embedding.potential is not None and potential is None:
            potential = np.zeros(len(self.mesh.faces))
        if self.embedding.potential is None:
            potential = None
        lattice = np.zeros(self.n_lattice) if lattice is None else np.asarray(lattice,
                                                                              np.float64)
        if lattice.shape != (self.n_lattice,):
            raise ValueError(f"lattice: expected {self.n_lattice} parameters, got shape "
                             f"{lattice.shape}")
        _, _, Vc, V = self._solve(theta, potential, lattice)
        return ShapeState(_frozen(theta), _frozen(potential), _frozen(lattice), _frozen(V),
                          _frozen(Vc))

    def comfortable(self, V) -> bool:
        """The tile keeps the editor's float64 margin (every triangle above
        :data:`EDITOR_MIN_AREA` of the mean, no thread-like stretch)."""
        return (min_area_ratio(self.mesh, V) >= EDITOR_MIN_AREA
                and extent_ratio(self.base, V) <= MAX_EXTENT_RATIO)

    def check(self, state: ShapeState | None = None):
        """:func:`~escherkit.check_tile` of a state (default the current one)."""
        state = self.state if state is None else state
        return check_tile(self.mesh, self.group_of(state), state.V)

    # ------------------------------------------------------------------ the fit
    def _pack(self, s: ShapeState) -> np.ndarray:
        parts = [s.theta] + ([s.potential] if s.potential is not None else [])
        return np.concatenate(parts + [s.lattice if self.lattice_on else np.zeros(0)])

    def _unpack(self, u: np.ndarray, like: ShapeState):
        E = self.mesh.n_edges
        theta = u[:E]
        k = E
        potential = None
        if like.potential is not None:
            potential = u[k:k + len(like.potential)]
            k += len(like.potential)
        lattice = u[k:] if self.lattice_on else like.lattice
        return theta, potential, lattice

    def _weight_chain(self, Jw, theta, potential) -> np.ndarray:
        """``dV/dw`` (rows, E) -> ``dV/d(theta, potential)`` for the embedding's weights
        (see :meth:`~escherkit.OrbifoldTutte.weights`)."""
        from scipy.special import expit  # (here: scipy.special is 45 ms of an import)

        sig = expit(theta)
        ds = self._span * sig * (1.0 - sig)
        lap = self.embedding.laplacian
        if lap == "directed":
            return Jw * ds
        rev = self.system.reverse
        Jt = 0.5 * ds * (Jw + Jw[:, rev])
        if lap == "symmetric":
            return Jt
        C = self._circulation
        c = C @ potential
        d = smooth_abs_width(self.weight_range)
        dc = c / np.sqrt(c * c + d * d) + 1.0
        Jp = (C.T @ (Jw * dc).T).T          # d w_e / d phi_f = dc_e C[e, f]
        return np.concatenate([Jt, Jp], axis=1)

    def _jacobian(self, factors, x, Vc, lattice, theta, potential, verts) -> np.ndarray:
        """(2m, P) derivative of the handles' positions ``V[verts]`` (x, y interleaved)
        by the parameters (theta, potential, lattice)."""
        m = len(verts)
        cols = np.arange(m)
        G = np.zeros((2 * self.system.n, 2 * m))  # unit cotangents: x and y of each handle
        G[2 * verts, 2 * cols] = 1.0
        G[2 * verts + 1, 2 * cols + 1] = 1.0
        Jw = factors.gradient(x, G).T                                  # (2m, E) = dV/dw
        Jc = self._weight_chain(np.ascontiguousarray(Jw), theta, potential)
        if not self.lattice_on:
            return Jc
        A = self._A(lattice)
        J = np.einsum("rc,mcp->mrp", A, Jc.reshape(m, 2, -1)).reshape(2 * m, -1)
        if self.lattice_on:
            dA = self._dA(lattice)                                     # (2, 2, n_lat)
            JL = np.einsum("rcq,mc->mrq", dA, Vc[verts]).reshape(2 * m, -1)
            J = np.concatenate([J, JL], axis=1)
        return J

    def fit(self, targets: dict, hold: dict | None = None, steps: int = 30,
            anchor: ShapeState | None = None, tol: float = 1e-10) -> DragResult:
        """Fit the parameters so that handle vertices go to ``targets``
        (``{vertex: (x, y)}``) while the vertices of ``hold`` (``{vertex: weight}``) stay
        at their positions in ``anchor`` (default the current state); at most ``steps``
        Levenberg-Marquardt steps from the current state.  The state is updated.
        """
        with serial():
            return self._fit(targets, hold, steps, anchor, tol)

    def _fit(self, targets, hold, steps, anchor, tol) -> DragResult:
        t0 = time.perf_counter()
        start = self.state
        anchor = start if anchor is None else anchor
        hold = hold or {}
        verts = np.array(list(targets) + list(hold), dtype=np.int64)
        T = np.array([_check_target(t) for t in targets.values()]
                     + [anchor.V[v] for v in hold]).reshape(-1, 2)
        wts = np.array([1.0] * len(targets) + [float(hold[v]) for v in hold])
        sw = np.repeat(np.sqrt(wts), 2)

        u = self._pack(start)
        theta, potential, lattice = self._unpack(u, start)
        if self._solved is not None and self._solved[0] is start:  # warm: its factors
            factors, x, Vc, V = self._solved[1]
        else:
            factors, x, Vc, V = self._solve(theta, potential, lattice)
        r = sw * (V[verts] - T).ravel()
        cost = float(r @ r)
        lam = self._lambda
        history = [cost]
        taken = 0
        for _ in range(steps):
            if cost <= tol:
                break
            J = sw[:, None] * self._jacobian(factors, x, Vc, lattice, theta, potential, verts)
            JJ = J @ J.T
            scale = max(float(np.trace(JJ)) / len(JJ), 1e-300)
            improved = False
            for _try in range(8):
                try:
                    y = np.linalg.solve(JJ + lam * scale * np.eye(len(JJ)), r)
                except np.linalg.LinAlgError:
                    lam *= 10.0
                    continue
                u_new = u - J.T @ y
                E = self.mesh.n_edges  # saturated weights: theta beyond +-40 changes nothing
                u_new[:E] = np.clip(u_new[:E], -THETA_MAX, THETA_MAX)
                if not np.all(np.isfinite(u_new)):
                    lam *= 4.0
                    continue
                th2, pot2, lat2 = self._unpack(u_new, start)
                try:
                    f2, x2, Vc2, V2 = self._solve(th2, pot2, lat2)
                except ValueError:  # weights beyond the solver's range: a smaller step
                    lam *= 4.0
                    continue
                r2 = sw * (V2[verts] - T).ravel()
                c2 = float(r2 @ r2)
                if c2 < cost and self.comfortable(V2):
                    improved = True
                    break
                lam *= 4.0
            if not improved:
                break
            gain = cost - c2
            u, theta, potential, lattice = u_new, th2, pot2, lat2
            factors, x, Vc, V, r, cost = f2, x2, Vc2, V2, r2, c2
            history.append(cost)
            taken += 1
            lam = max(lam / 3.0, 1e-9)
            if gain <= 1e-9 * max(cost, tol):
                break
        self._lambda = min(max(lam, 1e-9), 1e3)
        if taken:
            self.state = ShapeState(_frozen(theta), _frozen(potential), _frozen(lattice),
                                    _frozen(V), _frozen(Vc))
        self._solved = (self.state, (factors, x, Vc, V))
        first = next(iter(targets))
        dist = float(np.linalg.norm(self.state.V[first] - _check_target(targets[first])))
        return DragResult(self.state, dist, taken, False, "", True,
                          time.perf_counter() - t0, history)

    def handle_index(self, k) -> int:
        K = len(self.handle_info)
        if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or not 0 <= k < K:
            raise ValueError(f"k: expected a handle index in [0, {K}), got {k!r}")
        return int(k)

    def drag(self, k: int, target, steps: int = 30, anchor: ShapeState | None = None
             ) -> DragResult:
        """Move handle ``k`` toward ``target`` (x, y), the other handles held where they
        are in ``anchor`` (default: the current state; a mouse drag passes the state at
        its start), its own copies on the orbifold following.  Returns the result with a
        status line; the tile is valid at every step (the state changes only to tiles
        with the editor's margin)."""
        k = self.handle_index(k)
        t = _check_target(target)
        h = self.handle_info[k]
        size = math.sqrt(abs(self.base.area))
        centre = self.state.V.mean(axis=0)
        far = np.linalg.norm(t - centre) > 20 * size
        if far:  # a target far outside: aim at the point in that direction, 20 sizes out
            t = centre + (t - centre) * (20 * size / np.linalg.norm(t - centre))
        own = set(h.orbit)
        hold = {} if self.hold == 0 else {
            o.vertex: self.hold for o in self.handle_info if o.vertex not in own}
        res = self.fit({h.vertex: t}, hold, steps=steps, anchor=anchor)
        res.distance = float(np.linalg.norm(self.state.V[h.vertex] - _check_target(target)))
        tol = 1e-3 * size
        res.reached = res.distance <= tol
        where = "({:.3f}, {:.3f})".format(*self.state.V[h.vertex])
        if res.reached:
            res.status = f"handle {k} at {where}"
        else:
            why = ""
            if far:
                why = " (the target is far outside the tile)"
            if h.freedom != "free":
                why = f" ({h.note})"
            res.status = (f"handle {k} stopped at {where}, {res.distance:.3g} from the target: "
                          f"the closest valid tile{why}")
        return res


# ------------------------------------------------------------------------ run folders
class _FlatGuidance:
    """The guidance of an edited tile's run (the editor fits no picture)."""

    def __call__(self, images, alpha=None):
        raise RuntimeError("an edited tile's run has no guidance to fit a texture to")


EDITOR_GUIDANCE = {"kind": "editor"}


def save_run(shaper: TileShaper, run_dir, overwrite: bool = False, phi: float = 0.0,
             grey: float = 0.9, tiling_size: int = 1024, extra: dict | None = None):
    """Write the shaper's current tile as a run folder (:func:`escherkit.load_run` reads
    it; ``escherkit.optimize``'s own writer, :func:`escherkit.fit.optimize.save_result`,
    with the folder's lock; a folder holding a run is refused unless ``overwrite``, a
    ``config.json`` that escherkit did not write always).  The texture is a flat
    ``grey``; ``config.json`` records the mesh, the group, the weight range and whether
    the lattice moved, so the tile goes on into a refinement or SDS from its weights."""
    run_dir = Path(run_dir)
    refuse_existing_run(run_dir, overwrite, legacy_config)
    report = shaper.check()
    if not report.ok:  # (never: the editor only keeps valid tiles)
        raise RuntimeError(f"refusing to save an invalid tile: {report}")
    s = shaper.state
    cfg = OptimizeConfig(
        group=shaper.base.name, guidance=dict(EDITOR_GUIDANCE),
        mesh_resolution=shaper.resolution, render_size=128, batch_size=1, steps=0,
        texture_size=64, random_background=False, texture_drop=0.0, augment=False,
        optimize_geometry=False, lattice=shaper.lattice_on,
        laplacian=shaper.laplacian, weight_range=list(shaper.weight_range), device="cpu")
    run_dir.mkdir(parents=True, exist_ok=True)
    with RunLock(run_dir), serial():
        refuse_existing_run(run_dir, overwrite, legacy_config)
        opt = TileOptimizer(cfg, guidance=[_FlatGuidance()], mesh=shaper.mesh)
        with torch.no_grad():
            opt.embedding.theta.copy_(torch.from_numpy(np.array(s.theta)))
            if opt.embedding.potential is not None:
                opt.embedding.potential.copy_(torch.from_numpy(np.array(s.potential)))
            if len(opt.lattice_params):
                opt.lattice_params.copy_(torch.from_numpy(np.array(s.lattice)))
            opt.phi.fill_(float(phi))
            opt.texture_logits.fill_(math.log(grey - 0.05) - math.log(0.95 - grey))
        fields = {"editor": {"handles": shaper.handles.tolist(),
                             "handle_vertices": shaper.handle_vertices.tolist(),
                             "per_side": shaper.per_side, "interior": shaper.interior},
                  **(extra or {})}
        return save_result(opt, run_dir, tiling_size=tiling_size, extra=fields)


def shaper_from_run(run_dir, per_side: int = 2, interior: int = 0,
                    hold: float = HOLD_WEIGHT) -> tuple[TileShaper, float]:
    """A shaper holding the tile of a run folder (any escherkit run: the editor's, an
    escherize fit, a generation), and the run's display rotation ``phi``.

    Raises ValueError (:class:`~escherkit.io.runfolder.RunFolderError` for a folder
    escherkit did not write, FileNotFoundError for one that holds no finished run) with
    the reason; a run at a resolution beyond the editor's is refused by name."""
    read_config_dict(run_dir, legacy_config)  # a foreign config.json: refused by name
    run = load_run(run_dir)
    res = run.config.mesh_resolution
    if res > MAX_EDITOR_RESOLUTION:
        raise ValueError(f"run folder {run_dir}: expected a mesh resolution of at most "
                         f"{MAX_EDITOR_RESOLUTION} for the editor, got {res}")
    shaper = TileShaper(run.config.group, res, per_side, interior, lattice=True,
                        weight_range=tuple(run.config.weight_range), hold=hold,
                        laplacian=run.config.laplacian, mesh=run.mesh)
    p = (lattice_params_from_matrix(shaper.base, run.lattice).numpy() if shaper.lattice_on
         else np.zeros(shaper.n_lattice))
    state = shaper.make_state(run.theta, run.potential, p)
    err = float(np.max(np.abs(state.V - run.V)))
    if err > 1e-9 * (1.0 + float(np.max(np.abs(run.V)))):
        raise ValueError(f"run folder {run_dir}: the editor's tile differs from the run's "
                         f"by {err:.3g}; expected the same tile")
    shaper.state = state
    return shaper, float(run.phi)
