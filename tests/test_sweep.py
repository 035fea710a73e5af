"""Sweeps on a local Ray instance (2 workers) and in-process: same numbers as runs done one by
one, worker deaths and Ctrl-C survived, failures reported, finished work never redone."""

import importlib
import json
import os
import shutil
import signal
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

import escherkit as ek
from escherkit.cli import main as cli_main
from escherkit.metrics import tile_metrics

sw = importlib.import_module("escherkit.experiments.sweep")  # (ek.sweep is the function)

try:
    import ray
except ImportError:  # the Ray tests are skipped, the in-process ones still run
    ray = None

TINY = {"guidance": {"kind": "image", "target": "bird"}, "mesh_resolution": 6,
        "render_size": 32, "texture_size": 16, "batch_size": 1, "augment": False,
        "steps": 6, "checkpoint_every": 3}
GRID = {"base": TINY, "grid": {"group": ["442", "632"],
                               "variant": {"full": {}, "rgb": {"rgb": True},
                                           "fixed bg": {"random_background": False}}}}


@pytest.fixture(scope="module")
def local_ray():
    if ray is None:
        pytest.skip("Ray is not installed (pip install escherkit[cluster])")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


@pytest.fixture
def one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)  # what a 1-CPU Ray run uses
    yield
    torch.set_num_threads(n)


def reference(cfg):
    return ek.optimize(cfg, progress=False)


def assert_same_run(run_dir, ref, metrics=None):
    got = ek.load_run(run_dir)
    assert np.array_equal(got.theta, ref.theta)
    assert got.phi == ref.phi
    assert np.array_equal(got.texture, ref.texture)
    assert [r["loss"] for r in got.history] == [r["loss"] for r in ref.history]
    assert [int(r["step"]) for r in got.history] == list(range(1, len(ref.history) + 1))
    if metrics is not None:
        want = tile_metrics(ref)
        assert {k: metrics[k] for k in want} == want


def snapshot(root):
    return {str(p): p.stat().st_mtime_ns for p in Path(root).rglob("*") if p.is_file()
            and p.name not in (sw.STATE, sw.RESULTS)}


@pytest.fixture(scope="module")
def finished(local_ray, tmp_path_factory):
    root = tmp_path_factory.mktemp("sweep")
    df = ek.sweep(GRID, root, workers=2, progress=False)
    return root, df


# ----------------------------------------------------------------------------- specs
def test_expand_grid_order_labels_and_errors(tmp_path):
    runs = sw.expand(GRID)
    assert [(lab["variant"], c.group) for lab, c in runs][:4] == [
        ("full", "442"), ("rgb", "442"), ("fixed bg", "442"), ("full", "632")]
    assert runs[1][1].rgb and not runs[2][1].random_background and runs[0][1].steps == 6
    path = tmp_path / "spec.json"
    path.write_text(json.dumps(GRID))
    assert [c for _, c in sw.expand(path)] == [c for _, c in runs]
    assert len({sw.run_name(c) for _, c in runs}) == 6
    assert sw.run_name(ek.OptimizeConfig(group="*632")).startswith("star632-")
    # checkpoint_every does not change what a run computes, so not its folder either
    a = ek.OptimizeConfig(**{**TINY, "checkpoint_every": 1})
    assert sw.run_name(a) == sw.run_name(ek.OptimizeConfig(**TINY))
    with pytest.raises(ValueError, match="grid axis 'colour' is not a config field"):
        sw.expand({"grid": {"colour": [1, 2]}})
    with pytest.raises(ValueError, match=r"unknown keys \['grids'\]"):
        sw.expand({"grids": {}})
    with pytest.raises(ValueError, match="run 1: unknown config keys"):
        sw.expand({"configs": [{}, {"stpes": 3}]})
    with pytest.raises(ValueError, match="configs 0 and 1 are the same run"):
        ek.sweep([TINY, dict(TINY)], tmp_path / "dup", backend="local")
    with pytest.raises(ValueError, match="resources: expected a dict with keys"):
        ek.sweep([TINY], tmp_path / "res", resources={"gpus": 1}, backend="local")
    with pytest.raises(FileNotFoundError, match="no such file"):
        sw.expand(tmp_path / "missing.json")
    assert cli_main(["sweep", str(tmp_path / "missing.json"), "--out", str(tmp_path)]) == 2


def test_default_resources_ask_a_gpu_for_cuda_runs():
    assert sw._resources(ek.OptimizeConfig(device="cuda"), None) == {"num_cpus": 1,
                                                                      "num_gpus": 1}
    assert sw._resources(ek.OptimizeConfig(device="cpu"), None) == {"num_cpus": 1}
    assert sw._resources(ek.OptimizeConfig(), lambda c: {"num_cpus": 2}) == {"num_cpus": 2}


