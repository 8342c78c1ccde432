"""Accuracy of a method's caustic map ``m`` against a reference ``r`` (CONTRACT.md ``compare``).

All maps are arrays ``[i, j]`` (``i`` the y index) in units of ``E_perp``, taken in
float64.  Sums and means run over all ``n`` pixels.  :func:`compare_maps` returns
every metric under the JSON key CONTRACT.md fixes; the definitions:

``captured_energy``
    ``sum(m) / sum(r)``; ``1 - captured_energy`` is the method's underestimation.
``captured_energy_bright`` / ``captured_energy_dark``
    The same ratio over the ``k = ceil(0.05 * n)`` brightest / dimmest pixels of the
    mask map (the reference, or a noise-free map given as ``mask``).  Where pixels
    tied at the k-th value straddle the cut, each tied pixel enters with the weight
    ``(k - pixels strictly beyond the cut) / tied pixels``: both sums are then the
    average over every way of breaking the tie, and the selection never depends on
    pixel order.  Without a straddling tie this is the plain top-k / bottom-k.
    ``None`` where the reference's pixels of the set sum to 0.
``rel_l1``
    ``sum|m - r| / sum|r|``.
``rel_rmse``
    ``sqrt(mean((m - r)^2)) / mean(r)``.
``max_abs_error``
    ``max|m - r|`` (units of ``E_perp``).
``mean_signed_error``
    ``mean(m - r) / mean(r)`` (``captured_energy - 1``; negative: the method is darker).
``psnr``
    ``10 log10(data_range^2 / mean((m - r)^2))`` by ``skimage.metrics.peak_signal_noise_ratio``
    with ``data_range = max(r)`` unless given (irradiance starts at 0, so the peak is
    the range).  ``None`` (JSON ``null``) when the maps are identical (infinite PSNR).
``ssim``
    ``skimage.metrics.structural_similarity(r, m)`` with the same ``data_range``, a
    uniform ``7 x 7`` window (``gaussian_weights=False``, sample covariance,
    ``K1 = 0.01``, ``K2 = 0.03``), the mean over the windows that fit inside the map
    (no periodic wrap).  A map smaller than 7 uses the largest odd window that fits;
    ``None`` below 3 pixels.
``delta_e_mean`` / ``delta_e_p95``
    Both maps light the same procedurally textured pool floor (:func:`pool_floor`):
    linear sRGB radiance ``exposure * sun_rgb * albedo * E`` with
    ``exposure = 0.5 / mean(r)`` unless given (the reference's mean lit floor at half
    the albedo); converted with colour-science (``RGB_to_XYZ`` from linear sRGB,
    ``XYZ_to_Lab`` against the sRGB white point D65, no clipping: highlights keep
    their error) and compared per pixel by CIEDE2000 (``colour.delta_E``,
    ``method='CIE 2000'``); the mean and the 95th percentile (``numpy.percentile``,
    linear interpolation).
``firefly_peak_ratio``
    ``max(m) / max(r)``: the map's brightest pixel over the reference's (1 for a map
    whose peak is right; a method that puts a fold's light into one pixel reads >> 1).
``firefly_light_fraction``
    ``sum(m[m > FIREFLY_FACTOR * max(r)]) / sum(m)`` with ``FIREFLY_FACTOR = 2``: the
    fraction of the map's light in pixels brighter than twice the reference's brightest
    pixel, light that no pixel of the truth holds (0 where there are none; ``None``
    for a map without light).
``noise_rel_rmse`` / ``pixels_within_noise`` (when the reference has ``Y_stderr``, else ``None``)
    ``sqrt(mean(stderr^2)) / mean(r)``: the ``rel_rmse`` a perfect method would show
    against this reference, its noise alone; and the fraction of pixels with
    ``|m - r| <= 3 * stderr``.

Noise awareness (only with ``Y_stderr``): ``noise_floor`` gives, per metric, what
the reference's noise alone would make it read for a method equal to the truth,
and ``noise_dominated`` lists the metrics whose deviation from perfect is at most
twice that floor, which are then not evidence of method error.  The floors
(``sigma`` = ``Y_stderr``, Gaussian): captured energies and ``mean_signed_error``:
``sqrt(2/pi) * sqrt(sum sigma^2) / sum r`` over the pixels concerned (the expected
``|deviation|``); ``rel_l1``: ``sqrt(2/pi) * sum sigma / sum r``; ``rel_rmse``:
``noise_rel_rmse``; ``max_abs_error``: ``max(sigma) * sqrt(2 ln(2 n))`` (a bound on
the expected largest of ``n`` half-normal deviates); ``psnr``: the PSNR of an MSE of
``mean(sigma^2)``, dominated when the MSE is at most 4 times that (the same rule
in squared units); ``ssim`` and ``delta_e_*``: the metric between ``r`` and ``r``
plus one seeded Gaussian draw of ``sigma`` (seed in ``parameters``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from fractions import Fraction

import numpy as np

from .errors import InputError

BRIGHT_DARK_FRACTION = 0.05
SSIM_WINDOW = 7
SSIM_K1, SSIM_K2 = 0.01, 0.03
WITHIN_NOISE_SIGMAS = 3.0
DOMINANCE_FACTOR = 2.0
NOISE_SIM_SEED = 0
DELTA_E_PERCENTILE = 95.0
EXPOSURE_MEAN_LEVEL = 0.5          # the reference's mean maps to this linear level times the albedo
FIREFLY_FACTOR = 2.0               # a firefly pixel is brighter than this times the reference's brightest

# The pool floor: square tiles in two blues with light grout lines, in map units.
SUN_RGB = (1.0, 0.97, 0.90)        # linear sRGB, a warm white
TILES_PER_EDGE = 8
GROUT_FRACTION = 0.15              # of a tile's edge
TILE_RGB = ((0.25, 0.55, 0.65), (0.18, 0.42, 0.58))
GROUT_RGB = (0.70, 0.70, 0.66)


def _as_map(a, name: str) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64)
    if a.ndim != 2:
        raise InputError(f"{name}: expected a 2-D map, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise InputError(f"{name}: {int(np.count_nonzero(~np.isfinite(a)))} pixels are NaN or infinite")
    return a


def difference(m, r) -> np.ndarray:
    """The signed difference image ``m - r`` (positive where the method is brighter)."""
    return np.asarray(m, dtype=np.float64) - np.asarray(r, dtype=np.float64)


def extreme_weights(values, fraction: float = BRIGHT_DARK_FRACTION, brightest: bool = True) -> np.ndarray:
    """Per-pixel weights in [0, 1] selecting the ``ceil(fraction * n)`` brightest (or dimmest) pixels.

    Pixels strictly beyond the k-th value get 1; those tied at it share the rest
    equally (see the module docstring); the weights sum to exactly ``k``.
    """
    v = np.asarray(values, dtype=np.float64)
    n = v.size
    k = max(1, math.ceil(Fraction(str(fraction)) * n))   # exact: ceil(0.05 * 300) is 15, not 16
    flat = v.ravel() if brightest else -v.ravel()
    cut = np.partition(flat, n - k)[n - k]           # the k-th largest
    beyond = flat > cut
    tied = flat == cut
    w = beyond.astype(np.float64)
    w[tied] = (k - np.count_nonzero(beyond)) / np.count_nonzero(tied)
    return w.reshape(v.shape)


def captured_energy(m, r, weights=None) -> float | None:
    """``sum(w * m) / sum(w * r)`` (``w = 1`` by default); ``None`` where the reference has no light there."""
    w = 1.0 if weights is None else weights
    den = float(np.sum(w * r))
    return float(np.sum(w * m)) / den if den > 0 else None


def ssim_window(shape) -> int | None:
    """The SSIM window used for a map of ``shape``: 7, or the largest odd size that fits (None below 3)."""
    w = min(SSIM_WINDOW, min(shape))
    w -= (w + 1) % 2
    return w if w >= 3 else None


def ssim(m, r, data_range: float) -> float | None:
    from skimage.metrics import structural_similarity
    w = ssim_window(np.shape(r))
    if w is None or not data_range > 0:
        return None
    return float(structural_similarity(r, m, win_size=w, data_range=data_range, gaussian_weights=False,
                                       use_sample_covariance=True, K1=SSIM_K1, K2=SSIM_K2))


def firefly_peak_ratio(m, r) -> float:
    """``max(m) / max(r)`` (the reference carries light, so ``max(r) > 0``)."""
    return float(np.max(m)) / float(np.max(r))


def firefly_light_fraction(m, r, factor: float = FIREFLY_FACTOR) -> float | None:
    """Fraction of the map's light in pixels above ``factor x max(r)``; ``None`` where the map has no light."""
    total = float(np.sum(m))
    if not total > 0:
        return None
    return float(np.sum(m[m > factor * float(np.max(r))])) / total


