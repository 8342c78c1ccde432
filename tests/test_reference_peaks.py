"""Ground truth at the caustic peaks: both Mitsuba estimators against the noise-free caustic of the
continuous surface, on a strongly focusing scene (peaks >= 10x the tile mean), at a 1 m and a 10 cm tile.

What the references are held to (the Student-t law with K - 1 = 15 degrees of freedom predicts 93.6% of
the pixels within 2 standard errors and 99.1% within 3):

* at least 90% of the pixels within 2 and 97% within 3 standard errors of the noise-free map (its own
  error estimate added in quadrature), and the project's per-pixel test (caustics.stats.PixelTest);
* the tile mean within 3 standard errors of the noise-free tile mean.

Before the fixes in reference/ the photon loop put ~87% within 2 s.e. at 1 m and ptracer 86% at 10 cm
(RMS bias 7% of the mean, 121% at the worst peak): the ground hit came from Mitsuba's offset ray origin,
and the mesh's second-order bias was left in.  The check has power against exactly that kind of shared
error: the raw coarse mesh, with no extrapolation, fails it.
"""
from __future__ import annotations

import functools

import numpy as np
import pytest

from caustics.scene import scene_from_dict
from caustics.stats import MeanTest, PixelTest
from experiments.reference_convergence import focusing_scene
from experiments.validation import COVERAGE_REQUIRED, agreement_entry
from reference import get_reference
from reference.stratified import converged_reference

pytestmark = pytest.mark.mitsuba

SPP = {"photon": 4096, "ptracer": 1024}


@functools.lru_cache(maxsize=None)
def reference(estimator: str, size: float, **kw):
    return get_reference(focusing_scene(size), estimator=estimator, spp=SPP[estimator], seed=3, cache=False,
                         progress=False, **kw)


@functools.lru_cache(maxsize=None)
def noise_free(estimator: str):
    """Converged to half that estimator's standard error (the map does not depend on the size)."""
    ref = reference(estimator, 1.0)
    return converged_reference(focusing_scene(1.0), 0.5 * ref.stderr)


def coverage(ref, nf) -> dict:
    se = np.sqrt(ref.stderr ** 2 + nf.error ** 2)
    z = np.abs(ref.mean - nf.mean) / se
    return {k: float(np.mean(z < k)) for k in (2.0, 3.0)}


def test_the_scene_focuses_and_stays_inside_the_model():
    nf = noise_free("photon")
    assert nf.valid and nf.converged
    assert nf.mean.max() >= 10 * nf.mean.mean()


@pytest.mark.parametrize("size", [1.0, 0.1], ids=["1m", "10cm"])
@pytest.mark.parametrize("estimator", ["photon", "ptracer"])
def test_error_bars_hold_at_the_peaks(estimator, size):
    ref, nf = reference(estimator, size), noise_free(estimator)
    cov = coverage(ref, nf)
    assert cov[2.0] >= COVERAGE_REQUIRED[2.0] and cov[3.0] >= COVERAGE_REQUIRED[3.0], cov
    test = PixelTest(ref.mean, ref.stderr, ref.dof, nf.mean, se_b=nf.error)
    assert test.run(), test.message
    tile = MeanTest(ref.tile_mean, ref.tile_stderr, ref.dof, float(nf.mean.mean()))
    assert tile.run(), tile.message
    # The errors are not large enough to hide anything: the peaks stand hundreds of standard errors high.
    assert float(np.median(ref.stderr)) < 0.05 * float(nf.mean.mean())


def test_no_pixel_claims_zero_error():
    """Along a wave that varies in one direction only, the lattice can give a pixel the same photons in every
    pass: its sample variance is 0.  The floor (one photon flipping, rule of three) keeps every standard error
    positive, and the pixels still cover the noise-free map as the t-law says."""
    scene = scene_from_dict({"surface": {"size": 1.0, "resolution": 32, "depth": 0.25, "ior": 1.333,
                                         "waves": [{"amplitude": 0.004, "cycles": [3, 0]}]}})
    ref = get_reference(scene, spp=1024, seed=5, cache=False, progress=False)
    floor = float(ref.attributes["stderr_floor"])
    assert floor > 0 and float(ref.stderr.min()) >= floor * (1 - 1e-6)
    nf = converged_reference(scene, 0.5 * ref.stderr)
    cov = coverage(ref, nf)
    assert cov[2.0] >= COVERAGE_REQUIRED[2.0] and cov[3.0] >= COVERAGE_REQUIRED[3.0], cov


