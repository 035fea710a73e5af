"""Run the notebooks as reports with papermill: ``python -m escherkit.reports PROFILE``.

Each profile is a JSON file in ``notebooks/params/`` mapping a notebook's stem to the
parameters papermill injects (``tiny`` for tests, ``full`` for the published reports,
``demo`` for ``make demo``).  Executed notebooks are written atomically (a temporary file,
then a rename), with an HTML export beside each and an index ``README.md``:

- ``full`` writes to ``reports/`` (its index and figures are the published ones, kept in
  git); every other profile writes to ``reports/<profile>/`` (ignored by git), so
  ``make demo`` never rewrites a tracked file and profiles do not overwrite each other;
- ``--out DIR`` moves everything: the executed notebooks, their HTML, the index and the
  run folders the notebooks write (a notebook's ``out_dir`` parameter is set to
  ``DIR/<notebook stem>``);
- outside a source checkout (an installed package with its ``notebooks`` extra) the
  notebooks and profiles shipped in the package are used and ``reports/`` is made in the
  current folder.

A profile runs the notebooks it lists (``demo``: only 04; ``--only`` picks any notebook by
its number).  A notebook that needs an extra which is not installed (:data:`NEEDS`, or a
``MissingExtraError`` raised while it runs) is skipped with a line saying which extra to
install; a notebook that fails is reported in one line and the others still run; the
index is written in every case.

Widgets (progress bars, the explorer of notebook 01, the live view) keep their final state
offline: the executed notebook gets a text (and PNG) fallback of each widget's last state,
and the HTML is exported from a static copy that needs no widget JavaScript.  The HTML
loads nothing from the internet: no require.js, no MathJax; the maths of the markdown
cells is converted to MathML at export (:func:`export_html`), which browsers draw natively.
"""

from __future__ import annotations

import argparse
import base64
import copy
import html as html_lib
import importlib.resources
import importlib.util
import json
import os
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path

from .._optional import EXTRAS, MissingExtraError, headless_vtk, install_command, require
from ..io.atomic import atomic_path, atomic_write_text

ROOT = Path(__file__).resolve().parents[2]
WIDGET_VIEW = "application/vnd.jupyter.widget-view+json"
WIDGET_STATE = "application/vnd.jupyter.widget-state+json"
PUBLISHED = "full"  # the profile whose index and figures are kept in git
#: the extras a notebook needs beyond ``notebooks`` (checked before it is run)
NEEDS = {"05_sds_generation": ("sds",), "09_fabrication": ("print",)}


def in_checkout() -> bool:
    """True when running from a source checkout (the notebooks beside the package)."""
    return (ROOT / "notebooks" / "params").is_dir() and (ROOT / "pyproject.toml").is_file()


def notebooks_dir() -> Path:
    """The folder of the source notebooks: ``notebooks/`` of a checkout, else the copy
    shipped inside the installed package (``escherkit/notebooks``)."""
    if in_checkout():
        return ROOT / "notebooks"
    return Path(str(importlib.resources.files("escherkit") / "notebooks"))


def reports_root() -> Path:
    """``reports/`` of the checkout, or of the current folder for an installed package."""
    return ROOT / "reports" if in_checkout() else Path.cwd() / "reports"


def default_out_dir(profile: str) -> Path:
    """Where ``profile`` writes by default: ``reports/`` for the published profile,
    ``reports/<profile>/`` (ignored by git) for every other one."""
    root = reports_root()
    return root if profile == PUBLISHED else root / profile


def notebook_paths() -> list[Path]:
    """The numbered source notebooks, in order."""
    return sorted(notebooks_dir().glob("[0-9][0-9]_*.ipynb"))


def load_profile(name: str) -> dict:
    folder = notebooks_dir() / "params"
    path = folder / f"{name}.json"
    if not path.exists():
        known = sorted(p.stem for p in folder.glob("*.json"))
        where = "" if known else f" (no profiles found in {folder})"
        raise ValueError(f"unknown report profile {name!r}; expected one of {known}{where}")
    return json.loads(path.read_text())


