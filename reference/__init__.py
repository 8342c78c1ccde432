"""The ground truth of a caustics scene: Mitsuba 3 particle tracing, or the noise-free map.

Public API (what the experiment runner and ``caustics reference`` call)::

    from reference import get_reference, load_reference, ReferenceResult

    ref = get_reference(scene, estimator="photon", spp=1024, seed=0,
                        target_rel_stderr=None, target_of="pixels", passes=16,
                        mesh_density=None, variant=None, cache=True,
                        progress=True, estimate_bias=False)
    ref.mean      # float64 [i, j] (i = y index, row 0 at y = 0), units of E_perp
    ref.stderr    # its Monte Carlo standard error, same shape (K - 1 = ref.dof degrees of freedom)
    ref.attributes  # the EXR header (str -> str): scene, estimator, samples, seed, variant, ...
    ref.write("MAP.exr")      # channels Y and Y_stderr, as `caustics reference` writes them

    nf = get_reference(scene, estimator="stratified", supersample=16, target_rel_stderr=1e-3)
    nf.error      # its per-pixel error bound (nf.stderr is None, nf.dof inf), nf.flags the model checks
    nf.write("NF.exr")        # channels Y and Y_error

    ref = load_reference("MAP.exr")   # a reference file; bad or damaged file -> InputError

Every estimator returns a :class:`ReferenceResult` (:mod:`reference.result`).

``get_reference`` arguments

``scene``             a :class:`caustics.scene.Scene`.
``estimator``         ``'photon'`` (default: the periodic Dr.Jit photon loop over the Mitsuba
                      scene, several times cheaper for the same noise, see reference/README.md)
                      or ``'ptracer'`` (Mitsuba's own particle tracer, the named ground truth).
                      Where ``ptracer`` cannot work (a pinhole fov beyond 150 degrees in very
                      shallow water) the photon loop runs and ``attributes['estimator_fallback']``
                      says why; ``photon`` on ``scalar_rgb`` falls back to ``ptracer`` likewise.
                      ``'stratified'``: the noise-free map of the continuous surface
                      (:func:`reference.stratified.noise_free_reference`), refined from
                      ``supersample`` until converged; it takes only ``supersample``,
                      ``target_rel_stderr`` (its error bound per pixel over the tile mean,
                      default 1e-3) and ``tolerance`` (the same, absolute: a scalar or a map),
                      and is not cached (it is deterministic and computed in seconds).
``spp``               samples per pixel over all passes (photons per pixel for ``photon``);
                      default 1024, or with a target the budget, default 65536.
``seed``              base seed (default 0); pass ``k`` uses seeds hashed from (seed, k).
``target_rel_stderr`` stop once the relative standard error of ``target_of`` (``'pixels'``, the
                      default: RMS per-pixel stderr / tile mean; ``'tile'``: the tile mean, which
                      for the photon loop is nearly exact from the first pass) is below it.
``passes``            independent passes, at least 16 (the error bars come from their spread).
``mesh_density``      water-mesh vertices per tile edge; default max(4 x resolution, 128 per
                      shortest wavelength) (:func:`reference.mitsuba_scene.default_mesh_density`).
``variant``           Mitsuba variant; default cuda_ad_mono > llvm_ad_mono > scalar_rgb.
``cache``             look up / store the result in the reference cache (``$CAUSTICS_CACHE``
                      or ``<repo>/.cache/references``), checkpointing finished passes.
``estimate_bias``     also render at twice the mesh density with the same seeds and record the
                      paired difference (the discretisation-bias estimate) in the header.

All bad input raises :class:`caustics.errors.InputError`.
"""
from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np

from caustics.errors import InputError
from caustics.scene import Scene

from .result import ReferenceResult

DEFAULT_SPP = 1024
DEFAULT_TARGET_BUDGET = 65536
DEFAULT_ESTIMATOR = "photon"
#: The noise-free estimator (no Mitsuba): :func:`reference.stratified.noise_free_reference`.
NOISE_FREE_ESTIMATOR = "stratified"

__all__ = ["get_reference", "load_reference", "ReferenceResult", "DEFAULT_SPP", "DEFAULT_ESTIMATOR",
           "NOISE_FREE_ESTIMATOR"]


def _result_from_map(cm, path=None, from_cache=False) -> ReferenceResult:
    a = cm.attributes
    try:
        bias = json.loads(a["discretisation_bias"]) if "discretisation_bias" in a else None
        return ReferenceResult(mean=cm.channels["Y"], stderr=cm.channels["Y_stderr"], attributes=dict(a),
                               estimator=a.get("estimator", "?"), samples=int(a.get("samples_per_pixel", 0)),
                               passes=int(a.get("passes", 0)), seed=int(a.get("seed", 0)),
                               variant=a.get("variant", "?"), mesh_density=int(a.get("mesh_density", 0)),
                               from_cache=from_cache, path=path, bias=bias)
    except (ValueError, KeyError) as e:
        raise InputError(f"reference '{path}': malformed header ({e})")


