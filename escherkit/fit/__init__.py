"""Wing ``fit``: finding a tile: the generation loop and escherization.

Owns the configs (``configs``: the run's config, the field checks), the raster / SDS loop
(``optimize``, torch), the run folder a finished run is written as (``results``), the
outline fit (``escherize``), outlines and their procrustes distance (``outline``), the
fitted tile made clean and saved (``saving``) and loading a finished run (``runs``).
Imports every wing below it (groups, tile, render, guidance, io, pictures); the outline
fit, its saving and the escherize command use none of torch's (``tile.tutte``,
``pictures``, ``io.ptfile``).
"""