def parameter_names(source: Path) -> set[str]:
    """The names assigned in the notebook's cell tagged ``parameters``."""
    nbformat = require("nbformat", extra="notebooks", purpose="the reports")
    nb = nbformat.read(source, 4)
    names = set()
    for cell in nb.cells:
        if "parameters" in cell.metadata.get("tags", []):
            names |= set(re.findall(r"^([A-Za-z_]\w*)\s*=", cell.source, flags=re.M))
    return names


def _kernel_options() -> dict:
    """papermill engine options: an IPC kernel transport where the OS has Unix sockets (no
    "running over TCP without encryption" warning, nothing listening on a port)."""
    if os.name != "posix":
        return {}
    from traitlets.config import Config

    return {"config": Config({"KernelManager": {"transport": "ipc"}})}


class _EchoLines:
    """A file-like sink for the kernel's printed output: each complete line is shown on
    stderr above the progress bars (so a long cell is not a silent wait)."""

    def __init__(self, prefix: str = "  | ", width: int = 150):
        self.prefix, self.width, self.pending = prefix, width, ""

    def write(self, text: str) -> None:
        from tqdm.auto import tqdm

        self.pending += text
        *lines, self.pending = self.pending.split("\n")
        for line in lines:
            if line.strip():
                line = line if len(line) <= self.width else line[:self.width - 3] + "..."
                tqdm.write(self.prefix + line, file=sys.stderr)

    def flush(self) -> None:
        pass


def run_notebook(source: Path, parameters: dict, out_dir: Path, html: bool = True,
                 kernel: str = "python3", cwd: Path | None = None,
                 progress: bool = False) -> Path:
    """Execute ``source`` with ``parameters`` into ``out_dir/<name>.ipynb`` (+ .html).

    ``progress`` shows papermill's per-cell progress bar and the lines the notebook
    prints as they come.  The executed notebook gets the
    final state of its widgets as text/PNG fallbacks (:func:`add_widget_fallbacks`); the
    HTML is exported from a copy without widget views (:func:`static_notebook`), so it
    shows that final state without internet.  Both files get the usual permissions (0666
    less the umask).
    """
    pm = require("papermill", extra="notebooks", purpose="the reports")
    nbformat = require("nbformat", extra="notebooks", purpose="the reports")

    source, out_dir = Path(source), Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    target = out_dir / source.name
    headless_vtk()  # the kernel inherits the environment: no X warnings in the reports
    if cwd is None:
        cwd = ROOT if in_checkout() else out_dir
    with atomic_path(target) as tmp:
        pm.execute_notebook(str(source), str(tmp), parameters=parameters, kernel_name=kernel,
                            cwd=str(cwd), progress_bar=progress,
                            stdout_file=_EchoLines() if progress else None, **_kernel_options())
        nb = nbformat.read(tmp, 4)
        add_widget_fallbacks(nb)
        nbformat.write(nb, str(tmp))
    if html:
        atomic_write_text(target.with_suffix(".html"), export_html(nb))
    return target


def missing_extras(stem: str) -> list[str]:
    """The extras of :data:`NEEDS` that notebook ``stem`` needs and that are not
    installed (one of their packages cannot be found)."""
    missing = []
    for extra in NEEDS.get(stem, ()):
        for module in EXTRAS[extra][:2]:
            try:
                found = importlib.util.find_spec(module) is not None
            except (ImportError, ValueError):
                found = False
            if not found:
                missing.append(extra)
                break
    return missing


def _require_runner(html: bool) -> None:
    """Fail at once (before any progress bar) when the ``notebooks`` extra is missing."""
    for module in ("papermill", "nbformat") + (("nbconvert", "latex2mathml") if html else ()):
        require(module, extra="notebooks", purpose="the reports runner")


@dataclass
class ProfileRun:
    """What :func:`run_profile` did: the executed notebooks, the skipped ones (stem ->
    why) and the failed ones (stem -> one line), and the index written."""

    done: list[Path] = field(default_factory=list)
    skipped: dict[str, str] = field(default_factory=dict)
    failed: dict[str, str] = field(default_factory=dict)
    index: Path | None = None


def select_notebooks(params: dict, only: list[str] | None) -> list[Path]:
    """The notebooks a run executes: those of the profile (its keys), in order, or with
    ``only`` every notebook whose stem starts with one of its entries."""
    every = notebook_paths()
    if only:
        paths = [p for p in every if any(p.stem.startswith(o) for o in only)]
        if not paths:
            raise ValueError(f"--only {only}: expected prefixes of the notebooks "
                             f"{[p.stem for p in every]}")
        return paths
    unknown = sorted(set(params) - {p.stem for p in every})
    if unknown:
        raise ValueError(f"profile: expected notebook names {[p.stem for p in every]}, "
                         f"got {unknown}")
    return [p for p in every if p.stem in params]


