"""Wing ``tile``: one tile of a group, as a mesh and its embedding.

Owns the base meshes (``mesh``), the orbifold Tutte system and its sparse, adjoint solve
in numpy (``tutte``, no torch), the differentiable embedding on it (``embedding``,
torch), the inverse from a tile back to weights (``inverse``), the float64 bounds of a
valid tile (``bounds``), a new triangulation of a valid tile inside its outline
(``remesh``) and the validity checks of a tile and its tiling (``checks``). Imports only
``groups`` (and inside the wing: bounds <- tutte <- embedding, tutte <- checks).
"""
