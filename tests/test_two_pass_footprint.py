"""two-pass-footprint (fragment, compute and fused): its passes are the float64 footprint gather, its
pre-pass is the float64 mirror, it is exact on flat water, keeps all the light once the window
holds every box (and --radius auto knows when that is), and it is more accurate than the two-pass
against the noise-free reference and the sinusoid's closed form."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from caustics import footprint, optics
from caustics.auto_radius import auto_radius
from caustics.beams import search_centre
from caustics.errors import InputError
from caustics.methods import REGISTRY, MethodParams
from caustics.render import MethodPool, render
from conftest import Context33, make_scene, scene_with_displacement

POOL = MethodPool()
FORMS = ("two-pass-footprint", "two-pass-footprint-compute", "two-pass-footprint-fused")
# Focal lines just below the ground: boxes from ~0.1 px (focused) to ~2 px (spread) wide, R = 3 holds them all.
FOCUSING = dict(resolution=64, depth=0.6, zenith=20.0, azimuth=30.0,
                waves=[(0.008, (4, 0), 0.0), (0.004, (0, 4), 1.0), (0.002, (3, 5), 0.5)])


def gl_map_and_beams(method, scene, radius, weight="physical"):
    res = render(scene, method=method, radius=radius, weight=weight, repeats=1, pool=POOL)
    m = POOL.get(method, scene.resolution, MethodParams(radius=radius, weight=weight))
    return res, m.read_footprint_beams()


def rel_l1(m, r):
    return float(np.sum(np.abs(m - r)) / np.sum(np.abs(r)))


# ------------------------------------------------------------------ against the float64 mirror
@pytest.mark.parametrize("method", FORMS)
@pytest.mark.parametrize("zenith,azimuth", [(0.0, 0.0), (35.0, 27.0)])
@pytest.mark.parametrize("radius", [0, 1, 3, 7, 16])
def test_glsl_passes_equal_footprint_gather(gl, rng, method, radius, zenith, azimuth):
    """max|GL - oracle| <= 1e-5 max(oracle) on the GL's own beams, displacements reaching ~0.8 R."""
    target = max(0.8 * radius, 0.4)
    scene = scene_with_displacement(rng, target, 64, zenith, azimuth)
    res, beams = gl_map_and_beams(method, scene, radius)
    assert res.largest_displacement == pytest.approx(target, rel=0.05)
    assert beams.wx.min() < 0.9 and beams.wx.max() > 1.1, "the boxes must differ from the unit square"
    oracle = footprint.gather_oracle(beams, radius, search_centre(scene))
    err = np.max(np.abs(res.map - oracle))
    assert err <= 1e-5 * np.max(oracle), f"max |GL - oracle| = {err:.3g}, max oracle = {np.max(oracle):.3g}"


@pytest.mark.slow
@pytest.mark.gl43
def test_radius_40_three_fragment_slices_and_compute_agree(gl, rng):
    """R = 40 (81 offsets: three fragment Pass 1 draws, 81 compute layers) is still the gather, in every form."""
    scene = scene_with_displacement(rng, 32.0, 96, 30.0, 200.0)
    maps = {}
    for method in FORMS:
        res, beams = gl_map_and_beams(method, scene, 40)
        oracle = footprint.gather_oracle(beams, 40, search_centre(scene))
        assert np.max(np.abs(res.map - oracle)) <= 1e-5 * np.max(oracle), method
        maps[method] = res.map
    for other in FORMS[1:]:
        assert np.max(np.abs(maps[FORMS[0]] - maps[other])) <= 1e-6 * np.max(maps[FORMS[0]]), other


@pytest.mark.parametrize("method", FORMS)
@pytest.mark.parametrize("weight", ["physical", "unit"])
def test_prepass_matches_float64_mirror(gl, method, weight):
    """Hits within 1e-4 px, weights within 1e-5, widths within 1e-4 px of caustics.footprint."""
    scene = make_scene(64, waves=[(0.012, (3, 1), 0.2), (0.008, (-2, 5), 1.3), (0.004, (7, -4), 2.0)],
                       zenith=40.0, azimuth=33.0)
    _, got = gl_map_and_beams(method, scene, 2, weight)
    want = footprint.beams_from_heights(scene, scene.heights().astype(np.float32), weight)
    for name, tol in (("dx", 1e-4), ("dy", 1e-4), ("weight", 1e-5), ("wx", 1e-4), ("wy", 1e-4)):
        assert np.max(np.abs(getattr(got, name) - getattr(want, name))) <= tol, name
    assert got.facing_away == want.facing_away
    assert want.wx.min() < 0.5 and want.wy.max() > 1.5