def _kernel_path(path: Path, cwd: Path) -> str:
    """``path`` as the notebook should see it: relative to the kernel's folder when it is
    inside it (no absolute path of this machine in the report), else absolute."""
    path, cwd = Path(path).resolve(), Path(cwd).resolve()
    return path.relative_to(cwd).as_posix() if path.is_relative_to(cwd) else str(path)


def run_profile(profile: str, only: list[str] | None = None, out_dir: Path | None = None,
                html: bool = True, progress: bool = True) -> ProfileRun:
    """Execute the profile's notebooks (or those whose stem starts with an entry of
    ``only``) into ``out_dir``, then write its index (also after a failure).

    A notebook whose extra is missing is skipped (its reason in ``skipped``), a notebook
    that raises is recorded in ``failed`` and the rest still run.
    """
    params = load_profile(profile)
    _require_runner(html)
    from papermill.exceptions import PapermillExecutionError
    from tqdm.auto import tqdm

    paths = select_notebooks(params, only)
    out_dir = Path(out_dir) if out_dir is not None else default_out_dir(profile)
    out_dir.mkdir(parents=True, exist_ok=True)
    cwd = ROOT if in_checkout() else out_dir
    run = ProfileRun()

    def say(line: str) -> None:  # as it happens, above the progress bar (main recaps)
        if progress:
            tqdm.write(line, file=sys.stderr)

    try:
        for path in tqdm(paths, desc=f"reports ({profile})", disable=not progress):
            missing = missing_extras(path.stem)
            if missing:
                run.skipped[path.stem] = (f"needs the extra {missing[0]!r}, which is not "
                                          f"installed: {install_command(missing[0])}")
                say(f"skipped {path.stem}: {run.skipped[path.stem]}")
                continue
            given = dict(params.get(path.stem, {}))
            if "out_dir" in parameter_names(path):
                given.setdefault("out_dir", _kernel_path(out_dir / path.stem, cwd))
            try:
                run.done.append(run_notebook(path, given, out_dir, html=html,
                                             progress=progress, cwd=cwd))
            except PapermillExecutionError as exc:
                line = f"cell {exc.exec_count}: {exc.ename}: {exc.evalue}"
                if exc.ename == MissingExtraError.__name__:
                    run.skipped[path.stem] = exc.evalue
                    say(f"skipped {path.stem}: {exc.evalue}")
                else:
                    run.failed[path.stem] = line
                    say(f"failed {path.stem}: {line}")
            except Exception as exc:  # noqa: BLE001 - a dead kernel, a bad notebook: go on
                run.failed[path.stem] = f"{type(exc).__name__}: {exc}".splitlines()[0]
                say(f"failed {path.stem}: {run.failed[path.stem]}")
    finally:
        run.index = write_index(out_dir, skipped=run.skipped, failed=run.failed)
    return run


# ------------------------------------------------------------------ HTML, offline

OFFLINE_TEMPLATE = """{%- extends 'index.html.j2' -%}
{%- block html_head_js_requirejs -%}{%- endblock html_head_js_requirejs -%}
{%- block html_head_js_mathjax -%}{%- endblock html_head_js_mathjax -%}
{%- block html_head_js_mermaidjs -%}{%- endblock html_head_js_mermaidjs -%}
"""
_EXPORTER = None


def _mathml(tex: str, display: str) -> str:
    """``tex`` as a MathML element (latex2mathml); what it cannot convert stays as
    escaped TeX in a ``<code>``, never a script."""
    latex2mathml = require("latex2mathml.converter", extra="notebooks",
                           purpose="the maths of the HTML reports")
    try:
        return latex2mathml.convert(tex.strip(), display=display)
    except Exception:  # noqa: BLE001 - any TeX it does not know: show the source
        return f'<code class="tex">{html_lib.escape(tex)}</code>'


