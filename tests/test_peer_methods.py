"""The peer methods: naive-gather(-compute), scatter(-compute), mesh-warp, two-pass-compute, and the bytes-moving bound.

naive-gather, its compute form and two-pass-compute are the brute-force gather (float64
oracle) to the two-pass tolerance; scatter is two-pass once R covers every displacement,
and scatter-compute is scatter up to the order of its float sums;
mesh-warp is exact on flat water; with exact coverage it is the float64 clipped
overlap pixel by pixel, keeps the tile's light to 1e-5 at folds for every grid and
converges towards the noise-free reference and the closed form as its grid is
refined, while each engine choice (pixel-centre coverage, a clamped area ratio,
overwritten folds) is measured against the same reference.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from caustics import optics
from caustics.beams import gather_oracle, search_centre
from caustics.cli import main
from caustics.errors import InputError
from caustics.methods import REGISTRY, MethodParams
from caustics.methods.mesh_warp import MeshWarpOptions, mesh_energy
from caustics.render import MethodPool, render
from conftest import Context33, make_scene, scene_with_displacement

POOL = MethodPool()
PEERS = ("naive-gather", "naive-gather-compute", "scatter", "scatter-compute", "mesh-warp", "two-pass-compute")


def beams_of(method, scene, radius, **options):
    cls = REGISTRY[method]
    return POOL.get(method, scene.resolution, MethodParams(radius=radius, options=cls.Options(**options))).read_beams()


def rel_l1(m, r):
    return float(np.sum(np.abs(m - r)) / np.sum(np.abs(r)))


# ------------------------------------------------------------------ gathers
@pytest.mark.parametrize("method", ["naive-gather", "naive-gather-compute", "two-pass-compute"])
@pytest.mark.parametrize("zenith,azimuth", [(0.0, 0.0), (35.0, 27.0)])
@pytest.mark.parametrize("radius", [0, 1, 3, 7, 16])
def test_gathers_equal_brute_force_gather(gl, rng, method, radius, zenith, azimuth):
    """max|GL - oracle| <= 1e-5 max(oracle), displacements reaching ~0.8 R (as test_two_pass_gather)."""
    target = max(0.8 * radius, 0.4)
    scene = scene_with_displacement(rng, target, 64, zenith, azimuth)
    res = render(scene, method=method, radius=radius, repeats=1, pool=POOL)
    assert res.largest_displacement == pytest.approx(target, rel=0.05)
    oracle = gather_oracle(beams_of(method, scene, radius), radius, search_centre(scene))
    err = np.max(np.abs(res.map - oracle))
    assert err <= 1e-5 * np.max(oracle), f"max |GL - oracle| = {err:.3g}, max oracle = {np.max(oracle):.3g}"


@pytest.mark.gl43
@pytest.mark.parametrize("stage_window", [False, True])
def test_naive_gather_compute_is_the_fragment_gather(gl, rng, stage_window):
    """The same window terms (naive_gather.glsl) in both pipelines, fetched or staged in shared memory: the same
    map to 1e-6 of the max, bit for bit on llvmpipe (one compiler for both); R larger than the map and a search
    centre several periods away (deep water, low sun) included."""
    from caustics.gl import is_software
    scenes = [(radius, scene_with_displacement(rng, max(0.4, 0.8 * radius), n, 30.0, 200.0))
              for radius, n in ((0, 17), (3, 64), (9, 16), (15, 40))]
    scenes.append((3, make_scene(16, depth=20.0, waves=[(0.002, (1, 1), 0.3)], zenith=60.0, azimuth=40.0)))
    for radius, scene in scenes:
        frag = render(scene, method="naive-gather", radius=radius, repeats=1, pool=POOL).map
        comp = render(scene, method="naive-gather-compute", radius=radius, repeats=1, pool=POOL,
                      stage_window=stage_window).map
        assert np.max(np.abs(comp - frag)) <= 1e-6 * np.max(frag)
        if is_software(gl):
            assert np.array_equal(comp, frag)
    assert max(abs(c) for c in search_centre(scenes[-1][1])) > 3 * 16


@pytest.mark.gl43
def test_staged_window_over_the_shared_memory_is_refused(gl):
    with pytest.raises(InputError, match=r"stage_window at R=100 needs 559872 bytes of shared memory"):
        REGISTRY["naive-gather-compute"].check_fits(gl, 256, MethodParams(radius=100, options=REGISTRY[
            "naive-gather-compute"].Options(stage_window=True)))


@pytest.mark.gl43
def test_two_pass_compute_is_two_pass_within_rounding(gl, rng):
    """Same pre-pass beams (compute vs fragment) and the same map, R = 40 included (81 layers, 3 fragment slices)."""
    for radius, n in ((5, 64), (40, 96)):
        scene = scene_with_displacement(rng, 0.8 * radius, n, 30.0, 200.0)
        frag = render(scene, method="two-pass", radius=radius, repeats=1, pool=POOL)
        comp = render(scene, method="two-pass-compute", radius=radius, repeats=1, pool=POOL)
        bf, bc = beams_of("two-pass", scene, radius), beams_of("two-pass-compute", scene, radius)
        for a, b in ((bf.dx, bc.dx), (bf.dy, bc.dy), (bf.weight, bc.weight)):
            np.testing.assert_allclose(b, a, rtol=0, atol=1e-6 * np.max(np.abs(a)))
        assert np.max(np.abs(comp.map - frag.map)) <= 1e-6 * np.max(frag.map)


@pytest.mark.parametrize("method", PEERS)
@pytest.mark.parametrize("weight", ["physical", "unit"])
def test_flat_water_gives_cos_times_fresnel_everywhere(gl, method, weight):
    for zenith, azimuth in ((0.0, 0.0), (30.0, 20.0), (60.0, 135.0)):
        scene = make_scene(32, zenith=zenith, azimuth=azimuth)
        res = render(scene, method=method, radius=2, weight=weight, repeats=1, pool=POOL)
        np.testing.assert_allclose(res.map, optics.flat_irradiance(zenith, scene.ior), rtol=2e-6,
                                   err_msg=f"{method} at zenith {zenith}")


# ------------------------------------------------------------------ scatter
@pytest.mark.parametrize("zenith,azimuth,disp", [(0.0, 0.0, 3.0), (40.0, 250.0, 6.0)])
def test_scatter_equals_two_pass_once_radius_covers_every_displacement(gl, rng, zenith, azimuth, disp):
    scene = scene_with_displacement(rng, disp, 64, zenith, azimuth)
    sc = render(scene, method="scatter", repeats=1, pool=POOL)
    beams = beams_of("scatter", scene, 7)
    # Nothing is lost to a window: the map holds every beam's light, wherever (wrapped) it lands.
    assert np.sum(sc.map) == pytest.approx(np.sum(beams.weight), rel=1e-6)
    # R >= D + 1.5 covers every beam (the search centre rounds the flat offset by up to half a pixel).
    radius = math.ceil(sc.largest_displacement + 1.5)
    tp = render(scene, method="two-pass", radius=radius, repeats=1, pool=POOL)
    assert np.max(np.abs(sc.map - tp.map)) <= 1e-5 * np.max(tp.map)
    # Below the displacement the gather loses light that scatter keeps.
    small = render(scene, method="two-pass", radius=max(0, math.floor(sc.largest_displacement) - 2), repeats=1, pool=POOL)
    assert np.sum(small.map) < np.sum(sc.map) * (1 - 1e-4)


@pytest.mark.gl43
@pytest.mark.parametrize("map_writes", ["image", "buffer"])
@pytest.mark.parametrize("disp,n", [(3.0, 64), (6.0, 48), (150.0, 64), (4.0, 37)])
def test_scatter_compute_is_scatter_up_to_the_sums_order(gl, rng, disp, n, map_writes):
    """The same tent products, atomics instead of blending, into the map image or the storage buffer copied into
    it: <= 1e-6 of the max apart (float sums in another order), the light of every beam kept; 150 px (more than
    two periods of a 64-texel map) checks the wrap, 37^2 (no multiple of a group) the buffer's row length."""
    scene = scene_with_displacement(rng, disp, n, 40.0, 250.0)
    raster = render(scene, method="scatter", repeats=1, pool=POOL)
    comp = render(scene, method="scatter-compute", repeats=1, pool=POOL, map_writes=map_writes)
    m = POOL.get("scatter-compute", n, MethodParams(radius=7, options=REGISTRY["scatter-compute"].Options(map_writes=map_writes)))
    assert m.config == ("map buffer" if map_writes == "buffer" else "")
    assert comp.largest_displacement == pytest.approx(disp, rel=0.05)
    assert np.max(np.abs(comp.map - raster.map)) <= 1e-6 * np.max(raster.map)
    assert np.sum(comp.map) == pytest.approx(np.sum(m.read_beams().weight), rel=1e-6)


