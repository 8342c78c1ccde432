"""Flat water: the reference must give cos(zenith) * T(zenith) everywhere (METHOD.md).

This is the furnace test of the reference: every pixel's answer is known in
closed form (caustics.optics.flat_irradiance), so a wrong unit (pi / albedo),
a missing cosine, a camera that does not cover exactly one tile, Fresnel left
out, or light slipping under the water's edge each fail it.
"""
import math

import pytest

from caustics import optics
from caustics.stats import MeanTest, PixelTest
from conftest import FLAT_CASES, IOR, flat_reference

pytestmark = pytest.mark.mitsuba

# 0.3%: the photon loop's tile mean is exact to float rounding, ptracer's
# has a standard error of ~0.07% at 4096 spp, so 0.3% is >4 sigma.
REL_TOLERANCE = 0.003
# float32 accumulation (Mitsuba's film, the photon loop's scatter_reduce) leaves
# ~1e-7 relative rounding that the pass spread need not show when every pass
# receives the same photons (vertical sun, photon loop): a floor of 1e-6 of the value.
FLOAT_FLOOR = 1e-6


@pytest.mark.parametrize("estimator", ["photon", "ptracer"])
@pytest.mark.parametrize("zenith,azimuth", FLAT_CASES)
def test_flat_tile_mean_is_cos_times_fresnel(zenith, azimuth, estimator):
    ref = flat_reference(zenith, azimuth, estimator)
    expect = optics.flat_irradiance(zenith, IOR)
    se = math.hypot(ref.tile_stderr, FLOAT_FLOOR * expect)
    test = MeanTest(ref.tile_mean, se, ref.dof, expect, rel_tolerance=REL_TOLERANCE)
    ok = test.run()
    assert abs(ref.tile_mean - expect) <= 3 * se, test.message
    assert ok, test.message
    assert ref.mean.shape == (32, 32)


@pytest.mark.parametrize("estimator", ["photon", "ptracer"])
@pytest.mark.parametrize("zenith,azimuth", FLAT_CASES)
def test_flat_pixels_pass_per_pixel_test(zenith, azimuth, estimator):
    """At least 97.5% of pixels agree with cos*T at p > 0.01, and no pixel beyond the Sidak level."""
    ref = flat_reference(zenith, azimuth, estimator)
    expect = optics.flat_irradiance(zenith, IOR)
    test = PixelTest(ref.mean, ref.stderr, ref.dof, expect, stderr_floor=FLOAT_FLOOR * expect)
    assert test.run(), test.message
    # The error bars are honest, not inflated: the typical pixel's stderr is small.
    assert float((ref.stderr / expect).mean()) < 0.05


def test_scalar_variant_fallback_gives_cos_times_fresnel():
    """scalar_rgb (no LLVM): the photon loop needs a vectorised variant, so ptracer runs, and says so."""
    from reference import get_reference
    from conftest import flat_scene
    ref = get_reference(flat_scene(30.0, 35.0, resolution=8), spp=1024, seed=1, variant="scalar_rgb",
                        cache=False, progress=False)
    assert ref.variant == "scalar_rgb" and ref.estimator == "ptracer"
    assert "vectorised" in ref.attributes["estimator_fallback"]
    test = MeanTest(ref.tile_mean, ref.tile_stderr, ref.dof, optics.flat_irradiance(30.0, IOR), rel_tolerance=0.03)
    assert test.run(), test.message
