"""A method from outside the harness (tests/plugin_method/) runs everywhere a built-in one does.

The package is a researcher's own: one module, its options dataclass and its shader
(which includes the core's common.glsl), and no edit anywhere in caustics/.  It is
reached as ``package.module:Class`` and, through a fake installed distribution, as an
entry point of ``caustics.methods``; it renders through the CLI (its map is ``gain``
times the float64 ``N x N`` gather, to the two-pass's 1e-5 of the maximum), its
options are checked once (bad ones exit 2 in one line), and a tiny sweep of it is run
and reported.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from caustics.beams import beams_from_heights, gather_oracle, search_centre
from caustics.cli import main
from caustics.exr import read_exr
from caustics.scene import load_scene

SPEC = "plugin_method.scaled_gather:ScaledGather"
TESTS = Path(__file__).parent
SCENE = """[surface]
size = 1.0
resolution = 32
depth = 0.3
ior = 1.333
[[surface.waves]]
amplitude = 0.004
cycles = [2, 1]
[light]
zenith = 30.0
azimuth = 40.0
"""


@pytest.fixture
def plugin_path(monkeypatch):
    """The plugin package importable, as a researcher's installed package would be."""
    monkeypatch.syspath_prepend(str(TESTS))


def scene_file(tmp_path) -> Path:
    p = tmp_path / "s.toml"
    p.write_text(SCENE)
    return p


def oracle(path: Path, radius: int) -> np.ndarray:
    sc = load_scene(path)
    return gather_oracle(beams_from_heights(sc, sc.heights().astype(np.float32)), radius, search_centre(sc))


def assert_gathers(map_, want):
    assert np.max(np.abs(map_ - want)) <= 1e-5 * np.max(want)


def test_module_class_method_renders_through_the_cli(gl, tmp_path, plugin_path, capsys):
    s, out = scene_file(tmp_path), tmp_path / "m.exr"
    rc = main(["render", str(s), "--method", SPEC, "--radius", "2", "--gain", "2.5", "--order", "columns",
               "--repeats", "1", "--out", str(out)])
    assert rc == 0, capsys.readouterr().err
    m = read_exr(out)
    assert_gathers(m.Y, 2.5 * oracle(s, 2))
    assert m.attributes["method"] == SPEC
    params = m.attributes["method_parameters"]
    params = json.loads(params) if isinstance(params, str) else params
    assert params == {"radius": 2, "weight": "physical", "gain": 2.5, "order": "columns"}


@pytest.mark.parametrize("args,says", [
    (["--gain", "-1"], "--gain: must be in [0, 100]"),
    (["--gain", "lots"], "--gain: expected a number"),
    (["--order", "diagonal"], "--order: expected rows | columns"),
    (["--mesh-grid", "2"], "--mesh-grid: not an option of"),
    (["--bogus", "1"], "unrecognized arguments: --bogus 1"),
])
def test_its_options_are_checked_once_and_refused_in_one_line(gl, tmp_path, plugin_path, capsys, args, says):
    s, out = scene_file(tmp_path), tmp_path / "m.exr"
    rc = main(["render", str(s), "--method", SPEC, "--out", str(out)] + args)
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1 and says in err, err
    assert not out.exists()


def test_a_method_that_does_not_load_is_refused_in_one_line(tmp_path, plugin_path, capsys):
    s, out = scene_file(tmp_path), tmp_path / "m.exr"
    for spec, says in (("plugin_method.nowhere:X", "cannot import module 'plugin_method.nowhere'"),
                       ("plugin_method.scaled_gather:Missing", "has no 'Missing'"),
                       ("plugin_method.scaled_gather:ScaledGatherOptions", "not a caustics.methods.GLMethod subclass"),
                       ("bogus", "unknown method 'bogus'")):
        assert main(["render", str(s), "--method", spec, "--out", str(out)]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and says in err, err
    assert not out.exists()


def test_installed_package_registers_through_the_entry_point_group(gl, tmp_path, plugin_path, monkeypatch, capsys):
    """A distribution on the path whose entry_points.txt names the class: ``--method scaled-gather``,
    its flags in ``caustics render --help``, and its map."""
    from caustics.methods import ENTRY_POINT_GROUP, method_names
    site = tmp_path / "site"
    dist = site / "scaled_gather_plugin-1.0.dist-info"
    dist.mkdir(parents=True)
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: scaled-gather-plugin\nVersion: 1.0\n")
    (dist / "entry_points.txt").write_text(f"[{ENTRY_POINT_GROUP}]\nscaled-gather = {SPEC}\n")
    monkeypatch.syspath_prepend(str(site))
    assert "scaled-gather" in method_names()
    assert main(["render", "--help"]) == 0
    assert "options of scaled-gather" in capsys.readouterr().out
    s, out = scene_file(tmp_path), tmp_path / "m.exr"
    rc = main(["render", str(s), "--method", "scaled-gather", "--radius", "3", "--gain", "3",
               "--repeats", "1", "--out", str(out)])
    assert rc == 0, capsys.readouterr().err
    assert_gathers(read_exr(out).Y, 3.0 * oracle(s, 3))


def test_it_sweeps_and_reports_beside_the_two_pass(gl, tmp_path, plugin_path, capsys):
    """A tiny sweep (32^2, stratified reference, R = 1 and 3) of the plugin and the two-pass with the
    plugin's option as an axis: the option reaches the plugin's cells only, its gain scales the light
    exactly, at gain 1 it is the two-pass's gather, and the report lists it."""
    sweep = tmp_path / "plugin.toml"
    sweep.write_text(f"""[sweep]
name = "plugin"
repeats = 1
[scene]
surface = {{ size = 1.0, resolution = 32, depth = 0.3, ior = 1.333, waves = [{{ amplitude = 0.004, cycles = [2, 1] }}] }}
light = {{ zenith = 30.0, azimuth = 40.0 }}
[reference]
estimator = "stratified"
supersample = 4
[axes]
method = ["{SPEC}", "two-pass"]
radius = [1, 3]
gain = [1.0, 2.0]
""")
    run, report = tmp_path / "run", tmp_path / "report"
    assert main(["sweep", str(sweep), "--out", str(run), "--no-progress"]) == 0, capsys.readouterr().err
    df = pd.read_parquet(run / "results.parquet")
    assert len(df) == 8 and (df["status"] == "ok").all()
    key = ["radius"]
    plug = df[df["method"] == SPEC].sort_values(key + ["axis_gain"])
    two = df[df["method"] == "two-pass"].sort_values(key + ["axis_gain"])
    e1, e2 = (plug[plug["axis_gain"] == g].set_index("radius")["captured_energy"] for g in (1.0, 2.0))
    np.testing.assert_allclose(e2, 2 * e1, rtol=1e-6)
    # The two-pass has no 'gain': both of its cells per R are one map.
    assert (two.groupby("radius")["rel_l1"].nunique() == 1).all()
    np.testing.assert_allclose(e1, two.groupby("radius")["captured_energy"].first(), rtol=1e-5)
    assert main(["report", str(run), "--out", str(report)]) == 0, capsys.readouterr().err
    assert SPEC in (report / "index.html").read_text()