def test_scatter_compute_refuses_a_context_without_float_atomics(gl):
    from caustics.methods.base import FLOAT_ATOMICS

    class NoAtomics(Context33):
        version_code = 430
        extensions = set()
    with pytest.raises(InputError, match=f"scatter-compute needs {FLOAT_ATOMICS}"):
        REGISTRY["scatter-compute"].check_fits(NoAtomics(gl), 32, MethodParams())


# ------------------------------------------------------------------ mesh-warp
SINUSOID = dict(resolution=64, depth=0.3, waves=[(0.006, (3, 0), 0.3)])          # no focal line on the ground
WAVES = dict(resolution=64, depth=0.3, zenith=25.0, azimuth=40.0,
             waves=[(0.002, (2, 1), 0.3), (0.0015, (-1, 3), 1.0), (0.001, (3, -2), 2.0)])
# Focal lines just above the ground: caustic peaks ~19x the mean, ~4% of the refracted grid's triangles
# folded over (experiments/mesh_convergence.py's 'focusing' scene).
FOCUS = dict(resolution=64, depth=2.0, zenith=25.0, azimuth=40.0,
             waves=[(0.004, (2, 1), 0.3), (0.003, (-1, 3), 1.0), (0.002, (3, -2), 2.0)])
# Triangles larger than a pixel (up to ~4 px at K = 1), crossing the tile's edges: the general coverage path.
DIVERGING = dict(resolution=16, depth=6.0, zenith=20.0, azimuth=100.0, waves=[(0.03, (1, 0), 0.0), (0.012, (1, 2), 1.0)])
MESH_OPTIONS = {   # name -> render() keywords: the engines' choices the harness measures
    "exact": {},
    "exact max-gain": {"max_gain": 10.0},
    "pixel-centre": {"coverage": "pixel-centre"},
    "pixel-centre max-gain": {"coverage": "pixel-centre", "max_gain": 10.0},
    "pixel-centre overwrite": {"coverage": "pixel-centre", "fold": "overwrite"},
}