def load_reference(path) -> ReferenceResult:
    """A reference EXR (``Y`` and ``Y_stderr``); unreadable, incomplete or damaged -> InputError."""
    from .cache import read_reference_file
    return _result_from_map(read_reference_file(path), Path(path))


def resolve_estimator(scene: Scene, estimator: str, variant: str, mesh_density: int | None) -> tuple[str, str | None]:
    """The estimator that will run, and why it differs from the one asked for (None if it does not)."""
    from . import mitsuba_scene, variants
    from .estimators import ESTIMATORS
    if estimator not in ESTIMATORS:
        raise InputError(f"--estimator: unknown '{estimator}' (known: {', '.join(ESTIMATORS)})")
    vectorized = variants.is_vectorized(variant)
    if estimator == "ptracer":
        ok, fov = mitsuba_scene.ptracer_feasible(scene, mesh_density)
        if not ok:
            if not vectorized:
                raise InputError(f"scene: the water is too shallow for ptracer (fov {fov:.1f} deg) and the photon "
                                 f"loop needs a vectorised variant, not '{variant}'")
            return "photon", (f"ptracer's in-water pinhole would need a {fov:.1f} degree field of view "
                              f"(> {mitsuba_scene.MAX_FOV_DEG:g}): water too shallow; used the photon loop")
        return "ptracer", None
    if not vectorized:
        ok, fov = mitsuba_scene.ptracer_feasible(scene, mesh_density)
        if not ok:
            raise InputError(f"--estimator photon needs a vectorised variant, not '{variant}', and the water is "
                             f"too shallow for ptracer (fov {fov:.1f} deg)")
        return "ptracer", f"the photon loop needs a vectorised variant, not '{variant}'; used ptracer"
    return "photon", None


def reference_key_fields(scene: Scene, estimator: str, mesh_density: int, spp: int, passes: int,
                         target: float | None, target_of: str, seed: int, variant: str,
                         estimate_bias: bool, companion_density: int | None = None) -> dict:
    from .estimators import ALGORITHM_VERSION
    from .variants import mitsuba_version
    return {"scene_id": scene.identity(), "estimator": estimator, "estimator_version": ALGORITHM_VERSION[estimator],
            "mesh_density": int(mesh_density), "spp": int(spp), "passes": int(passes),
            "target_rel_stderr": target, "target_of": target_of if target is not None else None,
            "seed": int(seed), "mitsuba": mitsuba_version(), "variant": variant, "bias_check": bool(estimate_bias),
            "companion_density": companion_density}


