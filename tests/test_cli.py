import json

import numpy as np
import pytest
import torch
from PIL import Image

from escherkit import load_run, tiling_image
from escherkit.cli import _config_from, build_parser, main


def test_groups_lists_all(capsys):
    assert main(["groups"]) == 0
    out = capsys.readouterr().out
    assert "632" in out and "p6m" in out and len(out.splitlines()) == 19


def test_help_explains_every_option():
    for cmd in ["generate", "escherize", "render-tiling"]:
        text = build_parser()._subparsers._group_actions[0].choices[cmd].format_help()
        for opt in (["--device", "--seed", "--steps", "--resolution", "--mesh-resolution"]
                    if cmd != "render-tiling" else ["--size"]):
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
    assert "not a finished run" in capsys.readouterr().err
    assert main(["render-tiling", str(tmp_path / "nowhere")]) == 2
    assert "no such folder" in capsys.readouterr().err


@pytest.mark.parametrize("argv", [["generate"], ["escherize", "--out", "x"]])
def test_missing_required_options_exit_with_usage(argv):
    with pytest.raises(SystemExit):
        main(argv)
