"""Waves: energy conservation, the two estimators against each other, mesh convergence, orientation."""
import math

import numpy as np
import pytest

from caustics import optics
from caustics.stats import MeanTest, PassAccumulator, PixelTest
from conftest import closed_form_tile_mean, wave_reference, wave_scene

pytestmark = pytest.mark.mitsuba


@pytest.fixture(scope="module")
def closed_form():
    return closed_form_tile_mean(wave_scene())


@pytest.mark.parametrize("estimator", ["photon", "ptracer"])
def test_wave_tile_mean_is_closed_form_surface_sum(estimator, closed_form):
    """Over a periodic tile the mean irradiance is sum T * (-l . N) dA / L^2 (METHOD.md), within 0.5%."""
    ref = wave_reference(estimator)
    test = MeanTest(ref.tile_mean, math.hypot(ref.tile_stderr, 1e-5 * closed_form), ref.dof, closed_form,
                    rel_tolerance=0.005)
    assert test.run(), test.message


def test_photon_tile_mean_resolves_local_fresnel(closed_form):
    """The photon loop's tile mean has no Monte Carlo noise to speak of, so hold it far tighter:
    within 1e-4 of the surface sum (mesh bias at the default density: ~1e-5), while the
    flat cos*T for every beam (ignoring the local angle and projected area) is off by 1.3e-3."""
    sc = wave_scene()
    flat = optics.flat_irradiance(sc.light.zenith, sc.ior)
    assert abs(flat / closed_form - 1) > 1e-3  # the scene is able to tell them apart
    ref = wave_reference("photon")
    assert abs(ref.tile_mean / closed_form - 1) < 1e-4, (ref.tile_mean, closed_form)


def test_ptracer_and_photon_agree_per_pixel():
    """Welch's t per pixel with the combined standard errors; Mitsuba's rule: >= 97.5% pass at p > 0.01."""
    a, b = wave_reference("photon"), wave_reference("ptracer")
    test = PixelTest(a.mean, a.stderr, a.dof, b.mean, b.stderr, b.dof)
    assert test.run(), test.message
    # ... and they are not agreeing merely because the errors are huge: the caustic's
    # contrast is many standard errors.
    contrast = float(np.std(a.mean))
    assert contrast > 5 * float(np.sqrt(np.mean(a.stderr ** 2 + b.stderr ** 2)))


def test_ptracer_and_photon_disagree_when_one_is_shifted():
    """The agreement test has power: the same maps shifted by one pixel fail it."""
    a, b = wave_reference("photon"), wave_reference("ptracer")
    test = PixelTest(a.mean, a.stderr, a.dof, np.roll(b.mean, 1, axis=1), np.roll(b.stderr, 1, axis=1), b.dof)
    assert not test.run(), test.message


def test_mesh_convergence_is_second_order():
    """Successive doublings of the mesh density (common seeds, photon loop): the differences
    shrink at second order (ratio ~4; accept > 2.5), per pixel and for the tile mean.

    Densities 12, 24, 48 vertices per tile edge (3.8 to 15 per shortest wavelength) on a
    32^2 map are coarse on purpose, so the mesh error stands out of the binning noise; the
    per-pixel RMS has its paired Monte Carlo noise subtracted in quadrature.
    """
    from reference import estimators
    sc = wave_scene(32)
    ms = [12, 24, 48]
    es = {m: estimators.make("photon", sc, m) for m in ms}
    d = {m: PassAccumulator() for m in ms[:-1]}
    dt = {m: PassAccumulator() for m in ms[:-1]}
    for k in range(16):
        imgs = {m: es[m].run_pass(128, 3, k) for m in ms}
        for a, b in zip(ms, ms[1:]):
            d[a].add(imgs[a] - imgs[b])
            dt[a].add(np.array(float(np.mean(imgs[a] - imgs[b]))))

    def pixel_rms(acc):
        rms2 = float(np.mean(acc.mean ** 2))
        noise2 = float(np.mean(acc.stderr ** 2))
        assert rms2 > 4 * noise2, "mesh error does not stand out of the noise"
        return math.sqrt(rms2 - noise2)

    r_pix = pixel_rms(d[12]) / pixel_rms(d[24])
    r_tile = float(dt[12].mean) / float(dt[24].mean)
    assert float(dt[24].mean) > 10 * float(dt[24].stderr)
    assert r_pix > 2.5, r_pix
    assert r_tile > 2.5, r_tile
    assert r_pix < 8 and r_tile < 8  # second order, not an accident of cancellation


