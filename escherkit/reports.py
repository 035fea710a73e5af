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
    return done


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