def test_five_point_slopes_and_widths_are_fourth_order():
    """On h = sin(k x) the five-point slope's error is 1 - (8 sin(kh) - sin(2kh)) / (6 kh), the central
    difference's 1 - sin(kh)/kh: at 8 texels per wavelength 1.2% against 10%."""
    n, texel = 64, 1.0 / 64
    x = (np.arange(n) + 0.5) * texel
    k = 2 * math.pi * 8
    h = np.tile(np.sin(k * x), (n, 1))
    hx, hy = footprint.fourth_order_slopes(h, texel)
    kh = k * texel
    np.testing.assert_allclose(hx[0], k * np.cos(k * x) * (8 * math.sin(kh) - math.sin(2 * kh)) / (6 * kh), atol=1e-9 * k)
    assert np.max(np.abs(hy)) < 1e-9
    assert 1 - (8 * math.sin(kh) - math.sin(2 * kh)) / (6 * kh) == pytest.approx(0.0119, abs=5e-4)
    # Widths: hits displaced by dx = A sin(kappa j) along x only stretch the box to |1 + dx'| (the same
    # five-point factor on the derivative) and leave wy = |(0, 1)| = 1.
    kappa, A = 2 * math.pi * 3 / n, 4.0
    j = np.tile(np.arange(n, dtype=float), (n, 1))
    wx, wy = footprint.footprint_widths(A * np.sin(kappa * j), np.zeros((n, n)))
    factor = (8 * math.sin(kappa) - math.sin(2 * kappa)) / 6
    np.testing.assert_allclose(wx, np.maximum(np.abs(1 + A * factor * np.cos(kappa * j)), footprint.MIN_WIDTH), atol=1e-12)
    np.testing.assert_array_equal(wy, 1.0)


# ------------------------------------------------------------------ flat water and energy
@pytest.mark.parametrize("method", FORMS)
@pytest.mark.parametrize("weight", ["physical", "unit"])
def test_flat_water_gives_cos_times_fresnel_everywhere(gl, method, weight):
    # The flat offset's fraction spreads each square over two columns: R = 0 holds it only under a vertical sun.
    for zenith, azimuth, radii in ((0.0, 0.0, (0, 2)), (30.0, 20.0, (1, 2)), (60.0, 135.0, (1, 3))):
        scene = make_scene(32, zenith=zenith, azimuth=azimuth)
        for r in radii:
            res, beams = gl_map_and_beams(method, scene, r, weight)
            assert np.all(beams.wx == 1.0) and np.all(beams.wy == 1.0), "flat water's boxes are the unit square"
            np.testing.assert_allclose(res.map, optics.flat_irradiance(zenith, scene.ior), rtol=2e-6,
                                       err_msg=f"{method} at zenith {zenith}, R={r}")


def test_box_fraction_closed_forms():
    """A box's fractions over the pixels sum to 1 for any width; width 1 is the tent; the window mass
    counts the box, not its centre: a box of width 3 at d = 2.3 needs R = 4 where its centre needs 3."""
    e = np.linspace(-6, 6, 1201)
    for w in (1 / 16, 0.3, 1.0, 1.7, 4.2):
        total = sum(footprint.box_fraction(e + q, w) for q in range(-8, 9))
        np.testing.assert_allclose(total, 1.0, atol=1e-12)
    np.testing.assert_allclose(footprint.box_fraction(e, 1.0), np.maximum(0, 1 - np.abs(e)), atol=1e-15)
    assert footprint.box_fraction(0.2, 0.1) == 1.0 and footprint.box_fraction(0.5, 0.1) == pytest.approx(0.5)
    m = footprint._window_mass(np.array([2.3]), np.array([3.0]), 0, np.array([2, 3, 4]))[:, 0]
    np.testing.assert_allclose(m, [(2.5 - 0.8) / 3, (3.5 - 0.8) / 3, 1.0])
    tent = footprint._window_mass(np.array([2.3]), np.array([1.0]), 0, np.array([2, 3]))[:, 0]
    np.testing.assert_allclose(tent, [0.7, 1.0])


