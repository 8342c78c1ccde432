"""``caustics reference SCENE.toml --out MAP.exr [--spp N] [--seed S] ...`` (CONTRACT.md).

``--estimator photon|ptracer`` (Mitsuba, channels ``Y`` and ``Y_stderr``) or ``stratified``
(the noise-free map of the continuous surface, channels ``Y`` and ``Y_error``, refined from
``--supersample`` until its error bound is below ``--target-error`` of the tile mean);
all through :func:`reference.get_reference`.
"""
from __future__ import annotations

import sys
import warnings

from caustics.errors import InputError


def add_arguments(p):
    p.add_argument("scene", help="scene file (TOML, see CONTRACT.md)")
    p.add_argument("--out", "-o", required=True, help="reference map to write (OpenEXR, channels Y and Y_stderr)")
    p.add_argument("--spp", default=None,
                   help="samples per pixel over all passes (photons per pixel for the photon loop); "
                        "default 1024, with --target-error the budget (default 65536)")
    p.add_argument("--seed", default=None, help="base seed (default 0); pass k uses seeds hashed from (seed, k)")
    p.add_argument("--estimator", default="photon",
                   help="photon (default: periodic Dr.Jit photon loop), ptracer (Mitsuba's particle tracer) or "
                        "stratified (the noise-free map of the continuous surface, no Mitsuba)")
    p.add_argument("--target-error", default=None,
                   help="stop at this relative standard error (e.g. 0.01) instead of spending --spp; with "
                        "--estimator stratified the per-pixel error bound over the tile mean (default 1e-3)")
    p.add_argument("--supersample", default=None,
                   help="with --estimator stratified: sub-beams per texel edge to start refining from (default 16)")
    p.add_argument("--target-of", default=None,
                   help="what --target-error applies to: pixels (RMS per-pixel standard error / tile mean, "
                        "default) or tile (the tile mean)")
    p.add_argument("--passes", default=None, help="independent passes, >= 16 (default 16)")
    p.add_argument("--variant", default=None,
                   help="Mitsuba variant (default: cuda_ad_mono on an NVIDIA GPU, else llvm_ad_mono, else scalar_rgb)")
    p.add_argument("--mesh-density", default=None,
                   help="water-mesh vertices per tile edge (default max(4 x resolution, 128 per shortest wavelength))")
    p.add_argument("--no-mesh-extrapolation", action="store_true",
                   help="do not extrapolate each pass to the continuous surface with a half-density companion "
                        "mesh (about half the time; leaves the mesh's second-order bias in the map)")
    p.add_argument("--bias-check", action="store_true",
                   help="also render at twice the mesh density (same seeds) and record the difference in the header")
    p.add_argument("--no-cache", action="store_true", help="neither read nor write the reference cache")
    p.add_argument("--quiet", "-q", action="store_true", help="no progress bar")


def _int(text, name):
    if text is None:
        return None
    try:
        return int(str(text))
    except ValueError:
        raise InputError(f"{name}: expected an integer, got '{text}'")


def _float(text, name):
    if text is None:
        return None
    try:
        return float(text)
    except ValueError:
        raise InputError(f"{name}: expected a number, got '{text}'")


def run(args) -> int:
    from caustics.scene import load_scene

    from . import NOISE_FREE_ESTIMATOR, get_reference
    from .cache import CacheWarning

    from caustics.outputs import check_output_file
    from . import variants
    from .cache import check_cache_dir

    out = check_output_file(args.out, [("scene file", args.scene)])
    spp = _int(args.spp, "--spp")
    seed = _int(args.seed, "--seed")
    passes = _int(args.passes, "--passes")
    target = _float(args.target_error, "--target-error")
    density = _int(args.mesh_density, "--mesh-density")
    supersample = _int(args.supersample, "--supersample")
    if spp is not None and spp <= 0:
        raise InputError(f"--spp: must be > 0, got {spp}")
    noise_free = args.estimator == NOISE_FREE_ESTIMATOR
    if not noise_free:
        variants.check_libllvm_env()
    if not args.no_cache and not noise_free:
        with warnings.catch_warnings():  # a read-only cache is get_reference's warning, said once
            warnings.simplefilter("ignore")
            check_cache_dir()
    scene = load_scene(args.scene)
    if scene.heightmap_source is not None:
        check_output_file(out, [("scene's height map", scene.heightmap_source)])

    def show(message, category, filename, lineno, file=None, line=None):
        prefix = "warning" if issubclass(category, CacheWarning) else category.__name__
        print(f"caustics reference: {prefix}: {message}", file=sys.stderr)

    old = warnings.showwarning
    warnings.showwarning = show
    try:
        ref = get_reference(scene, estimator=args.estimator, spp=spp, seed=seed, target_rel_stderr=target,
                            target_of=args.target_of, passes=passes, mesh_density=density, variant=args.variant,
                            cache=not args.no_cache, progress=(not args.quiet) and sys.stderr.isatty(),
                            estimate_bias=args.bias_check, mesh_extrapolation=not args.no_mesh_extrapolation,
                            supersample=supersample)
    finally:
        warnings.showwarning = old
    ref.write(out)
    if noise_free:
        _print_noise_free(ref, scene, out)
        return 0
    a = ref.attributes
    src = "from the cache" if ref.from_cache else f"in {float(a.get('render_seconds', 0)):.1f} s"
    print(f"reference {ref.estimator} ({a.get('variant')}) {scene.resolution}^2, mesh {ref.mesh_density}, "
          f"{ref.samples} spp in {ref.passes} passes, seed {ref.seed}, {src}")
    if "estimator_fallback" in a:
        print(f"  note: {a['estimator_fallback']}")
    print(f"  tile mean {float(a['tile_mean']):.6g} +- {float(a['tile_stderr']):.3g} "
          f"(rel. stderr tile {float(a['rel_stderr_tile']):.2e}, pixels {float(a['rel_stderr_pixels']):.2e}; "
          f"stopped by {a.get('stopped_by')})")
    if ref.bias:
        b = ref.bias
        print(f"  mesh {b['density']} vs {b['check_density']}: tile mean {b['tile_mean_rel']:+.2e}, "
              f"pixels rel. RMS {b['pixel_rel_rms']:.2e} (noise {b['pixel_noise_rel_rms']:.2e})")
    print(f"wrote {out}")
    return 0


def _print_noise_free(ref, scene, out) -> None:
    import json
    import numpy as np
    conv = ref.attributes.get("convergence", {})
    conv = json.loads(conv) if isinstance(conv, str) else conv
    steps = conv.get("steps", [])
    s = steps[-1]["supersample"] if steps else round(ref.samples ** 0.5)
    print(f"reference {ref.estimator} (noise-free) {scene.resolution}^2, supersample {s} "
          f"({'converged' if ref.converged else 'NOT converged'}) in {ref.seconds:.1f} s")
    finite = ref.error[np.isfinite(ref.error)] if ref.error is not None else np.zeros(0)
    bound = f"{float(np.quantile(finite, 0.995)):.3g} at 99.5% of the pixels" if finite.size else "none"
    print(f"  tile mean {float(np.mean(ref.mean)):.6g}; error bound {bound}")
    if not ref.valid:
        print(f"  note: outside the model: {'; '.join(ref.flags.problems())}")
    print(f"wrote {out}")