def test_the_check_catches_an_error_both_mitsuba_estimators_share():
    """The raw mesh at 32 vertices per wavelength with no extrapolation (what both estimators shared before)
    fails the validation check; the default reference passes it."""
    biased = reference("photon", 1.0, mesh_density=173, mesh_extrapolation=False)
    good, nf = reference("photon", 1.0), noise_free("photon")
    failed = agreement_entry(biased.mean, biased.stderr, biased.dof, nf.mean, nf.error, nf.attributes)
    passed = agreement_entry(good.mean, good.stderr, good.dof, nf.mean, nf.error, nf.attributes)
    assert not failed["passed"], failed["detail"]
    assert passed["passed"], passed["detail"]


def test_mesh_extrapolation_is_recorded_in_the_header():
    import json
    ref = reference("photon", 1.0)
    ex = json.loads(ref.attributes["mesh_extrapolation"])
    assert ex["on"] and ex["companion_density"] == ref.mesh_density // 2
    # The correction is the raw mesh's estimated bias: small on the tile, visible at the peaks.
    assert abs(ex["raw_bias_tile_rel"]) < 1e-4 < ex["raw_bias_pixel_rel_max"]


def test_project_optics_match_mitsubas_dielectric():
    """The noise-free reference and the real-time methods share caustics/optics.py; Mitsuba does not.  Its
    dielectric BSDF, sampled in importance mode with the transmission lobe only (as the photon loop samples it),
    refracts into the same direction (1e-5) with the same Fresnel transmittance (1e-5) for 200 random slopes
    and suns up to 80 degrees."""
    from caustics import optics
    from reference import variants
    choice = variants.select_variant(None)
    mi = variants.mitsuba(choice.variant)
    if not variants.is_vectorized(choice.variant):
        pytest.skip("needs a vectorised Mitsuba variant")
    rng = np.random.default_rng(4)
    n = 200
    hx, hy = rng.uniform(-0.5, 0.5, n), rng.uniform(-0.5, 0.5, n)
    zen, az = np.radians(rng.uniform(0, 80, n)), np.radians(rng.uniform(0, 360, n))
    l = np.stack([np.sin(zen) * np.cos(az), np.sin(zen) * np.sin(az), -np.cos(zen)], axis=-1)
    t_ref, cos_i, cos_t, facing = optics.refract(l.T, hx, hy, 1.333)
    keep = facing
    normal = np.stack([-hx, -hy, np.ones(n)], axis=-1)
    normal /= np.linalg.norm(normal, axis=-1, keepdims=True)
    bsdf = mi.load_dict({"type": "dielectric", "int_ior": 1.333, "ext_ior": 1.0})
    si = mi.SurfaceInteraction3f()
    si.sh_frame = mi.Frame3f(mi.Vector3f(*[normal[:, k].astype(np.float32) for k in range(3)]))
    si.n = si.sh_frame.n
    si.wi = si.sh_frame.to_local(mi.Vector3f(*[(-l[:, k]).astype(np.float32) for k in range(3)]))
    ctx = mi.BSDFContext(mi.TransportMode.Importance, mi.BSDFFlags.DeltaTransmission, 1)
    bs, w = bsdf.sample(ctx, si, mi.Float(np.full(n, 0.5, np.float32)), mi.Point2f(0.5, 0.5))
    wo = si.sh_frame.to_world(bs.wo)
    got = np.stack([np.array(wo.x), np.array(wo.y), np.array(wo.z)], axis=-1)
    T = np.array(w[0])   # mono: the one channel
    np.testing.assert_allclose(got[keep], t_ref[keep], atol=1e-5)
    np.testing.assert_allclose(T[keep], optics.fresnel_transmittance(cos_i, cos_t, 1.333)[keep], atol=1e-5)