@pytest.mark.parametrize("method", FORMS)
def test_energy_exact_once_window_holds_every_box_and_auto_radius_predicts_it(gl, method):
    """sum(map) / sum(weights) is captured_fraction(R) (the float64 model --radius auto uses) at every R,
    1 from R = reach (every box whole) on, below 1 before; auto_radius(fraction=1) is that reach."""
    scene = make_scene(**FOCUSING)
    want = footprint.beams_from_heights(scene, scene.heights().astype(np.float32))
    reach = footprint.reach(scene, want)
    assert reach >= 2 and want.wx.min() < 0.2 and want.wx.max() > 1.5
    a = auto_radius(scene, fraction=1.0, method=method)
    assert a["radius"] == reach and a["fraction_predicted"] == pytest.approx(1.0, abs=1e-12)
    predicted = footprint.captured_fraction(scene, want, range(reach + 2))
    for r in range(reach + 2):
        res, beams = gl_map_and_beams(method, scene, r)
        got = float(np.sum(res.map) / np.sum(beams.weight))
        assert got == pytest.approx(predicted[r], abs=2e-6), f"R={r}"
        if r >= reach:
            assert got == pytest.approx(1.0, abs=2e-6), f"R={r} >= reach {reach} must keep every box"
    assert predicted[reach - 1] < 1 - 1e-6
    assert all(b >= a for a, b in zip(predicted, predicted[1:]))


def test_render_cli_radius_auto_uses_the_footprint_rule(gl, tmp_path):
    """A scene where 98.5% of the light needs R = 2 for the boxes and R = 1 for the tents: the CLI picks 2."""
    from caustics.cli import main
    from caustics.exr import read_exr
    from caustics.scene import load_scene
    scene_path, out = tmp_path / "s.toml", tmp_path / "m.exr"
    scene_path.write_text("[surface]\nsize = 1.0\nresolution = 32\ndepth = 0.6\nior = 1.333\n"
                          "[[surface.waves]]\namplitude = 0.016\ncycles = [2, 0]\n"
                          "[[surface.waves]]\namplitude = 0.008\ncycles = [1, 2]\nphase = 1.0\n")
    sc = load_scene(scene_path)
    assert auto_radius(sc, fraction=0.985)["radius"] == 1
    assert main(["render", str(scene_path), "--method", "two-pass-footprint", "--radius", "auto",
                 "--energy-fraction", "0.985", "--out", str(out), "--repeats", "1"]) == 0
    recorded = json.loads(read_exr(out).attributes["auto_radius"])
    fb = footprint.beams_from_heights(sc, sc.heights().astype(np.float32))
    assert recorded["radius"] == 2
    assert footprint.captured_fraction(sc, fb, [1])[0] < 0.985 <= footprint.captured_fraction(sc, fb, [2])[0]


# ------------------------------------------------------------------ accuracy
@pytest.mark.slow
def test_more_accurate_than_two_pass_on_a_focusing_scene(gl, capsys):
    """Against the noise-free reference (s = 16), everything captured: measured ratio ~0.1 (asserted < 1/3)."""
    from reference.stratified import stratified_reference
    scene = make_scene(**FOCUSING)
    ref = stratified_reference(scene, 16).mean
    R = footprint.reach(scene, footprint.beams_from_heights(scene, scene.heights().astype(np.float32))) + 1
    tp = rel_l1(render(scene, method="two-pass", radius=R, repeats=1, pool=POOL).map, ref)
    fp = rel_l1(render(scene, method="two-pass-footprint", radius=R, repeats=1, pool=POOL).map, ref)
    with capsys.disabled():
        print(f"\nfocusing scene rel. L1: two-pass {tp:.4f}, two-pass-footprint {fp:.4f}, ratio {fp / tp:.3f}")
    assert fp < tp / 3, (tp, fp)


def test_converges_towards_the_sinusoid_closed_form(gl):
    """One sinusoid under a vertical sun (no focal line on the ground): the footprint's error against the
    closed form shrinks faster than the two-pass's as the texels per wavelength grow, and is below it."""
    from reference.stratified import closed_form_sinusoid
    errs = {}
    for n in (32, 64, 128):
        scene = make_scene(n, depth=0.3, waves=[(0.006, (3, 0), 0.3)])
        cf = closed_form_sinusoid(scene)
        R = footprint.reach(scene, footprint.beams_from_heights(scene, scene.heights().astype(np.float32))) + 1
        errs[n] = tuple(rel_l1(render(scene, method=m, radius=R, repeats=1, pool=POOL).map, cf)
                        for m in ("two-pass", "two-pass-footprint"))
    for n, (tp, fp) in errs.items():
        assert fp < tp / 3, (n, errs)
    assert errs[128][1] / errs[32][1] < errs[128][0] / errs[32][0], errs


