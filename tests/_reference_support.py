"""Scenes and references shared by the tests/test_reference_*.py files (computed once per session).

Sizes are kept small (32^2 and 64^2) so the whole reference suite runs in a few
minutes on two CPU cores; the statistics of caustics.stats account for the
noise that leaves.
"""
from __future__ import annotations

import functools

import numpy as np

from caustics import optics
from caustics.scene import scene_from_dict, surface_grid

IOR = 1.333
# Flat water: one vertical sun, two oblique ones, one of them at an azimuth
# that is not axis-aligned (so x and y both matter).
FLAT_CASES = [(0.0, 0.0), (30.0, 35.0), (60.0, 0.0)]
# Samples per pixel: ~1-3% per-pixel error at 32^2 in a second or two; ptracer needs more
# for the same noise (its tile mean has a ~0.07% standard error at 4096, well inside 0.3%).
SPP = {"photon": 256, "ptracer": 4096}


def flat_scene(zenith: float, azimuth: float, resolution: int = 32):
    return scene_from_dict({"surface": {"size": 1.0, "resolution": resolution, "depth": 0.25, "ior": IOR},
                            "light": {"zenith": zenith, "azimuth": azimuth}})


def wave_scene(resolution: int = 64):
    """Asymmetric in x and y (no mirror or transpose symmetry), oblique sun at a non-axis azimuth.

    Slopes up to ~0.4, far below cot(30 deg) = 1.7: the closed-form surface sum
    holds (no texel faces away, nothing is shadowed); curvatures focus the light
    to a contrasted caustic (focal distance ~2x the depth).
    """
    return scene_from_dict({"surface": {"size": 1.0, "resolution": resolution, "depth": 0.25, "ior": IOR,
                                        "waves": [{"amplitude": 0.01, "cycles": [2, 1]},
                                                  {"amplitude": 0.015, "cycles": [1, 3], "phase": 0.5}]},
                            "light": {"zenith": 30.0, "azimuth": 35.0}})


def closed_form_tile_mean(scene, m: int = 2048) -> float:
    """sum T * (-l . N) dA / L^2 on an m x m grid of the exact surface (caustics.optics)."""
    _, hx, hy = surface_grid(scene, m)
    return float(np.mean(optics.beam_weight(scene.light.direction, hx, hy, scene.ior, "physical")))


@functools.lru_cache(maxsize=None)
def flat_reference(zenith: float, azimuth: float, estimator: str):
    from reference import get_reference
    return get_reference(flat_scene(zenith, azimuth), estimator=estimator, spp=SPP[estimator], seed=1,
                         cache=False, progress=False)


# At 64^2: ptracer 1024 spp is 4 M paths (~3 s), per-pixel errors ~3%; photon 256 spp ~1.5%.
WAVE_SPP = {"photon": 256, "ptracer": 1024}


@functools.lru_cache(maxsize=None)
def wave_reference(estimator: str, seed: int = 2):
    from reference import get_reference
    return get_reference(wave_scene(), estimator=estimator, spp=WAVE_SPP[estimator], seed=seed,
                         cache=False, progress=False)
