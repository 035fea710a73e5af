"""The house and its wings: imports point down the wing order, no circles, old paths warn."""

import ast
import importlib
import subprocess
import sys
import warnings
from pathlib import Path

import pytest

import escherkit as ek
from escherkit import _moved

PACKAGE = Path(ek.__file__).parent
# low to high: a module may import its own wing and the wings before it in this list
WINGS = ["_optional", "data", "groups", "tile", "render", "guidance", "io", "pictures", "fit",
         "studio", "experiments"]
TOP = {"__init__", "__main__", "_moved", "_startup", "cli", "metrics", "reports",
       "nbclean"}  # the edge


def _modules():
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = list(path.relative_to(PACKAGE).with_suffix("").parts)
        yield path, parts


def _wing(parts) -> str:
    return parts[0] if len(parts) > 1 or parts[0] in WINGS else "<top>"


def _imports(path, parts):
    """(line, absolute target parts, inside a function) of each relative import."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    package = parts[:-1] if parts[-1] != "__init__" else parts[:-1]
    functions = {id(n) for n in ast.walk(tree)
                 if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))}
    inside = set()
    for node in ast.walk(tree):
        if id(node) in functions:
            inside.update(id(s) for s in ast.walk(node))
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.level > 0:
            base = package[: len(package) - (node.level - 1)]
            target = base + (node.module.split(".") if node.module else [])
            names = [target + [a.name] for a in node.names] if not node.module else [target]
            for t in names:
                yield node.lineno, t, id(node) in inside


def test_the_tree_is_the_wings():
    folders = {p.name for p in PACKAGE.iterdir() if p.is_dir() and p.name != "__pycache__"}
    assert folders == {"data", "groups", "tile", "render", "guidance", "io", "pictures", "fit",
                       "studio", "experiments"} | ({"notebooks"} & folders)
    flat = {p.stem for p in PACKAGE.glob("*.py")}
    assert flat <= TOP | {"_optional"}, f"modules outside the wings: {sorted(flat - TOP)}"
    for wing in folders - {"notebooks", "data"}:
        doc = ast.get_docstring(ast.parse((PACKAGE / wing / "__init__.py").read_text()))
        assert doc and "import" in doc.lower(), f"{wing}/__init__ must say what it owns and imports"


def test_imports_point_down_the_wing_order_and_none_hides_in_a_function():
    bad = []
    for path, parts in _modules():
        wing = _wing(parts)
        for line, target, in_function in _imports(path, parts):
            where = f"{path.relative_to(PACKAGE)}:{line} imports {'.'.join(target)}"
            tw = target[0] if target else "<top>"
            if tw not in WINGS and tw != "<top>":
                tw = "<top>"
            if wing == "<top>":
                if in_function:   # the edge (cli, package namespace) may import any wing,
                    bad.append(where + " (inside a function)")   # at its top
                continue
            if tw == "<top>":
                bad.append(where + " (a wing imports the top level)")
            elif WINGS.index(tw) > WINGS.index(wing):
                bad.append(where + f" (wing {wing} imports the higher wing {tw})")
            elif in_function:
                bad.append(where + " (inside a function)")
    assert not bad, "\n".join(bad)


def test_no_module_import_cycle():
    graph = {}
    for path, parts in _modules():
        name = ".".join(p for p in parts if p != "__init__")
        deps = set()
        for _, target, _ in _imports(path, parts):
            for k in range(len(target), 0, -1):  # the longest prefix that is a module
                cand = PACKAGE.joinpath(*target[:k])
                if cand.with_suffix(".py").is_file() or (cand / "__init__.py").is_file():
                    deps.add(".".join(target[:k]))
                    break
        graph[name] = deps - {name}
    state, stack = {}, []

    def visit(node):
        state[node] = 1
        stack.append(node)
        for dep in graph.get(node, ()):
            # a package's __init__ importing its own submodules is not a cycle
            if node and dep.startswith(node + "."):
                continue
            if state.get(dep) == 1 and not (dep and node.startswith(dep + ".")):
                raise AssertionError("import cycle: " + " -> ".join(stack[stack.index(dep):]
                                                                     + [dep]))
            if dep not in state:
                visit(dep)
        stack.pop()
        state[node] = 2

    for node in graph:
        if node not in state:
            visit(node)


@pytest.mark.parametrize("old", sorted(_moved.MOVED))
def test_an_old_module_path_warns_and_forwards(old):
    new = importlib.import_module(f"escherkit.{_moved.MOVED[old]}")
    sys.modules.pop(f"escherkit.{old}", None)
    with pytest.warns(DeprecationWarning, match=f"escherkit.{_moved.MOVED[old]}"):
        module = importlib.import_module(f"escherkit.{old}")
    public = [n for n in dir(new) if not n.startswith("__")]
    assert public and all(getattr(module, n) is getattr(new, n) for n in public)


def test_the_package_names_survive_an_old_import():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        sys.modules.pop("escherkit.optimize", None)
        importlib.import_module("escherkit.optimize")  # rebinds ek.optimize to the module
    cfg = ek.OptimizeConfig(group="442", mesh_resolution=4, steps=1, render_size=16,
                            batch_size=1, texture_size=8, device="cpu",
                            guidance={"kind": "image", "target": "bird"})
    assert isinstance(ek.optimize(cfg, progress=False), ek.OptimizeResult)


def _fresh(code: str) -> str:
    """What ``code`` prints in a fresh Python (which must end well)."""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    return out.stdout.strip()


def test_importing_escherkit_warns_nothing():
    code = ("import warnings; warnings.simplefilter('error'); import escherkit as ek; "
            "ek.metrics.procrustes_distance; import escherkit.reports, escherkit.metrics")
    _fresh(code)


def test_the_numpy_side_imports_without_torch():
    """import escherkit, the outline fit, the command line, the pictures and the run writer
    need no torch (its import is about 2 s of a 3 s command): torch comes in only with the
    names that need it (ek.OrbifoldTutte, the render loop, the guidance)."""
    code = ("import sys; import escherkit as ek; import escherkit.cli, escherkit.fit.escherize, "
            "escherkit.fit.saving, escherkit.fit.results, escherkit.pictures.tiling, "
            "escherkit.pictures.export, escherkit.tile.tutte, escherkit.data.picture; "
            "ek.make_mesh, ek.check_tile, ek.tiling_image, ek.get_group, ek.TutteSystem; "
            "print(sorted(m for m in sys.modules if m.split('.')[0] in "
            "('torch', 'matplotlib', 'kornia', 'diffusers')))")
    assert _fresh(code) == "[]"
    code = "import escherkit as ek; ek.OrbifoldTutte; import sys; print('torch' in sys.modules)"
    assert _fresh(code) == "True"


def test_every_public_name_binds_on_first_use():
    """``ek.__all__`` is what the package binds lazily, each name the object of its home
    module; ``from escherkit import *`` gives them all (in a fresh process: an old module
    path imported by another test rebinds its name, as it should)."""
    code = (
        "import importlib, escherkit as ek\n"
        "assert set(ek.__all__) == set(ek._LAZY), set(ek.__all__) ^ set(ek._LAZY)\n"
        "for name, (module, attr) in ek._LAZY.items():\n"
        "    home = importlib.import_module('escherkit.' + module)\n"
        "    assert getattr(ek, name) is (home if attr is None else getattr(home, attr)), name\n"
        "scope = {}\n"
        "exec('from escherkit import *', scope)\n"
        "assert set(ek.__all__) <= set(scope)\n"
        "try:\n"
        "    ek.nope\n"
        "except AttributeError as err:\n"
        "    print(err)\n")
    assert _fresh(code) == "module 'escherkit' has no attribute 'nope'"
