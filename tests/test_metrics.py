"""Each metric of caustics.metrics on inputs whose answer is known by hand.

Cases: identical maps, a constant scale, shifted patterns (a spot moved by one
pixel, a cosine moved by one column), pure noise of a known size (an exact
+-sigma pattern and a seeded Gaussian draw), and the noise-aware metrics against a
reference with a known standard error.  Tolerances are float rounding (1e-12)
unless a test states a statistical one.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from caustics import metrics
from caustics.errors import InputError
from caustics.metrics import compare_maps

ERROR_KEYS = ("rel_l1", "rel_rmse", "max_abs_error", "mean_signed_error")
CONTRACT_KEYS = ("captured_energy", "captured_energy_bright", "captured_energy_dark", "rel_l1", "rel_rmse",
                 "max_abs_error", "mean_signed_error", "psnr", "ssim", "delta_e_mean", "delta_e_p95",
                 "noise_rel_rmse", "pixels_within_noise", "parameters")


@pytest.fixture
def pattern(rng):
    """A positive caustic-like map without ties: 1 + a smooth pattern + a little jitter."""
    y, x = np.mgrid[0:32, 0:32] / 32.0
    return 1.0 + 0.4 * np.sin(2 * np.pi * 3 * x) * np.cos(2 * np.pi * 2 * y) + 0.01 * rng.random((32, 32))


def test_identical_maps_score_perfectly(pattern):
    out = compare_maps(pattern, pattern)
    assert set(CONTRACT_KEYS) <= set(out)
    for k in ("captured_energy", "captured_energy_bright", "captured_energy_dark"):
        assert out[k] == pytest.approx(1.0, abs=1e-12)
    for k in ERROR_KEYS + ("delta_e_mean", "delta_e_p95"):
        assert out[k] == 0.0
    assert out["psnr"] is None            # infinite: JSON null
    assert out["ssim"] == pytest.approx(1.0, abs=1e-12)
    assert out["noise_rel_rmse"] is None and out["pixels_within_noise"] is None


def test_constant_scale(pattern):
    c = 0.9
    out = compare_maps(c * pattern, pattern)
    r = pattern
    for k in ("captured_energy", "captured_energy_bright", "captured_energy_dark"):
        assert out[k] == pytest.approx(c, rel=1e-12)
    assert out["rel_l1"] == pytest.approx(1 - c, rel=1e-12)
    assert out["rel_rmse"] == pytest.approx((1 - c) * math.sqrt(np.mean(r * r)) / np.mean(r), rel=1e-12)
    assert out["max_abs_error"] == pytest.approx((1 - c) * r.max(), rel=1e-12)
    assert out["mean_signed_error"] == pytest.approx(c - 1, rel=1e-12)
    D = r.max()
    assert out["parameters"]["data_range"] == D
    assert out["psnr"] == pytest.approx(10 * math.log10(D * D / ((1 - c) ** 2 * np.mean(r * r))), rel=1e-12)
    assert out["delta_e_mean"] > 0 and out["delta_e_p95"] >= out["delta_e_mean"]
    # A larger error reads larger.
    assert compare_maps(0.8 * pattern, pattern)["delta_e_mean"] > out["delta_e_mean"]


def test_ssim_of_a_constant_scale_of_a_flat_map():
    """Flat maps: every window has zero variance, so SSIM = (2 c a^2 + C1) / ((1 + c^2) a^2 + C1), C1 = (K1 a)^2."""
    a, c = 0.85, 0.7
    r = np.full((16, 16), a)
    out = compare_maps(c * r, r)
    C1 = (metrics.SSIM_K1 * a) ** 2
    assert out["ssim"] == pytest.approx((2 * c * a * a + C1) / ((1 + c * c) * a * a + C1), rel=1e-12)


def test_ssim_uses_the_recorded_parameters(pattern):
    """The parameters block is what was used: skimage called with them gives the same number."""
    from skimage.metrics import structural_similarity
    m = np.roll(pattern, 1, axis=1)
    out = compare_maps(m, pattern)
    p = out["parameters"]["ssim"]
    ref = structural_similarity(pattern, m, data_range=out["parameters"]["data_range"], win_size=p["win_size"],
                                gaussian_weights=p["gaussian_weights"], use_sample_covariance=p["use_sample_covariance"],
                                K1=p["K1"], K2=p["K2"])
    assert p["win_size"] == 7 and out["ssim"] == pytest.approx(ref, rel=1e-12) and out["ssim"] < 1
    assert compare_maps(np.ones((5, 5)), np.ones((5, 5)))["parameters"]["ssim"]["win_size"] == 5


def test_spot_moved_by_one_pixel():
    """Background 1, a spot of 1+P at one pixel, moved one pixel in the map."""
    n_side, P = 20, 3.0
    r = np.ones((n_side, n_side))
    r[7, 9] += P
    m = np.roll(r, 1, axis=1)
    n = r.size
    out = compare_maps(m, r)
    assert out["captured_energy"] == pytest.approx(1.0, abs=1e-12)
    assert out["mean_signed_error"] == pytest.approx(0.0, abs=1e-15)
    assert out["rel_l1"] == pytest.approx(2 * P / r.sum(), rel=1e-12)
    assert out["max_abs_error"] == pytest.approx(P, rel=1e-12)
    assert out["rel_rmse"] == pytest.approx(math.sqrt(2 * P * P / n) / r.mean(), rel=1e-12)
    assert out["psnr"] == pytest.approx(10 * math.log10((1 + P) ** 2 / (2 * P * P / n)), rel=1e-12)
    # k = ceil(0.05 * 400) = 20 brightest: the spot and 19 of the 399 tied background pixels,
    # each tied one weighted f = 19/399, whatever the pixel order.
    k = 20
    assert out["mask_pixels"] == k
    f = (k - 1) / (n - 1)
    assert out["captured_energy_bright"] == pytest.approx((1 + (k - 1) + f * P) / (k + P), rel=1e-12)
    # The 20 dimmest: all tied background pixels at weight 20/399; one of them holds the moved spot.
    assert out["captured_energy_dark"] == pytest.approx((n - 1 + P) / (n - 1), rel=1e-12)


def test_cosine_moved_by_one_column():
    """r = a + b cos(2 pi j / n), m = r shifted one column: m - r = 2 b sin(pi/n) sin(2 pi (j - 1/2) / n), so
    rel_rmse = sqrt(2) b sin(pi/n) / a, rel_l1 = 4 b / (n a) and max_abs = b sin(2 pi / n) (n a multiple of 4)."""
    n, a, b = 32, 1.0, 0.4
    col = a + b * np.cos(2 * np.pi * np.arange(n) / n)
    r = np.tile(col, (n, 1))
    m = np.roll(r, 1, axis=1)
    out = compare_maps(m, r)
    assert out["captured_energy"] == pytest.approx(1.0, abs=1e-12)
    assert out["rel_rmse"] == pytest.approx(math.sqrt(2) * b * math.sin(math.pi / n) / a, rel=1e-12)
    assert out["rel_l1"] == pytest.approx(4 * b / (n * a), rel=1e-12)
    assert out["max_abs_error"] == pytest.approx(b * math.sin(2 * math.pi / n), rel=1e-12)
    assert out["ssim"] < 1


def test_exact_plus_minus_sigma_noise():
    """A +-sigma checkerboard on a flat map: rel_rmse = rel_l1 = sigma / a, max = sigma, no net error."""
    a, sigma = 2.0, 0.05
    i, j = np.mgrid[0:16, 0:16]
    m = a + sigma * np.where((i + j) % 2 == 0, 1.0, -1.0)
    out = compare_maps(m, np.full((16, 16), a))
    assert out["rel_rmse"] == pytest.approx(sigma / a, rel=1e-12)
    assert out["rel_l1"] == pytest.approx(sigma / a, rel=1e-12)
    assert out["max_abs_error"] == pytest.approx(sigma, rel=1e-12)
    assert out["mean_signed_error"] == pytest.approx(0.0, abs=1e-15)
    assert out["captured_energy"] == pytest.approx(1.0, abs=1e-15)


def test_gaussian_noise_of_known_size(rng):
    """m = r + N(0, sigma^2) on 128^2 pixels.  Statistical tolerances, 4 standard deviations of each estimate:
    the sample RMS has relative sd 1/sqrt(2n) (0.55%), the mean |Z| sqrt(1 - 2/pi)/sqrt(2/pi)/sqrt(n) (0.59%)."""
    n_side, a, sigma = 128, 1.0, 0.02
    n = n_side * n_side
    r = np.full((n_side, n_side), a)
    m = r + sigma * rng.standard_normal(r.shape)
    out = compare_maps(m, r)
    assert out["rel_rmse"] == pytest.approx(sigma / a, rel=4 / math.sqrt(2 * n))
    assert out["rel_l1"] == pytest.approx(math.sqrt(2 / math.pi) * sigma / a, rel=4 * 0.755 / math.sqrt(n))
    assert abs(out["mean_signed_error"]) < 4 * sigma / (a * math.sqrt(n))
    assert abs(out["captured_energy"] - 1) < 4 * sigma / (a * math.sqrt(n))
    assert out["psnr"] == pytest.approx(20 * math.log10(a / sigma), abs=20 * math.log10(1 + 4 / math.sqrt(2 * n)))


def test_pixels_within_noise_counts_exactly():
    """|m - r| of 0, 2, 3 and 3.5 sigma (exact in binary): 3 of 4 pixels are within 3 sigma."""
    sigma = 0.25
    m = np.ones((2, 2))
    r = m + sigma * np.array([[0.0, 2.0], [3.0, 3.5]])
    out = compare_maps(m, r, r_stderr=np.full((2, 2), sigma))
    assert out["pixels_within_noise"] == 0.75
    assert out["noise_rel_rmse"] == pytest.approx(sigma / r.mean(), rel=1e-12)


def test_noise_awareness_on_a_noisy_reference(rng):
    """A perfect method against a reference with Gaussian noise sigma: the noise floor explains rel_rmse
    (flagged noise-dominated) and 99.73% of pixels agree within 3 sigma (binomial tolerance +-0.002, 5 sd);
    a method 5% too dark is not flagged (its error is 25 times the noise floor)."""
    n_side, sigma = 128, 0.002
    y, x = np.mgrid[0:n_side, 0:n_side] / n_side
    truth = 1.0 + 0.3 * np.sin(2 * np.pi * 2 * x) * np.sin(2 * np.pi * 3 * y)
    ref = truth + sigma * rng.standard_normal(truth.shape)
    se = np.full(truth.shape, sigma)
    out = compare_maps(truth, ref, r_stderr=se)
    assert out["noise_rel_rmse"] == pytest.approx(sigma / ref.mean(), rel=1e-12)
    assert out["rel_rmse"] == pytest.approx(out["noise_rel_rmse"], rel=0.03)
    assert out["pixels_within_noise"] == pytest.approx(0.9973, abs=0.002)
    for k in ("rel_rmse", "rel_l1", "psnr", "max_abs_error", "mean_signed_error", "captured_energy"):
        assert k in out["noise_dominated"], k
    biased = compare_maps(0.95 * truth, ref, r_stderr=se)
    for k in ("rel_rmse", "rel_l1", "psnr", "mean_signed_error", "captured_energy", "captured_energy_bright"):
        assert k not in biased["noise_dominated"], k
    assert biased["pixels_within_noise"] < 0.01


def test_bright_and_dark_sets_come_from_the_mask_map(pattern, rng):
    """Without ties the sets are the plain top/bottom k = ceil(0.05 n); a mask map replaces the reference's
    choice (the mask -r turns the brightest set into the dimmest)."""
    m = pattern * (1 + 0.1 * rng.standard_normal(pattern.shape))
    k = math.ceil(0.05 * pattern.size)
    order = np.argsort(pattern.ravel())
    top, bottom = order[-k:], order[:k]
    out = compare_maps(m, pattern)
    assert out["captured_energy_bright"] == pytest.approx(m.ravel()[top].sum() / pattern.ravel()[top].sum(), rel=1e-12)
    assert out["captured_energy_dark"] == pytest.approx(m.ravel()[bottom].sum() / pattern.ravel()[bottom].sum(), rel=1e-12)
    flipped = compare_maps(m, pattern, mask=-pattern, mask_source="negated")
    assert flipped["captured_energy_bright"] == pytest.approx(out["captured_energy_dark"], rel=1e-12)
    assert flipped["parameters"]["bright_dark"]["mask_source"] == "negated"


def test_mask_size_is_the_exact_ceiling():
    """ceil(0.05 * 300) is 15 (0.05 * 300 is 15.000000000000002 in floating point)."""
    w = metrics.extreme_weights(np.arange(300.0).reshape(15, 20))
    assert w.sum() == 15 and np.all(w.ravel()[-15:] == 1) and np.all(w.ravel()[:-15] == 0)


def test_delta_e_of_grey_floors_by_hand():
    """On a neutral floor (albedo 1, white sun) a lit pixel is grey: L* = 116 f(Y) - 16 with Y the exposed
    irradiance, a* = b* = 0 (to ~0.01, the sRGB white point's rounding), and CIEDE2000 reduces to
    |dL| / S_L, S_L = 1 + 0.015 (Lbar - 50)^2 / sqrt(20 + (Lbar - 50)^2).  Tolerance 2e-3."""
    def lstar(Y):
        return 116 * Y ** (1 / 3) - 16 if Y > (6 / 29) ** 3 else Y * (29 / 3) ** 3

    exposure = 0.5
    for Em, Er in ((1.0, 0.8), (0.3, 0.35), (2.5, 2.0)):
        L1, L2 = lstar(exposure * Em), lstar(exposure * Er)
        Lb = 0.5 * (L1 + L2)
        expected = abs(L1 - L2) / (1 + 0.015 * (Lb - 50) ** 2 / math.sqrt(20 + (Lb - 50) ** 2))
        got = metrics.delta_e_map(np.full((1, 1), Em), np.full((1, 1), Er), exposure, albedo=(1.0, 1.0, 1.0),
                                  sun_rgb=(1.0, 1.0, 1.0))
        assert float(got[0, 0]) == pytest.approx(expected, abs=2e-3)


def test_delta_e_is_computed_on_the_recorded_floor(pattern):
    """delta_e_* are the mean and 95th percentile of the per-pixel CIEDE2000 on the recorded floor and exposure."""
    m = 1.1 * pattern
    out = compare_maps(m, pattern)
    p = out["parameters"]["delta_e"]
    assert p["exposure"] == pytest.approx(0.5 / pattern.mean(), rel=1e-12)
    dE = metrics.delta_e_map(m, pattern, p["exposure"])
    assert out["delta_e_mean"] == pytest.approx(dE.mean(), rel=1e-12)
    assert out["delta_e_p95"] == pytest.approx(np.percentile(dE, 95), rel=1e-12)
    albedo = metrics.pool_floor(pattern.shape)
    assert albedo.shape == (32, 32, 3) and len(np.unique(albedo.reshape(-1, 3), axis=0)) == 3  # two tiles, grout


def test_difference_image_is_map_minus_reference(pattern):
    m = pattern + 0.25
    assert np.array_equal(metrics.difference(m, pattern), m - pattern)


@pytest.mark.parametrize("m, r, words", [
    (np.ones((4, 4)), np.ones((4, 5)), "4x4"),
    (np.full((4, 4), np.nan), np.ones((4, 4)), "NaN"),
    (np.ones((4, 4)), np.zeros((4, 4)), "no light"),
])
def test_bad_input_is_an_input_error(m, r, words):
    with pytest.raises(InputError, match=words):
        compare_maps(m, r)


def test_dark_set_without_light_reads_none():
    """A reference whose dimmest 5% are black leaves captured_energy_dark undefined: None, not a division by 0."""
    r = np.ones((10, 10))
    r[0, :] = 0.0
    out = compare_maps(r * 0.5, r)
    assert out["captured_energy_dark"] is None and out["captured_energy"] == pytest.approx(0.5)


def test_firefly_measures(pattern):
    """A map with one pixel at 5x the reference's peak: the peak ratio reads 5, the light fraction is that
    pixel's share of the map's light; nothing above 2x the reference's peak reads 0; a dark map reads None."""
    r = pattern
    assert compare_maps(r, r)["firefly_peak_ratio"] == pytest.approx(1.0, abs=1e-12)
    assert compare_maps(r, r)["firefly_light_fraction"] == 0.0
    m = r.copy()
    m[3, 4] = 5 * r.max()
    m[5, 6] = 1.9 * r.max()          # bright, but below 2x the reference's peak: not a firefly
    out = compare_maps(m, r)
    assert out["firefly_peak_ratio"] == pytest.approx(5.0, rel=1e-12)
    assert out["firefly_light_fraction"] == pytest.approx(m[3, 4] / m.sum(), rel=1e-12)
    assert out["parameters"]["firefly"]["factor"] == metrics.FIREFLY_FACTOR == 2.0
    assert compare_maps(np.zeros_like(r), r)["firefly_light_fraction"] is None
