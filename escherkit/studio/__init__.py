"""The studio: shaping a tile by hand, live, while it stays a tile (``ek.TileEditor``).

It owns the handle fit (``shaping``: a drag of a boundary handle becomes a few
Levenberg-Marquardt steps on the Laplacian weights and the lattice map, every shown state
checked) and the JupyterLab widget over it (``editor``, anywidget; its front end is
``editor.js``).  It imports the wings below it (groups, tile, pictures, io, fit) and is
imported only by ``experiments`` and the package's edge.
"""