def mesh(scene, k, **kw):
    return render(scene, method="mesh-warp", mesh_grid=k, repeats=1, pool=POOL, **kw)


def folded_fraction(scene, k):
    """Fraction of the refracted grid's triangles whose orientation flipped (the grid folds over there)."""
    from caustics.methods.mesh_warp import lattice_ground
    X, Y, _ = lattice_ground(scene, scene.heights(), k)
    ex, ey = np.diff(X, axis=1)[:-1], np.diff(Y, axis=1)[:-1]   # along J
    fx, fy = np.diff(X, axis=0)[:, :-1], np.diff(Y, axis=0)[:, :-1]   # along I
    return float(np.mean(ex * fy - ey * fx < 0))


@pytest.fixture(scope="module")
def focus_reference():
    """The converged noise-free caustic of FOCUS (s = 32: ~0.07% relative L1 from s = 64) and its flags."""
    from reference.stratified import stratified_reference
    return stratified_reference(make_scene(**FOCUS), supersample=32)


@pytest.mark.parametrize("option", [pytest.param(o, marks=pytest.mark.gl43) if o.startswith("exact") else o
                                    for o in MESH_OPTIONS])
def test_mesh_warp_flat_water_exact_at_every_grid(gl, option):
    for zenith, azimuth in ((0.0, 0.0), (30.0, 20.0), (60.0, 135.0)):
        scene = make_scene(32, zenith=zenith, azimuth=azimuth)
        for k in (1, 2, 3, 4):
            res = mesh(scene, k, **MESH_OPTIONS[option])
            np.testing.assert_allclose(res.map, optics.flat_irradiance(zenith, scene.ior), rtol=1e-6,
                                       err_msg=f"K={k} zenith {zenith}")


@pytest.mark.slow
def test_focus_scene_folds_and_focuses(gl, focus_reference):
    """What the fold tests below rely on: FOCUS is inside the model, its peaks >= 10x the mean, its grid folded."""
    ref = focus_reference
    assert ref.flags.valid
    assert np.max(ref.mean) >= 10 * np.mean(ref.mean)
    assert folded_fraction(make_scene(**FOCUS), 4) > 0.01