def psnr(m, r, data_range: float) -> float | None:
    from skimage.metrics import peak_signal_noise_ratio
    if not data_range > 0 or np.array_equal(m, r):
        return None
    return float(peak_signal_noise_ratio(r, m, data_range=data_range))


# ---------------------------------------------------------------- the lit pool floor
def pool_floor(shape) -> np.ndarray:
    """Albedo (linear sRGB, ``[i, j, 3]``) of the procedural pool floor for a map of ``shape``.

    ``TILES_PER_EDGE`` square tiles per map edge in two alternating blues
    (checkerboard), with grout lines ``GROUT_FRACTION`` of a tile wide on each tile's
    low-x and low-y edges; a pixel takes the colour at its centre.
    """
    ni, nj = shape
    v = (np.arange(ni) + 0.5) / ni * TILES_PER_EDGE
    u = (np.arange(nj) + 0.5) / nj * TILES_PER_EDGE
    ti, fi = np.divmod(v, 1.0)
    tj, fj = np.divmod(u, 1.0)
    checker = ((ti[:, None] + tj[None, :]) % 2).astype(np.int64)
    tiles = np.asarray(TILE_RGB)[checker]
    grout = (fi[:, None] < GROUT_FRACTION) | (fj[None, :] < GROUT_FRACTION)
    return np.where(grout[..., None], np.asarray(GROUT_RGB), tiles)


