import json
import subprocess
import sys

import numpy as np
import pytest
import torch
from PIL import Image

import escherkit as ek
from escherkit import load_run, tiling_image
from escherkit.cli import _config_from, build_parser, main


def test_groups_lists_all(capsys):
    assert main(["groups"]) == 0
    out = capsys.readouterr().out
    assert "632" in out and "p6m" in out and len(out.splitlines()) == len(ek.group_names())
    assert len(ek.group_names()) >= 19


def test_help_explains_every_option():
    for cmd in ["generate", "escherize", "render-tiling"]:
        text = build_parser()._subparsers._group_actions[0].choices[cmd].format_help()
        for opt in (["--device", "--seed", "--steps", "--resolution", "--mesh-resolution"]
                    if cmd != "render-tiling" else ["--size", "--cells", "--cell-size",
                                                     "more detail", "more copies"]):
            assert opt in text


def test_escherize_then_render_tiling(tmp_path, capsys):
    out = tmp_path / "bird"
    rc = main(["escherize", "--target", "bird", "--group", "2222", "--out", str(out),
               "--steps", "2", "--resolution", "32", "--mesh-resolution", "6",
               "--texture-size", "16", "--weight-range", "0.02", "0.98"])
    assert rc == 0 and (out / "tiling.png").exists()
    assert "valid tile" in capsys.readouterr().out
    config = json.loads((out / "config.json").read_text())
    assert config["lattice"] is True and config["weight_range"] == [0.02, 0.98]
    # escherize moves the lattice: the saved tile is the deformed one, and so is its tiling
    A = np.array(json.loads((out / "result.json").read_text())["lattice"])
    assert not np.array_equal(A, np.eye(2)) and np.linalg.det(A) == pytest.approx(1.0)
    assert main(["render-tiling", str(out), "--size", "128"]) == 0
    assert (out / "tiling_128.png").exists()
    drawn = np.asarray(Image.open(out / "tiling_128.png"))
    run = load_run(out)
    again = tiling_image(run.mesh, run.V, torch.from_numpy(run.texture), run.group,
                         phi=run.phi, size=128, dtype="uint8")
    np.testing.assert_array_equal(drawn, again)
    # a landscape frame at a fixed cell size (more copies), or cells across (more detail)
    assert main(["render-tiling", str(out), "--size", "96x64", "--cell-size", "20"]) == 0
    wide = np.asarray(Image.open(out / "tiling_96x64.png"))
    assert wide.shape == (64, 96, 3)
    np.testing.assert_array_equal(wide, tiling_image(
        run.mesh, run.V, torch.from_numpy(run.texture), run.group, phi=run.phi,
        size=(64, 96), cell_size=20.0, dtype="uint8"))
    capsys.readouterr()
    assert main(["render-tiling", str(out), "--size", "96x0"]) == 2
    assert "--size: expected a positive number of pixels, N or WxH, got '96x0'" in \
        capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["render-tiling", str(out), "--cells", "2", "--cell-size", "20"])
    assert "not allowed with argument" in capsys.readouterr().err
    assert main(["render-tiling", str(out), "--cells", "0"]) == 2
    assert "--cells: expected a positive number, got 0.0" in capsys.readouterr().err
    (out / "result.json").write_text("{")
    assert main(["render-tiling", str(out)]) == 2
    assert capsys.readouterr().err.strip() == (
        f"error: {out / 'result.json'}: expected JSON, got text that is not (line 1, column 2: "
        "Expecting property name enclosed in double quotes)")


def test_fixed_lattice_switch(tmp_path):
    ns = build_parser().parse_args(["escherize", "--target", "bird", "--out", "x",
                                    "--fixed-lattice"])
    assert _config_from(ns, {"kind": "image", "target": "bird"}).lattice is False
    ns = build_parser().parse_args(["generate", "--prompt", "a cat", "--out", "x"])
    assert _config_from(ns, {"kind": "sds", "prompt": "a cat"}).lattice is False
    ns = build_parser().parse_args(["generate", "--prompt", "a cat", "--out", "x",
                                    "--lattice"])
    assert _config_from(ns, {"kind": "sds", "prompt": "a cat"}).lattice is True


def test_generate_without_weights_fails_fast_and_clearly(tmp_path, capsys):
    rc = main(["generate", "--prompt", "A dolphin", "--model", str(tmp_path / "nowhere"),
               "--out", str(tmp_path / "d"), "--steps", "1"])
    assert rc == 2
    err = capsys.readouterr().err
    assert "nowhere" in err


def test_bad_group_is_a_clear_error(tmp_path, capsys):
    assert main(["escherize", "--target", "bird", "--group", "p7", "--out",
                 str(tmp_path / "x")]) == 2
    assert "unknown wallpaper group" in capsys.readouterr().err


