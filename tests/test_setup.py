"""A new user's first hour: optional extras, where reports go, offline widgets, the wheel."""

import base64
import copy
import io
import json
import os
import shutil
import subprocess
import sys
import zipfile

import nbformat
import numpy as np
import pytest
from PIL import Image

import escherkit as ek
import escherkit.guidance
import escherkit.pictures.export
from escherkit import _optional, nbclean, reports
from escherkit._optional import MissingExtraError, install_command, require
from escherkit.io.atomic import _umask

ROOT = reports.ROOT
EXTRA_MODULES = ["diffusers", "transformers", "huggingface_hub", "tokenizers", "pyvista", "vtk",
                 "papermill", "nbformat", "nbconvert", "nbclient", "ipywidgets", "IPython",
                 "ipykernel", "jupyter_client"]


def _png(w=24, h=16, value=90) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(np.full((h, w, 3), value, np.uint8)).save(buf, format="PNG")
    return buf.getvalue()


def _git(*args):
    return subprocess.run(["git", "-C", str(ROOT), *args], capture_output=True, text=True)


needs_git = pytest.mark.skipif(shutil.which("git") is None or _git("rev-parse").returncode != 0,
                               reason="needs a git checkout")


# ---------------------------------------------------------------- optional extras

@pytest.mark.parametrize("module,extra,call", [
    ("diffusers", "sds", lambda tmp: ek.guidance.build_tiny_sd(tmp / "sd")),
    ("pyvista", "print", lambda tmp: ek.pictures.export.save_stl(
        tmp / "t.stl", ek.make_mesh(ek.get_group("442"), 4),
        ek.OrbifoldTutte(ek.make_mesh(ek.get_group("442"), 4), ek.get_group("442"))().detach(),
        3.0, 50.0)),
    ("papermill", "notebooks", lambda tmp: reports.run_notebook(
        reports.notebook_paths()[0], {}, tmp, html=False)),
])
def test_missing_extra_names_it(module, extra, call, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, module, None)  # "not installed"
    monkeypatch.chdir(ROOT)
    with pytest.raises(MissingExtraError) as err:
        call(tmp_path)
    # escherkit is on no index: from a checkout the extra comes from the checkout
    assert f'pip install ".[{extra}]"' in str(err.value) and module in str(err.value)
    assert "escherkit[" not in str(err.value)
    assert isinstance(err.value, ImportError) and err.value.extra == extra


