"""Same seed, same result; the cache returns stored references and re-renders damaged ones;
an interrupted render resumes from its checkpoint."""
import json
import math
import warnings

import numpy as np
import pytest

import reference
from caustics.errors import InputError
from caustics.exr import read_exr, write_exr
from reference import estimators, get_reference, load_reference
from reference.cache import CacheWarning
from conftest import wave_scene

pytestmark = pytest.mark.mitsuba

SPP = {"photon": 64, "ptracer": 128}


def assert_same(a, b):
    """The same result: per pixel within 1e-5 relative or 1e-3 standard errors; tile mean within 1e-6 relative.

    (LLVM variants are not bit-identical for one seed: float atomics add in any order.)"""
    close = (np.abs(a.mean - b.mean) <= 1e-5 * np.abs(b.mean)) | (np.abs(a.mean - b.mean) <= 1e-3 * b.stderr)
    assert close.all(), float(np.max(np.abs(a.mean - b.mean)))
    assert abs(a.mean.mean() / b.mean.mean() - 1) <= 1e-6


@pytest.fixture(scope="module")
def scene():
    return wave_scene(32)


@pytest.mark.parametrize("estimator", ["photon", "ptracer"])
def test_same_seed_same_result_other_seed_other_result(scene, estimator):
    a = get_reference(scene, estimator=estimator, spp=SPP[estimator], seed=7, cache=False, progress=False)
    b = get_reference(scene, estimator=estimator, spp=SPP[estimator], seed=7, cache=False, progress=False)
    c = get_reference(scene, estimator=estimator, spp=SPP[estimator], seed=8, cache=False, progress=False)
    assert_same(a, b)
    # another seed is another sample: it differs by about the noise, not by rounding
    z = (a.mean - c.mean) / np.sqrt(a.stderr ** 2 + c.stderr ** 2)
    assert 0.5 < float(np.std(z)) < 2.0


def test_header_records_what_made_it(scene):
    r = get_reference(scene, spp=32, seed=3, cache=False, progress=False)
    a = r.attributes
    for key in ("scene", "scene_id", "estimator", "mesh_density", "samples_per_pixel", "passes", "seed",
                "mitsuba_version", "variant", "stderr_dof", "tile_mean", "tile_stderr"):
        assert key in a, key
    assert a["scene_id"] == scene.identity()
    assert (a["estimator"], a["samples_per_pixel"], a["passes"], a["seed"]) == ("photon", "32", "16", "3")
    assert int(a["mesh_density"]) == reference.mitsuba_scene.default_mesh_density(scene) == r.mesh_density
    from reference.variants import find_libllvm, _llvm_version
    assert a["variant"] in ("llvm_ad_mono", "cuda_ad_mono")
    if a["variant"] == "llvm_ad_mono":
        assert _llvm_version(a["libllvm"]) >= 16 and find_libllvm() == a["libllvm"]


def test_cache_hit_without_rendering(scene, tmp_path, monkeypatch):
    first = get_reference(scene, spp=32, seed=4, cache_dir=tmp_path, progress=False)
    assert not first.from_cache and first.path.is_file()

    def no_rendering(*a, **k):
        raise AssertionError("rendered although the reference was cached")
    monkeypatch.setattr(estimators, "make", no_rendering)
    again = get_reference(scene, spp=32, seed=4, cache_dir=tmp_path, progress=False)
    assert again.from_cache
    np.testing.assert_array_equal(again.mean, first.mean)
    np.testing.assert_array_equal(again.stderr, first.stderr)
    # anything that changes the numbers is another key: not a hit
    with pytest.raises(AssertionError, match="rendered although"):
        get_reference(scene, spp=32, seed=5, cache_dir=tmp_path, progress=False)


def _truncate(path):
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def _tamper(path):
    cm = read_exr(path)  # a valid EXR whose data no longer matches its checksum
    y = cm.channels["Y"].copy()
    y[3, 5] *= 1.5
    write_exr(path, {"Y": y, "Y_stderr": cm.channels["Y_stderr"]}, cm.attributes)


