"""``caustics reference``: bad input exits 2 with one line and writes nothing; a good run writes
Y and Y_stderr with the header CONTRACT.md asks for; shallow water falls back to the photon loop."""
from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from caustics.cli import main
from caustics.exr import read_exr
from conftest import BAD_SCENES, scene_text, write_scene_inputs


@pytest.fixture
def scene_dir(tmp_path, monkeypatch):
    monkeypatch.setenv("CAUSTICS_CACHE", str(tmp_path / "cache"))
    write_scene_inputs(tmp_path)
    (tmp_path / "ok.toml").write_text(scene_text().replace("resolution = 32", "resolution = 16"))
    return tmp_path


def run_cli(args, capsys):
    try:
        code = main(["reference", *args])
    except SystemExit as e:  # argparse's own errors
        code = e.code
    cap = capsys.readouterr()
    return code, cap.err.strip(), cap.out


def assert_bad(code, err, needle, out_path, folder):
    assert code == 2, err
    assert len(err.splitlines()) == 1 and needle.lower() in err.lower(), err
    assert not out_path.exists()
    assert not [p for p in folder.iterdir() if p.name.startswith(".tmp-")]


@pytest.mark.parametrize("case", sorted(BAD_SCENES))
def test_bad_scene_exits_2_with_one_line(case, scene_dir, capsys):
    text, needle = BAD_SCENES[case]
    (scene_dir / "bad.toml").write_text(text)
    out = scene_dir / "out.exr"
    code, err, _ = run_cli([str(scene_dir / "bad.toml"), "--out", str(out), "--spp", "16"], capsys)
    assert_bad(code, err, needle, out, scene_dir)


@pytest.mark.parametrize("args,needle", [
    (["--spp", "0"], "--spp"),
    (["--spp", "-16"], "--spp"),
    (["--spp", "many"], "--spp"),
    (["--spp", "8"], "--spp"),                    # fewer than one sample per pass
    (["--variant", "cuda_rgb_nonsense"], "--variant"),
    (["--variant", "scalar_spectral"], "--variant"),  # exists in Mitsuba, not a variant we support
    (["--estimator", "bdpt"], "--estimator"),
    (["--mesh-density", "1"], "--mesh-density"),
    (["--mesh-density", "dense"], "--mesh-density"),
    (["--target-error", "0"], "--target-error"),
    (["--target-error", "1.5"], "--target-error"),
    (["--target-error", "0.01", "--target-of", "corners"], "--target-of"),
    (["--passes", "4"], "--passes"),
    (["--seed", "-1"], "--seed"),
])
def test_bad_options_exit_2(args, needle, scene_dir, capsys):
    out = scene_dir / "out.exr"
    code, err, _ = run_cli([str(scene_dir / "ok.toml"), "--out", str(out), "--spp", "16", *args], capsys)
    assert_bad(code, err, needle, out, scene_dir)


@pytest.mark.mitsuba
def test_writes_reference_with_header(scene_dir, capsys):
    out = scene_dir / "ref.exr"
    code, err, stdout = run_cli([str(scene_dir / "ok.toml"), "--out", str(out), "--spp", "32", "--seed", "5"], capsys)
    assert code == 0, err
    m = read_exr(out)
    assert set(m.channels) == {"Y", "Y_stderr"} and m.Y.shape == (16, 16)
    assert np.all(m.channels["Y_stderr"] > 0) and abs(m.Y.mean() / float(m.attributes["tile_mean"]) - 1) < 1e-6
    a = m.attributes
    assert (a["estimator"], a["samples_per_pixel"], a["seed"]) == ("photon", "32", "5")
    for key in ("scene", "scene_id", "mesh_density", "mitsuba_version", "variant", "passes"):
        assert key in a
    # the same command again is served from the cache
    code, err, stdout = run_cli([str(scene_dir / "ok.toml"), "--out", str(out), "--spp", "32", "--seed", "5"], capsys)
    assert code == 0 and "from the cache" in stdout, stdout


