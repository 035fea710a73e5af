"""Run folders are data: no pickle runs, corrupt files are clear errors, one writer at a
time, unfinished runs are marked, foreign config.json files are left alone."""

import json
import os
import shutil
import subprocess
import sys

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
    import escherkit.fit.results

    out = tmp_path / "killed"

    def killed(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(escherkit.fit.results, "save_obj", killed)  # the name it saves with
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


# --------------------------------------------------------------- issue 18 items 4, 6-8
REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_a_finished_fit_run_is_not_overwritten(run, capsys):
    """Item 4: a folder holding a finished run without a checkpoint (what the outline fit
    writes) was silently replaced by a render run; it is refused unless --overwrite."""
    (run / "checkpoint.pt").unlink()
    before = (run / "result.json").read_text()
    rc = main(["escherize", "--method", "render", "--group", "442", "--steps", "1",
               "--target", "bird", "--out", str(run), "--mesh-resolution", "5",
               "--resolution", "24", "--texture-size", "8"])
    err = capsys.readouterr().err
    assert rc == 2 and "holds a run already" in err and "--overwrite" in err
    assert "--resume" not in err  # nothing to resume: no checkpoint
    assert (run / "result.json").read_text() == before and is_finished(run)
    with pytest.raises(RunFolderError, match="holds a run already"):
        optimize(small(), out_dir=run, progress=False)
    assert (run / "result.json").read_text() == before
    res = optimize(small(), out_dir=run, progress=False, overwrite=True)
    assert res.report.ok and is_finished(run)


def test_a_stale_lock_taken_over_by_two_writers_goes_to_one(tmp_path, monkeypatch):
    """Item 6: writer A finds a stale lock; before A takes it over, writer B (another
    process) takes it.  A must not remove B's fresh lock: one of them holds it."""
    import escherkit.io.runfolder as rf

    out = tmp_path / "race"
    out.mkdir()
    dead = subprocess.Popen(["true"])
    dead.wait()
    (out / LOCK).write_text(json.dumps({"pid": dead.pid, "host": os.uname().nodename}))
    script = (f"import sys, time; sys.path.insert(0, {REPO!r})\n"
              "from escherkit.io.runfolder import RunLock, RunFolderError\n"
              f"lock = RunLock({str(out)!r})\n"
              "try:\n    lock.acquire()\nexcept RunFolderError:\n    print('refused', flush=True)\n"
              "else:\n    print('held', flush=True); time.sleep(60)\n")
    other = {}
    real_alive = rf._alive

    def delayed(pid):  # A is about to judge the old lock: B comes in now
        if not other:
            other["p"] = p = subprocess.Popen([sys.executable, "-c", script],
                                              stdout=subprocess.PIPE, text=True)
            other["said"] = p.stdout.readline().strip()
        return real_alive(pid)

    monkeypatch.setattr(rf, "_alive", delayed)
    a = RunLock(out)
    try:
        try:
            a.acquire()
        except RunFolderError:
            pass
        said = other.get("said")
        assert not (a.held and said == "held"), "both writers hold the lock"
        assert a.held or said == "held"
    finally:
        a.release()
        if "p" in other:
            other["p"].kill()
            other["p"].wait()


def test_a_second_run_on_a_busy_out_is_refused_at_once(tmp_path, capsys):
    """Issue 19 item 6: the lock was taken only when saving, so a second escherize on a
    busy --out worked for a minute (the fit of every group) before it was refused."""
    import time

    out = tmp_path / "busy"
    out.mkdir()
    sleeper = subprocess.Popen(["sleep", "60"])
    try:
        (out / LOCK).write_text(json.dumps({"pid": sleeper.pid, "host": os.uname().nodename}))
        t0 = time.perf_counter()
        rc = main(["escherize", "--target", "fish", "--out", str(out)])
        took = time.perf_counter() - t0
    finally:
        sleeper.kill()
        sleeper.wait()
    err = capsys.readouterr().err
    assert rc == 2 and "in use by another run" in err and f"process {sleeper.pid}" in err
    assert took < 5, took
    assert sorted(p.name for p in out.iterdir()) == [LOCK]  # nothing written, lock kept


@pytest.mark.parametrize("stop", [ValueError("a picture too small"), KeyboardInterrupt()])
def test_a_refused_or_stopped_escherize_leaves_no_folder(tmp_path, monkeypatch, capsys, stop):
    """Item 8: a run refused (or stopped) after its folder was made left it empty; the
    folder the run made is removed again, with its lock."""
    import escherkit.fit.saving as saving

    def fail(*args, **kwargs):
        raise stop

    monkeypatch.setattr(saving, "prepare_tile", fail)
    out = tmp_path / "new" / "run"
    rc = main(["escherize", "--target", "fish", "--group", "442", "--steps", "2",
               "--out", str(out)])
    assert rc == (2 if isinstance(stop, ValueError) else 130)
    assert not out.exists() and not out.parent.exists()


def test_sigterm_stops_a_run_like_ctrl_c(tmp_path):
    """Item 8: a killed (SIGTERM) raster run left its lock behind; it now stops as on
    Ctrl-C: a checkpoint to resume from, no lock."""
    import signal
    import sys
    import time

    out = tmp_path / "term"
    p = subprocess.Popen(
        [sys.executable, "-m", "escherkit", "escherize", "--method", "render", "--group",
         "442", "--target", "fish", "--steps", "100000", "--mesh-resolution", "5",
         "--resolution", "24", "--texture-size", "8", "--checkpoint-every", "1",
         "--out", str(out)], cwd=REPO, env={**os.environ, "PYTHONPATH": REPO},
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        t0 = time.time()
        while not (out / "checkpoint.pt").exists() and time.time() - t0 < 120:
            time.sleep(0.2)
        assert (out / "checkpoint.pt").exists()
        p.send_signal(signal.SIGTERM)
        err = p.communicate(timeout=60)[1]
    finally:
        p.kill()
    assert p.returncode == 130, err
    assert "--resume" in err
    assert not (out / LOCK).exists() and (out / INCOMPLETE).exists()


def test_cli_input_checks_come_first(tmp_path, capsys):
    """Item 8: a negative step count was accepted; item 7: a polygon with 1e300
    coordinates gave an OverflowError traceback.  Both are one-line errors and leave no
    folder."""
    out = tmp_path / "o"
    assert main(["escherize", "--target", "fish", "--steps", "-3", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "steps" in err and "-3" in err
    poly = tmp_path / "huge.txt"
    poly.write_text("0 0\n1e300 0\n1e300 1e300\n0 1e300\n")
    assert main(["escherize", "--target", str(poly), "--group", "442",
                 "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and str(poly) in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1
    assert not out.exists()


def test_params_of_the_wrong_types_are_refused_with_a_message(run, capsys):
    """Item 7: weights_only loading lets lists and dicts through; a params.pt whose theta
    or lattice is a list, or texture_logits a dict, gave an AttributeError."""
    from escherkit.fit.runs import load_run

    good = torch.load(run / "params.pt", weights_only=True)
    for key, bad in [("theta", good["theta"].tolist()), ("lattice", [0.1, 0.2]),
                     ("texture_logits", {"a": 1}), ("phi", "0.5"),
                     ("theta", good["theta"] + float("nan"))]:
        torch.save({**good, key: bad}, run / "params.pt")
        with pytest.raises(ValueError, match=f"expected '{key}' to be a"):
            load_run(run)
        assert main(["render-tiling", str(run), "--size", "16"]) == 2
        err = capsys.readouterr().err
        assert f"'{key}'" in err and "Traceback" not in err
        assert len(err.strip().splitlines()) == 1


def test_messages_do_not_quote_a_file_read_through_a_symlink(run, tmp_path, capsys):
    """Item 8: an error about a run's file quoted its contents (a mesh.obj or
    history.csv that is a symlink to another file)."""
    from escherkit.fit.runs import load_run, read_history

    secret = tmp_path / "secret"
    secret.write_text("v token-8f3a2c hunter2\nf 1 2 3\n")
    (run / "mesh.obj").unlink()
    (run / "mesh.obj").symlink_to(secret)
    with pytest.raises(ValueError) as info:
        load_run(run)
    assert "hunter2" not in str(info.value) and "token" not in str(info.value)
    assert main(["render-tiling", str(run), "--size", "16"]) == 2
    assert "hunter2" not in capsys.readouterr().err
    hist = tmp_path / "history.csv"
    hist.write_text("step,loss\n1,hunter2\n")
    with pytest.raises(ValueError) as info:
        read_history(hist)
    assert "hunter2" not in str(info.value) and "line 2" in str(info.value)
