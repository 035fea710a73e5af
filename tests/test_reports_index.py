"""The reports index: a section per executed notebook, its first picture and headline."""

import base64
import io

import nbformat
import numpy as np
from PIL import Image

from escherkit.reports import write_index


def _png(w, h) -> str:
    buf = io.BytesIO()
    Image.fromarray(np.full((h, w, 3), 128, np.uint8)).save(buf, format="PNG")
    return base64.b64encode(buf.getvalue()).decode()


def test_write_index_on_a_fake_executed_notebook(tmp_path):
    nb = nbformat.v4.new_notebook()
    code = nbformat.v4.new_code_cell("print('x')")
    code.outputs = [
        nbformat.v4.new_output("stream", name="stdout", text='HEADLINE: {"success": 0.5}\n'),
        nbformat.v4.new_output("display_data", data={"image/png": _png(1600, 400)}),
    ]
    nb.cells = [nbformat.v4.new_markdown_cell("# 06 · Ablations\n\ntext"), code]
    nbformat.write(nb, tmp_path / "06_ablations.ipynb")
    (tmp_path / "06_ablations.html").write_text("<html></html>")
    nbformat.write(nbformat.v4.new_notebook(), tmp_path / "07_empty.ipynb")
    readme = write_index(tmp_path)
    text = readme.read_text()
    assert "## 06 · Ablations" in text and "## 07_empty" in text
    assert "[notebook](06_ablations.ipynb)" in text and "[html](06_ablations.html)" in text
    assert "![06_ablations](figures/06_ablations.png)" in text
    assert "| success | 0.5 |" in text
    with Image.open(tmp_path / "figures" / "06_ablations.png") as im:
        assert im.size == (800, 200)