def test_install_command_names_where_escherkit_comes_from(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # a checkout, seen from elsewhere: its path
    assert install_command("sds") == f'pip install "{ROOT}[sds]"'
    # an installed copy: the folder or wheel pip recorded (PEP 610), else the name
    monkeypatch.setattr(_optional, "_checkout_root", lambda: None)
    wheel = tmp_path / "escherkit-0.1.0-py3-none-any.whl"
    wheel.write_bytes(b"")

    class Dist:
        def __init__(self, text):
            self.text = text

        def locate_file(self, name):
            return _optional.PACKAGE_DIR.parent / name

        def read_text(self, name):
            return self.text if name == "direct_url.json" else None

    for text, where in [(json.dumps({"url": wheel.as_uri(), "archive_info": {}}), str(wheel)),
                        (json.dumps({"url": tmp_path.as_uri(), "dir_info": {}}), str(tmp_path)),
                        (json.dumps({"url": (tmp_path / "gone").as_uri(), "dir_info": {}}),
                         "escherkit"),
                        (None, "escherkit")]:
        monkeypatch.setattr(_optional.importlib.metadata, "distribution",
                            lambda name, text=text: Dist(text))
        assert install_command("notebooks") == f'pip install "{where}[notebooks]"'


def test_clip_score_without_transformers_is_skipped_not_crashed(monkeypatch):
    from escherkit import metrics

    monkeypatch.setitem(sys.modules, "transformers", None)
    monkeypatch.setattr(metrics, "_CLIP_CACHE", {})
    with pytest.raises(metrics.ClipUnavailableError, match=r"skipped: .*pip install .*\[sds\]"):
        metrics.load_clip("openai/clip-vit-base-patch32")


def test_require_keeps_errors_from_inside_an_installed_package(tmp_path, monkeypatch):
    (tmp_path / "pkg_h11").mkdir()
    (tmp_path / "pkg_h11" / "__init__.py").write_text("import not_a_real_module_h11\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.raises(ModuleNotFoundError) as err:
        require("pkg_h11", extra="sds")
    assert not isinstance(err.value, MissingExtraError)
    assert err.value.name == "not_a_real_module_h11"
    with pytest.raises(ValueError, match="expected one of"):
        require("numpy", extra="gpu")


CORE_ONLY = r"""
import importlib.abc, sys
BLOCKED = set(sys.argv[1].split(","))
class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCKED:
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
sys.meta_path.insert(0, Block())
import escherkit as ek
import escherkit.guidance
from escherkit.pictures import export
cfg = ek.OptimizeConfig(group="442", guidance={"kind": "image", "target": "bird"}, steps=2,
                        mesh_resolution=5, render_size=24, texture_size=8, augment=False)
res = ek.optimize(cfg, out_dir=sys.argv[2], progress=False)
export.save_obj(sys.argv[2] + "/again.obj", res.mesh, res.V)
try:
    ek.guidance.build_tiny_sd(sys.argv[2] + "/sd")
except ImportError as exc:
    print("MESSAGE", exc)
print("LOADED", sorted(m for m in BLOCKED if m in sys.modules), res.report.ok)
"""


def test_core_escherize_runs_without_any_extra(tmp_path):
    out = subprocess.run([sys.executable, "-c", CORE_ONLY, ",".join(EXTRA_MODULES),
                          str(tmp_path / "run")], capture_output=True, text=True, timeout=300,
                         env={**os.environ, "MPLBACKEND": "Agg"}, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    assert "LOADED [] True" in out.stdout
    assert 'pip install ".[sds]"' in out.stdout
    assert (tmp_path / "run" / "tiling.png").is_file()
    assert (tmp_path / "run" / "again.obj").is_file()


def test_pyvista_renders_headless_without_x_warning(tmp_path):
    code = ("from escherkit._optional import require\n"
            "pv = require('pyvista', extra='print')\n"
            "p = pv.Plotter(off_screen=True, window_size=(64, 48))\n"
            "p.add_mesh(pv.Sphere())\n"
            "print('SHAPE', p.screenshot(return_img=True).shape)\n")
    env = {k: v for k, v in os.environ.items()
           if k not in ("DISPLAY", "WAYLAND_DISPLAY", "VTK_DEFAULT_OPENGL_WINDOW")}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120, env=env, cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert "SHAPE (48, 64, 3)" in out.stdout
    assert "X server" not in out.stderr and "WARN" not in out.stderr, out.stderr


# ---------------------------------------------------------------- where outputs go

@needs_git
def test_every_profile_but_the_published_one_writes_only_ignored_paths(tmp_path, monkeypatch):
    """`make demo` (and tiny, and the notebooks' own defaults in JupyterLab) never touch a
    tracked file: the runner's folders, the index, figures and run folders are ignored."""
    calls = []

    def fake_run(source, parameters, out_dir, html=True, progress=False, **kw):
        calls.append((source.stem, dict(parameters), out_dir))
        nb = nbformat.v4.new_notebook()
        nb.cells = [nbformat.v4.new_markdown_cell(f"# {source.stem}")]
        target = out_dir / source.name
        nbformat.write(nb, target)
        return target

    monkeypatch.setattr(reports, "run_notebook", fake_run)
    monkeypatch.setattr(reports, "write_index", lambda out, **kw: out / "README.md")
    paths = []
    for profile in ("demo", "tiny"):
        out = reports.default_out_dir(profile)
        assert out != reports.default_out_dir("full") and out.is_relative_to(ROOT / "reports")
        paths += [out / "README.md", out / "figures" / "04_escherize.png",
                  out / "04_escherize.html"]
    reports.run_profile("demo", only=["04", "09"], out_dir=tmp_path, progress=False)
    assert {c[0] for c in calls} == {"04_escherize", "09_fabrication"}
    for stem, params, out in calls:
        assert out == tmp_path and params["out_dir"] == str((tmp_path / stem).resolve())
    assert calls[0][1]["steps"] == reports.load_profile("demo")["04_escherize"]["steps"]
    # the run folders under each profile, and the notebooks' defaults (run from the
    # repository root or, in JupyterLab, from notebooks/)
    for profile in ("demo", "tiny"):
        paths.append(reports.default_out_dir(profile) / "04_escherize" / "bird_442" / "tile.png")
    for nb_path in reports.notebook_paths():
        nb = nbformat.read(nb_path, 4)
        cell = next(c for c in nb.cells if "parameters" in c.metadata.get("tags", []))
        for line in cell.source.splitlines():
            if line.startswith("out_dir ="):
                default = json.loads(line.split("=", 1)[1].split("#")[0].strip())
                paths += [ROOT / default / "x.png", ROOT / "notebooks" / default / "x.png"]
    rel = [str(p.relative_to(ROOT)) for p in paths]
    out = _git("check-ignore", "--no-index", "-v", "-n", *rel)
    # each line is "source:line:pattern<TAB>path"; "::" = no pattern, "!..." = re-included
    rows = [line.split("\t") for line in out.stdout.splitlines()]
    unignored = [path for source, path in rows
                 if not source.split(":", 2)[-1] or source.split(":", 2)[-1].startswith("!")]
    assert len(out.stdout.splitlines()) == len(rel) and not unignored, unignored
    tracked = _git("ls-files", "reports").stdout.split()
    assert "reports/README.md" in tracked and not any(t.startswith("reports/demo") for t in tracked)


def test_runner_cli_rejects_unknown_profile_and_prefix(capsys):
    assert reports.main(["nosuch"]) == 2
    assert "unknown report profile 'nosuch'; expected one of ['demo', 'full', 'tiny']" in \
        capsys.readouterr().err
    assert reports.main(["tiny", "--only", "99"]) == 2
    assert "expected prefixes of the notebooks" in capsys.readouterr().err


def test_demo_profile_runs_what_make_demo_runs():
    demo = reports.select_notebooks(reports.load_profile("demo"), None)
    assert [p.stem for p in demo] == ["04_escherize"]
    tiny = reports.select_notebooks(reports.load_profile("tiny"), None)
    assert tiny == reports.notebook_paths()
    assert [p.stem for p in reports.select_notebooks({}, ["05", "09"])] == [
        "05_sds_generation", "09_fabrication"]
    with pytest.raises(ValueError, match=r"profile: expected notebook names .*got \['99_x'\]"):
        reports.select_notebooks({"99_x": {}}, None)


def test_reports_without_the_notebooks_extra_fail_before_any_progress_bar(capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "papermill", None)
    monkeypatch.chdir(ROOT)
    assert reports.main(["demo"]) == 2
    captured = capsys.readouterr()
    assert captured.err.splitlines() == [
        "error: the reports runner needs the optional package 'papermill', which is not "
        'installed: install the extra with `pip install ".[notebooks]"` '
        '(or `pip install ".[all]"`)']
    assert captured.out == ""


def test_notebooks_see_a_run_folder_relative_to_their_folder(tmp_path):
    assert reports._kernel_path(ROOT / "reports" / "demo" / "04_escherize", ROOT) == \
        "reports/demo/04_escherize"
    assert reports._kernel_path(tmp_path / "a", ROOT) == str((tmp_path / "a").resolve())


FAKE_NOTEBOOKS = {
    "01_plain": ['out_dir = "x"', "print('out_dir', out_dir)"],
    "05_sds_generation": ["print('never run: diffusers is missing')"],
    "07_raises": ["from escherkit._optional import MissingExtraError\n"
                  "raise MissingExtraError('ray', 'cluster', 'this sweep')"],
    "08_fails": ["raise ValueError('boom')"],
}


def test_a_profile_skips_missing_extras_reports_failures_and_writes_its_index(
        tmp_path, monkeypatch, capsys):
    folder = tmp_path / "notebooks"
    (folder / "params").mkdir(parents=True)
    for stem, cells in FAKE_NOTEBOOKS.items():
        nb = nbformat.v4.new_notebook()
        nb.cells = [nbformat.v4.new_markdown_cell(f"# {stem}")]
        nb.cells += [nbformat.v4.new_code_cell(c, metadata={"tags": ["parameters"]} if i == 0
                                               else {}) for i, c in enumerate(cells)]
        nb.metadata = copy.deepcopy(nbclean.NOTEBOOK_METADATA)
        nbformat.write(nb, folder / f"{stem}.ipynb")
    (folder / "params" / "p.json").write_text(json.dumps({k: {} for k in FAKE_NOTEBOOKS}))
    monkeypatch.setattr(reports, "notebooks_dir", lambda: folder)
    monkeypatch.setitem(sys.modules, "diffusers", None)
    monkeypatch.chdir(ROOT)
    out = tmp_path / "out"
    assert reports.main(["p", "--out", str(out), "--quiet"]) == 1  # one notebook failed
    printed = capsys.readouterr().out.splitlines()
    assert printed[0] == f"wrote {out / '01_plain.ipynb'} and {out / '01_plain.html'}"
    assert ("skipped 05_sds_generation: needs the extra 'sds', which is not installed: "
            'pip install ".[sds]"') in printed
    skipped_07 = next(line for line in printed if line.startswith("skipped 07_raises"))
    assert 'this sweep needs the optional package \'ray\'' in skipped_07
    assert 'pip install ".[cluster]"' in skipped_07
    assert "failed 08_fails: cell 1: ValueError: boom" in printed
    assert printed[-2:] == [f"index: {out / 'README.md'}",
                            f"open {out / '01_plain.html'} in a browser (it needs no internet)"]
    index = (out / "README.md").read_text()
    assert "## 01_plain" in index and "Skipped in the last run: 05_sds_generation" in index
    assert "Failed in the last run: 08_fails: cell 1: ValueError: boom" in index
    assert sorted(p.name for p in out.glob("*.ipynb")) == ["01_plain.ipynb"]


def test_offline_html_loads_no_script_and_renders_the_maths():
    import re

    nb = nbformat.v4.new_notebook()
    nb.cells = [nbformat.v4.new_markdown_cell(
        "# Maths\n\nA tile $\\mathcal{T}$ of $G$, with $a < b$, and\n\n"
        "$$\\sum_{j \\in \\mathcal{N}_i} w_{ij}\\,(v_i - v_j) = 0$$\n\n"
        "`echo $HOME` is code, not maths."),
        nbformat.v4.new_code_cell("x = 1")]
    html = reports.export_html(nb)
    assert not re.search(r"<script[^>]*\ssrc=", html), "a script loaded from elsewhere"
    assert "mathjax" not in html.lower() and "require.js" not in html
    assert not re.search(r"""(src|href)=["']?(https?:)?//""", html)
    maths = re.findall(r"<math [^>]*>.*?</math>", html, flags=re.S)
    assert len(maths) == 4 and sum('display="block"' in m for m in maths) == 1
    assert "\U0001D4AF" in maths[0]  # script T
    assert "&#x0003C;" in maths[2] or "&lt;" in maths[2]
    assert "\\mathcal" not in html and "\\sum" not in html
    assert "<code>echo $HOME</code>" in html  # code is not maths
    # the source notebooks: every formula of their markdown becomes MathML
    for path in reports.notebook_paths()[:3]:
        source = nbformat.read(path, 4)
        tex = [m for c in source.cells if c.cell_type == "markdown"
               for m in re.findall(r"\$\$.+?\$\$|\$[^$\n]+\$", c.source, flags=re.S)]
        html = reports.export_html(source)
        assert html.count("<math ") >= len(tex) > 0, path.name
        assert not re.search(r"\\(mathcal|sum|theta|pi)\b", html.split("</style>")[-1]), \
            path.name


def test_index_keeps_sections_of_notebooks_not_run_and_shows_notes(tmp_path):
    old = ("# escherkit reports\n\nintro\n\n## 01 · Groups\n\n[notebook](01_groups.ipynb)\n\n"
           "| | |\n|---|---|\n| groups shown | 19 |\n\n## 05 · SDS\n\n"
           "[notebook](05_sds.ipynb)\n\n| final loss | 3 |\n")
    (tmp_path / "README.md").write_text(old)
    nb = nbformat.v4.new_notebook()
    code = nbformat.v4.new_code_cell("print()")
    code.outputs = [nbformat.v4.new_output(
        "stream", name="stdout", text='NOTE: a wiring check, not generation\nHEADLINE: {"a": 1}\n')]
    nb.cells = [nbformat.v4.new_markdown_cell("# 05 · SDS again"), code]
    nbformat.write(nb, tmp_path / "05_sds.ipynb")
    text = reports.write_index(tmp_path).read_text()
    assert "## 01 · Groups" in text and "| groups shown | 19 |" in text
    assert "## 05 · SDS again" in text and "## 05 · SDS\n" not in text
    assert "> a wiring check, not generation" in text and "| a | 1 |" in text
    assert text.index("## 01") < text.index("## 05")


def test_published_sds_report_says_it_is_a_wiring_check():
    text = (ROOT / "reports" / "README.md").read_text()
    section = text[text.index("## 05"):text.index("## 06")]
    assert "wiring check" in section and "random weights" in section
    assert "With real weights" in section


# ---------------------------------------------------------------- widgets offline

WIDGETS_NB = [
    "from tqdm.auto import tqdm\nfor _ in tqdm(range(400), desc='steps'):\n    pass",
    "import base64, ipywidgets as w\nfrom IPython.display import display\n"
    "img = w.Image(format='png')\nslider = w.IntSlider(value=3, description='seed')\n"
    "display(w.VBox([slider, img]))\n",
    "img.value = base64.b64decode({png!r})\nslider.value = 7",
]


def test_widgets_show_their_final_state_offline(tmp_path, capfd):
    png = _png()
    nb = nbformat.v4.new_notebook()
    nb.cells = [nbformat.v4.new_code_cell("x = 1", metadata={"tags": ["parameters"]})]
    nb.cells += [nbformat.v4.new_code_cell(src.format(png=base64.b64encode(png).decode()))
                 for src in WIDGETS_NB]
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3",
                                 "language": "python"}
    nbformat.write(nb, tmp_path / "w.ipynb")
    out = reports.run_notebook(tmp_path / "w.ipynb", {}, tmp_path / "out", cwd=tmp_path)
    done = nbformat.read(out, 4)
    bar, view = [o for c in done.cells[1:3] for o in c.outputs if "data" in o]
    assert "400/400" in bar.data["text/plain"] and "100%" in bar.data["text/plain"]
    assert "seed: 7" in view.data["text/plain"]
    assert base64.b64decode(view.data["image/png"]) == png
    html = out.with_suffix(".html").read_text()
    assert "400/400" in html and "seed: 7" in html and view.data["image/png"] in html
    assert "widget-state" not in html and "widget-view" not in html
    modes = {os.stat(p).st_mode & 0o777 for p in (out, out.with_suffix(".html"))}
    assert modes == {0o666 & ~_umask()}
    err = capfd.readouterr().err
    assert "without encryption" not in err, err


# ---------------------------------------------------------------- notebook hygiene

def _committed_text(path) -> str:
    """The notebook as committed (git's index), or the file itself outside a checkout."""
    out = _git("show", f":{path.relative_to(ROOT).as_posix()}")
    return out.stdout if out.returncode == 0 else path.read_text()


def _jupyterlab_model(nb_json: dict) -> dict:
    """What JupyterLab 4 sends to the server after *Run All*: every code cell with an
    execution count and outputs (text, a figure, a widget view, a result, an error), the
    editor's cell metadata, and the notebook metadata of the ipykernel it ran (kernel
    display name, the full language_info, the widget state)."""
    png = base64.b64encode(_png()).decode()
    count = 0
    for cell in nb_json["cells"]:
        cell["source"] = "".join(cell["source"])  # the front end holds one string
        if cell["cell_type"] != "code":
            cell["metadata"]["jp-MarkdownHeadingCollapsed"] = True
            continue
        count += 1
        cell["execution_count"] = count
        cell["metadata"].update({"scrolled": True, "trusted": True, "collapsed": False,
                                 "jupyter": {"outputs_hidden": False},
                                 "execution": {"iopub.execute_input": "2026-05-01T10:00:00Z",
                                               "shell.execute_reply": "2026-05-01T10:00:01Z"}})
        cell["outputs"] = [
            {"output_type": "stream", "name": "stdout", "text": "632: valid\n"},
            {"output_type": "display_data", "metadata": {},
             "data": {"image/png": png, "text/plain": "<Figure size 640x480 with 1 Axes>"}},
            {"output_type": "display_data", "metadata": {},
             "data": {WIDGET_VIEW: {"version_major": 2, "version_minor": 0,
                                    "model_id": "abc123"}, "text/plain": "VBox()"}},
            {"output_type": "execute_result", "execution_count": count, "metadata": {},
             "data": {"text/plain": "42"}},
            {"output_type": "error", "ename": "KeyboardInterrupt", "evalue": "",
             "traceback": ["KeyboardInterrupt"]}]
    nb_json["metadata"] = {
        "kernelspec": {"display_name": "Python 3 (ipykernel)", "language": "python",
                       "name": "python3"},
        "language_info": {"codemirror_mode": {"name": "ipython", "version": 3},
                          "file_extension": ".py", "mimetype": "text/x-python",
                          "name": "python", "nbconvert_exporter": "python",
                          "pygments_lexer": "ipython3", "version": "3.11.9"},
        "widgets": {"application/vnd.jupyter.widget-state+json": {
            "version_major": 2, "version_minor": 0, "state": {"abc123": {
                "model_name": "VBoxModel", "model_module": "@jupyter-widgets/controls",
                "model_module_version": "2.0.0", "state": {"children": []}}}}},
        "toc-autonumbering": False,
    }
    return nb_json


WIDGET_VIEW = "application/vnd.jupyter.widget-view+json"


@pytest.mark.parametrize("index", [0, 3], ids=["01", "04"])
def test_nbclean_restores_a_notebook_jupyterlab_saved(index, tmp_path, monkeypatch):
    """A notebook saved by JupyterLab's server after *Run All* (whatever the working copy
    holds now) is put back byte for byte as committed by ``make clean-notebooks``."""
    from jupyter_server.services.contents.filemanager import FileContentsManager

    source = reports.notebook_paths()[index]
    committed = _committed_text(source)
    monkeypatch.setenv("JUPYTER_DATA_DIR", str(tmp_path / "data"))  # the trust database
    manager = FileContentsManager(root_dir=str(tmp_path))
    manager.save({"type": "notebook", "format": "json",
                  "content": _jupyterlab_model(json.loads(committed))}, source.name)
    path = tmp_path / source.name
    saved = json.loads(path.read_text())
    assert saved["metadata"]["kernelspec"]["display_name"] == "Python 3 (ipykernel)"
    assert any(c.get("execution_count") for c in saved["cells"])
    assert nbclean.main([str(path), "--check"]) == 1
    assert nbclean.main([str(path)]) == 0
    assert path.read_text() == committed
    assert nbclean.main([str(path), "--check"]) == 0
    assert nbclean.main([str(tmp_path / "x.txt")]) == 2


def test_every_source_notebook_has_the_one_committed_metadata():
    for path in reports.notebook_paths():
        nb = nbformat.reads(_committed_text(path), 4)
        assert dict(nb.metadata) == nbclean.NOTEBOOK_METADATA, path.name


# ---------------------------------------------------------------- an installed copy

BLOCKER = """
import importlib.abc, os, sys
BLOCKED = set(filter(None, os.environ.get("ESCHERKIT_TEST_BLOCK", "").split(",")))
class _Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCKED:
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
sys.meta_path.insert(0, _Block())
"""


@pytest.fixture(scope="module")
def installed_copy(tmp_path_factory):
    """The wheel built from this checkout, unpacked as a site folder (what pip installs),
    with a ``sitecustomize`` that hides the packages named in ESCHERKIT_TEST_BLOCK."""
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    src.mkdir()
    for name in ("pyproject.toml", "setup.py", "MANIFEST.in", "README.md"):
        shutil.copy(ROOT / name, src / name)
    for name in ("escherkit", "notebooks"):
        shutil.copytree(ROOT / name, src / name,
                        ignore=shutil.ignore_patterns("__pycache__", ".ipynb_checkpoints", "runs"))
    out = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps",
                          "--no-build-isolation", "-q", "-w", str(tmp / "dist"), str(src)],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    (wheel,) = (tmp / "dist").glob("escherkit-*.whl")
    with zipfile.ZipFile(wheel) as z:
        z.extractall(tmp / "site")
    (tmp / "block").mkdir()
    (tmp / "block" / "sitecustomize.py").write_text(BLOCKER)
    return wheel, tmp / "site", tmp / "block"


def _run_installed(installed_copy, args, cwd, block=()):
    _, site, blocker = installed_copy
    env = {**os.environ, "PYTHONPATH": f"{blocker}{os.pathsep}{site}",
           "ESCHERKIT_TEST_BLOCK": ",".join(block), "MPLBACKEND": "Agg"}
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, env=env,
                          cwd=cwd, timeout=120)


