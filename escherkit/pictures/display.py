"""Small display helpers for the notebooks."""

from __future__ import annotations

from .._optional import require


def show_table(rows, columns) -> None:
    """Display ``rows`` (lists) under ``columns``: a pandas DataFrame when pandas is
    installed, else a Markdown table (both render in Jupyter and in HTML reports)."""
    require("IPython", extra="notebooks", purpose="show_table")
    from IPython.display import Markdown, display

    try:
        import pandas as pd
    except ImportError:
        lines = ["| " + " | ".join(map(str, columns)) + " |", "|" + "---|" * len(columns)]
        lines += ["| " + " | ".join(str(v) for v in r) + " |" for r in rows]
        display(Markdown("\n".join(lines)))
        return
    display(pd.DataFrame(rows, columns=columns).set_index(columns[0]))