def _offline_exporter():
    """An ``HTMLExporter`` (the lab template) that loads no script from the internet and
    writes the markdown cells' ``$...$``, ``$$...$$`` and ``\\begin{...}`` as MathML."""
    global _EXPORTER
    if _EXPORTER is not None:
        return _EXPORTER
    nbconvert = require("nbconvert", extra="notebooks", purpose="the HTML reports")
    from jinja2 import DictLoader
    from jinja2 import pass_context as _pass_context
    from nbconvert.filters.markdown_mistune import IPythonRenderer, MarkdownWithMath

    class MathMLRenderer(IPythonRenderer):
        def block_math(self, body: str) -> str:
            return _mathml(body, "block")

        def inline_math(self, body: str) -> str:
            return _mathml(body, "inline")

        def latex_environment(self, name: str, body: str) -> str:
            return _mathml(f"\\begin{{{name}}}{body}\\end{{{name}}}", "block")

    class OfflineHTMLExporter(nbconvert.HTMLExporter):
        @_pass_context
        def markdown2html(self, context, source):
            cell = context.get("cell", {})
            renderer = MathMLRenderer(
                escape=False, attachments=cell.get("attachments", {}),
                embed_images=self.embed_images,
                path=context.get("resources", {}).get("metadata", {}).get("path", ""),
                anchor_link_text=self.anchor_link_text,
                exclude_anchor_links=self.exclude_anchor_links,
                **getattr(self, "lexer_options", {}))
            return MarkdownWithMath(renderer=renderer).render(source)

    _EXPORTER = OfflineHTMLExporter(
        extra_loaders=[DictLoader({"escherkit_offline.html.j2": OFFLINE_TEMPLATE})],
        template_file="escherkit_offline.html.j2")
    return _EXPORTER


def export_html(nb) -> str:
    """The HTML report of an executed notebook: widgets as their final state
    (:func:`static_notebook`), maths as MathML, and no ``<script src=...>`` at all, so it
    reads the same offline."""
    body, _ = _offline_exporter().from_notebook_node(static_notebook(nb))
    return body


# ------------------------------------------------------------------ widgets, offline

def _widget_models(nb) -> dict:
    return nb.metadata.get("widgets", {}).get(WIDGET_STATE, {}).get("state", {})


def _ref(value) -> str | None:
    return value[len("IPY_MODEL_"):] if isinstance(value, str) and \
        value.startswith("IPY_MODEL_") else None


def _strip_html(text: str) -> str:
    return html_lib.unescape(re.sub(r"<[^>]+>", "", str(text))).replace("\u2007", " ").strip()


def _widget_text(models: dict, model_id: str, depth: int = 0) -> str:
    """A plain-text picture of a widget's stored state (boxes are laid out as rows)."""
    model = models.get(model_id)
    if model is None or depth > 20:
        return ""
    name, st = model.get("model_name", ""), model.get("state", {})
    children = [c for c in (_ref(v) for v in st.get("children", [])) if c]
    if children:
        parts = [_widget_text(models, c, depth + 1) for c in children]
        sep = "\n" if name in ("VBoxModel", "GridBoxModel", "AccordionModel", "TabModel") \
            else " "
        return sep.join(p for p in parts if p)
    label = _strip_html(st.get("description", ""))
    if name in ("FloatProgressModel", "IntProgressModel"):
        lo, hi, v = float(st.get("min", 0)), float(st.get("max", 100)), float(st.get("value", 0))
        frac = 0.0 if hi <= lo else min(max((v - lo) / (hi - lo), 0.0), 1.0)
        bar = "\u2588" * round(10 * frac) + " " * (10 - round(10 * frac))
        return f"{label}|{bar}|".strip()
    if name == "ImageModel":
        return "[picture]"
    if name in ("DropdownModel", "SelectModel", "RadioButtonsModel", "ToggleButtonsModel"):
        labels, index = st.get("_options_labels", []), st.get("index")
        value = labels[index] if isinstance(index, int) and index < len(labels) else index
        return f"{label}: {value}" if label else str(value)
    if "value" in st and not isinstance(st["value"], dict | list):
        value = st["value"]
        value = _strip_html(value) if isinstance(value, str) else value
        return f"{label}: {value}" if label else str(value)
    return label


