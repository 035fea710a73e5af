import pytest

from escherkit.cli import build_parser, main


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
    rc = main(["escherize", "--target", "bird", "--group", "333", "--out", str(out),
               "--steps", "2", "--resolution", "32", "--mesh-resolution", "6",
               "--texture-size", "16"])
    assert rc == 0 and (out / "tiling.png").exists()
    assert "valid tile" in capsys.readouterr().out
    assert main(["render-tiling", str(out), "--size", "128"]) == 0
    assert (out / "tiling_128.png").exists()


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


@pytest.mark.parametrize("argv", [["generate"], ["escherize", "--out", "x"]])
def test_missing_required_options_exit_with_usage(argv):
    with pytest.raises(SystemExit):
        main(argv)
