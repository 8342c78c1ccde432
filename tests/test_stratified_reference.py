"""The noise-free stratified reference (reference/stratified.py): exact where the answer is known, convergent
where it is not, flagged where the model breaks, and in agreement with the two-pass method and with Mitsuba.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import integrate

from caustics import optics
from caustics.scene import scene_from_dict, surface_grid, surface_points
from conftest import make_scene
from reference.stratified import closed_form_sinusoid, stratified_reference

IOR = 1.333


def _sinusoid(A=0.003, c=3, n=32, phase=0.3, **kw):
    return make_scene(n, waves=[(A, (c, 0), phase)], **kw)


def _weight_1d(scene):
    """x -> T(local angle) * (-l . N) of a wave along x, at y = 0."""
    l = scene.light.direction

    def w(x):
        _, hx, hy = surface_points(scene, np.asarray(x, dtype=np.float64), 0.0 * np.asarray(x, dtype=np.float64))
        return optics.beam_weight(l, hx, hy, scene.ior)
    return w


# ---------------------------------------------------------------- exact cases
@pytest.mark.parametrize("zenith, azimuth", [(0, 0), (30, 20), (60, 200), (75, 90)])
@pytest.mark.parametrize("deposit", ["footprint", "area", "point"])
def test_flat_water_is_exact(zenith, azimuth, deposit):
    """Flat water: every pixel is cos(zenith) * T(zenith), to float rounding (1e-12), and nothing is flagged."""
    scene = make_scene(16, zenith=zenith, azimuth=azimuth)
    ref = stratified_reference(scene, 3, deposit=deposit)
    np.testing.assert_allclose(ref.mean, optics.flat_irradiance(zenith, IOR), rtol=0, atol=1e-12)
    assert ref.valid and ref.flags.facing_away == 0 and ref.attributes["valid"] == "true"


def test_tile_energy_of_a_sinusoid_is_the_surface_integral():
    """Vertical sun over A sin(kx), slopes up to 0.38: the tile mean equals (1/L) * integral of T(local angle) dx
    (scipy quad, 1e-13), within 1e-6, for both deposits (it does to ~1e-15: the binning loses and adds nothing).
    The integral is 8e-5 below flat water's, so a reference weighting every beam alike would fail."""
    scene = _sinusoid(A=0.02, c=3)
    exact = integrate.quad(lambda x: float(_weight_1d(scene)(np.array([x]))[0]), 0.0, 1.0,
                           epsabs=1e-14, epsrel=1e-13, limit=200)[0]
    assert exact < optics.flat_irradiance(0, IOR) - 5e-5   # tilted facets transmit less: the test can tell
    for deposit in ("area", "point"):
        assert stratified_reference(scene, 4, deposit=deposit).mean.mean() == pytest.approx(exact, abs=1e-6)


def test_tile_energy_with_an_oblique_sun_is_the_surface_sum():
    """Two crossing waves, oblique sun, beams landing ~6 pixels downstream (so wrapping matters): the tile mean
    equals the surface sum of T * (-l . N) dA / L^2 within 1e-6.  The sum (optics.surface_tile_mean) is a midpoint
    rule on its own 512^2 grid, converged (256^2 agrees to 1e-12: spectral accuracy for a smooth periodic
    integrand)."""
    scene = make_scene(32, waves=[(0.003, (4, 0), 0.0), (0.0015, (1, 3), 0.7)], zenith=40, azimuth=20)
    exact = optics.surface_tile_mean(scene, 512)
    assert optics.surface_tile_mean(scene, 256) == pytest.approx(exact, abs=1e-12)
    assert abs(exact - optics.flat_irradiance(40, IOR)) > 1e-5
    for deposit in ("area", "point"):
        assert stratified_reference(scene, 4, deposit=deposit).mean.mean() == pytest.approx(exact, abs=1e-6)