def test_render_tiling_of_a_non_run(tmp_path, capsys):
    assert main(["render-tiling", str(tmp_path)]) == 2
    assert "expected a finished run folder" in capsys.readouterr().err
    assert main(["render-tiling", str(tmp_path / "nowhere")]) == 2
    assert "no such folder" in capsys.readouterr().err


@pytest.mark.parametrize("argv", [["generate"], ["escherize", "--out", "x"]])
def test_missing_required_options_exit_with_usage(argv):
    with pytest.raises(SystemExit):
        main(argv)


TINY = ["--steps", "1", "--resolution", "24", "--mesh-resolution", "5", "--texture-size", "8",
        "--group", "442"]


def _one_line_error(capsys, *words):
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "Traceback" not in err, err
    assert len(err.strip().splitlines()) == 1, err
    for w in words:
        assert w in err, (w, err)
    return err


@pytest.mark.parametrize("extra, words", [
    (["--checkpoint-every", "0"], ["checkpoint_every: expected a positive int, got 0"]),
    (["--device", "banana"], ["device: expected 'auto', 'cpu'", "'banana'"]),
    (["--seed", "-1"], ["seed: expected an int", "got -1"]),
    (["--steps", "-3"], ["steps: expected a non-negative int, got -3"]),
    (["--mesh-resolution", "2000"], ["mesh_resolution: expected at most 256, got 2000"]),
    (["--resolution", "100000"], ["render_size: expected at most 2048, got 100000"]),
    (["--starts", "0"], ["starts: expected a positive int, got 0"]),
    (["--finish", "-1"], ["finish: expected a non-negative int, got -1"]),
])
def test_bad_options_are_one_line_errors(tmp_path, capsys, extra, words):
    rc = main(["escherize", "--target", "bird", "--out", str(tmp_path / "x"), *TINY, *extra])
    assert rc == 2
    _one_line_error(capsys, *words)
    assert not (tmp_path / "x").exists()  # refused before anything is written


def test_the_fit_mesh_is_chosen_on_the_command_line(tmp_path, capsys):
    """--mesh-faces 0 fits on the group's regular mesh (saved as the fit's config); a
    negative count is a one-line error before anything is written."""
    out = tmp_path / "regular"
    assert main(["escherize", "--target", "bird", "--group", "2222", "--steps", "2",
                 "--mesh-faces", "0", "--out", str(out)]) == 0
    assert json.loads((out / "result.json").read_text())["fit_config"]["mesh_faces"] == 0
    capsys.readouterr()
    rc = main(["escherize", "--target", "bird", "--group", "2222", "--mesh-faces", "-1",
               "--out", str(tmp_path / "x")])
    assert rc == 2
    _one_line_error(capsys, "mesh_faces: expected a non-negative int, got -1")
    assert not (tmp_path / "x").exists()


def test_the_search_effort_is_chosen_on_the_command_line(tmp_path):
    """--starts and --finish reach the fit (saved as its config; bad counts are among the
    one-line errors above)."""
    out = tmp_path / "effort"
    assert main(["escherize", "--target", "bird", "--groups", "2222,632", "--steps", "2",
                 "--starts", "2", "--finish", "3", "--out", str(out)]) == 0
    cfg = json.loads((out / "result.json").read_text())["fit_config"]
    assert (cfg["starts"], cfg["finish"]) == (2, 3)


def test_cuda_without_cuda_is_a_clear_error(tmp_path, capsys):
    import torch

    if torch.cuda.is_available():
        pytest.skip("this machine has CUDA")
    rc = main(["escherize", "--target", "bird", "--out", str(tmp_path / "x"), *TINY,
               "--device", "cuda"])
    assert rc == 2
    _one_line_error(capsys, "CUDA is not available")


def test_bad_targets_are_one_line_errors(tmp_path, capsys):
    text = tmp_path / "notes.png"
    text.write_text("this is not a picture\n")
    assert main(["escherize", "--target", str(text), "--out", str(tmp_path / "x"), *TINY]) == 2
    _one_line_error(capsys, "expected a PNG, JPEG or WebP picture", "notes.png")
    assert main(["escherize", "--target", str(tmp_path / "nowhere.png"), "--out",
                 str(tmp_path / "x"), *TINY]) == 2
    _one_line_error(capsys, "existing picture file", "nowhere.png")
    # the fit takes outlines too: a missing text file or a folder is named as such
    assert main(["escherize", "--target", str(tmp_path / "nowhere.txt"), "--out",
                 str(tmp_path / "x"), *TINY]) == 2
    _one_line_error(capsys, "SVG or polygon text file", "no such file")
    assert main(["escherize", "--target", str(tmp_path), "--out", str(tmp_path / "x"),
                 *TINY]) == 2
    _one_line_error(capsys, "polygon .txt file", "got a folder")
    from PIL import Image

    Image.new("L", (1, 1), 0).save(tmp_path / "dot.png")
    assert main(["escherize", "--target", str(tmp_path / "dot.png"), "--out",
                 str(tmp_path / "x"), *TINY]) == 2
    _one_line_error(capsys, "at least 8 x 8 pixels")


