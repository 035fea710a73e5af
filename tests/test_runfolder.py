"""Run folders are data: no pickle runs, corrupt files are clear errors, one writer at a
time, unfinished runs are marked, foreign config.json files are left alone."""

import json
import os
import shutil
import subprocess

import pytest
import torch

from escherkit.cli import main
from escherkit.fit.optimize import OptimizeConfig, optimize
from escherkit.io.runfolder import (
    INCOMPLETE,
    LOCK,
    RunFolderError,
    RunLock,
    is_finished,
    load_pt,
)


def small(**kw):
    base = dict(group="442", guidance={"kind": "image", "target": "fish"}, mesh_resolution=5,
                render_size=24, batch_size=1, steps=2, texture_size=8, checkpoint_every=1,
                seed=1, device="cpu")
    base.update(kw)
    return OptimizeConfig(**base)


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    run = tmp_path_factory.mktemp("runs") / "done"
    optimize(small(), out_dir=run, progress=False)
    return run


@pytest.fixture
def run(finished, tmp_path):
    dst = tmp_path / "run"
    shutil.copytree(finished, dst)
    return dst


class _Payload:
    """Unpickling this makes a folder: a stand-in for a shell command."""

    def __init__(self, target):
        self.target = str(target)

    def __reduce__(self):
        return (os.mkdir, (self.target,))


def test_finished_run_is_marked_finished_and_unlocked(run):
    assert is_finished(run)
    assert not (run / INCOMPLETE).exists() and not (run / LOCK).exists()
    assert json.loads((run / "config.json").read_text())["format"] == "escherkit-run/1"
    # what is saved loads without pickle
    assert set(load_pt(run / "checkpoint.pt", "checkpoint")) >= {"optimizer", "generator"}
    assert set(load_pt(run / "params.pt", "parameters")) == {"theta", "phi", "lattice",
                                                               "texture_logits"}


def test_crafted_checkpoint_is_refused_not_run(run, tmp_path, capsys):
    pwned = tmp_path / "pwned"
    state = torch.load(run / "checkpoint.pt", weights_only=True)
    state["history"] = [_Payload(pwned)]
    torch.save(state, run / "checkpoint.pt")
    with pytest.raises(RunFolderError, match="refusing to load the checkpoint"):
        optimize(small(steps=3), out_dir=run, resume=True, progress=False)
    assert not pwned.exists()
    rc = main(["escherize", "--method", "render", "--target", "fish", "--group", "442",
               "--out", str(run),
               "--resume", "--steps", "3", "--mesh-resolution", "5", "--resolution", "24",
               "--batch-size", "1", "--texture-size", "8", "--seed", "1"])
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("error: refusing to load") and "Traceback" not in err
    assert not pwned.exists()


def test_crafted_params_are_refused_by_render_tiling(run, tmp_path, capsys):
    pwned = tmp_path / "pwned"
    torch.save({"theta": _Payload(pwned), "phi": 0, "texture_logits": 0}, run / "params.pt")
    assert main(["render-tiling", str(run), "--size", "32"]) == 2
    assert "refusing to load the parameters" in capsys.readouterr().err
    assert not pwned.exists()


