"""The README's examples run as written: its ```python blocks and its escherize line.

Each block runs in a fresh namespace, in README order, in an empty folder that holds only
the user's files the README names (``my_drawing.png``, ``cat.svg``: stand-ins made from a
shipped target), after the step-3 command ``escherkit escherize ... --out runs/mine``
that the "Print it" block reads back.  A block may be skipped only when it needs a GPU or
model weights, marked by ``<!-- readme-test: skip (needs ...) -->`` on the line before it.
"""

import re
import shlex
import shutil
import textwrap

import numpy as np
import pytest

from escherkit import cli
from escherkit.data.make_targets import TARGETS_DIR
from escherkit.fit.outline import load_outline
from escherkit.reports import ROOT

README = (ROOT / "README.md").read_text()
FENCE = re.compile(r"^(?P<indent>[ \t]*)```python[ \t]*\n(?P<code>.*?)^(?P=indent)```[ \t]*$",
                   re.M | re.S)
SKIP = re.compile(r"<!--\s*readme-test:\s*skip\s*\((?P<why>[^)]*)\)\s*-->\s*$")


def python_blocks(text: str) -> list[tuple[int, str, str | None]]:
    """``(line, code, why skipped or None)`` of every ```python block (dedented when it
    sits in a list item)."""
    blocks = []
    for m in FENCE.finditer(text):
        line = text.count("\n", 0, m.start()) + 1
        before = text[:m.start()].rstrip("\n").rsplit("\n", 1)[-1]
        skip = SKIP.search(before)
        blocks.append((line, textwrap.dedent(m.group("code")),
                       skip.group("why") if skip else None))
    return blocks


def escherize_line(text: str) -> list[str]:
    """The arguments of the first-hour escherize command (``.venv/bin/escherkit ...``)."""
    line = next(ln for ln in text.splitlines()
                if ln.strip().startswith(".venv/bin/escherkit escherize"))
    return shlex.split(line)[1:]


def test_the_readme_blocks_are_found_and_only_gpu_ones_may_be_skipped():
    blocks = python_blocks(README)
    assert len(blocks) >= 2
    assert any("save_stl" in code and 'load_run("runs/mine")' in code for _, code, _ in blocks)
    for line, _, why in blocks:
        assert why is None or re.search(r"GPU|weights", why), \
            f"README line {line}: a block may be skipped only for a GPU or weights, got {why!r}"
    assert python_blocks("- x\n\n   ```python\n   a = 1\n   ```\n") == [(3, "a = 1\n", None)]
    marked = "<!-- readme-test: skip (needs a GPU) -->\n```python\nb = 2\n```\n"
    assert python_blocks(marked) == [(2, "b = 2\n", "needs a GPU")]


def _user_files(folder):
    """The user's files the README names: a drawing (the shipped bird) and an SVG."""
    shutil.copy(TARGETS_DIR / "bird.png", folder / "my_drawing.png")
    P = load_outline("fish")
    P = (P - P.min(axis=0)) / np.ptp(P, axis=0).max() * 100.0
    d = "M " + " L ".join(f"{x:.3f},{100.0 - y:.3f}" for x, y in P) + " Z"
    (folder / "cat.svg").write_text(
        '<svg xmlns="http://www.w3.org/2000/svg" viewBox="0 0 100 100">'
        f'<path d="{d}" fill="black"/></svg>\n')


@pytest.mark.slow
def test_the_readme_examples_run_as_written(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    _user_files(tmp_path)
    assert cli.main(escherize_line(README)) == 0
    assert (tmp_path / "runs" / "mine" / "result.json").is_file()
    for line, code, why in python_blocks(README):
        if why is not None:
            continue
        try:
            exec(compile(code, f"README.md:{line}", "exec"), {"__name__": "__readme__"})
        except Exception as exc:  # noqa: BLE001 - say which block failed
            raise AssertionError(f"the README block at line {line} failed: "
                                 f"{type(exc).__name__}: {exc}") from exc
    stl = tmp_path / "runs" / "mine" / "tile.stl"
    assert stl.is_file() and stl.stat().st_size > 1000