def test_unwritable_output_is_a_one_line_error(tmp_path, capsys, monkeypatch):
    import tempfile

    blocker = tmp_path / "file"
    blocker.write_text("")
    assert main(["escherize", "--target", "bird", "--out", str(blocker), *TINY]) == 2
    _one_line_error(capsys, "expected a folder")

    def read_only(*args, dir=None, **kwargs):  # what a read-only folder answers (as non-root)
        raise PermissionError(13, "Permission denied", str(dir))

    monkeypatch.setattr(tempfile, "mkstemp", read_only)
    assert main(["escherize", "--target", "bird", "--out", str(tmp_path / "ro"), *TINY]) == 2
    _one_line_error(capsys, "permission denied", "ro")


RENDER = [*TINY, "--method", "render"]  # the raster loop: the runs that resume


def test_existing_run_needs_resume_or_overwrite(tmp_path, capsys):
    out = str(tmp_path / "r")
    assert main(["escherize", "--target", "bird", "--out", out, *RENDER]) == 0
    capsys.readouterr()
    assert main(["escherize", "--target", "bird", "--out", out, *RENDER]) == 2
    err = _one_line_error(capsys, "--resume", "--overwrite", "--out")
    assert "=True" not in err and "out_dir" not in err
    assert main(["escherize", "--target", "bird", "--out", out, *RENDER, "--steps", "2",
                 "--resume", "--seed", "5"]) == 2
    err = _one_line_error(capsys, "seed: saved 0, given 5", "--out")
    assert "out_dir" not in err
    assert main(["escherize", "--target", "bird", "--out", out, *RENDER, "--resume",
                 "--overwrite"]) == 2
    _one_line_error(capsys, "exclude each other")
    assert main(["escherize", "--target", "bird", "--out", out, *RENDER, "--overwrite",
                 "--seed", "5"]) == 0
    # render-tiling's bad input
    capsys.readouterr()
    assert main(["render-tiling", out, "--size", "0"]) == 2
    _one_line_error(capsys, "--size: expected a positive number of pixels, N or WxH, got '0'")
    assert main(["render-tiling", out, "--size", "20000"]) == 2
    _one_line_error(capsys, "at most")
    assert main(["render-tiling", out, "--size", "32", "--out",
                 str(tmp_path / "missing" / "t.png")]) == 2
    _one_line_error(capsys, "existing folder", "missing")


def test_generate_flags_and_messages_in_cli_terms(tmp_path, capsys):
    args = build_parser().parse_args(["generate", "--prompt", "x", "--out", "o",
                                      "--allow-download", "--overwrite"])
    assert args.allow_download and args.overwrite and args.device == "auto"
    assert args.guidance_convention == "paper"
    rc = main(["generate", "--prompt", "A dolphin", "--model", str(tmp_path / "nowhere"),
               "--out", str(tmp_path / "d"), "--steps", "1"])
    err = capsys.readouterr().err
    assert rc == 2 and "--model" in err and "--allow-download" in err
    for python_name in ("model=", "local_files_only", "pass "):
        assert python_name not in err, python_name


def test_render_tiling_of_a_folder_that_is_not_a_run_says_so_once(tmp_path, capsys):
    (tmp_path / "half").mkdir()
    (tmp_path / "half" / "config.json").write_text("{")
    assert main(["render-tiling", str(tmp_path / "half")]) == 2
    err = capsys.readouterr().err.strip()
    assert err == (f"error: {tmp_path / 'half'}: expected a finished run folder (config.json, "
                   "params.pt, mesh.obj, result.json), missing params.pt, mesh.obj, result.json")