def _corruptions(path):
    data = path.read_bytes()
    yield "truncated", data[: len(data) // 2]
    yield "empty", b""
    yield "garbage", os.urandom(4096)
    yield "flipped bytes", data[:200] + bytes(b ^ 0xFF for b in data[200:400]) + data[400:]
    buf = path.with_suffix(".tmp")
    torch.save([1, 2, 3], buf)
    yield "not a dict", buf.read_bytes()
    torch.save({"step": 3}, buf)
    yield "missing keys", buf.read_bytes()
    state = torch.load(path, weights_only=True)
    state["theta"] = torch.zeros(7, dtype=torch.float64)
    torch.save(state, buf)
    yield "wrong shape", buf.read_bytes()


def test_corrupt_checkpoints_are_clear_errors(run, capsys):
    original = (run / "checkpoint.pt").read_bytes()
    for what, data in _corruptions(run / "checkpoint.pt"):
        (run / "checkpoint.pt").write_bytes(data)
        with pytest.raises(RunFolderError) as info:
            optimize(small(steps=3), out_dir=run, resume=True, progress=False)
        assert "checkpoint" in str(info.value), what
        assert not (run / LOCK).exists(), what  # the lock is released on errors
    (run / "checkpoint.pt").write_bytes(original[:1000])
    rc = main(["escherize", "--method", "render", "--target", "fish", "--group", "442",
               "--out", str(run),
               "--resume", "--steps", "3", "--mesh-resolution", "5", "--resolution", "24",
               "--batch-size", "1", "--texture-size", "8", "--seed", "1"])
    err = capsys.readouterr().err
    assert rc == 2 and "truncated or corrupt" in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1


def test_a_second_writer_is_refused(tmp_path):
    out = tmp_path / "busy"
    out.mkdir()
    with RunLock(out):
        with pytest.raises(RunFolderError, match="in use by another run"):
            optimize(small(), out_dir=out, progress=False)
    assert not (out / "config.json").exists()  # the refused run wrote nothing
    # another live process holds it
    sleeper = subprocess.Popen(["sleep", "30"])
    try:
        (out / LOCK).write_text(json.dumps({"pid": sleeper.pid, "host": os.uname().nodename}))
        with pytest.raises(RunFolderError, match=f"process {sleeper.pid}"):
            optimize(small(), out_dir=out, progress=False)
    finally:
        sleeper.kill()
        sleeper.wait()
    # its process is gone: the lock is stale and taken over
    with RunLock(out) as lock:
        assert json.loads(lock.path.read_text())["pid"] == os.getpid()
    assert not (out / LOCK).exists()


def test_a_run_killed_while_saving_is_marked_incomplete(tmp_path, monkeypatch, capsys):
    import escherkit.fit.optimize

    out = tmp_path / "killed"

    def killed(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(escherkit.fit.optimize, "save_obj", killed)  # the name it saves with
    with pytest.raises(KeyboardInterrupt):
        optimize(small(), out_dir=out, progress=False)
    monkeypatch.undo()
    assert (out / "params.pt").exists()  # some results were written before the kill
    assert (out / INCOMPLETE).exists() and not is_finished(out)
    assert main(["render-tiling", str(out), "--size", "32"]) == 2
    assert INCOMPLETE in capsys.readouterr().err
    # resumed with the device left to "auto" (the run used "cpu"): the device is no
    # part of what must match, and config.json keeps it as given
    res = optimize(small(device="auto"), out_dir=out, resume=True, progress=False)
    assert res.report.ok and is_finished(out)
    assert json.loads((out / "config.json").read_text())["device"] == "auto"
    assert main(["render-tiling", str(out), "--size", "32"]) == 0


def test_a_run_stopped_mid_way_is_not_finished(tmp_path):
    def stop(opt, row):
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        optimize(small(), out_dir=tmp_path / "r", callback=stop, progress=False)
    assert (tmp_path / "r" / INCOMPLETE).exists() and not (tmp_path / "r" / LOCK).exists()


@pytest.mark.parametrize("text", ['{"name": "my thesis", "epochs": 3}', "not json", "[1, 2]"])
def test_a_foreign_config_json_is_refused_not_overwritten(tmp_path, text, capsys):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "config.json").write_text(text)
    for overwrite in (False, True):
        with pytest.raises(RunFolderError, match="not written by escherkit"):
            optimize(small(), out_dir=out, progress=False, overwrite=overwrite)
    assert (out / "config.json").read_text() == text
    rc = main(["escherize", "--target", "fish", "--out", str(out), "--overwrite"])
    assert rc == 2 and "not written by escherkit" in capsys.readouterr().err
    assert (out / "config.json").read_text() == text