@pytest.mark.gl43
@pytest.mark.parametrize("scene_kw", [DIVERGING, dict(WAVES, resolution=16)], ids=["diverging", "gentle"])
@pytest.mark.parametrize("k,max_gain", [(1, None), (2, None), (1, 4.0), (3, None)])
def test_exact_coverage_is_the_clipped_overlap(gl, scene_kw, k, max_gain):
    """Pixel by pixel, exact coverage is the float64 polygon clipping of every triangle against every pixel
    (wrapped), to 3e-6 of the largest pixel: float32 positions (~1e-7 px) over slivers and large triangles."""
    from caustics.methods.mesh_warp import exact_coverage_oracle, lattice_ground
    scene = make_scene(**scene_kw)
    h = scene.heights().astype(np.float32)
    oracle = exact_coverage_oracle(scene, h, k, max_gain=max_gain)
    got = mesh(scene, k, max_gain=max_gain).map
    assert np.max(np.abs(got - oracle)) <= 3e-6 * np.max(oracle)
    if scene_kw is DIVERGING and k == 1:   # the general path (triangles over more than 2 x 2 pixels) was taken
        X, Y, _ = lattice_ground(scene, h, k)
        assert max(np.ptp(np.diff(X, axis=1)), np.ptp(np.diff(Y, axis=0))) > 3


@pytest.mark.slow
@pytest.mark.gl43
def test_exact_coverage_keeps_the_tile_light_at_folds(gl, capsys):
    """Exact coverage: the map's light over the tile is the mesh's own light (which is the continuous surface's)
    to 1e-5 for every K, on FOCUS's folds too; pixel-centre coverage misses it by more than 1e-3 there."""
    scene = make_scene(**FOCUS)
    h = scene.heights().astype(np.float32)
    tile = optics.surface_tile_mean(scene) * scene.resolution ** 2
    exact, centre = {}, {}
    for k in (1, 2, 4, 8):
        light = mesh_energy(scene, h, k)
        assert light == pytest.approx(tile, rel=1e-6)
        exact[k] = float(np.sum(mesh(scene, k).map)) / light - 1
        centre[k] = float(np.sum(mesh(scene, k, coverage="pixel-centre").map)) / light - 1
    with capsys.disabled():
        print("\nmesh-warp tile light error on FOCUS, exact: " + ", ".join(f"K={k}: {e:+.1e}" for k, e in exact.items())
              + "; pixel-centre: " + ", ".join(f"K={k}: {e:+.1e}" for k, e in centre.items()))
    assert all(abs(e) <= 1e-5 for e in exact.values()), exact
    assert max(abs(e) for e in centre.values()) > 1e-3, centre


@pytest.mark.gl43
def test_exact_coverage_is_deterministic(gl):
    """Integer atomics add in any order to the same sums: two frames of a folded scene are bit-identical."""
    scene = make_scene(**FOCUS)
    assert np.array_equal(mesh(scene, 4).map, mesh(scene, 4).map)


@pytest.mark.slow
def test_pixel_centre_tile_energy_converges_from_grid_4(gl, capsys):
    """Pixel-centre coverage is a quadrature of each triangle's light: without folds its error over the tile,
    measured against the mesh's own light (float64 mirror), is <= 1e-3 from K = 4; K = 1 and 2 are reported."""
    errors = {}
    for name, kw in (("sinusoid", SINUSOID), ("waves", WAVES)):
        scene = make_scene(**kw)
        h = scene.heights().astype(np.float32)
        for k in (1, 2, 4, 8):
            errors[name, k] = float(np.sum(mesh(scene, k, coverage="pixel-centre").map)) / mesh_energy(scene, h, k) - 1
    with capsys.disabled():
        print("\nmesh-warp tile energy error (pixel-centre quadrature): "
              + ", ".join(f"{n} K={k}: {e:+.2e}" for (n, k), e in errors.items()))
    for (name, k), e in errors.items():
        if k >= 4:
            assert abs(e) <= 1e-3, f"{name} K={k}: {e:+.2e}"
    for name in ("sinusoid", "waves"):
        assert abs(errors[name, 1]) > abs(errors[name, 4]) and abs(errors[name, 1]) > 1e-3


@pytest.mark.slow
@pytest.mark.gl43
def test_catmull_rom_surface_keeps_a_coverage_bias(gl):
    """The C1 surface's curvature (so irradiance) jumps at texel centres, which land near pixel centres:
    pixel-centre coverage keeps a ~+0.4% tile energy error however fine the grid, where the C2 spline's
    vanishes; exact coverage has no such bias on either surface (1e-5)."""
    scene = make_scene(64, depth=0.3, waves=[(0.004, (2, 0), 0.3)])
    h = scene.heights().astype(np.float32)
    for k in (4, 8):
        light_cr = mesh_energy(scene, h, k, surface="catmull-rom")
        cr = np.sum(mesh(scene, k, mesh_surface="catmull-rom", coverage="pixel-centre").map) / light_cr - 1
        sp = np.sum(mesh(scene, k, coverage="pixel-centre").map) / mesh_energy(scene, h, k) - 1
        assert cr > 3e-3 and abs(sp) < 5e-4, (k, cr, sp)
        assert abs(np.sum(mesh(scene, k, mesh_surface="catmull-rom").map) / light_cr - 1) < 1e-5


