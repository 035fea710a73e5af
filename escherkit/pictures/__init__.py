"""Wing ``pictures``: what a tile looks like, on screen and on disk.

Owns tiling pictures and colourings (``tiling``), export to PNG, SVG, OBJ and STL
(``export``) and live views in Jupyter (``display``). Imports ``groups``, ``tile``,
``render`` and ``io``; a new export format goes here.
"""