@pytest.mark.mitsuba
def test_shallow_water_falls_back_to_photon_loop_and_says_so(scene_dir, capsys):
    """depth 0.02 under a 1 m tile: the pinhole would need a ~175 degree field of view."""
    scene = scene_dir / "shallow.toml"
    scene.write_text(scene_text(waves="").replace("resolution = 32", "resolution = 16")
                     .replace("depth = 0.25", "depth = 0.02"))
    out = scene_dir / "shallow.exr"
    code, err, stdout = run_cli([str(scene), "--out", str(out), "--spp", "32", "--estimator", "ptracer"], capsys)
    assert code == 0, err
    a = read_exr(out).attributes
    assert a["estimator"] == "photon" and a["estimator_requested"] == "ptracer"
    assert "field of view" in a["estimator_fallback"] and "note:" in stdout


@pytest.mark.slow
def test_console_script_exit_status_is_2(scene_dir):
    r = subprocess.run([sys.executable, "-m", "caustics.cli", "reference", str(scene_dir / "ok.toml"),
                        "--out", str(scene_dir / "x.exr"), "--spp", "0"], capture_output=True, text=True)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert not (scene_dir / "x.exr").exists()


# --------------------------------------------------------------------------- the noise-free estimator
def test_noise_free_estimator_writes_the_flat_water_closed_form(scene_dir, capsys):
    """``--estimator stratified`` on flat water: every pixel is cos(zenith) T(zenith), channels Y and Y_error."""
    from caustics import optics
    scene = scene_dir / "flat.toml"
    scene.write_text(scene_text(waves="").replace("resolution = 32", "resolution = 16"))
    out = scene_dir / "nf.exr"
    code, err, stdout = run_cli([str(scene), "--out", str(out), "--estimator", "stratified", "--supersample", "2"],
                                capsys)
    assert code == 0, err
    m = read_exr(out)
    assert set(m.channels) == {"Y", "Y_error"} and m.Y.shape == (16, 16)
    want = optics.flat_irradiance(10.0, 1.333)
    np.testing.assert_allclose(m.Y, want, rtol=1e-6)      # float32 storage
    assert m.attributes["valid"] == "true" and "stratified" in m.attributes["estimator"]
    assert "noise-free" in stdout and "converged" in stdout


def test_noise_free_estimator_is_the_sweeps_reference(scene_dir, capsys):
    """The command and a sweep's ``estimator = "stratified"`` are one entry point: the same map, bit for bit."""
    from caustics.scene import load_scene
    from experiments.references import reference_for
    from experiments.sweep import ReferenceSpec
    out = scene_dir / "nf.exr"
    code, err, _ = run_cli([str(scene_dir / "ok.toml"), "--out", str(out), "--estimator", "stratified",
                            "--supersample", "4"], capsys)
    assert code == 0, err
    ref = reference_for(load_scene(scene_dir / "ok.toml"), ReferenceSpec(estimator="stratified", supersample=4))
    assert ref.stderr is None and ref.dof == float("inf") and ref.converged
    m = read_exr(out)
    np.testing.assert_array_equal(m.Y, ref.mean.astype(np.float32))
    np.testing.assert_array_equal(m.channels["Y_error"], ref.error.astype(np.float32))


@pytest.mark.parametrize("args,needle", [
    (["--estimator", "stratified", "--spp", "64"], "--spp"),
    (["--estimator", "stratified", "--seed", "3"], "--seed"),
    (["--estimator", "stratified", "--passes", "32"], "--passes"),
    (["--estimator", "stratified", "--variant", "scalar_rgb"], "--variant"),
    (["--estimator", "stratified", "--bias-check"], "--bias-check"),
    (["--estimator", "stratified", "--supersample", "0"], "--supersample"),
    (["--estimator", "stratified", "--supersample", "fine"], "--supersample"),
    (["--estimator", "stratified", "--target-error", "0"], "--target-error"),
    (["--estimator", "photon", "--supersample", "4"], "--supersample"),
])
def test_bad_noise_free_options_exit_2(args, needle, scene_dir, capsys):
    out = scene_dir / "out.exr"
    code, err, _ = run_cli([str(scene_dir / "ok.toml"), "--out", str(out), *args], capsys)
    assert_bad(code, err, needle, out, scene_dir)