def _srgb_white():
    import colour
    return colour.RGB_COLOURSPACES["sRGB"].whitepoint


def floor_lab(E, exposure: float, albedo=None, sun_rgb=SUN_RGB) -> np.ndarray:
    """CIE Lab (``[i, j, 3]``) of the pool floor lit by irradiance map ``E``."""
    import colour
    E = np.asarray(E, dtype=np.float64)
    albedo = pool_floor(E.shape) if albedo is None else np.broadcast_to(np.asarray(albedo, dtype=np.float64), E.shape + (3,))
    rgb = exposure * np.asarray(sun_rgb, dtype=np.float64) * albedo * E[..., None]
    cs = colour.RGB_COLOURSPACES["sRGB"]
    xyz = colour.RGB_to_XYZ(rgb, cs, apply_cctf_decoding=False)
    return colour.XYZ_to_Lab(xyz, cs.whitepoint)


def delta_e_map(m, r, exposure: float, albedo=None, sun_rgb=SUN_RGB) -> np.ndarray:
    """Per-pixel CIEDE2000 between the floor lit by ``m`` and by ``r``."""
    import colour
    return np.asarray(colour.delta_E(floor_lab(m, exposure, albedo, sun_rgb), floor_lab(r, exposure, albedo, sun_rgb),
                                     method="CIE 2000"))


def default_exposure(r) -> float:
    """``0.5 / mean(r)``: the reference's mean lit floor at half the albedo."""
    return EXPOSURE_MEAN_LEVEL / float(np.mean(r))


# ---------------------------------------------------------------- all together
@dataclass
class _Masks:
    bright: np.ndarray
    dark: np.ndarray
    source: str