@pytest.mark.slow
@pytest.mark.gl43
def test_exact_coverage_converges_to_noise_free_reference_at_folds(gl, focus_reference):
    """Relative L1 against FOCUS's converged noise-free caustic falls with every refinement K = 1, 2, 4, 8:
    by 3x from K = 1 to 2 and 2.5x from 2 to 4, then towards the reference's own error (s = 32: ~7e-4), to
    below 1.5e-3 at K = 8 (measured: 1.22e-2, 3.27e-3, 1.15e-3, 8.0e-4; against s = 64: 1.2e-2, 3.1e-3,
    8e-4, 4e-4)."""
    scene = make_scene(**FOCUS)
    ref = focus_reference.mean
    errs = {k: rel_l1(mesh(scene, k).map, ref) for k in (1, 2, 4, 8)}
    seq = [errs[k] for k in (1, 2, 4, 8)]
    assert all(b < a for a, b in zip(seq, seq[1:])), errs
    assert errs[2] < errs[1] / 3 and errs[4] < errs[2] / 2.5, errs
    assert errs[8] < 1.5e-3, errs


@pytest.mark.slow
@pytest.mark.gl43
def test_every_mesh_option_against_noise_free_reference(gl, focus_reference, capsys):
    """Each engine choice at K = 4 on FOCUS against its converged noise-free caustic (stated tolerances,
    measured values in the comments from experiments/mesh_convergence.py against s = 64):
    exact: rel L1 < 2e-3 (8e-4), light 1 to 1e-5, peak within 5% of the true peak, no fireflies;
    a clamped area ratio (G = 10) loses light (0.95) and dims the peaks (0.52x): rel L1 > 10x exact's;
    pixel-centre: rel L1 > 5% (13%), fireflies (peak > 2x the true peak: 4.3x; > 1% of the light above it);
    pixel-centre with G = 10: fewer fireflies (peak < pixel-centre's) yet still > 10x exact's error;
    overwrite: below add everywhere, > 3% of the light lost (6%)."""
    from caustics.metrics import compare_maps
    scene = make_scene(**FOCUS)
    ref = focus_reference.mean
    maps = {name: mesh(scene, 4, **kw).map for name, kw in MESH_OPTIONS.items()}
    m = {name: compare_maps(v, ref) for name, v in maps.items()}
    with capsys.disabled():
        print("\nmesh-warp K=4 on FOCUS: " + "; ".join(
            f"{n}: rel L1 {v['rel_l1']:.4f}, light {v['captured_energy']:.4f}, peak x{v['firefly_peak_ratio']:.2f}, "
            f"firefly light {v['firefly_light_fraction']:.3f}" for n, v in m.items()))
    ex = m["exact"]
    assert ex["rel_l1"] < 2e-3 and ex["captured_energy"] == pytest.approx(1.0, abs=1e-5)
    assert ex["firefly_peak_ratio"] == pytest.approx(1.0, abs=0.05) and ex["firefly_light_fraction"] == 0.0
    g = m["exact max-gain"]
    assert 0.9 < g["captured_energy"] < 0.99 and g["firefly_peak_ratio"] < 0.9 and g["rel_l1"] > 10 * ex["rel_l1"]
    pc = m["pixel-centre"]
    assert pc["rel_l1"] > 0.05 and pc["firefly_peak_ratio"] > 2 and pc["firefly_light_fraction"] > 0.01
    pg = m["pixel-centre max-gain"]
    assert pg["firefly_peak_ratio"] < pc["firefly_peak_ratio"] and pg["rel_l1"] > 10 * ex["rel_l1"]
    ov = m["pixel-centre overwrite"]
    assert np.all(maps["pixel-centre overwrite"] <= maps["pixel-centre"]) and ov["captured_energy"] < 0.97


