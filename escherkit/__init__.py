"""escherkit: generative Escher meshes, tiles that always tile the plane.

    import escherkit as ek
    group = ek.get_group("632")
    mesh = ek.make_mesh(group, 40)
    emb = ek.OrbifoldTutte(mesh, group)
    V = emb()                        # (n, 2) float64, a valid tile for any emb.theta
    ek.check_tile(mesh, group, V).ok
"""

from .checks import TileReport, check_tile, signed_areas, tile_copies, tiling_overlap_gap
from .embedding import (
    OrbifoldTutte,
    TutteSystem,
    random_theta,
    theta_from_weights,
    weights_from_theta,
)
from .groups import GroupSpec, get_group, group_names
from .lattice import (
    deform_group,
    lattice_kind,
    lattice_matrix,
    lattice_params_from_matrix,
    n_lattice_params,
)
from .mesh import TileMesh, make_mesh
from .optimize import OptimizeConfig, OptimizeResult, TileOptimizer, optimize
from .runs import Run, load_run
from .tiling import plot_tile, plot_tiling, tiling_image

__version__ = "0.1.0"

__all__ = [
    "GroupSpec", "OptimizeConfig", "OptimizeResult", "OrbifoldTutte", "TileMesh",
    "TileOptimizer", "TileReport", "TutteSystem", "check_tile", "deform_group", "get_group",
    "group_names", "lattice_kind", "lattice_matrix",
    "lattice_params_from_matrix", "load_run", "n_lattice_params", "Run",
    "make_mesh", "optimize", "plot_tile", "plot_tiling", "random_theta", "signed_areas",
    "theta_from_weights",
    "tile_copies", "tiling_image", "tiling_overlap_gap", "weights_from_theta",
]
