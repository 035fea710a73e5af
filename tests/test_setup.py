"""A new user's first hour: optional extras, where reports go, offline widgets, the wheel."""

import base64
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
from escherkit import nbclean, reports
from escherkit._optional import MissingExtraError, require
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
    with pytest.raises(MissingExtraError) as err:
        call(tmp_path)
    assert f'pip install "escherkit[{extra}]"' in str(err.value) and module in str(err.value)
    assert isinstance(err.value, ImportError) and err.value.extra == extra


def test_clip_score_without_transformers_is_skipped_not_crashed(monkeypatch):
    from escherkit import metrics

    monkeypatch.setitem(sys.modules, "transformers", None)
    monkeypatch.setattr(metrics, "_CLIP_CACHE", {})
    with pytest.raises(metrics.ClipUnavailableError, match=r"skipped: .*escherkit\[sds\]"):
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
                         env={**os.environ, "MPLBACKEND": "Agg"})
    assert out.returncode == 0, out.stderr
    assert "LOADED [] True" in out.stdout
    assert 'pip install "escherkit[sds]"' in out.stdout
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
    monkeypatch.setattr(reports, "write_index", lambda out: out / "README.md")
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

def test_nbclean_restores_a_notebook_jupyterlab_saved(tmp_path):
    source = reports.notebook_paths()[0]
    original = source.read_text()
    nb = nbformat.reads(original, 4)
    code = next(c for c in nb.cells if c.cell_type == "code")
    code.outputs = [nbformat.v4.new_output("stream", name="stdout", text="hi\n")]
    code.execution_count = 3
    code.metadata["scrolled"] = True
    code.metadata["execution"] = {"iopub.status.busy": "2026-01-01"}
    nb.metadata["widgets"] = {"state": {}}
    nb.metadata["language_info"] = {"name": "python", "version": "3.11.9",
                                    "codemirror_mode": {"name": "ipython", "version": 3}}
    path = tmp_path / source.name
    nbformat.write(nb, path)
    assert nbclean.main([str(path), "--check"]) == 1
    assert path.read_text() != original
    assert nbclean.main([str(path)]) == 0
    assert path.read_text() == original
    assert nbclean.main([str(path), "--check"]) == 0
    assert nbclean.main([str(tmp_path / "x.txt")]) == 2


# ---------------------------------------------------------------- an installed copy

def test_wheel_ships_notebooks_and_the_runner_works_from_it(tmp_path):
    src = tmp_path / "src"
    src.mkdir()
    for name in ("pyproject.toml", "setup.py", "MANIFEST.in", "README.md"):
        shutil.copy(ROOT / name, src / name)
    for name in ("escherkit", "notebooks"):
        shutil.copytree(ROOT / name, src / name,
                        ignore=shutil.ignore_patterns("__pycache__", ".ipynb_checkpoints", "runs"))
    out = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps",
                          "--no-build-isolation", "-q", "-w", str(tmp_path / "dist"), str(src)],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    (wheel,) = (tmp_path / "dist").glob("escherkit-*.whl")
    with zipfile.ZipFile(wheel) as z:
        names = set(z.namelist())
        meta = z.read(next(n for n in names if n.endswith("METADATA"))).decode()
        z.extractall(tmp_path / "site")
    for nb_path in reports.notebook_paths():
        assert f"escherkit/notebooks/{nb_path.name}" in names
    for profile in ("tiny", "demo", "full"):
        assert f"escherkit/notebooks/params/{profile}.json" in names
    requires = [line for line in meta.splitlines() if line.startswith("Requires-Dist:")]
    torch_req = next(r for r in requires if r.split()[1].startswith("torch"))
    assert "==" not in torch_req and ">=" in torch_req
    for pkg, extra in (("diffusers", "sds"), ("transformers", "sds"), ("pyvista", "print"),
                       ("papermill", "notebooks"), ("nbconvert", "notebooks"),
                       ("ipywidgets", "notebooks")):
        line = next(r for r in requires if r.split()[1].startswith(pkg))
        assert f'extra == "{extra}"' in line, line
    # the runner of the installed copy (not this checkout) finds its notebooks and
    # profiles, and writes under the current folder
    work = tmp_path / "work"
    work.mkdir()
    env = {**os.environ, "PYTHONPATH": str(tmp_path / "site")}
    code = ("from escherkit import reports as r\n"
            "print(r.in_checkout(), r.notebooks_dir(), r.default_out_dir('demo'))\n"
            "print(len(r.notebook_paths()), sorted(r.load_profile('tiny')) == "
            "[p.stem for p in r.notebook_paths()])\n"
            "print('out_dir' in r.parameter_names(r.notebook_paths()[3]))\n")
    where = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                           env=env, cwd=work, timeout=120)
    assert where.returncode == 0, where.stderr
    assert where.stdout.split() == [
        "False", str(tmp_path / "site" / "escherkit" / "notebooks"),
        str(work / "reports" / "demo"), str(len(reports.notebook_paths())), "True", "True"]


def test_printed_lines_of_a_running_notebook_are_echoed_whole(capsys):
    echo = reports._EchoLines(prefix="> ", width=12)
    echo.write("632: valid\n44")
    echo.write("2: valid tile, long line\n\n")
    echo.flush()
    assert capsys.readouterr().err.splitlines() == ["> 632: valid", "> 442: vali..."]
