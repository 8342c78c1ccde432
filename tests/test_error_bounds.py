"""The claims the experiments support, as bounds on small canonical scenes.

Canonical scenes: two crossing sinusoids of constant steepness (peak slope 0.12,
the second wave half the first) over 1 m of water at 64^2, vertical and oblique
(30 deg) sun, f = 1, 2, 4 cycles per tile.  All lie inside the model's validity
(no texel faces away, no focal line above the ground: depth * curvature * (1 - 1/n)
< 1 for f <= 4), which the noise-free reference confirms via its flags.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from caustics.auto_radius import auto_radius
from caustics.metrics import compare_maps
from caustics.render import MethodPool, render
from conftest import make_scene
from reference.stratified import stratified_reference

POOL = MethodPool()
FREQS = (1, 2, 4)
SUNS = ((0.0, 0.0), (30.0, 25.0))

# Relative L1 of the two-pass map (R = auto) against the continuous surface, per
# frequency.  The method's error here is its discretisation, not lost light: a
# one-texel tent cannot resolve caustic peaks narrower than a pixel, and central
# differences flatten slopes by sinc(k d) (2.4% at 16 texels per wavelength),
# which sharpens with frequency.  Measured (llvmpipe, supersample 16): f=1
# 0.042/0.050, f=2 0.057/0.100, f=4 0.18/0.29 (vertical/oblique); the bounds
# leave ~25% headroom so they catch regressions, not noise-free jitter.
REL_L1_BOUND = {1: 0.065, 2: 0.125, 4: 0.36}


def canonical(f, zenith, azimuth, resolution=64):
    a = 0.12 / (2 * math.pi * f)
    return make_scene(resolution, depth=1.0, waves=[(a, (f, 0), 0.0), (a / 2, (0, f), 1.0)],
                      zenith=zenith, azimuth=azimuth)


@pytest.fixture(scope="module")
def noise_free():
    """Noise-free references of every canonical scene, shared by the tests below."""
    out = {}
    for f in FREQS:
        for sun in SUNS:
            sc = canonical(f, *sun)
            ref = stratified_reference(sc, supersample=16)
            assert ref.valid, f"canonical scene f={f} sun={sun} must lie inside the model: {ref.flags.problems()}"
            out[f, sun] = (sc, ref.mean)
    return out


@pytest.mark.slow
@pytest.mark.parametrize("sun", SUNS)
@pytest.mark.parametrize("f", FREQS)
def test_auto_radius_captures_99_percent_and_bounds_l1(gl, noise_free, f, sun):
    sc, ref = noise_free[f, sun]
    a = auto_radius(sc, fraction=0.99)
    m = render(sc, radius=a["radius"], repeats=1, pool=POOL).map
    c = compare_maps(m, ref)
    assert c["captured_energy"] >= 0.99, (a, c["captured_energy"])
    assert c["rel_l1"] < REL_L1_BOUND[f], c["rel_l1"]
    # The rule is tight: one pixel less would capture less than asked (unless R is already 0).
    if a["radius"] > 0:
        smaller = render(sc, radius=a["radius"] - 1, repeats=1, pool=POOL).map
        assert compare_maps(smaller, ref)["captured_energy"] < 0.99 + 2e-3


@pytest.mark.slow
@pytest.mark.parametrize("sun", SUNS)
@pytest.mark.parametrize("f", FREQS)
def test_captured_energy_never_above_one_and_non_decreasing_in_r(gl, noise_free, f, sun):
    sc, ref = noise_free[f, sun]
    D = auto_radius(sc)["largest_displacement_px"]
    energies = [compare_maps(render(sc, radius=r, repeats=1, pool=POOL).map, ref)["captured_energy"]
                for r in range(0, int(math.ceil(D)) + 3)]
    assert max(energies) <= 1 + 1e-4, energies
    assert all(b >= a - 1e-7 for a, b in zip(energies, energies[1:])), energies
    assert energies[-1] >= 1 - 1e-4, "R beyond every displacement captures all the light"


STABILITY = {
    "grazing sun 80 deg": dict(zenith=80.0, azimuth=0.0, waves=[(0.012, (2, 0), 0.0), (0.006, (1, 2), 0.4)]),
    "focal lines above ground": dict(depth=0.3, waves=[(0.006, (8, 0), 0.0)]),
    "aliasing: 2 texels per wave": dict(waves=[(0.0002, (16, 0), 0.0)]),
    "very shallow water": dict(depth=0.01, waves=[(0.001, (2, 0), 0.0)]),
    "very deep water": dict(depth=5.0, waves=[(0.002, (2, 0), 0.0)]),
}


@pytest.mark.parametrize("radius", [0, 3, 31])
@pytest.mark.parametrize("case", sorted(STABILITY))
def test_stability_cases_finite_and_bounded(gl, case, radius):
    """Outside the model the map may be wrong, but never non-finite, negative or absurd.

    Bound: no more light than every beam carries (sum of the beam weights), so the
    method can overestimate only where the reference loses light it does not model.
    """
    kw = dict(STABILITY[case])
    sc = make_scene(32, **{"depth": kw.pop("depth", 0.3)}, **kw)
    res = render(sc, radius=radius, repeats=1, pool=POOL)
    assert np.all(np.isfinite(res.map)) and res.map.min() >= 0
    assert res.map.sum() <= res.beam_sum * (1 + 1e-5)
    if case.startswith("grazing"):
        assert res.facing_away > 0, "at 80 deg these waves face away from the sun in places: counted"


@pytest.mark.slow
@pytest.mark.parametrize("seed", [101, 202, 303])
def test_auto_radius_on_random_spectra_it_was_never_tuned_on(gl, seed):
    """Ocean-like random spectra (the rule only ever saw sinusoid pairs): still >= 99% of the light."""
    from caustics.scene import scene_from_dict
    sc = scene_from_dict({"surface": {"size": 1.0, "resolution": 48, "depth": 1.0, "ior": 1.333,
                                      "spectrum": {"seed": seed, "rms_height": 0.006, "max_cycles": 5, "count": 16}},
                          "light": {"zenith": 25.0, "azimuth": 60.0}})
    ref = stratified_reference(sc, supersample=16)
    a = auto_radius(sc, fraction=0.99)
    assert a["largest_displacement_px"] > 1.0, "the spectrum must displace light beyond R = 0"
    m = render(sc, radius=a["radius"], repeats=1, pool=POOL).map
    assert compare_maps(m, ref.mean)["captured_energy"] >= 0.99


@pytest.fixture(scope="module")
def mitsuba_reference():
    """One photon-loop reference of a canonical scene at 48^2, shared by the Mitsuba bounds."""
    from reference import get_reference
    sc = canonical(2, 30.0, 25.0, resolution=48)
    return sc, get_reference(sc, estimator="photon", spp=1024, seed=7, progress=False)


@pytest.mark.mitsuba
def test_captured_energy_against_mitsuba_within_three_standard_errors(gl, mitsuba_reference):
    sc, ref = mitsuba_reference
    total_se = float(np.sqrt(np.sum(ref.stderr ** 2)) / np.sum(ref.mean))
    D = auto_radius(sc)["largest_displacement_px"]
    energies = []
    for r in range(0, int(math.ceil(D)) + 3):
        m = render(sc, radius=r, repeats=1, pool=POOL).map
        energies.append(compare_maps(m, ref.mean, r_stderr=ref.stderr)["captured_energy"])
    assert max(energies) <= 1 + 3 * total_se, (energies, total_se)
    assert all(b >= a - 1e-7 for a, b in zip(energies, energies[1:])), energies
    assert energies[-1] >= 1 - 3 * total_se - 1e-3, "all the light, within the reference's noise and mesh bias"