def get_reference(scene: Scene, estimator: str = DEFAULT_ESTIMATOR, spp: int | None = None, seed: int | None = None,
                  target_rel_stderr: float | None = None, target_of: str | None = None, passes: int | None = None,
                  mesh_density: int | None = None, variant: str | None = None, cache: bool = True,
                  progress: bool = True, estimate_bias: bool = False, cache_dir: Path | None = None,
                  mesh_extrapolation: bool = True, supersample: int | None = None,
                  tolerance=None) -> ReferenceResult:
    """The reference caustic map of ``scene`` (see the module docstring for the arguments).

    ``seed``, ``target_of`` and ``passes`` left None mean 0, ``'pixels'`` and 16; the
    noise-free estimator refuses any Mitsuba setting given.
    """
    from caustics.provenance import map_attributes
    from . import cache as cache_mod, estimators, mitsuba_scene, progressive, variants

    if not isinstance(scene, Scene):
        raise InputError(f"scene: expected a caustics.scene.Scene, got {type(scene).__name__}")
    if estimator == NOISE_FREE_ESTIMATOR:
        inapplicable = [name for name, given in (
            ("--spp", spp is not None), ("--seed", seed is not None), ("--passes", passes is not None),
            ("--target-of", target_of is not None), ("--mesh-density", mesh_density is not None),
            ("--variant", variant is not None), ("--bias-check", estimate_bias),
            ("--no-mesh-extrapolation", not mesh_extrapolation)) if given]
        if inapplicable:
            raise InputError(f"{inapplicable[0]}: does not apply to --estimator {NOISE_FREE_ESTIMATOR} "
                             "(a deterministic map of the continuous surface)")
        return _noise_free(scene, supersample, target_rel_stderr, tolerance)
    if supersample is not None:
        raise InputError(f"--supersample: only with --estimator {NOISE_FREE_ESTIMATOR}")
    if tolerance is not None:
        raise InputError(f"tolerance: only with estimator '{NOISE_FREE_ESTIMATOR}'")
    seed = 0 if seed is None else seed
    passes = 16 if passes is None else passes
    target_of = "pixels" if target_of is None else target_of
    if spp is None:
        spp = DEFAULT_SPP if target_rel_stderr is None else DEFAULT_TARGET_BUDGET
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise InputError(f"--seed: must be a non-negative integer, got {seed!r}")
    progressive.validate(spp, passes, target_rel_stderr, target_of)
    if mesh_density is not None:
        mesh_density = mitsuba_scene.check_mesh_density(scene, mesh_density)
    elif mitsuba_scene.default_mesh_density(scene) > mitsuba_scene.MAX_MESH_DENSITY:
        raise InputError(f"surface.resolution: {scene.resolution}^2 needs a reference water mesh of "
                         f"{mitsuba_scene.default_mesh_density(scene)} vertices per edge (4 per texel, 128 per "
                         f"shortest wave), above the {mitsuba_scene.MAX_MESH_DENSITY} the reference supports")
    if estimator not in estimators.ESTIMATORS:
        raise InputError(f"--estimator: unknown '{estimator}' (known: {', '.join((*estimators.ESTIMATORS, NOISE_FREE_ESTIMATOR))})")
    choice = variants.select_variant(variant)
    used, fallback = resolve_estimator(scene, estimator, choice.variant, mesh_density)
    m = mesh_density or mitsuba_scene.default_mesh_density(scene)
    if estimate_bias:
        mitsuba_scene.check_mesh_density(scene, 2 * m)
    m_c = mitsuba_scene.companion_density(scene, m) if mesh_extrapolation else None
    fields = reference_key_fields(scene, used, m, spp, passes, target_rel_stderr, target_of, seed,
                                  choice.variant, estimate_bias, m_c)
    key = cache_mod.cache_key(fields)
    folder = Path(cache_dir) if cache_dir is not None else None
    store = cache and cache_mod.check_cache_dir(folder)
    if cache:
        cm = cache_mod.load(key, folder)
        if cm is not None:
            return _result_from_map(cm, cache_mod.path_for(key, folder), from_cache=True)

    est = estimators.make(used, scene, m, choice.variant)
    paired = estimators.make(used, scene, 2 * m, choice.variant) if estimate_bias else None
    companion = estimators.make(used, scene, m_c, choice.variant) if m_c else None
    t0 = time.perf_counter()
    pr = progressive.render(est, spp, seed, passes, target_rel_stderr, target_of,
                            checkpoint=cache_mod.checkpoint_path(key, folder) if store else None, key=key,
                            progress=progress, paired=paired, companion=companion)
    wall = time.perf_counter() - t0
    floor = stderr_floor(scene, pr.samples, pr.passes)
    # Stored as float32; return exactly what a later cache hit will return.
    mean = pr.mean.astype(np.float32).astype(np.float64)
    stderr = np.maximum(pr.stderr, floor).astype(np.float32).astype(np.float64)
    extra = {
        "method": "reference",
        "estimator": used,
        "estimator_requested": estimator,
        "samples_per_pixel": str(pr.samples),
        "passes": str(pr.passes),
        "pass_spp": pr.pass_spp,
        "seed": str(seed),
        "stderr_dof": str(pr.passes - 1),
        "target_rel_stderr": "none" if target_rel_stderr is None else repr(float(target_rel_stderr)),
        "target_of": target_of if target_rel_stderr is not None else "none",
        "stopped_by": pr.stopped_by,
        "tile_mean": repr(pr.tile_mean),
        "tile_stderr": repr(pr.tile_stderr),
        "rel_stderr_tile": repr(pr.rel_stderr_tile),
        "rel_stderr_pixels": repr(pr.rel_stderr_pixels),
        "render_seconds": f"{pr.seconds:.3f}",
        "mitsuba_version": variants.mitsuba_version(),
        "units": "irradiance / E_perp (sun normal irradiance)",
        "Y_stderr": "standard error of Y from the spread of the passes (each pass extrapolated to the "
                    "continuous surface when mesh_extrapolation is on, so it covers the correction's noise), "
                    "at least stderr_floor",
        "stderr_floor": repr(floor),
        "mesh_extrapolation": json.dumps(_extrapolation_summary(pr, m, stderr) if m_c else
                                         {"on": False, "why": "turned off" if not mesh_extrapolation else
                                          "no coarser mesh of a valid density"}, sort_keys=True),
    }
    extra.update(choice.attributes())
    extra.update(est.attributes())
    if est.lost:
        extra["photons_lost"] = est.lost
    if fallback:
        extra["estimator_fallback"] = fallback
    bias = None
    if paired is not None:
        bias = _bias_summary(pr, m)
        extra["discretisation_bias"] = bias
    extra["reference_key_fields"] = fields
    attrs = {k: (v if isinstance(v, str) else json.dumps(v, sort_keys=True))
             for k, v in map_attributes(scene, extra).items()}
    path = None
    if store:
        path = cache_mod.store(key, mean, stderr, attrs, folder)
        attrs["cache_key"] = key
        attrs["data_sha256"] = cache_mod.data_digest(mean, stderr)
        cache_mod.checkpoint_path(key, folder).unlink(missing_ok=True)
    return ReferenceResult(mean=mean, stderr=stderr, attributes=attrs, estimator=used, samples=pr.samples,
                           passes=pr.passes, seed=seed, variant=choice.variant, mesh_density=m,
                           from_cache=False, path=path, seconds=wall, bias=bias)