def test_bad_specs_are_refused_before_any_run(tmp_path, capsys):
    """Issue 18 items 7-8, issue 19 item 8: an unknown guidance kind was caught only inside
    the run (exit 1); a spec of 100,000 nested brackets gave a RecursionError; /dev/null
    was "no such file"; a value of the spec file was quoted back."""
    spec = {"base": {**TINY, "guidance": {"kind": "imagee", "target": "bird"}}}
    with pytest.raises(ValueError, match=r"guidance kind: expected one of \['image', "
                                         r"'composite', 'sds'\], got 'imagee'"):
        sw.expand(spec)
    path = tmp_path / "kind.json"
    path.write_text(json.dumps(spec))
    out = tmp_path / "sweep"
    assert cli_main(["sweep", str(path), "--out", str(out)]) == 2
    assert "guidance kind" in capsys.readouterr().err and not out.exists()
    deep = tmp_path / "deep.json"
    deep.write_text("[" * 100_000)
    with pytest.raises(ValueError, match="nested too deeply"):
        sw.expand(deep)
    assert cli_main(["sweep", str(deep), "--out", str(out)]) == 2
    assert "nested too deeply" in capsys.readouterr().err
    with pytest.raises(ValueError, match="expected a JSON file, got '/dev/null', which is "
                                         "not a regular file"):
        sw.expand("/dev/null")
    assert cli_main(["sweep", "/dev/null", "--out", str(out)]) == 2
    assert "no such file" not in capsys.readouterr().err
    with pytest.raises(ValueError) as info:
        sw.expand({"base": "hunter2-secret"})
    assert "hunter2" not in str(info.value) and "a str" in str(info.value)


@pytest.mark.skipif(torch.cuda.is_available(), reason="needs a machine without CUDA")
def test_a_cuda_sweep_without_cuda_is_refused_at_once(tmp_path, capsys):
    """Issue 18 item 5: a spec with "device": "cuda" on a machine without CUDA never
    returned (the Ray task waited for a GPU forever)."""
    t0 = time.perf_counter()
    with pytest.raises(ValueError, match="asks for a GPU .*CUDA is not available"):
        ek.sweep([{**TINY, "device": "cuda"}], tmp_path / "cuda")
    path = tmp_path / "cuda.json"
    path.write_text(json.dumps([{**TINY, "device": "cuda"}]))
    assert cli_main(["sweep", str(path), "--out", str(tmp_path / "cuda")]) == 2
    assert "CUDA is not available" in capsys.readouterr().err
    assert time.perf_counter() - t0 < 10


# ------------------------------------------------------------------------ on Ray
def test_sweep_equals_runs_one_by_one(finished, one_thread):
    root, df = finished
    runs = sw.expand(GRID)
    assert list(df["status"]) == ["done"] * 6 and not df["reused"].any()
    assert list(df["variant"]) == [lab["variant"] for lab, _ in runs]
    assert list(df["group"]) == [c.group for _, c in runs]
    pids = set()
    for (_, cfg), (_, row) in zip(runs, df.iterrows()):
        assert_same_run(row["run_dir"], reference(cfg), row)
        pids.add(json.loads((Path(row["run_dir"]) / sw.ATTEMPT).read_text())["pid"])
    assert len(pids) >= 2 and os.getpid() not in pids  # in 2 worker processes
    csv = pd.read_csv(root / sw.RESULTS)
    assert list(csv["run_dir"]) == list(df["run_dir"])
    assert np.array_equal(csv["loss"].to_numpy(), df["loss"].to_numpy())
    state = json.loads((root / sw.STATE).read_text())
    assert [r["status"] for r in state["runs"]] == ["done"] * 6


def test_rerun_of_a_finished_sweep_does_no_work(finished):
    root, df = finished
    before = snapshot(root)
    again = ek.sweep(GRID, root, workers=2, progress=False)
    assert again["reused"].all() and list(again["status"]) == ["done"] * 6
    assert snapshot(root) == before  # no run folder touched, no attempt made
    cols = ["run_dir", "loss", "iou", "valid"]
    assert again[cols].equals(df[cols])
    assert cli_main(["sweep", str(_write_spec(root)), "--out", str(root)]) == 0
    assert snapshot(root) == before


def _write_spec(root):
    path = Path(root).parent / "grid.json"
    path.write_text(json.dumps(GRID))
    return path


def test_failing_config_is_reported_and_the_rest_complete(local_ray, tmp_path, capsys):
    bad = tmp_path.parent / f"{tmp_path.name}-no-such-bird.png"
    bad.write_text("not a picture")  # passes the config's checks, fails when the run loads it
    spec = {"base": TINY, "configs": [{"seed": 1}, {"guidance": {"kind": "image",
                                                                 "target": str(bad)}},
                                      {"seed": 2}]}
    df = ek.sweep(spec, tmp_path, workers=2, progress=False)
    assert list(df["status"]) == ["done", "failed", "done"]
    assert "no-such-bird" in df["error"][1] and df["error"][0] == ""
    assert np.isnan(df["loss"][1]) and df["loss"][0] > 0
    assert "Traceback" in (Path(df["run_dir"][1]) / sw.ERROR).read_text()
    # the CLI says so too, and exits 1
    path = tmp_path / "spec.json"
    path.write_text(json.dumps(spec))
    assert cli_main(["sweep", str(path), "--out", str(tmp_path)]) == 1
    out = capsys.readouterr()
    assert "1 failed" in out.out and "no-such-bird" in out.err