@pytest.mark.gl43
@pytest.mark.parametrize("refract,map_writes", [("prepass", "image"), ("tile", "image"), ("prepass", "buffer"),
                                                ("tile", "buffer")])
@pytest.mark.parametrize("n,radius,disp", [(4, 2, None), (7, 2, None), (18, 2, None), (33, 0, 0.4), (64, 3, 2.4),
                                           (64, 16, 12.8)])
def test_fused_form_is_the_compute_form_wherever_it_refracts(gl, rng, refract, map_writes, n, radius, disp):
    """Refracted by the pre-pass or inside the deposit's tiles, added to the map image or to the storage buffer:
    the compute form's map to 1e-6 of the max (sums in atomic order) and the float64 footprint gather to 1e-5.
    4^2 and 7^2 are smaller than a tile and its 2-texel border, 18^2 leaves the second group of each row mostly
    outside the map (its border wraps; with the buffer, rows of 18 floats, not of a group's 16)."""
    if disp is None:   # maps too small for scene_with_displacement's waves: two gentle ones
        scene = make_scene(n, depth=0.5, waves=[(0.01, (1, 1), 0.3), (0.005, (1, -1), 1.0)], zenith=30.0, azimuth=40.0)
    else:
        scene = scene_with_displacement(rng, disp, n, 30.0, 200.0)
    comp = render(scene, method="two-pass-footprint-compute", radius=radius, repeats=1, pool=POOL).map
    res = render(scene, method="two-pass-footprint-fused", radius=radius, repeats=1, pool=POOL, refract=refract,
                 map_writes=map_writes)
    assert np.max(np.abs(res.map - comp)) <= 1e-6 * np.max(comp)
    m = POOL.get("two-pass-footprint-fused", n, MethodParams(radius=radius, options=REGISTRY[
        "two-pass-footprint-fused"].Options(refract=refract, map_writes=map_writes)))
    assert m.config == f"refract {refract}" + (", map buffer" if map_writes == "buffer" else "")
    if disp is not None:   # (scaled on central-difference slopes; the five-point ones are steeper at 33^2)
        assert res.largest_displacement == pytest.approx(disp, rel=0.1)
    beams = m.read_footprint_beams()     # the pre-pass's beams even where the frame does not run it
    oracle = footprint.gather_oracle(beams, radius, search_centre(scene))
    assert np.max(np.abs(res.map - oracle)) <= 1e-5 * np.max(oracle)


def test_fused_form_refracts_where_auto_says(gl):
    from caustics.gl import is_software
    from caustics.methods.two_pass_footprint import TILE_REFRACTION
    m = POOL.get("two-pass-footprint-fused", 32, MethodParams(radius=2))
    assert m.in_tile == TILE_REFRACTION["software" if is_software(gl) else "gpu"]
    assert m.uses_prepass == (not m.in_tile) and [p for p, _ in m.passes()] == ["deposit"]


# ------------------------------------------------------------------ refusals
@pytest.mark.gl43
def test_compute_forms_refuse_a_context_without_4_3_or_float_atomics(gl):
    for name in FORMS[1:]:
        with pytest.raises(InputError, match="4.3"):
            REGISTRY[name].check_fits(Context33(gl), 32, MethodParams(radius=2))

    class NoAtomics(Context33):
        version_code = 430
        extensions = set()
    with pytest.raises(InputError, match="two-pass-footprint-fused needs GL_NV_shader_atomic_float"):
        REGISTRY["two-pass-footprint-fused"].check_fits(NoAtomics(gl), 32, MethodParams(radius=2))
    for name in FORMS:
        with pytest.raises(InputError, match="budget"):
            REGISTRY[name].check_fits(gl, 4096, MethodParams(radius=15, memory_budget=2**20))


@pytest.mark.gl43
def test_timing_rows_interleave_every_timed_form(gl):
    """experiments.footprint_accuracy's timing table: every method of TIMED held at once (more than a default
    pool keeps) and timed, each against its baseline."""
    from experiments.footprint_accuracy import TIMED, timing_rows
    rows = timing_rows(32, 2, 2, MethodPool(), log=open("/dev/null", "w"))
    assert [r["method"] for r in rows] == [m for m, _ in TIMED] and len(TIMED) > 4
    for r in rows:
        assert r["frame_ms"] > 0 and (r["ratio_to_baseline"] == 1.0) == (r["method"] == r["baseline"])