def _noise_free(scene: Scene, supersample: int | None, target: float | None, tolerance) -> ReferenceResult:
    from .stratified import noise_free_reference
    s = 16 if supersample is None else supersample
    if isinstance(s, bool) or not isinstance(s, (int, np.integer)) or not 1 <= s <= 4096:
        raise InputError(f"--supersample: must be an integer from 1 to 4096, got {supersample!r}")
    if target is not None and not (isinstance(target, (int, float)) and math.isfinite(target) and 0 < target < 1):
        raise InputError(f"--target-error: must be a number in (0, 1) for the noise-free estimator, got {target!r}")
    return noise_free_reference(scene, int(s), target_rel_error=target, tolerance=tolerance)


def stderr_floor(scene: Scene, samples: int, passes: int) -> float:
    """The smallest standard error a pixel may claim: that of one photon flipping in or out of it.

    Along a wave that varies in one direction the lattice can hand a pixel exactly the
    same photons in every pass, so its sample variance is 0 although its value is not
    exact.  If a photon of weight ``w`` (one pass's ``cos(zenith) / pass_spp``, T <= 1)
    changed pixels with a probability too small to be seen in K passes (below ~3/K,
    the rule of three), the standard error of the mean would be up to
    ``w * sqrt(3) / K``, i.e. ``sqrt(3) * cos(zenith) / samples`` in all.
    """
    return math.sqrt(3.0) * math.cos(math.radians(scene.light.zenith)) / max(int(samples), 1)


def _extrapolation_summary(pr, m: int, stderr: np.ndarray) -> dict:
    """How far the extrapolation moved the map: the raw mesh's estimated bias."""
    e = pr.extrapolation
    c, mu = e["correction"], pr.tile_mean
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.abs(c) / np.where(stderr > 0, stderr, np.inf)
    return {"on": True, "density": int(m), "companion_density": e["companion_density"],
            "factor": e["factor"], "order": 2,
            "raw_bias_pixel_rel_rms": float(np.sqrt(np.mean(c * c))) / mu,
            "raw_bias_pixel_rel_max": float(np.max(np.abs(c))) / mu,
            "raw_bias_tile_rel": float(np.mean(c)) / mu,
            "raw_bias_over_stderr_max": float(np.max(z)),
            "residual": "the mesh lattice's aliasing: second order, not removed by the extrapolation, measured at "
                        "0.3-0.4 of the correction (reference/README.md); the estimate of the raw mesh's bias is the "
                        "correction itself (raw = this map - correction)"}


def _bias_summary(pr, m: int) -> dict:
    """The paired difference (this density - twice it), relative to the tile mean."""
    p = pr.paired
    mu = pr.tile_mean
    d, sd = p["diff_mean"], p["diff_stderr"]
    rms = float(np.sqrt(np.mean(d * d)))
    noise = float(np.sqrt(np.mean(sd * sd)))
    return {
        "density": int(m), "check_density": int(2 * m),
        "tile_mean_rel": p["tile_diff"] / mu, "tile_mean_rel_stderr": p["tile_diff_stderr"] / mu,
        "pixel_rel_rms": rms / mu, "pixel_noise_rel_rms": noise / mu,
        "pixel_bias_rel_rms": math.sqrt(max(rms * rms - noise * noise, 0.0)) / mu,
        "note": "difference of this map and the same passes at twice the mesh density (same seeds); at second "
                "order the bias of this density is about 4/3 of it",
    }
