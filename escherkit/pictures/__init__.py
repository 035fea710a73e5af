"""Wing ``pictures``: what a tile looks like, on screen and on disk.

Owns tiling pictures and colourings (``tiling``), the numpy rasteriser they are drawn with
(``_raster``: the render wing's rasterisation, exact coverage and mip-mapped lookup, in
float64 and without gradients, so that drawing and saving a picture never imports torch),
export to PNG, SVG, OBJ and STL (``export``) and live views in Jupyter (``display``).
Imports ``groups``, ``tile`` and ``io``; a new export format goes here.
"""
