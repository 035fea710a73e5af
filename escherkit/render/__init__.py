"""Differentiable 2D renderer of textured tile meshes (pure torch; nvdiffrast when present).

Four primitives in the spirit of nvdiffrast, each a tensor contract:

- :func:`rasterize` -> triangle id per pixel centre (B, H, W) + barycentrics (B, H, W, 3);
- :func:`interpolate` -> per-vertex attributes at pixels (B, H, W, C);
- :func:`texture` -> mip-mapped bilinear texture lookup (B, C, H, W);
- :func:`coverage` -> exact antialiased silhouette alpha (B, 1, H, W) whose gradient moves
  the boundary (the role of nvdiffrast's ``antialias``);

plus :func:`render_tiles` that chains them, and 2D similarity cameras
(:class:`Camera`, :func:`frame_tile`, :func:`random_similarity`).

Wing ``render`` (above ``groups`` and ``tile``): imports no other escherkit wing; it knows
meshes only as tensors.
"""

from .camera import Camera, frame_tile, random_similarity, rotation_matrix
from .interp import interpolate
from .raster import barycentrics, nvdiffrast_available, rasterize
from .render import RenderOutput, render_tiles
from .silhouette import boundary_edges, coverage
from .texturing import mip_pyramid, texture

__all__ = [
    "Camera",
    "RenderOutput",
    "barycentrics",
    "boundary_edges",
    "coverage",
    "frame_tile",
    "interpolate",
    "mip_pyramid",
    "nvdiffrast_available",
    "random_similarity",
    "rasterize",
    "render_tiles",
    "rotation_matrix",
    "texture",
]