def compare_maps(m, r, *, r_stderr=None, mask=None, mask_source: str | None = None,
                 data_range: float | None = None, exposure: float | None = None) -> dict:
    """Every metric of ``m`` against ``r`` as a JSON-ready dict (keys of CONTRACT.md; see the module docstring).

    ``r_stderr``: the reference's per-pixel standard error (``Y_stderr``).  ``mask``:
    the map whose brightest/dimmest pixels define the bright/dark sets (default
    ``r``); ``mask_source`` names it in ``parameters``.
    """
    m = _as_map(m, "map")
    r = _as_map(r, "reference")
    if m.shape != r.shape:
        raise InputError(f"map is {m.shape[0]}x{m.shape[1]} but reference is {r.shape[0]}x{r.shape[1]}")
    n = r.size
    if not np.sum(r) > 0:
        raise InputError("reference: carries no light (sum <= 0), relative metrics are undefined")
    mk = r if mask is None else _as_map(mask, "mask map")
    if mk.shape != r.shape:
        raise InputError(f"mask map is {mk.shape[0]}x{mk.shape[1]} but reference is {r.shape[0]}x{r.shape[1]}")
    masks = _Masks(extreme_weights(mk, brightest=True), extreme_weights(mk, brightest=False),
                   mask_source or ("reference" if mask is None else "mask map"))
    D = float(np.max(r)) if data_range is None else float(data_range)
    X = default_exposure(r) if exposure is None else float(exposure)
    d = m - r
    mean_r = float(np.mean(r))
    dE = delta_e_map(m, r, X)
    out = {
        "captured_energy": captured_energy(m, r),
        "captured_energy_bright": captured_energy(m, r, masks.bright),
        "captured_energy_dark": captured_energy(m, r, masks.dark),
        "rel_l1": float(np.sum(np.abs(d)) / np.sum(np.abs(r))),
        "rel_rmse": float(math.sqrt(np.mean(d * d)) / mean_r),
        "max_abs_error": float(np.max(np.abs(d))),
        "mean_signed_error": float(np.mean(d) / mean_r),
        "psnr": psnr(m, r, D),
        "ssim": ssim(m, r, D),
        "delta_e_mean": float(np.mean(dE)),
        "delta_e_p95": float(np.percentile(dE, DELTA_E_PERCENTILE)),
        "firefly_peak_ratio": firefly_peak_ratio(m, r),
        "firefly_light_fraction": firefly_light_fraction(m, r),
        "noise_rel_rmse": None,
        "pixels_within_noise": None,
        "noise_floor": None,
        "noise_dominated": [],
        "pixels": int(n),
        "mask_pixels": int(round(float(np.sum(masks.bright)))),
    }
    if r_stderr is not None:
        sig = _as_map(r_stderr, "reference Y_stderr")
        if sig.shape != r.shape:
            raise InputError(f"reference Y_stderr is {sig.shape} but Y is {r.shape}")
        if np.any(sig < 0):
            raise InputError("reference Y_stderr: negative standard errors")
        out["noise_rel_rmse"] = float(math.sqrt(np.mean(sig * sig)) / mean_r)
        out["pixels_within_noise"] = float(np.mean(np.abs(d) <= WITHIN_NOISE_SIGMAS * sig))
        floor, dominated = _noise_floor(m, r, sig, masks, D, X, out)
        out["noise_floor"] = floor
        out["noise_dominated"] = dominated
    out["parameters"] = {
        "data_range": D,
        "data_range_source": "max of reference" if data_range is None else "given",
        "ssim": {"implementation": "skimage.metrics.structural_similarity", "win_size": ssim_window(r.shape),
                 "gaussian_weights": False, "use_sample_covariance": True, "K1": SSIM_K1, "K2": SSIM_K2,
                 "boundary": "valid windows only (no wrap)"},
        "psnr": {"implementation": "skimage.metrics.peak_signal_noise_ratio", "null_when": "maps identical"},
        "bright_dark": {"fraction": BRIGHT_DARK_FRACTION, "pixels": out["mask_pixels"], "mask_source": masks.source,
                        "ties": "tied pixels at the cut share the remaining weight equally"},
        "delta_e": {"method": "CIE 2000 (colour.delta_E)", "percentile": DELTA_E_PERCENTILE,
                    "exposure": X, "exposure_source": "0.5 / mean(reference)" if exposure is None else "given",
                    "sun_rgb": list(SUN_RGB), "colourspace": "linear sRGB -> XYZ -> Lab (sRGB white point D65), no clipping",
                    "floor_texture": {"name": "pool tiles", "tiles_per_edge": TILES_PER_EDGE,
                                      "grout_fraction": GROUT_FRACTION, "tile_rgb": [list(c) for c in TILE_RGB],
                                      "grout_rgb": list(GROUT_RGB),
                                      "layout": "pixel (i, j), i the y index (file row n-1-i), samples "
                                                "u = 8 (j + 0.5) / n_x, v = 8 (i + 0.5) / n_y; tile (floor v, floor u) "
                                                "takes tile_rgb[(floor u + floor v) % 2], grout where frac(u) or "
                                                "frac(v) < grout_fraction"},
                    "white_point_xy": [float(v) for v in _srgb_white()]},
        "firefly": {"factor": FIREFLY_FACTOR, "peak_ratio": "max(map) / max(reference)",
                    "light_fraction": f"light of pixels above {FIREFLY_FACTOR:g} x max(reference) / light of the map"},
        "noise": {"within_sigmas": WITHIN_NOISE_SIGMAS, "dominated_when": f"deviation <= {DOMINANCE_FACTOR} x noise floor",
                  "simulation_seed": NOISE_SIM_SEED, "reference_has_stderr": r_stderr is not None},
    }
    return out


