"""Wing ``experiments``: many runs and what is measured on them.

Owns sweeps on Ray (``sweep``), baselines (``baselines``), the metrics tables
(``metrics``, public as ``escherkit.metrics``), papermill reports (``reports``) and the
notebook cleaner (``nbclean``). The top wing: imports any wing below it.
"""
