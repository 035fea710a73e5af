"""Run the notebooks as reports with papermill: ``python -m escherkit.reports PROFILE``.

Each profile is a JSON file in ``notebooks/params/`` mapping a notebook's stem to the
parameters papermill injects (``tiny`` for tests, ``full`` for the published reports,
``demo`` for ``make demo``).  Executed notebooks are written atomically to ``reports/``
(a temporary file, then a rename), with an HTML export beside each.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

from .atomic import atomic_write_text

ROOT = Path(__file__).resolve().parent.parent
NOTEBOOKS = ROOT / "notebooks"
REPORTS = ROOT / "reports"


def notebook_paths() -> list[Path]:
    """The numbered source notebooks, in order."""
    return sorted(NOTEBOOKS.glob("[0-9][0-9]_*.ipynb"))


def load_profile(name: str) -> dict:
    path = NOTEBOOKS / "params" / f"{name}.json"
    if not path.exists():
        known = sorted(p.stem for p in (NOTEBOOKS / "params").glob("*.json"))
        raise ValueError(f"unknown report profile {name!r}; expected one of {known}")
    return json.loads(path.read_text())


def run_notebook(source: Path, parameters: dict, out_dir: Path, html: bool = True,
                 kernel: str = "python3", cwd: Path | None = None) -> Path:
    """Execute ``source`` with ``parameters`` into ``out_dir/<name>.ipynb`` (+ .html)."""
    import papermill as pm

    source, out_dir = Path(source), Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    target = out_dir / source.name
    fd, tmp = tempfile.mkstemp(dir=out_dir, prefix=f".{source.stem}.", suffix=".ipynb")
    os.close(fd)
    try:
        pm.execute_notebook(str(source), tmp, parameters=parameters, kernel_name=kernel,
                            cwd=str(cwd or ROOT), progress_bar=False)
        os.replace(tmp, target)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    if html:
        import nbconvert
        import nbformat

        body, _ = nbconvert.HTMLExporter().from_notebook_node(nbformat.read(target, 4))
        atomic_write_text(target.with_suffix(".html"), body)
    return target


def run_profile(profile: str, only: list[str] | None = None, out_dir: Path = REPORTS,
                html: bool = True) -> list[Path]:
    """Execute every notebook (or those whose stem starts with an entry of ``only``)."""
    from tqdm.auto import tqdm

    params = load_profile(profile)
    paths = [p for p in notebook_paths() if not only or any(p.stem.startswith(o) for o in only)]
    done = []
    for path in tqdm(paths, desc=f"reports ({profile})"):
        done.append(run_notebook(path, params.get(path.stem, {}), out_dir, html=html))
    write_index(out_dir)
    return done


HEADLINE = "HEADLINE:"


def _main_image(nb) -> bytes | None:
    """The notebook's largest PNG output (the richest picture, e.g. a gallery)."""
    import base64

    pngs = [base64.b64decode(out["data"]["image/png"]) for cell in nb.cells
            if cell.cell_type == "code" for out in cell.get("outputs", [])
            if "image/png" in out.get("data", {})]
    return max(pngs, key=len) if pngs else None


def _headline(nb) -> dict | None:
    """The last ``HEADLINE: {json}`` line of the notebook's printed (stream) outputs."""
    found = None
    for cell in nb.cells:
        for out in cell.get("outputs", []) if cell.cell_type == "code" else []:
            if out.get("output_type") != "stream":
                continue
            for line in "".join(out.get("text", "")).splitlines():
                if line.startswith(HEADLINE):
                    try:
                        found = json.loads(line[len(HEADLINE):])
                    except json.JSONDecodeError:
                        continue
    return found


def _save_figure(png: bytes, path: Path, width: int = 800, max_bytes: int = 300_000) -> None:
    """Save ``png`` at most ``width`` pixels wide, atomically; when the file would exceed
    ``max_bytes`` it is stored with a 256-colour palette (and shrunk further if need be)."""
    import io

    from PIL import Image

    from .atomic import atomic_path

    with Image.open(io.BytesIO(png)) as src:
        im = src.convert("RGB")
    if im.width > width:
        im = im.resize((width, round(im.height * width / im.width)), Image.LANCZOS)

    def encode(img, palette):
        buf = io.BytesIO()
        (img.quantize(256, dither=Image.Dither.NONE) if palette else img).save(
            buf, format="PNG", optimize=True)
        return buf.getvalue()

    data = encode(im, False)
    while len(data) > max_bytes:
        data = encode(im, True)
        if len(data) <= max_bytes or im.width < 200:
            break
        im = im.resize((int(im.width * 0.8), int(im.height * 0.8)), Image.LANCZOS)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def _fmt_value(v) -> str:
    if isinstance(v, float):
        return f"{v:.3g}"
    return str(v)


def write_index(out_dir: Path = REPORTS) -> Path:
    """Write ``out_dir/README.md``: a section per executed notebook in ``out_dir``.

    Each section links the ``.ipynb`` (and ``.html`` when present), shows the notebook's
    largest image output (saved as ``figures/<stem>.png``, at most 800 px wide) and its
    headline numbers: the JSON of the last line ``HEADLINE: {...}`` it printed.
    """
    import nbformat

    out_dir = Path(out_dir)
    lines = ["# escherkit reports", "",
             "Notebooks executed with papermill (`python -m escherkit.reports PROFILE`). "
             "This index is rewritten after every run. The executed notebooks and their HTML "
             "are build artifacts (not kept in git): `make reports` (or `make demo` for 04) "
             "writes them next to this file; the figures and numbers below are kept.", ""]
    for nb_path in sorted(out_dir.glob("[0-9][0-9]_*.ipynb")):
        nb = nbformat.read(nb_path, 4)
        title = nb_path.stem
        first = nb.cells[0] if nb.cells else None
        if first is not None and first.cell_type == "markdown":
            head = first.source.strip().splitlines()[0] if first.source.strip() else ""
            title = head.lstrip("#").strip() or title
        lines += [f"## {title}", ""]
        links = [f"[notebook]({nb_path.name})"]
        if nb_path.with_suffix(".html").exists():
            links.append(f"[html]({nb_path.with_suffix('.html').name})")
        lines += [" · ".join(links), ""]
        png = _main_image(nb)
        if png is not None:
            fig = out_dir / "figures" / f"{nb_path.stem}.png"
            _save_figure(png, fig)
            lines += [f"![{nb_path.stem}](figures/{fig.name})", ""]
        head = _headline(nb)
        if head:
            lines += ["| | |", "|---|---|"]
            lines += [f"| {k} | {_fmt_value(v)} |" for k, v in head.items()]
            lines.append("")
    target = out_dir / "README.md"
    atomic_write_text(target, "\n".join(lines))
    return target


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="Execute the notebooks into reports/.")
    ap.add_argument("profile", help="tiny, demo or full (a file in notebooks/params/)")
    ap.add_argument("--only", nargs="*", help="notebook number prefixes, e.g. 01 04")
    ap.add_argument("--out", default=str(REPORTS), help="output folder (default reports/)")
    ap.add_argument("--no-html", action="store_true")
    args = ap.parse_args(argv)
    for p in run_profile(args.profile, args.only, Path(args.out), html=not args.no_html):
        print(f"wrote {p.relative_to(ROOT) if p.is_relative_to(ROOT) else p}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
