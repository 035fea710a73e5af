"""escherkit: generative Escher meshes, tiles that always tile the plane.

    import escherkit as ek
    group = ek.get_group("632")
    mesh = ek.make_mesh(group, 40)
    emb = ek.OrbifoldTutte(mesh, group)
    V = emb()                        # (n, 2) float64, a valid tile for any emb.theta
    ek.check_tile(mesh, group, V).ok

The package is a house of wings, each importing only the wings below it (see
``escherkit/README.md``)::

    experiments/  sweeps, baselines, metrics tables, reports (papermill)
    studio/       the tile editor: drag a tile's handles live, it stays a tile
    fit/          configs, the generation loop, escherize, outlines, load_run
    pictures/     tiling pictures, colourings, export (PNG, SVG, OBJ, STL)
    io/           run folders (lock, INCOMPLETE, weights-only loads), atomic writes
    guidance/     SDS (diffusers), image and silhouette targets
    render/       the differentiable rasteriser
    tile/         base meshes, the orbifold Tutte embedding, its inverse, checks, bounds
    groups/       the 17 groups and their general tiles as data, lattice maps

``ek.*`` is the one flat public namespace; the old flat module paths
(``escherkit.optimize``, ``escherkit.checks``, ...) still import for one release, with a
DeprecationWarning.
"""

from . import _moved

# ``ek.<name>`` -> (module, attribute; None: the module itself).  Each is imported on
# first use (PEP 562), so that ``import escherkit`` and a command that needs only numpy
# and SciPy (escherize, groups, --help) never import torch (about 2 s here); a name is
# bound on the package once read, as a plain import would bind it.
_LAZY = {
    "metrics": ("experiments.metrics", None),
    "load_metrics": ("experiments.sweep", "load_metrics"),
    "sweep": ("experiments.sweep", "sweep"),
    **{n: ("fit.optimize", n) for n in
       ("OptimizeConfig", "OptimizeResult", "TileOptimizer", "optimize")},
    **{n: ("fit.runs", n) for n in ("Run", "load_run")},
    **{n: ("groups", n) for n in
       ("GroupSpec", "deform_group", "get_group", "group_names", "lattice_kind",
        "lattice_matrix", "lattice_params_from_matrix", "n_lattice_params")},
    **{n: ("pictures.tiling", n) for n in
       ("colour_copies", "plot_tile", "plot_tiling", "tiling_image")},
    "TileEditor": ("studio.editor", "TileEditor"),
    **{n: ("tile.checks", n) for n in
       ("TileReport", "check_tile", "signed_areas", "tile_copies", "tiling_overlap_gap")},
    **{n: ("tile.embedding", n) for n in
       ("OrbifoldTutte", "random_theta", "weights_from_theta")},
    **{n: ("tile.tutte", n) for n in ("TutteSystem", "theta_from_weights")},
    **{n: ("tile.mesh", n) for n in ("TileMesh", "make_mesh")},
}

_WINGS = ("data", "experiments", "fit", "groups", "guidance", "io", "pictures", "render",
          "studio", "tile")
"""The subpackages: ``ek.tile``, ``ek.fit``, ... import on first use too."""

_moved.install(__name__)


def __getattr__(name):
    """``ek.<public name>``, imported on first use; ``ek.checks``, ``ek.embedding``, ...:
    the old flat modules, for one release (warns)."""
    import importlib

    if name in _LAZY:
        module, attr = _LAZY[name]
        value = importlib.import_module(f"{__name__}.{module}")
        if attr is not None:
            value = getattr(value, attr)
        globals()[name] = value
        return value
    if name in _moved.MOVED or name in _WINGS:
        return importlib.import_module(f"{__name__}.{name}")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_LAZY) | set(_WINGS))

__version__ = "0.1.0"

__all__ = [
    "GroupSpec", "OptimizeConfig", "OptimizeResult", "OrbifoldTutte", "TileMesh",
    "TileEditor", "TileOptimizer", "TileReport", "TutteSystem", "check_tile", "colour_copies",
    "deform_group", "get_group", "group_names", "lattice_kind", "lattice_matrix",
    "lattice_params_from_matrix", "load_metrics", "load_run", "metrics", "n_lattice_params",
    "Run", "make_mesh", "optimize", "plot_tile", "plot_tiling", "random_theta",
    "signed_areas", "sweep", "theta_from_weights",
    "tile_copies", "tiling_image", "tiling_overlap_gap", "weights_from_theta",
]
