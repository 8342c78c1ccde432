"""The two GLSL passes compute exactly the N x N gather (float64 oracle), and the
energy and flat-water properties that follow from it."""
from __future__ import annotations

import numpy as np
import pytest

from caustics import optics
from caustics.beams import beams_from_heights, gather_oracle, search_centre
from caustics.methods import MethodParams
from caustics.render import MethodPool, render
from conftest import make_scene, scene_with_displacement

POOL = MethodPool()


def gl_map_and_beams(scene, radius, weight="physical"):
    res = render(scene, radius=radius, weight=weight, repeats=1, pool=POOL)
    m = POOL.get("two-pass", scene.resolution, MethodParams(radius=radius, weight=weight))
    return res, m.read_beams()


@pytest.mark.parametrize("zenith,azimuth", [(0.0, 0.0), (35.0, 27.0)])
@pytest.mark.parametrize("radius", [0, 1, 3, 7, 16, pytest.param(40, marks=pytest.mark.slow)])
def test_glsl_passes_equal_brute_force_gather(gl, rng, radius, zenith, azimuth):
    """max|GL - oracle| <= 1e-5 max(oracle), displacements reaching ~0.8 R so every window row carries light."""
    n = 96 if radius == 40 else 64
    target = max(0.8 * radius, 0.4)
    scene = scene_with_displacement(rng, target, n, zenith, azimuth)
    res, beams = gl_map_and_beams(scene, radius)
    assert res.largest_displacement == pytest.approx(target, rel=0.05)
    oracle = gather_oracle(beams, radius, search_centre(scene))
    err = np.max(np.abs(res.map - oracle))
    assert err <= 1e-5 * np.max(oracle), f"max |GL - oracle| = {err:.3g}, max oracle = {np.max(oracle):.3g}"


@pytest.mark.parametrize("weight", ["physical", "unit"])
@pytest.mark.parametrize("zenith,azimuth,radii", [(0.0, 0.0, [0, 1, 4]), (30.0, 20.0, [1, 2, 9]), (60.0, 135.0, [1, 3])])
def test_flat_water_gives_cos_times_fresnel_everywhere(gl, weight, zenith, azimuth, radii):
    scene = make_scene(32, zenith=zenith, azimuth=azimuth)
    expect = optics.flat_irradiance(zenith, scene.ior)
    for r in radii:
        res = render(scene, radius=r, weight=weight, repeats=1, pool=POOL)
        np.testing.assert_allclose(res.map, expect, rtol=2e-6, err_msg=f"R={r}")


@pytest.mark.slow
def test_radius_64_at_512_runs_and_conserves_flat_water(gl):
    """R up to 64 at 512^2 (five Pass 1 slices): flat water still exact."""
    scene = make_scene(512, zenith=25.0, azimuth=70.0)
    res = render(scene, radius=64, repeats=1, pool=POOL)
    np.testing.assert_allclose(res.map, optics.flat_irradiance(25.0, scene.ior), rtol=2e-6)


def test_energy_complete_monotone_and_lost_below_displacement(gl, rng):
    scene = scene_with_displacement(rng, 6.3, 64, zenith=20.0, azimuth=-40.0)
    sums = {}
    for r in range(0, 10):
        res, beams = gl_map_and_beams(scene, r)
        sums[r] = float(np.sum(res.map))
    disp = res.largest_displacement
    total = float(np.sum(beams.weight))
    for r, s in sums.items():
        if r >= disp + 1:
            assert s == pytest.approx(total, rel=1e-5), f"R={r} >= D+1={disp + 1:.2f} must capture every beam"
        if r < disp - 1:
            assert s < total * (1 - 1e-4), f"R={r} < D-1 must lose light"
    vals = [sums[r] for r in sorted(sums)]
    assert all(b >= a * (1 - 1e-6) for a, b in zip(vals, vals[1:])), f"energy must not decrease with R: {vals}"


def test_orientation_brightest_pixel_in_file_where_contract_says(gl, tmp_path):
    """An x/y-asymmetric scene: the file's brightest (row, col) is the oracle's (n-1-i, j)."""
    import OpenEXR
    from caustics.cli import main
    toml = tmp_path / "s.toml"
    toml.write_text("""
[surface]
size = 1.0
resolution = 48
depth = 0.3
ior = 1.333
[[surface.waves]]
amplitude = 0.004
cycles = [1, 0]
phase = 0.3
[[surface.waves]]
amplitude = 0.003
cycles = [0, 1]
phase = 1.1
[[surface.waves]]
amplitude = 0.0015
cycles = [2, 3]
phase = 0.4
[light]
zenith = 30.0
azimuth = 60.0
""")
    out = tmp_path / "m.exr"
    assert main([ "render", str(toml), "--radius", "8", "--out", str(out), "--repeats", "1"]) == 0
    with OpenEXR.File(str(out)) as f:
        file_pixels = np.array(f.channels()["Y"].pixels)
    from caustics.scene import load_scene
    sc = load_scene(toml)
    oracle = gather_oracle(beams_from_heights(sc, sc.heights().astype(np.float32)), 8, search_centre(sc))
    i, j = np.unravel_index(np.argmax(oracle), oracle.shape)
    assert np.unravel_index(np.argmax(file_pixels), file_pixels.shape) == (sc.resolution - 1 - i, j)
    # The maximum is unique (nothing within 2% of it farther than 3 px away), so a flip would move it.
    yy, xx = np.indices(oracle.shape)
    far = np.hypot(yy - i, xx - j) > 3
    assert oracle[far].max() < 0.98 * oracle[i, j]
