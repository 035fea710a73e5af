"""Wing ``tile``: one tile of a group, as a mesh and its embedding.

Owns the base meshes (``mesh``), the orbifold Tutte embedding and its sparse, adjoint
solve (``embedding``), the inverse from a tile back to weights (``inverse``), the float64
bounds of a valid tile (``bounds``), a new triangulation of a valid tile inside its outline
(``remesh``) and the validity checks of a tile and its tiling
(``checks``). Imports only ``groups`` (and inside the wing: bounds <- embedding <- checks).
"""
