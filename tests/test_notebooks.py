"""Every notebook runs through papermill at tiny parameters; sources stay clean."""

import nbformat
import pytest

from escherkit.reports import load_profile, notebook_paths, run_notebook

NOTEBOOKS = notebook_paths()


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_source_is_clean(path):
    nb = nbformat.read(path, 4)
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert all(not c.outputs for c in code), "source notebooks keep no outputs"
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