def test_killed_worker_is_retried_and_resumes_identically(local_ray, tmp_path, one_thread):
    cfgs = [ek.OptimizeConfig(**{**TINY, "steps": 40, "checkpoint_every": 5, "seed": s})
            for s in (0, 1)]
    killed = []

    def killer():
        deadline = time.time() + 60
        while time.time() < deadline and not killed:
            for run in tmp_path.glob("*-*"):
                att = sw._read_json(run / sw.ATTEMPT)
                if att and (run / sw.CHECKPOINT).exists() and not (run / "result.json").exists():
                    os.kill(att["pid"], signal.SIGKILL)
                    killed.append(run)
                    break
            time.sleep(0.05)

    t = threading.Thread(target=killer)
    t.start()
    df = ek.sweep(cfgs, tmp_path, workers=2, progress=False)
    t.join()
    assert killed, "no run was caught in the middle"
    assert list(df["status"]) == ["done", "done"]
    attempts = [json.loads((Path(d) / sw.ATTEMPT).read_text())["attempt"] for d in df.run_dir]
    assert max(attempts) >= 2
    for cfg, d in zip(cfgs, df["run_dir"]):
        assert_same_run(d, reference(cfg))


def test_results_returned_through_ray_without_shared_storage(local_ray, tmp_path, one_thread):
    cfgs = [ek.OptimizeConfig(**{**TINY, "seed": s}) for s in (7, 8)]
    df = ek.sweep(cfgs, tmp_path / "root", workers=2, return_files=True, progress=False)
    assert list(df["status"]) == ["done", "done"]
    for cfg, d in zip(cfgs, df["run_dir"]):
        d = Path(d)
        assert d.parent == tmp_path / "root"
        assert (d / "result.json").is_file() and (d / sw.METRICS).is_file()
        assert not (d / sw.CHECKPOINT).exists()  # the run worked elsewhere
        scratch = Path(sw._scratch(tmp_path / "root", d.name))
        assert (scratch / sw.CHECKPOINT).is_file() and scratch != d
        assert_same_run(d, reference(cfg))
    shutil.rmtree(scratch.parent)


# ------------------------------------------------------------------- in-process
def test_without_ray_runs_in_process_with_a_note(tmp_path, monkeypatch, one_thread):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError
    cfgs = [{**TINY, "seed": 3}, {**TINY, "group": "632"}]
    with pytest.warns(UserWarning, match="Ray is not installed"):
        df = ek.sweep(cfgs, tmp_path, progress=False)
    assert list(df["status"]) == ["done", "done"]
    for c, d in zip(cfgs, df["run_dir"]):
        assert_same_run(d, reference(ek.OptimizeConfig(**c)))
    with pytest.raises(ImportError, match="Ray is not installed .needed for address="):
        ek.sweep([{**TINY, "seed": 4}], tmp_path, address="auto", progress=False)


def test_ctrl_c_of_the_driver_keeps_state_and_resumes(tmp_path, monkeypatch, one_thread,
                                                     default_sigint):
    cfgs = [ek.OptimizeConfig(**{**TINY, "steps": 8, "checkpoint_every": 2, "seed": s})
            for s in (5, 6)]
    render = ek.TileOptimizer.render

    def interrupted(self, *args, **kwargs):  # Ctrl-C in the middle of step 6 of run 2,
        if self.config.seed == 6 and self.step_count == 5:  # after its first random draw
            signal.raise_signal(signal.SIGINT)
        return render(self, *args, **kwargs)

    monkeypatch.setattr(ek.TileOptimizer, "render", interrupted)
    with pytest.raises(KeyboardInterrupt):
        ek.sweep(cfgs, tmp_path, backend="local", progress=False)
    state = json.loads((tmp_path / sw.STATE).read_text())
    assert [r["status"] for r in state["runs"]] == ["done", "pending"]
    assert list(pd.read_csv(tmp_path / sw.RESULTS)["status"]) == ["done", "pending"]
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    monkeypatch.setattr(ek.TileOptimizer, "render", render)
    df = ek.sweep(cfgs, tmp_path, backend="local", progress=False)
    assert list(df["reused"]) == [True, False] and list(df["status"]) == ["done", "done"]
    for cfg, d in zip(cfgs, df["run_dir"]):
        assert_same_run(d, reference(cfg))
