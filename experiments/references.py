"""The references a sweep compares with: Mitsuba (photon, ptracer) or noise-free (stratified)."""
from __future__ import annotations

from caustics.scene import Scene

from .sweep import ReferenceSpec


def noise_free_reference(scene: Scene, supersample: int) -> dict:
    from reference.stratified import stratified_reference
    r = stratified_reference(scene, supersample=supersample)
    return {"mean": r.mean, "stderr": None, "attributes": dict(r.attributes)}


def reference_for(scene: Scene, spec: ReferenceSpec) -> dict:
    if spec.estimator == "stratified":
        return noise_free_reference(scene, spec.supersample)
    from reference import get_reference
    r = get_reference(scene, estimator=spec.estimator, spp=spec.spp, seed=spec.seed,
                      target_rel_stderr=spec.target_error, mesh_density=spec.mesh_density,
                      passes=spec.passes, variant=spec.variant, cache=True, progress=False)
    return {"mean": r.mean, "stderr": r.stderr, "attributes": dict(r.attributes)}
