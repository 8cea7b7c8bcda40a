"""Names that become paths and output locations: nothing escapes its folder, a bad place is one line."""
from __future__ import annotations

import os
import threading

import pytest

from parkpilot.cli import main
from parkpilot.errors import ConfigError, SceneError
from parkpilot.paths import check_name, inside, name_problem, output_dir, output_file
from parkpilot.scene import parse_scene
from tests.conftest import ROOT

DEFAULT_TEXT = (ROOT / "scenes" / "default.toml").read_text()
COMPACT = str(ROOT / "scenes" / "compact.toml")


@pytest.mark.parametrize("name", ["../evil", "a/b", "/abs", ".hidden", "..", "", "x" * 101, "sp ace",
                                  "tab\t", "nul\0", "é", "a\\b"])
def test_unsafe_names_are_refused(name):
    assert name_problem(name) is not None
    with pytest.raises(ConfigError):
        check_name(name)


@pytest.mark.parametrize("name", ["default", "lot-2", "a.b_c", "A9"])
def test_safe_names_pass(name):
    assert check_name(name) == name


@pytest.mark.parametrize("name", ["../../escaped", "sub/dir", ".hidden"])
def test_a_scene_name_that_tries_to_escape_is_a_scene_error(name, tmp_path, capsys):
    text = DEFAULT_TEXT.replace('name = "default"', f'name = "{name}"', 1)
    with pytest.raises(SceneError, match="scene.name"):
        parse_scene(text, "evil.toml")
    path = tmp_path / "evil.toml"
    path.write_text(text)
    out = tmp_path / "deep" / "out"
    assert main(["collect", "--scene", str(path), "--episodes", "1", "--out", str(out), "--no-cameras",
                 "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "scene.name" in err and len(err.strip().splitlines()) == 1
    assert not any(p.suffix == ".mcap" for p in tmp_path.rglob("*"))


def test_inside_keeps_paths_in_their_folder(tmp_path):
    assert inside(tmp_path, "a.mcap") == (tmp_path / "a.mcap").resolve()
    for bad in ("../a.mcap", "/etc/passwd", "x/../../a", "."):
        with pytest.raises(ConfigError, match="outside"):
            inside(tmp_path, bad)
    (tmp_path / "link").symlink_to("/tmp")
    with pytest.raises(ConfigError, match="outside"):
        inside(tmp_path, "link/a.mcap")


def _bad_places(tmp_path):
    f = tmp_path / "a_file"
    f.write_text("x")
    return {"a file": str(f), "under a file": str(f / "sub"), "/proc": "/proc/parkpilot-no/such",
            "/dev/null": "/dev/null"}


@pytest.mark.parametrize("command", ["collect", "demo", "drive"])
def test_out_that_is_no_writable_folder_is_one_line(command, tmp_path, capsys):
    for what, place in _bad_places(tmp_path).items():
        args = {"collect": ["collect", "--scene", COMPACT, "--episodes", "1", "--no-cameras", "--quiet"],
                "demo": ["demo", "--short", "1", "--long", "0", "--no-cameras"],
                "drive": ["drive", "--scene", COMPACT, "--headless", "--max-frames", "1"]}[command]
        assert main(args + ["--out", place]) == 2, what
        err = capsys.readouterr().err
        assert len(err.strip().splitlines()) == 1 and "out" in err, (what, err)


def test_output_files_under_a_file_are_one_line(tmp_path, capsys):
    f = tmp_path / "a_file"
    f.write_text("x")
    assert main(["drive", "--scene", COMPACT, "--headless", "--max-frames", "1", "--no-record",
                 "--screenshot", str(f / "shot.png")]) == 2
    assert "--screenshot" in capsys.readouterr().err
    assert main(["replay", str(tmp_path / "rec.mcap"), "--video", str(f / "v.mp4")]) == 2
    err = capsys.readouterr().err
    assert "--video" in err and len(err.strip().splitlines()) == 1
    with pytest.raises(ConfigError, match="already exists"):
        output_file(f, field="--x")
    with pytest.raises(ConfigError, match="folder"):
        output_file(tmp_path, field="--x")
    assert output_dir(tmp_path / "new" / "dir").is_dir()


@pytest.mark.parametrize("value", ["0", "-1", "nan", "inf", "10000", "abc"])
def test_scenes_show_resolution_is_bounded(value, tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["scenes", "show", COMPACT, "--png", str(tmp_path / "x.png"), "--px-per-m", value])
    assert exc.value.code == 2
    assert "--px-per-m" in capsys.readouterr().err
    assert not (tmp_path / "x.png").exists()


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="needs FIFOs")
@pytest.mark.parametrize("command", ["inspect", "recover", "scene"])
def test_a_fifo_is_refused_at_once(command, tmp_path, capsys):
    fifo = tmp_path / "x.mcap"
    os.mkfifo(fifo)
    args = {"inspect": ["inspect", str(fifo)], "recover": ["recordings", "recover", str(fifo)],
            "scene": ["scenes", "validate", str(fifo)]}[command]
    result = []
    t = threading.Thread(target=lambda: result.append(main(args)), daemon=True)
    t.start()
    t.join(10)
    if t.is_alive():                       # unblock the reader so the test process can end
        fd = os.open(fifo, os.O_WRONLY | os.O_NONBLOCK)
        os.close(fd)
        pytest.fail(f"{command} hangs on a FIFO")
    assert result == [2]
    assert "regular file" in capsys.readouterr().err
