"""The benchmark scripts still run (tiny sizes; their timings are not asserted)."""

import importlib.util
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parent.parent / "benchmarks"


def load(name):
    spec = importlib.util.spec_from_file_location(name, BENCH / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.parametrize("name,argv", [
    ("bench_embedding", ["--quick", "--repeat", "1"]),
    ("bench_step", ["--repeat", "1", "--mesh", "6", "--size", "32", "--batch", "1"]),
    ("bench_render", ["--quick", "--repeats", "1"]),
    ("bench_editor", ["--quick"]),
    ("stress_validity", ["--trials", "19", "--max-resolution", "3"]),
])
def test_benchmark_runs(name, argv, capsys):
    load(name).main(argv)
    out = capsys.readouterr().out
    assert "ms" in out