def test_orientation_matches_realtime_map():
    """x and y as the real-time method has them: the circular cross-correlation of the
    reference with the two-pass map (GL, llvmpipe) peaks at shift (0, 0), for a scene
    with no mirror or transpose symmetry under an oblique, non-axis sun."""
    from caustics.render import render
    sc = wave_scene()
    rt = render(sc, radius=8, repeats=1).map
    ref = wave_reference("photon").mean
    a, b = ref - ref.mean(), rt - rt.mean()
    cc = np.real(np.fft.ifft2(np.fft.fft2(a) * np.conj(np.fft.fft2(b))))
    peak = np.unravel_index(int(np.argmax(cc)), cc.shape)
    assert peak == (0, 0), peak
    corr = float(cc[0, 0] / math.sqrt(np.sum(a * a) * np.sum(b * b)))
    assert corr > 0.8, corr
    for flipped in (rt[:, ::-1], rt[::-1, :], rt.T):  # a mirrored map would not match
        f = flipped - flipped.mean()
        assert float(np.sum(a * f) / math.sqrt(np.sum(a * a) * np.sum(f * f))) < 0.5


def test_heightmap_of_sampled_waves_renders_as_the_waves(tmp_path):
    """A height map's surface is the periodic band-limited interpolant of its samples: for
    samples of waves below Nyquist that is the waves themselves, so (same mesh density, same
    seed, same photons) the reference is the waves' reference up to float rounding."""
    from caustics.scene import scene_from_dict
    from reference import get_reference
    sc = wave_scene()
    np.save(tmp_path / "h.npy", sc.heights()[::-1, :])  # files are stored as seen from above
    d = sc.to_dict()
    del d["surface"]["waves"], d["surface"]["time"]
    d["surface"]["heightmap"] = "h.npy"
    hm = scene_from_dict(d, tmp_path)
    a = get_reference(hm, spp=64, seed=11, cache=False, progress=False, mesh_density=128)
    b = get_reference(sc, spp=64, seed=11, cache=False, progress=False, mesh_density=128)
    assert a.mesh_density == b.mesh_density == 128
    assert a.attributes["heightmap_sha256"] and a.attributes["scene_id"] != b.attributes["scene_id"]
    diff = np.abs(a.mean - b.mean)
    assert np.all((diff <= 1e-4 * b.mean) | (diff <= 1e-2 * b.stderr)), float(diff.max())


def test_bias_check_records_the_mesh_discretisation_error():
    """estimate_bias renders the same passes at twice the density; the header gets the
    paired difference, small at the default density and clearly larger on a coarse mesh."""
    import json
    from reference import get_reference
    sc = wave_scene(32)
    fine = get_reference(sc, spp=256, seed=4, cache=False, progress=False, estimate_bias=True)
    coarse = get_reference(sc, spp=256, seed=4, mesh_density=12, cache=False, progress=False, estimate_bias=True)
    b = json.loads(fine.attributes["discretisation_bias"])
    assert b == fine.bias and (b["density"], b["check_density"]) == (fine.mesh_density, 2 * fine.mesh_density)
    assert abs(b["tile_mean_rel"]) < 1e-4 and b["pixel_bias_rel_rms"] < 0.01
    assert coarse.bias["pixel_bias_rel_rms"] > 5 * b["pixel_bias_rel_rms"]
    assert coarse.bias["pixel_bias_rel_rms"] > 3 * coarse.bias["pixel_noise_rel_rms"]