@pytest.mark.slow
@pytest.mark.gl43
def test_mesh_warp_converges_to_sinusoid_closed_form(gl):
    """Exact coverage is the box filter of the mesh's irradiance, as the closed form is of the surface's: from
    K = 1 the error falls at least 2x per refinement to below 1e-4 at K = 8 (measured 8.2e-4, 3.2e-4, 1.1e-4,
    4.6e-5); pixel-centre coverage from K = 2 by 0.7x per refinement, towards the gap between the irradiance
    at pixel centres and its box filter."""
    from reference.stratified import closed_form_sinusoid
    scene = make_scene(**SINUSOID)
    cf = closed_form_sinusoid(scene)
    errs = {k: rel_l1(mesh(scene, k).map, cf) for k in (1, 2, 4, 8)}
    seq = [errs[k] for k in (1, 2, 4, 8)]
    assert all(b < a / 2 for a, b in zip(seq, seq[1:])), errs
    assert errs[8] < 1e-4, errs
    centre = {k: rel_l1(mesh(scene, k, coverage="pixel-centre").map, cf) for k in (2, 4, 8, 16)}
    seq = [centre[k] for k in (2, 4, 8, 16)]
    assert all(b < 0.7 * a for a, b in zip(seq, seq[1:])), centre


@pytest.mark.gl43
def test_mesh_warp_folds_add_up_or_overwrite(gl):
    """Without folds the two fold modes agree exactly. Where the refracted grid folds (focal lines before the
    ground) exact coverage keeps the tile's light to 1e-5; pixel-centre adding keeps it to a few percent
    (slivers of tiny area and huge intensity make pixel-centre coverage noisy) and overwriting (WebGL Water,
    HDRP) loses much of it; adding is never below overwriting. Exact coverage refuses 'overwrite'."""
    gentle = make_scene(**SINUSOID)
    pc = dict(coverage="pixel-centre")
    assert np.array_equal(mesh(gentle, 2, **pc).map, mesh(gentle, 2, fold="overwrite", **pc).map)
    from reference.stratified import closed_form_sinusoid
    with pytest.raises(ValueError):   # it does fold: the closed form's X(x) stops being monotone
        closed_form_sinusoid(make_scene(64, depth=4.0, waves=[(0.006, (3, 0), 0.3)]))
    folded = make_scene(64, depth=4.0, waves=[(0.006, (3, 0), 0.3), (0.004, (1, 2), 1.0)])
    light = mesh_energy(folded, folded.heights().astype(np.float32), 4)
    add, over = mesh(folded, 4, **pc).map, mesh(folded, 4, fold="overwrite", **pc).map
    assert np.all(over <= add)
    assert np.sum(add) / light == pytest.approx(1.0, abs=0.05)
    assert np.sum(over) / light < 0.6
    assert np.sum(mesh(folded, 4).map) / light == pytest.approx(1.0, abs=1e-5)
    with pytest.raises(InputError, match="pixel-centre"):
        mesh(folded, 4, fold="overwrite")