def _widget_pngs(models: dict, model_id: str, depth: int = 0) -> list[bytes]:
    model = models.get(model_id)
    if model is None or depth > 20:
        return []
    st = model.get("state", {})
    if model.get("model_name") == "ImageModel" and st.get("format", "png") == "png":
        for buf in model.get("buffers", []):
            if buf.get("path") == ["value"] and buf.get("data"):
                return [base64.b64decode(buf["data"])]
        return []
    return [png for c in st.get("children", []) if _ref(c)
            for png in _widget_pngs(models, _ref(c), depth + 1)]


def _side_by_side(pngs: list[bytes]) -> bytes:
    """One PNG of the pictures in a row, on white, at the height of the tallest."""
    import io

    from PIL import Image

    ims = [Image.open(io.BytesIO(p)).convert("RGB") for p in pngs]
    h = max(im.height for im in ims)
    ims = [im if im.height == h else im.resize((round(im.width * h / im.height), h))
           for im in ims]
    gap = 8
    row = Image.new("RGB", (sum(im.width for im in ims) + gap * (len(ims) - 1), h), "white")
    x = 0
    for im in ims:
        row.paste(im, (x, 0))
        x += im.width + gap
    buf = io.BytesIO()
    row.save(buf, format="PNG", optimize=True)
    return buf.getvalue()


def add_widget_fallbacks(nb) -> int:
    """Give every widget output of an executed notebook the widget's final state as its
    ``text/plain`` fallback (e.g. a progress bar's ``400/400``, not the ``0/400`` it
    showed when displayed) and, for widgets holding pictures, an ``image/png``.

    Returns the number of outputs updated.  Outputs whose widget has no stored state are
    left alone.
    """
    models, n = _widget_models(nb), 0
    for cell in nb.cells:
        for out in cell.get("outputs", []) if cell.cell_type == "code" else []:
            view = out.get("data", {}).get(WIDGET_VIEW)
            if not view or view.get("model_id") not in models:
                continue
            text = _widget_text(models, view["model_id"])
            if text:
                out["data"]["text/plain"] = text
            pngs = _widget_pngs(models, view["model_id"])
            if pngs:
                out["data"]["image/png"] = base64.b64encode(
                    pngs[0] if len(pngs) == 1 else _side_by_side(pngs)).decode()
            n += 1
    return n


def static_notebook(nb):
    """A copy of ``nb`` without widget views or widget state: what the HTML export uses,
    so the report needs no widget JavaScript from the internet (the fallbacks show)."""
    nb = copy.deepcopy(nb)
    nb.metadata.pop("widgets", None)
    for cell in nb.cells:
        for out in cell.get("outputs", []) if cell.cell_type == "code" else []:
            data = out.get("data")
            if data and WIDGET_VIEW in data:
                data.pop(WIDGET_VIEW)
                if "image/png" in data and data.get("text/plain") and "text/html" not in data:
                    # the picture and the controls' final values, both (HTML shows one
                    # representation per output)
                    data["text/html"] = (
                        f"<pre>{html_lib.escape(data['text/plain'].replace('[picture]', ''))}</pre>"
                        f'<img alt="final state of the widget" '
                        f'src="data:image/png;base64,{data["image/png"]}"/>')
                if not data:
                    data["text/plain"] = ""
    return nb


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


NOTE = "NOTE:"
SECTION = re.compile(r"\[notebook\]\((\d\d_[^)/]+)\.ipynb\)")


def _notes(nb) -> list[str]:
    """Every ``NOTE: text`` line of the notebook's printed outputs (shown in the index)."""
    return [line[len(NOTE):].strip() for cell in nb.cells if cell.cell_type == "code"
            for out in cell.get("outputs", []) if out.get("output_type") == "stream"
            for line in "".join(out.get("text", "")).splitlines() if line.startswith(NOTE)]


def _existing_sections(readme: Path) -> dict[str, str]:
    """The sections of an existing index, by notebook stem (from their notebook link)."""
    if not readme.is_file():
        return {}
    sections, current = {}, []
    for line in readme.read_text().splitlines() + ["## "]:
        if line.startswith("## ") and current:
            match = next((SECTION.search(x) for x in current if SECTION.search(x)), None)
            if match:
                sections[match.group(1)] = "\n".join(current).rstrip() + "\n"
            current = []
        if line.startswith("## ") or current:
            current.append(line)
    return sections


