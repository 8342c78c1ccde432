"""Bad input exits 2 with a one-line message naming the problem, and writes nothing."""
from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from caustics.cli import main

GOOD = """
[surface]
size = 1.0
resolution = 32
depth = 0.25
ior = 1.333
{extra_surface}
{waves}
[light]
zenith = {zenith}
"""
WAVE = "[[surface.waves]]\namplitude = 0.004\ncycles = {cycles}\n"


def scene_text(extra_surface="", waves=WAVE.format(cycles="[2, 1]"), zenith=10.0, replace=None):
    t = GOOD.format(extra_surface=extra_surface, waves=waves, zenith=zenith)
    if replace:
        t = t.replace(*replace)
    return t


CASES = {
    "malformed TOML": ("[surface\nsize = 1", "malformed TOML"),
    "missing field": (scene_text(replace=("depth = 0.25\n", "")), "'depth'"),
    "unknown field": (scene_text(extra_surface="colour = 3"), "'colour'"),
    "unknown light field": (scene_text(replace=("zenith =", "elevation =")), "'elevation'"),
    "non-integer cycles": (scene_text(waves=WAVE.format(cycles="[2.5, 1]")), "cycles"),
    "cycles 0 0": (scene_text(waves=WAVE.format(cycles="[0, 0]")), "cycles"),
    "waves and heightmap": (scene_text(extra_surface='heightmap = "h.npy"'), "heightmap"),
    "time with heightmap": (scene_text(extra_surface='heightmap = "h.npy"\ntime = 1.0', waves=""), "time"),
    "size <= 0": (scene_text(replace=("size = 1.0", "size = 0.0")), "size"),
    "resolution < 2": (scene_text(replace=("resolution = 32", "resolution = 1")), "resolution"),
    "depth <= 0": (scene_text(replace=("depth = 0.25", "depth = -0.1")), "depth"),
    "surface reaches ground": (scene_text(replace=("depth = 0.25", "depth = 0.003")), "ground"),
    "ior <= 1": (scene_text(replace=("ior = 1.333", "ior = 1.0")), "ior"),
    "zenith >= 90": (scene_text(zenith=90.0), "zenith"),
    "zenith < 0": (scene_text(zenith=-5.0), "zenith"),
    "nan heights": (scene_text(extra_surface='heightmap = "nan.npy"', waves=""), "NaN"),
    "inf heights": (scene_text(extra_surface='heightmap = "inf.npy"', waves=""), "infinite"),
    "unreadable heightmap": (scene_text(extra_surface='heightmap = "corrupt.npy"', waves=""), "cannot read"),
    "missing heightmap": (scene_text(extra_surface='heightmap = "absent.npy"', waves=""), "no such file"),
    "corrupt exr heightmap": (scene_text(extra_surface='heightmap = "corrupt.exr"', waves=""), "cannot read"),
    "wrong shape heightmap": (scene_text(extra_surface='heightmap = "small.npy"', waves=""), "shape"),
}


@pytest.fixture
def scene_dir(tmp_path):
    h = np.zeros((32, 32))
    np.save(tmp_path / "h.npy", h)
    np.save(tmp_path / "nan.npy", np.where(np.eye(32) > 0, np.nan, 0.0))
    np.save(tmp_path / "inf.npy", np.where(np.eye(32) > 0, np.inf, 0.0))
    np.save(tmp_path / "small.npy", np.zeros((16, 32)))
    (tmp_path / "corrupt.npy").write_bytes(b"\x93NUMPY garbage")
    (tmp_path / "corrupt.exr").write_bytes(b"v/1\x01" + b"\0" * 50)
    return tmp_path


def run_cli(args, capsys):
    code = main(args)
    err = capsys.readouterr().err.strip()
    return code, err


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_scene_exits_2_with_one_line_and_writes_nothing(case, scene_dir, capsys):
    text, needle = CASES[case]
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


def test_console_script_exit_status_is_2():
    """The installed `caustics` command itself (not just main()) returns 2."""
    r = subprocess.run([sys.executable, "-m", "caustics.cli", "render", "/nonexistent.toml", "--out", "/tmp/x.exr"],
                       capture_output=True, text=True)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