def test_heightmap_scene_matches_the_waves_it_samples(tmp_path):
    """A height map of band-limited waves is interpolated exactly (FFT), so its reference is the waves' (1e-9)."""
    waves = [(0.003, (3, 1), 0.2), (0.001, (-2, 5), 1.0)]
    wave_scene = make_scene(32, waves=waves, zenith=25, azimuth=-40)
    np.save(tmp_path / "h.npy", wave_scene.heights()[::-1, :])        # stored as seen from above
    hm_scene = scene_from_dict({"surface": {"size": 1.0, "resolution": 32, "depth": 0.25, "ior": IOR,
                                            "heightmap": "h.npy"},
                                "light": {"zenith": 25, "azimuth": -40}}, tmp_path)
    a = stratified_reference(wave_scene, 4).mean
    b = stratified_reference(hm_scene, 4).mean
    np.testing.assert_allclose(b, a, rtol=0, atol=1e-9)
    assert a.std() > 0.01   # a real caustic, not flat water


# ---------------------------------------------------------------- the closed form
def test_closed_form_sinusoid_is_sound():
    """The closed form conserves energy (mean = the quad integral, 1e-12), tends to flat water as A -> 0,
    follows the wave's axis, and refuses a focal line on the ground."""
    scene = _sinusoid(A=0.004, c=3)
    cf = closed_form_sinusoid(scene)
    exact = integrate.quad(lambda x: float(_weight_1d(scene)(np.array([x]))[0]), 0.0, 1.0,
                           epsabs=1e-14, epsrel=1e-13, limit=200)[0]
    assert cf.mean() == pytest.approx(exact, abs=1e-12)
    assert cf.max() / cf.min() > 1.15 and np.all(cf == cf[0:1, :])       # a caustic, constant along y
    tiny = closed_form_sinusoid(_sinusoid(A=1e-8, c=3))
    np.testing.assert_allclose(tiny, optics.flat_irradiance(0, IOR), rtol=1e-5)
    transposed = closed_form_sinusoid(make_scene(32, waves=[(0.004, (0, 3), 0.3)]))
    np.testing.assert_allclose(transposed, cf.T, rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="focal line"):
        closed_form_sinusoid(_sinusoid(A=0.04, c=4))
    with pytest.raises(ValueError):
        closed_form_sinusoid(_sinusoid(zenith=10))


@pytest.mark.slow
def test_point_deposit_converges_within_its_proven_bound():
    """Nearest-pixel deposit: a pixel's value is the midpoint rule of (1/texel) * integral of w over the preimage of
    the pixel, whose only error (beyond O(delta^2)) is the one sub-beam column straddling each of the pixel's two
    edges, at most delta * max(w) each: |ref - closed form| <= 2 max(w) / s per pixel.  The running sum across the
    pixels obeys the same bound (edge errors do not accumulate), which a mis-weighted beam would break.  The bound,
    2 max(w) / s -> 0, is the convergence; the error itself is not monotone in s (the sub-beam lattice beats
    against the pixel edges)."""
    scene = _sinusoid(A=0.004, c=3)
    cf = closed_form_sinusoid(scene)
    wmax = float(_weight_1d(scene)(np.linspace(0, 1, 4001)).max())
    errors = []
    for s in (2, 4, 8, 16, 32):
        ref = stratified_reference(scene, s, deposit="point", check=False).mean
        err = ref[0] - cf[0]
        bound = 2 * wmax / s + 1e-9
        assert np.max(np.abs(err)) <= bound, s
        assert np.max(np.abs(np.cumsum(err))) <= bound, s
        errors.append(float(np.max(np.abs(err))))
    assert errors[-1] < 0.03 < errors[0]   # measured 0.095 at s = 2, 0.029 at s = 32: the bound does shrink it


@pytest.mark.slow
def test_area_deposit_converges_towards_the_closed_form():
    """Area deposit, relative L1 to the closed form, A sin(kx) of 6 cycles on 64 pixels (contrast 1.7): falls with
    every doubling of s, by at least 5x from s = 4 to 32, and is below 0.3% at s = 16 (measured: 1.5%, 0.83%,
    0.24%, 0.15%), 5-10x below the nearest-pixel deposit at the same s."""
    scene = _sinusoid(A=0.003, c=6, n=64)
    cf = closed_form_sinusoid(scene)

    def rel_l1(s, deposit):
        return float(np.abs(stratified_reference(scene, s, deposit=deposit, check=False).mean - cf).sum() / cf.sum())
    errors = [rel_l1(s, "area") for s in (4, 8, 16, 32)]
    assert all(b < a for a, b in zip(errors, errors[1:])), errors
    assert errors[-1] < errors[0] / 5 and errors[2] < 0.003, errors
    assert errors[2] < rel_l1(16, "point") / 4


