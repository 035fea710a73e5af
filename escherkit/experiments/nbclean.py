"""Keep source notebooks clean: ``python -m escherkit.nbclean [--check] NOTEBOOK...``.

JupyterLab autosaves outputs and execution counts into a notebook being run, and rewrites
its metadata (the full ``language_info``, widget state, editor settings, the kernel's
display name, e.g. "Python 3 (ipykernel)").  A source notebook in this repository carries
none of that: ``make clean-notebooks`` restores the committed form (atomically, in place),
so that ``git status`` is clean again after a JupyterLab session, and ``--check`` only
reports it (exit status 1 when a notebook is not clean).  What is kept: the cells'
sources, cell ids and the ``tags`` of cell metadata; the notebook metadata is always
:data:`NOTEBOOK_METADATA` (the ``python3`` kernel, whatever kernel JupyterLab ran).
"""

from __future__ import annotations

import argparse
import copy
import sys
from pathlib import Path

from .._optional import require
from ..io.atomic import atomic_write_text

CELL_METADATA = ("tags",)
#: the notebook metadata of every source notebook, exactly (the reports run ``python3``)
NOTEBOOK_METADATA = {
    "kernelspec": {"display_name": "Python 3", "language": "python", "name": "python3"},
    "language_info": {"name": "python"},
}


def problems(nb) -> list[str]:
    """What is not clean in ``nb`` (a ``nbformat`` notebook), one line per finding."""
    found = []
    for i, cell in enumerate(nb.cells):
        if cell.cell_type == "code":
            if cell.get("outputs"):
                found.append(f"cell {i}: {len(cell.outputs)} saved output(s)")
            if cell.get("execution_count") is not None:
                found.append(f"cell {i}: execution count {cell.execution_count}")
        extra = sorted(set(cell.get("metadata", {})) - set(CELL_METADATA))
        if extra:
            found.append(f"cell {i}: editor metadata {extra}")
        if cell.cell_type != "code" and cell.get("attachments") == {}:
            found.append(f"cell {i}: empty attachments")
    extra = sorted(set(nb.metadata) - set(NOTEBOOK_METADATA))
    if extra:
        found.append(f"notebook metadata {extra}")
    for key, want in NOTEBOOK_METADATA.items():
        got = nb.metadata.get(key)
        if got != want:
            found.append(f"{key}: expected {want}, got {got}")
    return found


def clean(nb):
    """Strip ``nb`` in place (see the module docstring); returns ``nb``."""
    for cell in nb.cells:
        if cell.cell_type == "code":
            cell.outputs = []
            cell.execution_count = None
        meta = cell.get("metadata", {})
        for key in set(meta) - set(CELL_METADATA):
            del meta[key]
        if cell.cell_type != "code" and cell.get("attachments") == {}:
            del cell["attachments"]
    for key in set(nb.metadata) - set(NOTEBOOK_METADATA):
        del nb.metadata[key]
    for key, want in NOTEBOOK_METADATA.items():
        nb.metadata[key] = copy.deepcopy(want)
    return nb


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="Strip outputs and editor metadata from "
                                             "source notebooks (in place).")
    ap.add_argument("notebooks", nargs="+", type=Path)
    ap.add_argument("--check", action="store_true",
                    help="only report; exit status 1 when a notebook is not clean")
    args = ap.parse_args(argv)
    nbformat = require("nbformat", extra="notebooks", purpose="nbclean")
    dirty = 0
    for path in args.notebooks:
        if path.suffix != ".ipynb" or not path.is_file():
            print(f"error: expected a .ipynb file, got {str(path)!r}", file=sys.stderr)
            return 2
        nb = nbformat.read(path, 4)
        found = problems(nb)
        if not found:
            continue
        dirty += 1
        if args.check:
            print(f"{path}: not clean: {'; '.join(found)}")
        else:
            atomic_write_text(path, nbformat.writes(clean(nb)) + "\n")
            print(f"{path}: cleaned ({'; '.join(found)})")
    if args.check and dirty:
        print("fix: make clean-notebooks  (or python -m escherkit.nbclean NOTEBOOK...)")
    return 1 if args.check and dirty else 0


if __name__ == "__main__":
    sys.exit(main())
