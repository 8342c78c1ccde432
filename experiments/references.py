"""The references a sweep compares with, through the one entry point :func:`reference.get_reference`:
Mitsuba (photon, ptracer) or noise-free (stratified)."""
from __future__ import annotations

from caustics.scene import Scene
from reference import ReferenceResult, get_reference
from reference.stratified import NOISE_FREE_TOLERANCE

from .sweep import ReferenceSpec

__all__ = ["NOISE_FREE_TOLERANCE", "NOISE_FREE_FRACTION_OF_STDERR", "noise_free_reference", "reference_for"]

#: The noise-free check of a Mitsuba reference is refined until its error bound is
#: below this fraction of the Mitsuba reference's own standard error (the bound is
#: ~10x above the true error in RMS, so the true error is typically ~5% of it).
NOISE_FREE_FRACTION_OF_STDERR = 0.5


def noise_free_reference(scene: Scene, supersample: int, tolerance=None) -> ReferenceResult:
    """The converged noise-free reference, from ``supersample`` up; ``tolerance`` (absolute,
    scalar or per pixel) defaults to :data:`NOISE_FREE_TOLERANCE` of the tile mean."""
    return get_reference(scene, estimator="stratified", supersample=supersample, tolerance=tolerance)


def reference_for(scene: Scene, spec: ReferenceSpec) -> ReferenceResult:
    """The reference of ``scene`` that the sweep's ``[reference]`` asks for (Mitsuba's cached)."""
    if spec.estimator == "stratified":
        return noise_free_reference(scene, spec.supersample)
    return get_reference(scene, estimator=spec.estimator, spp=spec.spp, seed=spec.seed,
                         target_rel_stderr=spec.target_error, mesh_density=spec.mesh_density,
                         passes=spec.passes, variant=spec.variant, cache=True, progress=False)