@pytest.mark.slow
def test_footprint_deposit_converges_faster_than_the_area_deposit():
    """Footprint deposit (a box with the mean and variance of each sub-beam's image along x and y), relative L1
    to the closed form on the same sinusoid: at every s at least 5x below the area deposit, below 1e-4 at
    s = 16, and falling by at least 2.5x per doubling (second order: measured ~4x)."""
    scene = _sinusoid(A=0.003, c=6, n=64)
    cf = closed_form_sinusoid(scene)

    def rel_l1(s, deposit):
        return float(np.abs(stratified_reference(scene, s, deposit=deposit, check=False).mean - cf).sum() / cf.sum())
    errors = [rel_l1(s, "footprint") for s in (4, 8, 16)]
    assert all(b < a / 2.5 for a, b in zip(errors, errors[1:])), errors
    assert errors[2] < 1e-4, errors
    assert all(e < rel_l1(s, "area") / 5 for e, s in zip(errors, (4, 8, 16))), errors


def test_footprint_deposit_conserves_energy_on_focusing_waves():
    """Each box's fractions sum to one: the tile mean is the midpoint surface sum to float rounding, for any s."""
    scene = make_scene(32, waves=[(0.012, (3, 1), 0.0), (0.008, (-1, 4), 0.7)], zenith=35, azimuth=20)
    _, hx, hy = surface_grid(scene, 8 * 32)
    want = float(np.mean(optics.beam_weight(scene.light.direction, hx, hy, scene.ior)))
    assert stratified_reference(scene, 8, check=False).mean.mean() == pytest.approx(want, rel=1e-12)


@pytest.mark.slow
def test_converged_reference_bounds_its_own_error():
    """converged_reference doubles s until its per-pixel error bound (the largest change |M_s - M_(s/2)| over the
    pixel and its neighbours) is within the tolerance; against a map four times finer the true error is within
    that bound at >= 99% of the pixels (measured 99.8-100%), and the tolerance is met where it says so."""
    from reference.stratified import converged_reference
    scene = make_scene(32, waves=[(0.012, (3, 1), 0.0), (0.008, (-1, 4), 0.7), (0.006, (5, -2), 2.1)],
                       zenith=35, azimuth=20)
    tol = 2e-3
    r = converged_reference(scene, tol, start=4, max_sub_beams=1 << 22)
    assert r.converged and r.error is not None
    s = r.attributes["method_parameters"]["supersample"]
    assert s >= 8
    finer = stratified_reference(scene, 4 * s, check=False).mean
    true_err = np.abs(r.mean - finer)
    assert float(np.mean(true_err <= r.error + 1e-12)) >= 0.99
    assert float(np.quantile(r.error, 0.995)) <= tol


# ---------------------------------------------------------------- validity flags
def _brute_force_1d(scene, x, zenith):
    """Sun shadowing and re-hits of a wave along x (sun azimuth 0) by a fine march (1e-4 of the tile)."""
    A = sum(abs(w.amplitude) for w in scene.waves)
    l = scene.light.direction
    h, hx, hy = surface_points(scene, x, 0 * x)
    t = optics.refract(l, hx, hy, scene.ior)[0]
    w = optics.beam_weight(l, hx, hy, scene.ior)
    d = np.arange(1, 20001) * 1e-4
    hs = lambda u: surface_points(scene, u, 0 * u)[0]
    shadow = np.zeros(x.size, bool)
    rehit = np.zeros(x.size, bool)
    cot = 1 / math.tan(math.radians(zenith))
    for i in range(x.size):
        dd = d[d <= (A - h[i]) / cot + 1e-4]
        shadow[i] = np.any(hs(x[i] - dd) > h[i] + dd * cot)
        if w[i] > 0:
            drop = -t[i, 2] / abs(t[i, 0])
            dd = d[d <= (h[i] + A) / drop + 1e-4]
            rehit[i] = np.any(hs(x[i] + np.sign(t[i, 0]) * dd) < h[i] - dd * drop)
    return shadow, rehit


