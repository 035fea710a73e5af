"""Wing ``experiments``: many runs and what is measured on them.

Owns sweeps on Ray (``sweep``), baselines (``baselines``), the metrics tables
(``metrics``, public as ``escherkit.metrics``), papermill reports (``reports``) and the
notebook cleaner (``nbclean``). The top wing: imports any wing below it.
"""

RESULTS = "results.csv"
"""The table of a sweep, in its root folder (here, so that the command line names it
without importing the sweep and torch with it)."""
