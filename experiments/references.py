"""The references a sweep compares with: Mitsuba (photon, ptracer) or noise-free (stratified)."""
from __future__ import annotations

from caustics.scene import Scene

from .sweep import ReferenceSpec


#: A noise-free reference (``estimator = "stratified"``) is refined until its per-pixel
#: error estimate is below this fraction of the tile mean.
NOISE_FREE_TOLERANCE = 1e-3
#: The noise-free check of a Mitsuba reference is refined until its error bound is
#: below this fraction of the Mitsuba reference's own standard error (the bound is
#: ~10x above the true error in RMS, so the true error is typically ~5% of it).
NOISE_FREE_FRACTION_OF_STDERR = 0.5
#: Sub-beams at which the refinement stops (s = 64 at 128^2, ~1 minute on 2 cores).
MAX_SUB_BEAMS = 1 << 26


def noise_free_reference(scene: Scene, supersample: int, tolerance=None) -> dict:
    """The converged footprint reference, from ``supersample`` up; ``tolerance`` (absolute,
    scalar or per pixel) defaults to :data:`NOISE_FREE_TOLERANCE` of the tile mean."""
    from caustics import optics
    from reference.stratified import converged_reference
    if tolerance is None:
        tolerance = NOISE_FREE_TOLERANCE * optics.surface_tile_mean(scene)
    r = converged_reference(scene, tolerance, start=supersample, max_sub_beams=MAX_SUB_BEAMS)
    return {"mean": r.mean, "stderr": None, "error": r.error, "attributes": dict(r.attributes)}


def reference_for(scene: Scene, spec: ReferenceSpec) -> dict:
    if spec.estimator == "stratified":
        return noise_free_reference(scene, spec.supersample)
    from reference import get_reference
    r = get_reference(scene, estimator=spec.estimator, spp=spec.spp, seed=spec.seed,
                      target_rel_stderr=spec.target_error, mesh_density=spec.mesh_density,
                      passes=spec.passes, variant=spec.variant, cache=True, progress=False)
    return {"mean": r.mean, "stderr": r.stderr, "attributes": dict(r.attributes)}