# ------------------------------------------------------------------ refusals and bad parameters
def test_two_pass_compute_refuses_a_context_without_4_3(gl, tmp_path, monkeypatch, capsys):
    with pytest.raises(InputError, match="4.3"):
        REGISTRY["two-pass-compute"].check_fits(Context33(gl), 32, MethodParams(radius=2))
    import caustics.render
    monkeypatch.setattr(caustics.render, "_DEFAULT_POOL", MethodPool(Context33(gl)))
    scene, out = _scene_file(tmp_path), tmp_path / "m.exr"
    assert main(["render", str(scene), "--method", "two-pass-compute", "--out", str(out), "--repeats", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "OpenGL 4.3" in err and not out.exists()


def test_exact_coverage_refuses_a_context_without_4_3(gl):
    """Exact coverage is compute shaders: refused on a 3.3 context, where pixel-centre coverage still runs."""
    with pytest.raises(InputError, match="4.3"):
        REGISTRY["mesh-warp"].check_fits(Context33(gl), 32, MethodParams())
    REGISTRY["mesh-warp"].check_fits(Context33(gl), 32, MethodParams(options=MeshWarpOptions(coverage="pixel-centre")))


def _scene_file(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text("[surface]\nsize = 1.0\nresolution = 16\ndepth = 0.25\nior = 1.333\n"
                 "[[surface.waves]]\namplitude = 0.002\ncycles = [1, 1]\n")
    return p


BAD = [
    (["--radius", "-1"], "--radius"),
    (["--radius", "x"], "--radius"),
    (["--memory-budget", "1KiB"], "budget"),
    (["--weight", "heavy"], "--weight"),
]
BAD_MESH = [   # mesh-warp's own options: its Options dataclass checks them
    (["--mesh-grid", "0"], "--mesh-grid: must be in [1, 64]"),
    (["--mesh-grid", "65"], "--mesh-grid: must be in [1, 64]"),
    (["--mesh-grid", "two"], "--mesh-grid"),
    (["--fold", "blend"], "--fold"),
    (["--mesh-surface", "bilinear"], "--mesh-surface"),
    (["--coverage", "area"], "--coverage"),
    (["--max-gain", "0.5"], "--max-gain: must be >= 1"),
    (["--max-gain", "inf"], "--max-gain: must be finite"),
    (["--max-gain", "x"], "--max-gain"),
    (["--fold", "overwrite"], "pixel-centre"),
]
CASES = ([(m, a, n) for m in PEERS for a, n in BAD] + [("mesh-warp", a, n) for a, n in BAD_MESH]
         + [(m, ["--mesh-grid", "2"], "--mesh-grid: not an option of " + m) for m in PEERS if m != "mesh-warp"])


@pytest.mark.parametrize("method,args,names", CASES, ids=[f"{m} {' '.join(a)}" for m, a, _ in CASES])
def test_bad_parameters_exit_2_with_one_line(gl, tmp_path, capsys, method, args, names):
    """Bad values, and another method's options, are refused in one line (exit 2) before anything is written."""
    scene, out = _scene_file(tmp_path), tmp_path / "m.exr"
    try:
        rc = main(["render", str(scene), "--method", method, "--out", str(out), "--repeats", "1"] + args)
    except SystemExit as e:   # argparse's own errors (choices, int types) exit 2 from parse_args
        rc = e.code
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1 and names in err, err
    assert not out.exists()


@pytest.mark.gl43
def test_sizes_beyond_the_context_are_refused_before_allocating(gl):
    with pytest.raises(InputError, match="LAYERS"):
        REGISTRY["two-pass-compute"].check_fits(gl, 64, MethodParams(radius=1500))
    with pytest.raises(InputError, match="vertices per edge"):
        REGISTRY["mesh-warp"].check_fits(gl, 1024, MethodParams(options=MeshWarpOptions(mesh_grid=64)))
    for name in PEERS:
        with pytest.raises(InputError, match="budget"):
            REGISTRY[name].check_fits(gl, 4096, MethodParams(radius=15, memory_budget=2**20))
    for bad in (dict(mesh_grid=1.5), dict(mesh_grid=True), dict(fold="x"), dict(mesh_surface="x"), dict(coverage="x"),
                dict(max_gain=0.0), dict(max_gain="10"), dict(max_gain=float("nan")), dict(fold="overwrite")):
        with pytest.raises(InputError):
            MeshWarpOptions(**bad)


# ------------------------------------------------------------------ bound, benchmark, sweeps
@pytest.mark.gl43
def test_bytes_bound_moves_the_bytes(gl):
    from caustics.methods.bound import BytesBound
    b = BytesBound(gl)
    try:
        src = np.arange(4000, dtype=np.float32)
        b._buffers(16000, 4800)
        b.src.write(src.tobytes())
        b.run(16000, 4800)
        got = np.frombuffer(b.dst.read(4800), dtype=np.float32).reshape(-1, 4)
        want = np.zeros((300, 4))
        np.add.at(want, np.arange(1000) % 300, src.reshape(-1, 4))
        np.testing.assert_array_equal(got, want)
        # Chunked like a transfer over GL_MAX_SHADER_STORAGE_BLOCK_SIZE: every byte still read.
        b.limit = 4096
        parts = b._dispatches(40000, 100)
        assert sum(p[1] for p in parts) == 40000 and all(p[1] <= 4096 and p[3] > 0 for p in parts)
    finally:
        b.release()


@pytest.mark.slow
@pytest.mark.gl43
def test_benchmark_lists_every_method_with_its_bound(gl, tmp_path):
    import pandas as pd
    from experiments.benchmark import main as bench
    out = tmp_path / "b.csv"
    bench(["--methods", "all", "--resolutions", "32", "--radii", "1,2", "--repeats", "1", "--mesh-grid", "1,2",
           "--out", str(out)])
    df = pd.read_csv(out)
    assert set(df["method"]) == set(REGISTRY) and (df["status"] == "ok").all()
    assert (df["bound_ms"] > 0).all() and (df["x_bound"] > 0).all()
    mw = df[df["method"] == "mesh-warp"]
    assert sorted(mw["mesh_grid"].unique()) == [1, 2] and not mw["radius_applies"].any()


@pytest.mark.gl43
def test_sweep_axes_reach_the_method(gl, tmp_path):
    from experiments.runner import run_sweep
    from experiments.sweep import sweep_from_dict
    sw = sweep_from_dict({
        "sweep": {"name": "peers", "repeats": 1},
        "scene": {"surface": {"size": 1.0, "resolution": 16, "depth": 0.3, "ior": 1.333,
                              "waves": [{"amplitude": 0.003, "cycles": [1, 1]}]}},
        "reference": {"estimator": "stratified", "supersample": 2},
        "axes": {"method": ["mesh-warp"], "mesh_grid": [1, 4], "fold": ["add"]},
        "cells": [{"method": m, "radius": 2} for m in ("naive-gather", "scatter", "two-pass-compute")]})
    cells = sw.expand()
    assert [c.options.get("mesh_grid") for c in cells[:2]] == [1, 4]
    df = run_sweep(sw, tmp_path / "run", progress=False, validate=False)
    assert (df["status"] == "ok").all() and len(df) == 5
    mw = df[df["method"] == "mesh-warp"].sort_values("axis_mesh_grid")
    assert mw["rel_l1"].nunique() == 2   # K reached the renderer (exact coverage: the same light at every K)
    assert mw["firefly_peak_ratio"].notna().all()
    with pytest.raises(InputError, match="axis 'mesh_grid' = 0: must be in"):
        sweep_from_dict({**sw.to_dict(), "axes": {"method": ["mesh-warp"], "mesh_grid": [0]}, "cells": []})


def test_sweep_takes_coverage_and_max_gain_axes():
    from experiments.sweep import sweep_from_dict
    base = {"sweep": {"name": "mesh-options"},
            "scene": {"surface": {"size": 1.0, "resolution": 16, "depth": 0.3, "ior": 1.333}},
            "reference": {"estimator": "stratified", "supersample": 2}}
    cells = sweep_from_dict({**base, "axes": {"method": ["mesh-warp"], "coverage": ["exact", "pixel-centre"],
                                              "max_gain": [5.0]}}).expand()
    assert [c.options for c in cells] == [{"coverage": "exact", "max_gain": 5.0},
                                          {"coverage": "pixel-centre", "max_gain": 5.0}]
    with pytest.raises(InputError, match="pixel-centre"):   # overwrite with exact coverage (the default)
        sweep_from_dict({**base, "axes": {"method": ["mesh-warp"], "fold": ["overwrite"]}}).expand()


@pytest.mark.gl43
def test_map_writes_auto_follows_the_renderer_rule(gl, rng, monkeypatch):
    """``map_writes = auto`` takes MAP_WRITES's choice for this renderer, once, when the method is made: with the
    rule set to the buffer the shader adds to the buffer (the same map as the image's to float rounding), and the
    memory estimate (made before any context) counts the buffer wherever the rule may pick it."""
    from caustics.gl import is_software
    from caustics.methods import base
    kind = "software" if is_software(gl) else "gpu"
    scene = scene_with_displacement(rng, 5.0, 40, 30.0, 120.0)
    cls = REGISTRY["scatter-compute"]
    maps = {}
    for choice in ("image", "buffer"):
        monkeypatch.setitem(base.MAP_WRITES["scatter-compute"], kind, choice)
        m = cls(gl, 40, MethodParams())                   # not pooled: made under this rule
        try:
            assert m.map_in_buffer == (choice == "buffer") and len(m.map_buffers) == (1 if choice == "buffer" else 0)
            assert m.config == ("map buffer" if choice == "buffer" else "")
            m.set_scene(scene)
            m.upload(scene.heights())
            m.frame()
            m.frame()                                     # a second frame: the buffer is cleared in each
            maps[choice] = m.read_map()
        finally:
            m.release()
    assert np.max(maps["image"]) > 0
    assert np.max(np.abs(maps["buffer"] - maps["image"])) <= 1e-6 * np.max(maps["image"])
    auto = MethodParams(options=cls.Options(map_writes="auto"))
    image = MethodParams(options=cls.Options(map_writes="image"))
    assert cls.intermediate_bytes(40, auto) - cls.intermediate_bytes(40, image) == 4 * 40 * 40   # the rule has a buffer
    for k in ("software", "gpu"):
        monkeypatch.setitem(base.MAP_WRITES["scatter-compute"], k, "image")
    assert cls.intermediate_bytes(40, auto) == cls.intermediate_bytes(40, image)                # no rule picks it


def test_every_method_that_adds_into_the_map_has_a_map_writes_rule():
    """Each registered method with map atomics has its own measured rule in MAP_WRITES; a method the table does not
    name (a plugin's) gets the image on every renderer, not a KeyError."""
    from caustics.methods import base
    adders = [name for name, cls in REGISTRY.items() if issubclass(cls, base.AddsToMap)]
    assert sorted(adders) == sorted(base.MAP_WRITES)
    assert base.map_writes_rule("a.plugin:Method") == {"software": "image", "gpu": "image"}
