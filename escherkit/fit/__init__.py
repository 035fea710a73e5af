"""Wing ``fit``: finding a tile: the generation loop and escherization.

Owns the configs and the raster / SDS loop (``optimize``), the outline fit (``escherize``),
outlines and their procrustes distance (``outline``) and loading a finished run
(``runs``). Imports every wing below it (groups, tile, render, guidance, io, pictures).
"""