def test_wheel_ships_notebooks_and_the_runner_works_from_it(installed_copy, tmp_path):
    wheel, site, _ = installed_copy
    with zipfile.ZipFile(wheel) as z:
        names = set(z.namelist())
        meta = z.read(next(n for n in names if n.endswith("METADATA"))).decode()
    for nb_path in reports.notebook_paths():
        assert f"escherkit/notebooks/{nb_path.name}" in names
    for profile in ("tiny", "demo", "full"):
        assert f"escherkit/notebooks/params/{profile}.json" in names
    requires = [line for line in meta.splitlines() if line.startswith("Requires-Dist:")]
    torch_req = next(r for r in requires if r.split()[1].startswith("torch"))
    assert "==" not in torch_req and ">=" in torch_req
    for pkg, extra in (("diffusers", "sds"), ("transformers", "sds"), ("pyvista", "print"),
                       ("papermill", "notebooks"), ("nbconvert", "notebooks"),
                       ("ipywidgets", "notebooks"), ("latex2mathml", "notebooks")):
        line = next(r for r in requires if r.split()[1].startswith(pkg))
        assert f'extra == "{extra}"' in line, line
    # the runner of the installed copy (not this checkout) finds its notebooks and
    # profiles, writes under the current folder, and its demo is what `make demo` runs
    work = tmp_path / "work"
    work.mkdir()
    code = ("from escherkit import reports as r\n"
            "print(r.in_checkout(), r.notebooks_dir(), r.default_out_dir('demo'))\n"
            "print(len(r.notebook_paths()), sorted(r.load_profile('tiny')) == "
            "[p.stem for p in r.notebook_paths()])\n"
            "print('out_dir' in r.parameter_names(r.notebook_paths()[3]))\n"
            "print(*[p.stem for p in r.select_notebooks(r.load_profile('demo'), None)])\n")
    where = _run_installed(installed_copy, ["-c", code], work)
    assert where.returncode == 0, where.stderr
    assert where.stdout.split() == [
        "False", str(site / "escherkit" / "notebooks"),
        str(work / "reports" / "demo"), str(len(reports.notebook_paths())), "True", "True",
        "04_escherize"]
    make_demo = next(line for line in (ROOT / "Makefile").read_text().splitlines()
                     if "escherkit.reports demo" in line)
    assert make_demo.split("escherkit.reports")[1].split() == ["demo"]


