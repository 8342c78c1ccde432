"""Bad input exits 2 with a one-line message naming the problem, and writes nothing."""
from __future__ import annotations

import subprocess
import sys

import pytest

from caustics.cli import main
from conftest import BAD_SCENES, scene_text, write_scene_inputs


@pytest.fixture
def scene_dir(tmp_path):
    return write_scene_inputs(tmp_path)


def run_cli(args, capsys):
    code = main(args)
    err = capsys.readouterr().err.strip()
    return code, err


@pytest.mark.parametrize("case", sorted(BAD_SCENES))
def test_bad_scene_exits_2_with_one_line_and_writes_nothing(case, scene_dir, capsys):
    text, needle = BAD_SCENES[case]
    scene = scene_dir / "bad.toml"
    scene.write_text(text)
    out = scene_dir / "out.exr"
    code, err = run_cli(["render", str(scene), "--radius", "2", "--out", str(out), "--repeats", "1"], capsys)
    assert code == 2, err
    assert len(err.splitlines()) == 1 and needle.lower() in err.lower(), err
    assert not out.exists()
    assert not [p for p in scene_dir.iterdir() if p.name.startswith(".tmp-")]


@pytest.mark.parametrize("args,needle", [
    (["--radius", "-1"], "radius"),
    (["--radius", "three"], "radius"),
    (["--memory-budget", "1KiB"], "budget"),
    (["--memory-budget", "lots"], "budget"),
    (["--repeats", "0"], "repeats"),
])
def test_bad_options_exit_2(args, needle, scene_dir, capsys):
    scene = scene_dir / "ok.toml"
    scene.write_text(scene_text())
    out = scene_dir / "out.exr"
    code, err = run_cli(["render", str(scene), "--out", str(out), *args], capsys)
    assert code == 2 and len(err.splitlines()) == 1 and needle in err, err
    assert not out.exists()


def test_size_beyond_budget_refused_before_allocation(scene_dir, capsys):
    """4096^2 at R=64 needs ~9 GiB of intermediates: refused under the default 4 GiB budget."""
    scene = scene_dir / "big.toml"
    scene.write_text(scene_text(replace=("resolution = 32", "resolution = 4096")))
    out = scene_dir / "out.exr"
    code, err = run_cli(["render", str(scene), "--radius", "64", "--out", str(out)], capsys)
    assert code == 2 and "budget" in err and "GiB" in err, err
    assert not out.exists()


def test_size_beyond_texture_limit_refused(scene_dir, capsys, gl):
    limit = int(gl.info["GL_MAX_TEXTURE_SIZE"])
    scene = scene_dir / "huge.toml"
    scene.write_text(scene_text(replace=("resolution = 32", f"resolution = {2 * limit}")))
    code, err = run_cli(["render", str(scene), "--radius", "0", "--out", str(scene_dir / "o.exr"),
                         "--memory-budget", "1TiB"], capsys)
    assert code == 2 and "GL_MAX_TEXTURE_SIZE" in err, err


@pytest.mark.slow
def test_console_script_exit_status_is_2():
    """The installed `caustics` command itself (not just main()) returns 2."""
    r = subprocess.run([sys.executable, "-m", "caustics.cli", "render", "/nonexistent.toml", "--out", "/tmp/x.exr"],
                       capture_output=True, text=True)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
