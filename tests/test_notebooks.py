"""Every notebook runs through papermill at tiny parameters; sources stay clean."""

import subprocess
import warnings

import nbformat
import pytest

from escherkit import nbclean
from escherkit.reports import ROOT, load_profile, notebook_paths, run_notebook

NOTEBOOKS = notebook_paths()


def _committed(path):
    """The notebook as git will commit it (the index), or None outside a git checkout or
    for a file git does not track."""
    rel = path.resolve().relative_to(ROOT).as_posix() if path.resolve().is_relative_to(ROOT) \
        else None
    if rel is None:
        return None
    try:
        out = subprocess.run(["git", "-C", str(ROOT), "show", f":{rel}"], capture_output=True,
                             text=True, timeout=30)
    except (OSError, subprocess.TimeoutExpired):
        return None
    return nbformat.reads(out.stdout, 4) if out.returncode == 0 else None


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_source_is_clean(path):
    """What is committed carries no outputs nor editor metadata.  A working copy that
    JupyterLab autosaved (outputs, metadata) does not fail the suite: it gets a warning
    with the fix command, since that is the user's work in progress, not the repository's."""
    nb = nbformat.read(path, 4)
    committed = _committed(path)
    fix = f"fix: make clean-notebooks  (python -m escherkit.nbclean {path.name})"
    if committed is not None:
        found = nbclean.problems(committed)
        assert not found, f"{path.name} as committed is not clean: {found}; {fix}"
        local = nbclean.problems(nb)
        if local:
            warnings.warn(f"{path.name} has Jupyter outputs/metadata not committed "
                          f"({len(local)} findings); {fix}", stacklevel=1)
    else:
        found = nbclean.problems(nb)
        assert not found, f"{path.name} is not clean: {found}; {fix}"
    tagged = [c for c in nb.cells if "parameters" in c.metadata.get("tags", [])]
    assert len(tagged) == 1, "exactly one cell tagged 'parameters'"
    assert nb.cells[0].cell_type == "markdown" and nb.cells[0].source.lstrip().startswith("#")


def test_every_notebook_has_tiny_parameters():
    tiny, full = load_profile("tiny"), load_profile("full")
    for p in NOTEBOOKS:
        assert p.stem in tiny and p.stem in full, f"{p.stem} missing from a params profile"
        nb = nbformat.read(p, 4)
        cell = next(c for c in nb.cells if "parameters" in c.metadata.get("tags", []))
        for name in tiny[p.stem]:
            assert f"{name} =" in cell.source, f"{p.stem}: no parameter {name!r}"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_executes_at_tiny_parameters(path, tmp_path):
    params = dict(load_profile("tiny").get(path.stem, {}))
    params.setdefault("out_dir", str(tmp_path / "out"))  # kept only if the notebook has it
    nb_src = nbformat.read(path, 4)
    cell = next(c for c in nb_src.cells if "parameters" in c.metadata.get("tags", []))
    params = {k: v for k, v in params.items() if f"{k} =" in cell.source}
    out = run_notebook(path, params, tmp_path, html=False)
    nb = nbformat.read(out, 4)
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])
              if o.get("output_type") == "error"]
    assert not errors
    # no set-up noise in the report (it shows as red blocks in the HTML)
    noise = [o.text for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])
             if o.get("output_type") == "stream" and o.get("name") == "stderr"
             and any(k in o.text for k in ("X server", "without encryption", "WARN|"))]
    assert not noise, noise


def test_notebooks_count_the_group_variants_right():
    """Prose that counts the catalogue ("24 variants", "19 basic tiles") says how many
    group variants there are."""
    import re

    import escherkit as ek

    n = len(ek.group_names())
    for path in NOTEBOOKS:
        for cell in nbformat.read(path, 4).cells:
            if cell.cell_type != "markdown":
                continue
            for count in re.findall(r"(\d+) (?:group )?(?:variants|basic tiles)", cell.source):
                assert int(count) == n, f"{path.name}: {count} variants/basic tiles, not {n}"