def test_grazing_sun_on_steep_waves_is_flagged_not_silently_wrong():
    """Zenith 80 over slopes up to A k = 0.25 > cot(80) = 0.176: the facing-away fraction is the analytic
    arccos(cot z / (A k)) / pi (within 2 samples per period), crest shadows match a brute-force march (within 0.02),
    and the map says it is invalid."""
    A, c, z = 0.01, 4, 80
    scene = _sinusoid(A=A, c=c, phase=0.0, zenith=z)
    ref = stratified_reference(scene, 8)
    f = ref.flags
    m = 8 * 32
    expected_away = math.acos(1 / math.tan(math.radians(z)) / (A * 2 * math.pi * c)) / math.pi
    assert f.facing_away_fraction == pytest.approx(expected_away, abs=2 * c / m)
    assert f.sun_shadow_checked == m * m and f.check_stride == 1
    x = (np.arange(m) + 0.5) / m
    shadow, rehit = _brute_force_1d(scene, x, z)
    assert f.sun_shadowed / f.sun_shadow_checked == pytest.approx(shadow.mean(), abs=0.02)
    assert shadow.mean() > expected_away         # shadows reach beyond the facets that face away
    assert not ref.valid and ref.attributes["valid"] == "false"
    assert ref.attributes["validity"]["problems"] and 0 < f.affected_energy_fraction < 1


def test_refracted_rays_that_leave_the_water_are_flagged():
    """Slopes up to 1.5 under a 60 degree sun: some refracted rays cross the surface again before the ground; the
    fraction matches a brute-force march along each ray (within 0.02)."""
    scene = _sinusoid(A=0.06, c=4, phase=0.0, zenith=60)
    ref = stratified_reference(scene, 8)
    f = ref.flags
    m = 8 * 32
    _, rehit = _brute_force_1d(scene, (np.arange(m) + 0.5) / m, 60)
    assert rehit.mean() > 0.05
    assert f.refracted_rehit / (m * m) == pytest.approx(rehit.mean(), abs=0.02)
    assert not ref.valid


def test_gentle_waves_under_a_grazing_sun_are_valid():
    """Slope 0.05 < cot(80): nothing faces away, and the slope bound rules out shadows and re-hits (no march)."""
    ref = stratified_reference(_sinusoid(A=0.002, c=4, zenith=80), 8)
    assert ref.valid and ref.flags.facing_away == 0
    assert ref.flags.sun_shadow_checked == 0 and ref.flags.refracted_rehit_checked == 0


# ---------------------------------------------------------------- the two-pass method against it
@pytest.mark.slow
def test_two_pass_matches_the_noise_free_reference_on_gentle_waves(gl):
    """Two crossing gentle waves under a 30 degree sun, 64^2, R = 3 (largest displacement 0.32 px): the two-pass
    method's captured energy is within 1e-3 of the reference's (s = 16), and its relative L1 error is below

        B = mean_w(|d dx/dx| + |d dy/dy|) / 2  +  mean(|delta . grad E|) / mean(E)  +  0.005.

    Why: each texel's light is deposited as an undistorted unit square (tent) at its landing point, while the
    true footprint is the texel stretched by the Jacobian of the landing map, J = I + eps (eps = derivatives of
    the beam displacement, pixels per pixel).  For a stretch eps along x and a footprint centred f from the pixel
    edge it straddles, the light on each side differs by f eps / (1 + eps), so the binned L1 is 2 |f eps|;
    averaged over sub-pixel positions (|f| uniform on [0, 1/2]) that is |eps| / 2 per axis, and shear adds nothing
    at first order (a sheared edge gains on one half what it loses on the other).  Summed over beams (triangle
    inequality) that is the first term.  The second is the first-order effect of the slopes by central
    differences: beams displaced by delta (against analytic slopes) shift a smooth map by delta . grad E.  The
    0.005 is for the reference's own error at s = 16 (< 0.003, test above) and the texel-centre sampling of
    weights and landing points (second order, ~1e-3 here).  Measured: rel_l1 0.019 against B = 0.047; a flat map
    (no caustic at all) scores 0.070, so the bound tells a working method from none.
    """
    from caustics.beams import beams_from_heights
    from caustics.render import render

    scene = make_scene(64, waves=[(0.002, (4, 0), 0.0), (0.001, (1, 3), 0.7)], zenith=30, azimuth=20)
    ref = stratified_reference(scene, 16)
    assert ref.valid
    res = render(scene, radius=3, repeats=1)
    assert res.largest_displacement < 3 - 1
    E = ref.mean
    assert abs(res.map.sum() / E.sum() - 1) < 1e-3

    beams = beams_from_heights(scene, scene.heights())
    w = beams.weight / beams.weight.sum()
    dj = lambda a: (np.roll(a, -1, 1) - np.roll(a, 1, 1)) / 2
    di = lambda a: (np.roll(a, -1, 0) - np.roll(a, 1, 0)) / 2
    stretch = float(np.sum(w * (np.abs(dj(beams.dx)) + np.abs(di(beams.dy))))) / 2
    h, hx, hy = surface_grid(scene, scene.resolution, 0.5)
    ox, oy = optics.ground_offset(scene.light.direction, hx, hy, scene.depth + h, scene.ior)
    delta_x, delta_y = ox / scene.texel - beams.dx, oy / scene.texel - beams.dy
    normals = float(np.mean(np.abs(delta_x * dj(E)) + np.abs(delta_y * di(E)))) / E.mean()
    bound = stretch + normals + 0.005
    rel_l1 = float(np.abs(res.map - E).sum() / E.sum())
    flat_l1 = float(np.abs(E.mean() - E).sum() / E.sum())
    assert rel_l1 < bound < flat_l1, (rel_l1, bound, flat_l1)