def _section(nb_path: Path, out_dir: Path) -> str:
    nbformat = require("nbformat", extra="notebooks", purpose="the reports index")
    nb = nbformat.read(nb_path, 4)
    title = nb_path.stem
    first = nb.cells[0] if nb.cells else None
    if first is not None and first.cell_type == "markdown":
        head = first.source.strip().splitlines()[0] if first.source.strip() else ""
        title = head.lstrip("#").strip() or title
    lines = [f"## {title}", ""]
    links = [f"[notebook]({nb_path.name})"]
    if nb_path.with_suffix(".html").exists():
        links.append(f"[html]({nb_path.with_suffix('.html').name})")
    lines += [" · ".join(links), ""]
    for note in _notes(nb):
        lines += [f"> {note}", ""]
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
    return "\n".join(lines).rstrip() + "\n"


def write_index(out_dir: Path | None = None, skipped: dict | None = None,
                failed: dict | None = None) -> Path:
    """Write ``out_dir/README.md``: a section per executed notebook.

    Each section links the ``.ipynb`` (and ``.html`` when present), quotes the notebook's
    ``NOTE: ...`` lines, shows its largest image output (saved as ``figures/<stem>.png``,
    at most 800 px wide) and its headline numbers: the JSON of the last line
    ``HEADLINE: {...}`` it printed.  Sections of notebooks not executed in ``out_dir``
    (e.g. after ``--only 05``) are kept from the previous index, so running one notebook
    never drops the others.  ``skipped`` and ``failed`` (notebook stem -> reason) are
    listed under the introduction.
    """
    out_dir = Path(out_dir) if out_dir is not None else default_out_dir(PUBLISHED)
    target = out_dir / "README.md"
    sections = _existing_sections(target)
    for nb_path in sorted(out_dir.glob("[0-9][0-9]_*.ipynb")):
        sections[nb_path.stem] = _section(nb_path, out_dir)
    lines = ["# escherkit reports", "",
             "Notebooks executed with papermill (`python -m escherkit.reports PROFILE`). "
             "This index is updated after every run (the sections of the notebooks run). The "
             "executed notebooks and their HTML are build artifacts (not kept in git): "
             "`make reports` writes them next to this file (`make demo` writes to "
             "`reports/demo/`); the figures and numbers below are kept.", ""]
    for word, what in (("Skipped", skipped), ("Failed", failed)):
        lines += [f"{word} in the last run: {stem}: {why}" for stem, why in
                  sorted((what or {}).items())]
        lines += [""] if what else []
    text = "\n".join(lines) + "\n" + "\n".join(sections[k] for k in sorted(sections))
    atomic_write_text(target, text)
    return target


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(
        description="Execute the notebooks with papermill into reports (ipynb + HTML + index).")
    ap.add_argument("profile", help="tiny, demo or full (a file in notebooks/params/)")
    ap.add_argument("--only", nargs="*", help="notebook number prefixes, e.g. 01 04")
    ap.add_argument("--out", default=None,
                    help="output folder for everything (default: reports/ for full, "
                         "reports/PROFILE/ otherwise)")
    ap.add_argument("--no-html", action="store_true")
    ap.add_argument("--quiet", action="store_true", help="no progress bars")
    args = ap.parse_args(argv)
    try:
        run = run_profile(args.profile, args.only, None if args.out is None else Path(args.out),
                          html=not args.no_html, progress=not args.quiet)
    except (ValueError, ImportError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    for p in run.done:
        print(f"wrote {_shown(p)}" + ("" if args.no_html else
                                      f" and {_shown(p.with_suffix('.html'))}"))
    for stem, why in run.skipped.items():
        print(f"skipped {stem}: {why}")
    for stem, why in run.failed.items():
        print(f"failed {stem}: {why}")
    print(f"index: {_shown(run.index)}")
    if run.done and not args.no_html:
        print(f"open {_shown(run.done[0].with_suffix('.html'))} in a browser (it needs no "
              "internet)")
    return 1 if run.failed else 0


def _shown(p: Path) -> str:
    p = Path(p).resolve()
    for base in (Path.cwd(), ROOT):
        if p.is_relative_to(base):
            return str(p.relative_to(base))
    return str(p)


if __name__ == "__main__":
    sys.exit(main())