def test_the_command_is_main_with_the_collector_frozen_and_its_exit_code():
    # `python -m escherkit` (and the console script) run cli.run: main's exit code, its
    # output, and gc.freeze changing nothing of either
    ok = subprocess.run([sys.executable, "-m", "escherkit", "groups"], capture_output=True,
                        text=True, timeout=120)
    assert ok.returncode == 0 and "632" in ok.stdout and "copies/cell" in ok.stdout
    bad = subprocess.run([sys.executable, "-m", "escherkit", "escherize", "--target", "bird",
                          "--group", "nope", "--out", "unused"], capture_output=True,
                         text=True, timeout=120)
    assert bad.returncode == 2 and "nope" in bad.stderr
    # the exit skips the interpreter's teardown (os._exit), not the exit handlers (they
    # run, and see the collector frozen), nor what was printed but not yet flushed (a
    # pipe is block-buffered), nor the exit code
    code = ("import atexit, gc, sys\n"
            "from escherkit import cli\n"
            "atexit.register(lambda: print('handler', gc.get_freeze_count() > 10000, "
            "file=sys.stderr))\n"
            "sys.argv = ['escherkit', sys.argv[1]] + sys.argv[2:]\n"
            "print('unflushed', end='')\n"
            "cli.run()\n"
            "print('never reached', file=sys.stderr)\n")
    for argv, rc in ((["groups"], 0), (["render-tiling", "/nonexistent/run"], 2)):
        done = subprocess.run([sys.executable, "-c", code, *argv], capture_output=True,
                              text=True, timeout=120)
        assert done.returncode == rc, done.stderr
        assert done.stderr.strip().endswith("handler True"), done.stderr
        assert done.stdout.startswith("unflushed")
        assert "never reached" not in done.stderr


def test_escherize_runs_and_saves_without_torch(tmp_path):
    """The escherize command needs only numpy and SciPy: the fit, the clean tile, params.pt
    (torch's format, written by escherkit.io.ptfile) and the pictures (numpy rasteriser).
    torch is never imported, and what it wrote is a run that torch's side reads back."""
    out = tmp_path / "run"
    code = ("import sys; from escherkit.cli import main; "
            f"rc = main(['escherize', '--target', 'bird', '--groups', '442,632', '--out', "
            f"{str(out)!r}]); "
            "print('rc', rc, 'torch' in sys.modules, 'matplotlib' in sys.modules)")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=600)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip().splitlines()[-1] == "rc 0 False False", done.stdout
    run = load_run(out)                       # params.pt through torch.load(weights_only)
    assert run.report.ok and run.texture.shape[0] in (1, 3)
    saved = torch.load(out / "params.pt", weights_only=True)
    assert saved["theta"].dtype == torch.float64 and saved["texture"].dtype == torch.uint8
    tile = np.asarray(Image.open(out / "tile.png"))
    tiling = np.asarray(Image.open(out / "tiling.png"))
    assert tile.shape == (512, 512, 4) and 0 < (tile[..., 3] > 0).mean() < 1
    assert tiling.shape == (1024, 1024, 3) and tiling.std() > 10   # a picture, not paper


def test_numpy_extras_deferred_on_start_and_whole_when_used():
    # escherkit.cli defers numpy.f2py and numpy.testing (SciPy's import would run them):
    # neither runs on the command's start, and each works in full when first used
    code = ("import sys, types\n"
            "import escherkit.cli\n"
            "import numpy as np, scipy.sparse\n"
            "t = sys.modules['numpy.testing']\n"
            "print('lazy', type(t) is not types.ModuleType, 'numpy.testing._private.utils' "
            "not in sys.modules and 'numpy.f2py.crackfortran' not in sys.modules, "
            "np.testing is t)\n"
            "np.testing.assert_allclose(np.ones(2), [1.0, 1.0])\n"
            "from numpy.testing import assert_array_equal\n"
            "import numpy.f2py\n"
            "print('used', callable(assert_array_equal), numpy.f2py.get_include().endswith("
            "'src'), type(t) is types.ModuleType)\n")
    assert _python(code).split("\n")[:2] == ["lazy True True True", "used True True True"]


def test_numpy_extras_already_imported_are_left_alone():
    import numpy.testing

    from escherkit import _startup
    assert _startup.defer_numpy_extras(("numpy.testing",)) == []
    assert sys.modules["numpy.testing"] is numpy.testing
    assert _startup.defer_numpy_extras(("numpy.no_such_module",)) == []


def test_the_fast_exit_waits_for_a_thread_that_is_not_a_daemon():
    # a normal exit joins the threads that are not daemons: the command's end does too
    # (it then exits as Python does), so their work is never cut short
    code = ("import sys, threading, time\n"
            "from escherkit import cli\n"
            "def late():\n"
            "    time.sleep(0.5)\n"
            "    print('thread done', flush=True)\n"
            "threading.Thread(target=late).start()\n"
            "sys.argv = ['escherkit', 'groups']\n"
            "cli.run()\n")
    assert _python(code).rstrip().endswith("thread done")


def _python(code: str) -> str:
    """The stdout of ``python -c code``, which must succeed."""
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr
    return done.stdout