def test_installed_reports_skip_a_missing_extra_and_still_write_the_index(installed_copy,
                                                                          tmp_path):
    """`python -m escherkit.reports` of an installed package, outside a checkout, with
    only the notebooks extra: a notebook needing another extra is skipped with the pip
    command for it (the package name: this copy was not installed from a folder), the
    index is written, the exit status is 0."""
    out = _run_installed(installed_copy, ["-m", "escherkit.reports", "demo", "--only", "05",
                                          "09", "--quiet"], tmp_path,
                         block=("diffusers", "transformers", "pyvista", "vtk"))
    assert out.returncode == 0, out.stderr
    assert "skipped 05_sds_generation: needs the extra 'sds', which is not installed: " \
           'pip install "escherkit[sds]"' in out.stdout
    assert 'skipped 09_fabrication: needs the extra \'print\'' in out.stdout
    assert "Traceback" not in out.stderr, out.stderr
    index = tmp_path / "reports" / "demo" / "README.md"
    assert index.is_file() and "Skipped in the last run: 05_sds_generation" in index.read_text()
    # and without the notebooks extra: one line naming it, before any progress bar
    out = _run_installed(installed_copy, ["-m", "escherkit.reports", "demo"], tmp_path,
                         block=("papermill",))
    assert out.returncode == 2
    assert out.stderr.strip().splitlines() == [
        "error: the reports runner needs the optional package 'papermill', which is not installed: "
        'install the extra with `pip install "escherkit[notebooks]"` '
        '(or `pip install "escherkit[all]"`)']


def test_printed_lines_of_a_running_notebook_are_echoed_whole(capsys):
    echo = reports._EchoLines(prefix="> ", width=12)
    echo.write("632: valid\n44")
    echo.write("2: valid tile, long line\n\n")
    echo.flush()
    assert capsys.readouterr().err.splitlines() == ["> 632: valid", "> 442: vali..."]