# ---------------------------------------------------------------- Mitsuba against it
MITSUBA_WAVES = [(0.003, (3, 0), 0.0), (0.0015, (1, 2), 0.7)]
MITSUBA_SPP = 4096


@pytest.mark.mitsuba
@pytest.mark.parametrize("waves", [MITSUBA_WAVES, ()], ids=["waves", "flat"])
@pytest.mark.parametrize("zenith, azimuth", [(0, 0), (40, 30)])
def test_agrees_with_mitsuba_within_standard_errors(waves, zenith, azimuth):
    """Mitsuba's photon reference (4096 photons per pixel, 16 passes; over waves a per-pixel relative standard error
    of ~0.15%) agrees with the noise-free reference (s = 64, its own error ~0.05%; at s = 16 the oblique case
    fails, 93% of pixels) pixel by pixel under the
    project's test (caustics.stats.PixelTest: 97.5% of pixels at p > 0.01, the worst above the Sidak level), over
    two crossing waves and over flat water, at a vertical and an oblique sun.  The standard errors get a floor of one
    photon's share of a pixel (mean / spp): under a vertical sun over flat water every pass lands the same
    stratified photons in the same pixels, so the spread is ~0 and a photon rounded across a pixel edge
    (2.4e-4 here) would otherwise count as a failure.  Over waves the caustic's contrast is 18-33%, so a mirrored
    map fails by many standard errors (checked).  The tile means agree within 1e-5 relative (both conserve energy;
    what is left is Mitsuba's mesh and float32, ~1e-6, more than its tile standard error, so not a t-test)."""
    from caustics.stats import PixelTest
    from reference import get_reference

    scene = make_scene(32, waves=waves, zenith=zenith, azimuth=azimuth)
    mitsuba = get_reference(scene, estimator="photon", spp=MITSUBA_SPP, seed=1, passes=16, cache=False,
                            progress=False)
    nf = stratified_reference(scene, 64 if waves else 2)
    assert nf.valid
    floor = float(nf.mean.mean()) / MITSUBA_SPP
    test = PixelTest(a=mitsuba.mean, se_a=mitsuba.stderr, dof_a=mitsuba.dof, b=nf.mean, stderr_floor=floor)
    assert test.run(), test.message
    assert mitsuba.mean.mean() == pytest.approx(nf.mean.mean(), rel=1e-5)
    if waves:
        assert nf.mean.max() / nf.mean.min() > 1.15
        mirrored = PixelTest(a=mitsuba.mean, se_a=mitsuba.stderr, dof_a=mitsuba.dof, b=nf.mean[::-1, ::-1],
                             stderr_floor=floor)
        assert not mirrored.run()