def _noise_floor(m, r, sig, masks: _Masks, D, X, out):
    """Per-metric noise floors and the list of metrics the reference's noise dominates."""
    c = math.sqrt(2.0 / math.pi)
    n = r.size

    def energy_floor(w):
        den = float(np.sum(w * r))
        return c * math.sqrt(float(np.sum((w * sig) ** 2))) / den if den > 0 else None

    ones = np.ones_like(r)
    floor = {
        "captured_energy": energy_floor(ones),
        "captured_energy_bright": energy_floor(masks.bright),
        "captured_energy_dark": energy_floor(masks.dark),
        "mean_signed_error": energy_floor(ones),
        "rel_l1": c * float(np.sum(sig)) / float(np.sum(np.abs(r))),
        "rel_rmse": out["noise_rel_rmse"],
        "max_abs_error": float(np.max(sig)) * math.sqrt(2.0 * math.log(2.0 * n)),
    }
    noise_mse = float(np.mean(sig * sig))
    floor["psnr"] = 10 * math.log10(D * D / noise_mse) if noise_mse > 0 and D > 0 else None
    noisy = r + np.random.default_rng(NOISE_SIM_SEED).standard_normal(r.shape) * sig
    s_sim = ssim(noisy, r, D)
    floor["ssim"] = None if s_sim is None else 1.0 - s_sim   # floor of the deviation 1 - ssim
    dE = delta_e_map(noisy, r, X)
    floor["delta_e_mean"] = float(np.mean(dE))
    floor["delta_e_p95"] = float(np.percentile(dE, DELTA_E_PERCENTILE))

    deviation = {k: None if out[k] is None else abs(out[k] - 1.0)
                 for k in ("captured_energy", "captured_energy_bright", "captured_energy_dark")}
    deviation.update({k: abs(out[k]) for k in ("mean_signed_error", "rel_l1", "rel_rmse", "max_abs_error",
                                                "delta_e_mean", "delta_e_p95")})
    deviation["ssim"] = None if out["ssim"] is None else 1.0 - out["ssim"]
    dominated = [k for k, dev in deviation.items()
                 if dev is not None and floor[k] is not None and dev <= DOMINANCE_FACTOR * floor[k]]
    mse = float(np.mean((m - r) ** 2))
    if floor["psnr"] is not None and mse <= DOMINANCE_FACTOR ** 2 * noise_mse:
        dominated.append("psnr")
    return floor, sorted(dominated)