@pytest.mark.parametrize("damage", [_truncate, _tamper])
def test_damaged_cache_file_is_rendered_again_with_a_warning(scene, tmp_path, damage):
    first = get_reference(scene, spp=32, seed=6, cache_dir=tmp_path, progress=False)
    damage(first.path)
    with pytest.warns(CacheWarning, match="damaged reference"):
        again = get_reference(scene, spp=32, seed=6, cache_dir=tmp_path, progress=False)
    assert not again.from_cache
    assert_same(again, first)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the re-rendered file is whole again
        assert get_reference(scene, spp=32, seed=6, cache_dir=tmp_path, progress=False).from_cache


@pytest.mark.parametrize("damage", [_truncate, "no_stderr", "not_exr"])
def test_damaged_file_passed_in_is_bad_input(scene, tmp_path, damage):
    r = get_reference(scene, spp=32, seed=6, cache_dir=tmp_path, progress=False)
    path = tmp_path / "user.exr"
    r.write(path)
    assert load_reference(path).mean.shape == (32, 32)
    if damage == "no_stderr":
        write_exr(path, {"Y": r.mean}, r.attributes)
    elif damage == "not_exr":
        path.write_text("not an image\n")
    else:
        damage(path)
    with pytest.raises(InputError):
        load_reference(path)


class Interrupted(Exception):
    """Stands in for Ctrl-C or a killed job (pytest handles KeyboardInterrupt itself)."""


def test_interrupted_render_resumes_from_checkpoint(scene, tmp_path, monkeypatch):
    whole = get_reference(scene, spp=64, seed=9, cache=False, progress=False)
    real = estimators.PhotonEstimator.run_pass
    calls, crash_at = [], [11]   # each pass runs the mesh and its half-density companion: pass 5's first call

    def flaky(self, spp, seed, k):
        calls.append(k)
        if len(calls) == crash_at[0]:
            raise Interrupted
        return real(self, spp, seed, k)
    monkeypatch.setattr(estimators.PhotonEstimator, "run_pass", flaky)
    with pytest.raises(Interrupted):
        get_reference(scene, spp=64, seed=9, cache_dir=tmp_path, progress=False)
    assert list(tmp_path.glob("*.partial.npz"))  # five finished passes kept
    calls.clear()
    crash_at[0] = None
    resumed = get_reference(scene, spp=64, seed=9, cache_dir=tmp_path, progress=False)
    assert calls == [k for k in range(5, 16) for _ in (0, 1)]  # only the passes that had not finished
    assert resumed.passes == 16
    assert_same(resumed, whole)
    assert not list(tmp_path.glob("*.partial.npz"))


def test_target_error_stops_at_the_target(scene):
    """16 equal passes first (~0.2% here), then as many more equal passes as the error says."""
    r = get_reference(scene, spp=2**16, seed=1, target_rel_stderr=0.0015, target_of="pixels", cache=False,
                      progress=False)
    assert r.attributes["stopped_by"] == "target"
    assert float(r.attributes["rel_stderr_pixels"]) <= 0.0015
    assert r.passes > 16  # the first round was not enough
    assert len(set(json.loads(r.attributes["pass_spp"]))) == 1  # equal passes: the stderr stays exact
    assert r.samples < 2**16  # it did not need the whole budget
    rms = math.sqrt(float(np.mean(r.stderr ** 2)))
    assert rms / r.mean.mean() == pytest.approx(float(r.attributes["rel_stderr_pixels"]), rel=1e-3)


def test_target_error_out_of_budget_says_so(scene):
    r = get_reference(scene, spp=64, seed=1, target_rel_stderr=1e-4, target_of="pixels", cache=False,
                      progress=False)
    assert r.attributes["stopped_by"] == "budget" and r.samples == 64

