"""two-pass-fused is the N x N gather (float64 oracle) to the two-pass tolerance, at every tile it may
choose, and refuses with one line where no tile fits the context's shared memory."""
from __future__ import annotations

import numpy as np
import pytest

from caustics import optics
from caustics.beams import gather_oracle, search_centre
from caustics.cli import main
from caustics.errors import InputError
from caustics.methods import REGISTRY, MethodParams
from caustics.methods import two_pass_fused as fused
from caustics.render import MethodPool, render
from conftest import make_scene, scene_with_displacement

POOL = MethodPool()


def params(radius, **options):
    """two-pass-fused's MethodParams at ``radius`` with these options."""
    return MethodParams(radius=radius, options=fused.FusedOptions(**options))


def fused_error(scene, radius, pool=POOL, **options):
    """max |fused - oracle| / max(oracle), the oracle on the method's own pre-pass beams."""
    res = render(scene, method="two-pass-fused", radius=radius, repeats=1, pool=pool, **options)
    m = pool.get("two-pass-fused", scene.resolution, params(radius, **options))
    oracle = gather_oracle(m.read_beams(), radius, search_centre(scene))
    return float(np.max(np.abs(res.map - oracle)) / np.max(oracle)), res, m


# Resolutions that are not multiples of any tile edge (and one smaller than a tile), both suns.
CASES = [(0, 33, 0.0, 0.0), (1, 64, 35.0, 27.0), (3, 50, 0.0, 0.0), (7, 64, 35.0, 27.0), (7, 97, 60.0, 200.0),
         (16, 64, 0.0, 0.0), (16, 45, 35.0, 27.0), pytest.param(64, 40, 30.0, 120.0, marks=pytest.mark.slow)]


@pytest.fixture(params=["staged", "direct"])
def fetch(request):
    """The rows form, both ways of reading beams: staged in shared memory and texelFetch (its options)."""
    return {"form": "rows", "fetch": request.param}


FORM_OPTIONS = {"scatter": {"form": "scatter", "height_reads": "fetch", "region": "window"},
                "scatter-gather": {"form": "scatter", "height_reads": "gather", "region": "window"},
                "scatter-culled": {"form": "scatter", "region": "culled"},
                "texel-global": {"form": "texel", "accumulator": "global"},
                "texel-shared": {"form": "texel", "accumulator": "shared"},
                "staged": {"form": "rows", "fetch": "staged"}, "direct": {"form": "rows", "fetch": "direct"}}


@pytest.fixture(params=list(FORM_OPTIONS))
def form(request):
    """Every form, as its options: scatter (the default with float atomics, refracting in the dispatch; its
    heights fetched with wrapped indices or gathered from the repeating texture at unwrapped ones),
    texel (each texel refracted once, its products to the map with atomics: straight, llvmpipe's default,
    or through the shared accumulator) and rows (staged, direct)."""
    return request.param


@pytest.mark.gl43
@pytest.mark.parametrize("radius,n,zenith,azimuth", CASES)
def test_fused_equals_brute_force_gather(gl, rng, form, radius, n, zenith, azimuth):
    """max|GL - oracle| <= 1e-5 max(oracle), displacements reaching ~0.8 R so every window row carries light
    (R = 64 on a 40^2 map: the window wraps the tile three times over)."""
    target = max(0.8 * radius, 0.4)
    scene = scene_with_displacement(rng, target, n, zenith, azimuth)
    if form == "texel-shared" and fused.TexelTile(16, 8).shared_bytes(radius) > fused.max_shared_bytes(gl):
        with pytest.raises(InputError, match="GL_MAX_COMPUTE_SHARED_MEMORY_SIZE"):   # R = 64: too large a reach
            REGISTRY["two-pass-fused"].check_fits(gl, n, params(radius, **FORM_OPTIONS[form]))
        return
    err, res, m = fused_error(scene, radius, pool=MethodPool(), **FORM_OPTIONS[form])
    assert m.tile.form == FORM_OPTIONS[form]["form"]
    if m.tile.form == "scatter":
        assert m.tile.gathered == (form == "scatter-gather") or form == "scatter-culled"
        assert m.tile.culled == (form == "scatter-culled")
    if m.tile.form == "rows":
        assert m.tile.staged == (form == "staged")
    if m.tile.form == "texel":
        assert m.tile.shared == (form == "texel-shared")
    m.release()
    assert res.largest_displacement == pytest.approx(target, rel=0.05)
    assert err <= 1e-5, f"R={radius} n={n}: max |GL - oracle| / max = {err:.3g}"


@pytest.mark.gl43
def test_fused_is_two_pass_compute_within_rounding(gl, rng, form):
    scene = scene_with_displacement(rng, 5.0, 64, 30.0, 200.0)
    pool = MethodPool()
    f = render(scene, method="two-pass-fused", radius=6, repeats=1, pool=pool, **FORM_OPTIONS[form])
    assert pool.get("two-pass-fused", 64, params(6, **FORM_OPTIONS[form])).tile.form == FORM_OPTIONS[form]["form"]
    c = render(scene, method="two-pass-compute", radius=6, repeats=1, pool=pool)
    assert np.max(np.abs(f.map - c.map)) <= 1e-6 * np.max(c.map)


@pytest.mark.gl43
@pytest.mark.parametrize("zenith,azimuth,radii", [(0.0, 0.0, (0, 2, 9)), (60.0, 135.0, (1, 2, 9))])
def test_fused_flat_water_gives_cos_times_fresnel(gl, zenith, azimuth, radii, form):
    """(An oblique sun's flat shift is a fraction of a pixel off the search centre: R = 0 loses light there.)"""
    scene = make_scene(40, zenith=zenith, azimuth=azimuth)
    pool = MethodPool()
    for r in radii:
        res = render(scene, method="two-pass-fused", radius=r, repeats=1, pool=pool, **FORM_OPTIONS[form])
        np.testing.assert_allclose(res.map, optics.flat_irradiance(zenith, scene.ior), rtol=2e-6, err_msg=f"R={r}")


@pytest.mark.gl43
@pytest.mark.parametrize("tile", ["8x1x1", "16x3x2", "32x8x8", "8x64x1", "32x128x1"])
def test_every_tile_shape_gives_the_same_gather(gl, rng, fetch, tile):
    """Forced tiles: one output row per group, more slabs than rows, rows not a multiple of the slabs,
    a tile taller than the map."""
    scene = scene_with_displacement(rng, 5.0, 50, 35.0, 27.0)
    err, _, m = fused_error(scene, 7, pool=MethodPool(), tile=tile, **fetch)
    assert str(m.tile).split()[0] == tile and err <= 1e-5, (m.tile, err)
    m.release()


@pytest.mark.gl43
def test_small_shared_memory_falls_back_to_a_smaller_tile(gl, rng, monkeypatch, fetch):
    """With 6 KiB of shared memory (a fifth of GL 4.3's minimum) the tile shrinks and the map stays exact."""
    monkeypatch.setattr(fused, "max_shared_bytes", lambda ctx: 6144)
    tile = REGISTRY["two-pass-fused"].tile_for(gl, 16, fused.FusedOptions(**fetch))
    roomy = fused.choose_tile(16, 32768, fused.min_threads_for(gl), staged=tile.staged, many_threads=False)
    assert tile.shared_bytes(16) <= 6144 < roomy.shared_bytes(16)
    scene = scene_with_displacement(rng, 12.0, 48, 0.0, 0.0)
    err, _, m = fused_error(scene, 16, pool=MethodPool(), **fetch)
    assert m.tile == tile and err <= 1e-5, (m.tile, err)
    m.release()


def test_tile_choice_prefers_least_halo_within_the_limit():
    for radius in (0, 3, 7, 15, 31, 64):
        for limit in (32768, 49152):
            t = fused.choose_tile(radius, limit, min_threads=128)
            assert t.shared_bytes(radius) <= limit and t.tx * t.s >= 128
            better = [c for c in fused.CANDIDATES if c.shared_bytes(radius) <= limit and c.tx * c.s >= 128
                      and c.halo_factor(radius) < t.halo_factor(radius)]
            assert not better, (radius, limit, t, better[:3])
    assert fused.choose_tile(64, 4096, min_threads=32) is None


@pytest.mark.gl43
def test_no_tile_fits_is_refused_in_one_line(gl, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(fused, "max_shared_bytes", lambda ctx: 4096)
    with pytest.raises(InputError, match="GL_MAX_COMPUTE_SHARED_MEMORY_SIZE 4096"):   # the staged beams outgrow it
        REGISTRY["two-pass-fused"].check_fits(gl, 32, params(64, form="rows", fetch="staged"))
    scene, out = tmp_path / "s.toml", tmp_path / "m.exr"
    scene.write_text("[surface]\nsize = 1.0\nresolution = 16\ndepth = 0.25\nior = 1.333\n"
                     "[[surface.waves]]\namplitude = 0.002\ncycles = [1, 1]\n")
    rc = main(["render", str(scene), "--method", "two-pass-fused", "--radius", "64", "--out", str(out), "--repeats", "1",
               "--form", "rows", "--fetch", "staged"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1 and "shared memory" in err and not out.exists(), err


@pytest.mark.parametrize("options,match", [
    ({"form": "rows", "tile": "32x32"}, "tile '32x32': the rows form expects TXxTYxS"),
    ({"form": "rows", "tile": "axbxc"}, "tile 'axbxc'"), ({"form": "rows", "tile": "0x4x4"}, ">= 1"),
    ({"form": "rows", "fetch": "cached"}, "fetch: expected auto | staged | direct"),
    ({"form": "scatter", "tile": "32x16x4"}, "the scatter form expects TxL"), ({"form": "scatter", "tile": "0x8"}, ">= 1"),
    ({"form": "scatter", "stage_heights": "cached"}, "stage_heights: expected true | false"), ({"form": "bogus"}, "form: expected auto"),
    ({"form": "texel", "tile": "16"}, "the texel form expects TxL"), ({"form": "texel", "accumulator": "l2"}, "accumulator"),
    # An option of another form is refused, not ignored: with a form, or two forms' options together.
    ({"form": "scatter", "accumulator": "shared"}, "accumulator: an option of the texel form, not of form scatter"),
    ({"form": "texel", "fetch": "staged"}, "fetch: an option of the rows form"),
    ({"form": "rows", "stage_heights": True}, "stage_heights: an option of the scatter form"),
    ({"accumulator": "global", "stage_heights": True}, "options of different forms"),
    ({"form": "rows", "height_reads": "gather"}, "height_reads: an option of the scatter form"),
    ({"form": "scatter", "height_reads": "texture"}, "height_reads: expected auto | fetch | gather"),
    ({"stage_heights": True, "height_reads": "gather"}, "staged heights are read from shared memory"),
    ({"form": "texel", "region": "culled"}, "region: an option of the scatter form"),
    ({"region": "culled", "stage_heights": True}, "the staged heights are the whole region's"),
    ({"bounds": "interval"}, "the culled region's bounds pass"),
    ({"form": "texel", "bounds": "interval"}, "bounds: an option of the scatter form"),
    ({"empty_tiles": "clear"}, "the culled region's empty tiles"),
    ({"region": "culled", "empty_tiles": "skip"}, "empty_tiles: expected auto | store | clear")])
def test_bad_options_are_bad_input(options, match):
    with pytest.raises(InputError, match=match):
        fused.FusedOptions(**options)


@pytest.mark.gl43
def test_a_bad_option_on_the_command_line_is_one_line(gl, tmp_path, capsys):
    scene, out = tmp_path / "s.toml", tmp_path / "m.exr"
    scene.write_text("[surface]\nsize = 1.0\nresolution = 16\ndepth = 0.25\nior = 1.333\n")
    rc = main(["render", str(scene), "--method", "two-pass-fused", "--out", str(out), "--form", "scatter",
               "--accumulator", "shared"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1 and "texel form" in err and not out.exists(), err


def test_tile_none_on_the_command_line_is_the_default_tile():
    """'none' is the None of ``tile: str | None``, not a tile named 'none' (flags, sweep axes, benchmark lists)."""
    from caustics.methods.options import build_options
    assert build_options(fused.FusedOptions, {"tile": "none", "form": "texel"}, text=True) == fused.FusedOptions(form="texel")
    assert build_options(fused.FusedOptions, {"tile": "32x8"}, text=True).tile == "32x8"


def test_options_pin_their_form():
    """form auto with another form's option is that form; a tile alone is the scatter form's (TxL) or the
    rows form's (TXxTYxS)."""
    class Ctx:
        info = {"GL_RENDERER": "llvmpipe (LLVM 15.0.6, 256 bits)"}
        extensions = {fused.FLOAT_ATOMICS}
    for options, want in [({"accumulator": "shared"}, "texel"), ({"stage_heights": True}, "scatter"),
                          ({"height_reads": "fetch"}, "scatter"),
                          ({"fetch": "direct"}, "rows"), ({"tile": "32x8"}, "scatter"), ({"tile": "32x8x4"}, "rows"),
                          ({"tile": "32x8", "accumulator": "global"}, "texel"), ({}, "texel")]:
        assert fused.form_for(Ctx(), 31, fused.FusedOptions(**options)) == want, options


@pytest.mark.gl43
@pytest.mark.parametrize("form,tile", [("rows", "32x128x16"), ("scatter", "128x8"), ("scatter", "32x64")])
def test_a_forced_tile_over_the_limit_is_refused(gl, form, tile):
    """Over the shared memory (rows 32x128x16, scatter 128^2 floats = 64 KiB) or the invocations (64^2)."""
    with pytest.raises(InputError, match="GL_MAX_COMPUTE_SHARED_MEMORY_SIZE"):
        REGISTRY["two-pass-fused"].check_fits(gl, 32, params(7, form=form, tile=tile))


@pytest.mark.gl43
@pytest.mark.parametrize("heights", ["fetch", "gather", "staged"])
@pytest.mark.parametrize("tile", ["1x1", "7x3", "16x16", "64x32"])
def test_every_scatter_tile_gives_the_same_gather(gl, rng, tile, heights):
    """Forced scatter tiles: one pixel per group, a tile edge that divides nothing, as many invocations
    as pixels, fewer invocations than pixels; R = 7 on a 50^2 map (tiles overhang the edge); heights
    fetched or gathered per texel or staged in shared memory (64x32 staged needs 41 KiB: over llvmpipe's
    32 KiB, refused in one line)."""
    options = {"form": "scatter", "tile": tile, "stage_heights": heights == "staged",
               **({} if heights == "staged" else {"height_reads": heights})}
    scene = scene_with_displacement(rng, 5.0, 50, 35.0, 27.0)
    want = fused.ScatterTile(*(int(v) for v in tile.split("x")), staged=heights == "staged", gathered=heights == "gather")
    if want.shared_bytes(7) > fused.max_shared_bytes(gl):
        with pytest.raises(InputError, match="GL_MAX_COMPUTE_SHARED_MEMORY_SIZE"):
            REGISTRY["two-pass-fused"].check_fits(gl, 50, params(7, **options))
        return
    err, _, m = fused_error(scene, 7, pool=MethodPool(), **options)
    assert m.tile == want and not m.uses_prepass and err <= 1e-5, (m.tile, err)
    m.release()


@pytest.mark.gl43
@pytest.mark.parametrize("reads", ["fetch", "gather"])
@pytest.mark.parametrize("layout", ["list", "columns"])
@pytest.mark.parametrize("radius,n,tile", [(3, 50, "64x32"), (7, 97, "32x32"), (40, 24, "16x16"), (0, 33, "7x3")])
def test_both_lane_layouts_give_the_same_gather(gl, rng, monkeypatch, layout, radius, n, tile, reads):
    """The scatter form's region dealt out as one list (LIST_LANES) or by columns, each forced whatever the
    lanes' use, its heights fetched or gathered (each layout has its own loop for both): a map smaller
    than the region (R = 40 on 24^2: the list's wrap subtracts several periods, the gathers sample
    unwrapped indices several periods out, negative ones too), R = 0, an edge that divides nothing,
    displacements of several pixels."""
    monkeypatch.setattr(fused, "LIST_LANES_BELOW", 2.0 if layout == "list" else 0.0)
    compiled = []                                    # the scatter shader's defines, as compiled
    shader = fused.TwoPassFused.shader

    def recording(self, name, defines=None):
        if name == "two_pass_fused_scatter.comp.glsl":
            compiled.append(dict(defines or {}))
        return shader(self, name, defines)
    monkeypatch.setattr(fused.TwoPassFused, "shader", recording)
    scene = scene_with_displacement(rng, max(0.8 * radius, 3.0), n, 35.0, 27.0)
    err, res, m = fused_error(scene, radius, pool=MethodPool(), form="scatter", tile=tile, height_reads=reads)
    assert m.tile.list_lanes(radius) == (layout == "list") and m.tile.gathered == (reads == "gather")
    assert err <= 1e-5, (m.tile, err)
    assert compiled and all(("LIST_LANES" in d) == (layout == "list") for d in compiled)
    assert all(("GATHER_HEIGHTS" in d) == (reads == "gather") for d in compiled)
    if reads == "gather":   # the same heights in the same order: the fetched form's map to rounding
        fetched = render(scene, method="two-pass-fused", radius=radius, repeats=1, pool=MethodPool(), form="scatter",
                         tile=tile, height_reads="fetch").map
        np.testing.assert_allclose(res.map, fetched, rtol=0, atol=1e-6 * fetched.max())
    m.release()


def test_height_reads_default():
    """auto gathers (measured faster on llvmpipe and on an H100); fetches only when asked; staged heights are neither."""
    assert fused.gathered_for(fused.FusedOptions()) and fused.gathered_for(fused.FusedOptions(height_reads="gather"))
    assert not fused.gathered_for(fused.FusedOptions(height_reads="fetch"))
    assert not fused.gathered_for(fused.FusedOptions(stage_heights=True))
    assert str(fused.ScatterTile(64, 8, gathered=True)) == "scatter 64x8 gathered"


def test_gpu_scatter_tile_by_resolution():
    """The measured GPU rule: 64-pixel tiles, 32 where 64 makes too few groups (whatever R); the list layout
    only where columns leave over a tenth of the lane steps idle."""
    t = fused.gpu_scatter_tile
    assert t(512).t == 32                                                 # 64 groups of 64 pixels: too few
    assert [t(n).t for n in (724, 1024, 4096)] == [64] * 3                # 144+ groups: enough
    assert t(None) == fused.GPU_SCATTER_TILE and {t(n).l for n in (64, 512, 8192)} == {32}
    # whatever R: the method's own tile at R = 7 (512^2) and R = 31 (2048^2) is checked below
    lanes = [fused.ScatterTile(64, 32).list_lanes(r) for r in (0, 3, 7, 15, 31)]
    assert lanes == [False, True, True, False, False]                      # W = 64, 70, 78, 94, 126 over 32 lanes
    assert not any(fused.ScatterTile(64, 8).list_lanes(r) for r in range(0, 65))   # llvmpipe's 8 lanes: always full


@pytest.mark.gl43
def test_the_method_takes_the_gpu_tile_for_its_resolution(gl, monkeypatch):
    """Off llvmpipe the tile follows the resolution the method is made for, with the GPU's 48 KiB of shared
    memory."""
    monkeypatch.setattr(fused, "is_software", lambda ctx: False)
    monkeypatch.setattr(fused, "max_shared_bytes", lambda ctx: 49152)
    scatter = fused.FusedOptions(form="scatter")
    assert REGISTRY["two-pass-fused"].tile_for(gl, 7, scatter, 512).t == 32
    assert REGISTRY["two-pass-fused"].tile_for(gl, 31, scatter, 2048).t == 64
    # Culled (4096^2 and up): 32 pixels by 16 x 16 invocations up to GPU_CULLED_SMALL_TILE_TO, 64 x 32 beyond.
    small = fused.GPU_CULLED_SMALL_TILE_TO
    for r, want in ((3, (32, 16)), (small, (32, 16)), (small + 1, (64, 32)), (31, (64, 32))):
        got = REGISTRY["two-pass-fused"].tile_for(gl, r, scatter, fused.CULLED_FROM)
        assert got.culled and (got.t, got.l) == want, (r, got)
    assert REGISTRY["two-pass-fused"].tile_for(gl, 7, fused.FusedOptions(form="scatter", region="window"),
                                               fused.CULLED_FROM).t == 64
    # Where the shared memory would shrink the culled rule's own tile, auto takes the whole region (its tile shrunk
    # too); asked for, the culled region keeps its shrunk tile.
    small = fused.with_cull(fused.GPU_CULLED_SMALL_TILE, 7, fused.CULLED_FROM, True).shared_bytes(7)
    monkeypatch.setattr(fused, "max_shared_bytes", lambda ctx: small - 4)
    auto = REGISTRY["two-pass-fused"].tile_for(gl, 7, scatter, fused.CULLED_FROM)
    asked = REGISTRY["two-pass-fused"].tile_for(gl, 7, fused.FusedOptions(form="scatter", region="culled"),
                                                fused.CULLED_FROM)
    assert not auto.culled and auto.shared_bytes(7) <= small - 4
    assert asked.culled and asked.t < fused.GPU_CULLED_SMALL_TILE.t
    m = REGISTRY["two-pass-fused"](gl, 512, params(7, form="scatter"))
    assert m.tile == fused.ScatterTile(32, 32, gathered=True)
    m.release()


@pytest.mark.gl43
def test_the_region_is_culled_by_default_where_it_was_measured_to_pay(gl, monkeypatch):
    """region auto: on llvmpipe culled from SOFTWARE_CULLED_FROM_RADIUS at any resolution, the whole region below it;
    on a GPU culled from CULLED_FROM at any radius (with the interval bounds), the whole region below it; never with
    staged heights; region asked for wins either way."""
    tile = lambda r, n, **o: REGISTRY["two-pass-fused"].tile_for(gl, r, fused.FusedOptions(form="scatter", **o), n)
    big, wide = fused.CULLED_FROM, fused.SOFTWARE_CULLED_FROM_RADIUS
    assert not tile(wide - 1, big).culled and not tile(7, 8192).culled           # llvmpipe
    assert tile(wide, 64).culled and tile(wide, 64).interval and tile(wide + 8, 1024).culled
    assert not tile(wide, 64, region="window").culled and tile(7, 64, region="culled").culled
    assert not tile(wide, 64, stage_heights=True).culled
    # Where the block list's room would shrink the default tile or not fit, auto keeps the whole region's tile.
    whole, culled = tile(wide, 1024, region="window"), tile(wide, 1024, region="culled")
    monkeypatch.setattr(fused, "max_shared_bytes", lambda ctx: culled.shared_bytes(wide) - 4)
    assert whole.shared_bytes(wide) < culled.shared_bytes(wide) - 4
    assert tile(wide, 1024) == tile(wide, 1024, region="window") == whole
    assert tile(wide, 1024, region="culled").t < whole.t                       # asked for: culled, a smaller tile
    monkeypatch.setattr(fused, "is_software", lambda ctx: False)
    monkeypatch.setattr(fused, "max_shared_bytes", lambda ctx: 49152)
    assert not tile(7, big // 2).culled and not tile(wide, big // 2).culled and not tile(7, None).culled
    assert tile(7, big).culled and tile(7, big).interval and tile(3, 2 * big).culled
    assert not tile(7, big, region="window").culled
    assert not tile(7, big, stage_heights=True).culled and tile(7, big, stage_heights=True).staged
    assert tile(7, big // 2, region="culled", bounds="refract").culled and not tile(7, big // 2, region="culled", bounds="refract").interval


@pytest.mark.gl43
@pytest.mark.parametrize("radius,n", [(0, 33), (16, 40), (39, 24)])
def test_staged_heights_give_the_same_gather_at_any_radius(gl, rng, radius, n):
    """Staged heights with a window that wraps the map (R = 39 on 24^2: the staged region holds each texel
    several times), and R = 0."""
    scene = scene_with_displacement(rng, max(0.8 * radius, 0.4), n, 35.0, 27.0)
    err, _, m = fused_error(scene, radius, pool=MethodPool(), form="scatter", stage_heights=True, tile="8x8")
    assert m.tile.staged and err <= 1e-5, (m.tile, err)
    m.release()


@pytest.mark.gl43
def test_scatter_form_falls_back_to_a_smaller_tile(gl, monkeypatch):
    monkeypatch.setattr(fused, "max_shared_bytes", lambda ctx: 2048)
    tile = REGISTRY["two-pass-fused"].tile_for(gl, 7, fused.FusedOptions(form="scatter"))
    assert tile.shared_bytes(7) <= 2048 and tile.t >= 16
    # Staged heights grow with R: the default tile shrinks until they fit, at every R the window allows.
    monkeypatch.undo()
    staged = fused.FusedOptions(form="scatter", stage_heights=True)
    limit = fused.max_shared_bytes(gl)
    for radius in (0, 7, 31):
        tile = REGISTRY["two-pass-fused"].tile_for(gl, radius, staged)
        assert tile.staged and tile.shared_bytes(radius) <= limit, (radius, tile)
    with pytest.raises(InputError, match="two-pass-fused .* with staged heights"):
        REGISTRY["two-pass-fused"].tile_for(gl, 128, staged)      # (2R + 3)^2 floats alone exceed the limit


@pytest.mark.gl43
@pytest.mark.parametrize("accum", ["shared", "global"])
@pytest.mark.parametrize("tile", ["1x1", "7x3", "16x16", "32x8", "64x8"])
def test_every_texel_tile_gives_the_same_gather(gl, rng, tile, accum):
    """Forced texel tiles: one texel per group, an edge that divides nothing, one texel per invocation,
    several; R = 7 on a 50^2 map (tiles overhang the edge, the accumulator wraps it); products through the
    shared accumulator or straight to the map.  Two frames in a row give the same map: each clears it."""
    scene = scene_with_displacement(rng, 5.0, 50, 35.0, 27.0)
    err, _, m = fused_error(scene, 7, pool=MethodPool(), form="texel", tile=tile, accumulator=accum)
    want = fused.TexelTile(*(int(v) for v in tile.split("x")), shared=accum == "shared")
    assert m.tile == want and not m.uses_prepass and err <= 1e-5, (m.tile, err)
    first = m.read_map()
    m.frame()
    np.testing.assert_allclose(m.read_map(), first, rtol=1e-6, atol=1e-7 * first.max())
    m.release()


@pytest.mark.gl43
def test_texel_form_accumulator_falls_back_to_map_atomics(gl, rng):
    """The texel form's default is map atomics at every R (forced tiles too), on llvmpipe and on a GPU (both
    measured faster).  At R = 64 map atomics are exact; the accumulator asked for there is refused in one line."""
    texel = fused.FusedOptions(form="texel")
    limit = fused.max_shared_bytes(gl)
    assert not any(REGISTRY["two-pass-fused"].tile_for(gl, r, texel).shared for r in (0, 7, 16, 64))
    assert not REGISTRY["two-pass-fused"].tile_for(gl, 7, fused.FusedOptions(form="texel", tile="32x8")).shared

    class Gpu:
        info = {"GL_RENDERER": "NVIDIA H100 80GB HBM3/PCIe/SSE2"}
    t = fused.TexelTile(32, 16)
    assert not any(fused.default_shared(Gpu(), t, r, 49152) for r in (0, 3, 7, 16, 31))
    assert fused.TexelTile(16, 8).shared_bytes(64) > limit
    scene = scene_with_displacement(rng, 30.0, 40, 30.0, 120.0)
    err, _, m = fused_error(scene, 64, pool=MethodPool(), form="texel")
    assert not m.tile.shared and err <= 1e-5, (m.tile, err)
    m.release()
    with pytest.raises(InputError, match="GL_MAX_COMPUTE_SHARED_MEMORY_SIZE"):
        REGISTRY["two-pass-fused"].check_fits(gl, 40, params(64, form="texel", accumulator="shared"))


def test_the_scatter_form_is_the_default_only_with_float_atomics():
    class Ctx:
        info = {"GL_RENDERER": "test"}
        def __init__(self, ext): self.extensions = ext
    assert fused.form_for(Ctx({fused.FLOAT_ATOMICS})) == "scatter" and fused.form_for(Ctx(set())) == "rows"
    # By R: on llvmpipe the texel form once the scatter form's halo passes 2.2 texels a pixel (R = 16, 31 at
    # the 64-pixel tile), on a GPU the scatter form at every R; without float atomics rows, whatever R.
    soft = Ctx({fused.FLOAT_ATOMICS})
    soft.info = {"GL_RENDERER": "llvmpipe (LLVM 15.0.6, 256 bits)"}
    assert [fused.form_for(soft, r) for r in (0, 3, 7, 15, 16, 31)] == ["scatter"] * 4 + ["texel"] * 2
    assert fused.form_for(soft, 31, fused.FusedOptions(tile="32x8")) == "scatter"   # a forced tile alone: scatter's
    assert {fused.form_for(Ctx({fused.FLOAT_ATOMICS}), r) for r in (0, 7, 31, 64)} == {"scatter"}
    assert fused.form_for(Ctx(set()), 31) == "rows"
    for forced in ("scatter", "texel"):
        with pytest.raises(InputError, match=fused.FLOAT_ATOMICS):
            fused.form_for(Ctx(set()), options=fused.FusedOptions(form=forced))


def test_fused_needs_no_intermediate_memory():
    """The frame's memory is the height, beam and map textures only, whatever R."""
    cls = REGISTRY["two-pass-fused"]
    assert cls.intermediate_bytes(1024, MethodParams(radius=64)) == 1024 * 1024 * (4 + 16 + 4)
    assert REGISTRY["two-pass-compute"].intermediate_bytes(1024, MethodParams(radius=64)) > 20 * cls.intermediate_bytes(
        1024, MethodParams(radius=64))


@pytest.mark.slow
@pytest.mark.gl43
def test_fused_at_2048_flat_water_exact(gl):
    """A large map (2048 = 32 x 64 tiles of 64 rows, 1 ms of GL per frame on a GPU): flat water still exact."""
    scene = make_scene(2048, zenith=25.0, azimuth=70.0)
    res = render(scene, method="two-pass-fused", radius=2, repeats=1, pool=MethodPool())
    np.testing.assert_allclose(res.map, optics.flat_irradiance(25.0, scene.ior), rtol=2e-6)


# ------------------------------------------------------------------ the culled region
@pytest.mark.gl43
@pytest.mark.parametrize("reads,bounds", [("fetch", "refract"), ("gather", "refract"), ("fetch", "interval"),
                                          ("gather", "interval")])
@pytest.mark.parametrize("radius,n,tile", [(0, 32, "8x8"), (3, 50, "16x8"), (7, 97, "32x32"), (40, 24, "16x16"),
                                           (31, 128, "64x8"), (3, 12, "8x8"), (5, 40, "7x3")])
def test_the_culled_region_gives_the_whole_regions_sums(gl, rng, radius, n, tile, reads, bounds):
    """Visiting only the blocks whose beams can land in the tile adds the same products as visiting the whole
    region, with either bounds pass: maps that are no multiple of the block (partial blocks), a window wider
    than the map (R = 40 on 24^2: each block met once per period), R = 0, a map of 12 texels, 3 x 3
    invocations (the loop for groups that are no multiple of a block); the oracle to 1e-5 and the whole
    region's map to float rounding."""
    scene = scene_with_displacement(rng, max(0.8 * radius, 3.0), n, 35.0, 27.0)
    options = {"form": "scatter", "tile": tile, "height_reads": reads}
    err, res, m = fused_error(scene, radius, pool=MethodPool(), region="culled", bounds=bounds, **options)
    assert m.culled and [p for p, _ in m.passes()] == ["bounds", "fused"]
    assert str(m.tile).endswith("culled" + (" interval" if bounds == "interval" else ""))
    assert err <= 1e-5, (m.tile, err)
    whole = render(scene, method="two-pass-fused", radius=radius, repeats=1, pool=MethodPool(), region="window",
                   **options).map
    np.testing.assert_allclose(res.map, whole, rtol=0, atol=1e-6 * whole.max())
    m.release()


def block_bounds(beams, centre, radius, n, b=fused.CULL_BLOCK):
    """The bounds pass in numpy from the method's own beams: per block the offsets its texels can add to."""
    nb = -(-n // b)
    lo = np.full((nb, nb, 2), 1 << 29)
    hi = np.full((nb, nb, 2), -(1 << 29))
    c = np.array(centre)
    for i in range(n):
        for j in range(n):
            if not beams.weight[i, j] > 0:
                continue
            fl = np.floor(np.clip([beams.dx[i, j], beams.dy[i, j]], -1e9, 1e9)).astype(int)
            a, z = np.maximum(fl - 1, c - radius), np.minimum(fl + 2, c + radius)
            if (a <= z).all():
                k = (j // b, i // b)          # map [i, j] is texel (x = j, y = i); the bounds image is (x, y)
                lo[k] = np.minimum(lo[k], a)
                hi[k] = np.maximum(hi[k], z)
    return lo, hi


@pytest.mark.gl43
@pytest.mark.parametrize("radius,n,spread", [(15, 64, 2.0), (4, 36, 6.0)])
def test_the_bounds_pass_bounds_where_each_block_adds(gl, rng, radius, n, spread):
    """The bounds pass's offsets per block are those of the method's own beams (floor of the displacement,
    clamped to the window, widened by one), so a block whose beams stay near home is culled from every
    tile they cannot reach: with displacements of ~2 pixels at R = 15 each block's range spans a few
    pixels, not the window's 31."""
    scene = scene_with_displacement(rng, spread, n, 35.0, 27.0)
    m, _, got = culled_frame(gl, scene, radius, bounds="refract")
    lo, hi = block_bounds(m.read_beams(), search_centre(scene), radius, n)
    # got[y, x] holds block (x, y): (lo.x, lo.y, hi.x, hi.y); one texel's floor may differ by one between
    # the two shaders' float contractions (what the widening covers), so equal to within one.
    want = np.concatenate([lo, hi], axis=-1).transpose(1, 0, 2)
    assert np.abs(got - want).max() <= 1
    if spread < radius:
        assert (got[..., 2:] - got[..., :2]).max() <= 2 * spread + 8 < 2 * radius
    m.release()


@pytest.mark.gl43
@pytest.mark.parametrize("n,radius,spread,zenith,azimuth,weight", [
    (64, 7, 3.0, 35.0, 27.0, "physical"), (50, 15, 9.0, 60.0, 200.0, "physical"), (97, 3, 1.5, 0.0, 0.0, "physical"),
    (36, 31, 25.0, 50.0, 310.0, "physical"), (64, 7, 4.0, 70.0, 100.0, "unit")])
def test_the_interval_bounds_hold_every_texels_own(gl, rng, n, radius, spread, zenith, azimuth, weight):
    """The interval bounds pass (each block's box of heights and slopes refracted once as intervals) keeps every
    block the texels' own union keeps, with a range that holds that union's, for both grouping layouts (a GPU's
    columns and llvmpipe's serial blocks), sun angles to 70 degrees, displacements beyond R and the unit weight
    (where beams facing away add too); and not much looser than the union: on average at most a quarter and two
    pixels wider (the box ignores how a block's heights and slopes go together)."""
    scene = scene_with_displacement(rng, spread, n, zenith, azimuth)
    _, _, exact = culled_frame(gl, scene, radius, weight=weight, bounds="refract")
    m, _, boxed = culled_frame(gl, scene, radius, weight=weight)      # auto: the interval bounds
    assert m.tile.interval
    kept = exact[..., 0] <= exact[..., 2]
    assert kept.any()
    assert (boxed[..., 0] <= boxed[..., 2])[kept].all()
    assert (boxed[..., :2][kept] <= exact[..., :2][kept]).all() and (boxed[..., 2:][kept] >= exact[..., 2:][kept]).all()
    widths = lambda b: (b[..., 2:] - b[..., :2])[kept].mean()
    assert widths(boxed) <= 1.25 * widths(exact) + 2, (widths(boxed), widths(exact))
    columns = bounds_pass_by_columns(gl, m, scene)
    assert columns == m.bounds_tex.read()
    m.release()


def bounds_pass_by_columns(gl, m, scene, rows: int | None = None) -> bytes:
    """The bounds pass of ``m`` (its heights uploaded) as a GPU without clustered subgroup operations runs it: an
    invocation two columns of a block, a block's invocations joined in shared memory, ``rows`` rows of blocks a
    group (the method's choice by default); its output bytes."""
    rows = m.bounds_rows if rows is None else rows
    cs = gl.compute_shader(m.shader("two_pass_fused_bounds.comp.glsl", {**m.bounds_defines(columns=True), "ROWS": rows}))
    m.set_optics_uniforms(cs, scene)
    cs["u_centre"].value = m.centre
    out = gl.texture((m.bounds_blocks,) * 2, 4, dtype="i4")
    m.height_tex.use(0)
    out.bind_to_image(1, read=False, write=True)
    if "u_frame" in cs:
        cs["u_frame"].value = m.frame_id
    m.tile_flags.bind_to_image(2, read=False, write=True)
    cs.run(*fused.bounds_groups(m.bounds_blocks, by_rows=True, rows=rows))
    gl.memory_barrier()
    data = out.read()
    out.release()
    cs.release()
    return data


def culled_frame(gl, scene, radius, weight="physical", **options):
    """A culled scatter form's frame of ``scene``: the method, its map and its bounds ([block y, block x, 4])."""
    n = scene.resolution
    m = REGISTRY["two-pass-fused"](gl, n, MethodParams(radius=radius, weight=weight, options=fused.FusedOptions(
        form="scatter", region="culled", **options)))
    m.set_scene(scene)
    m.upload(scene.heights())
    m.frame()
    bounds = np.frombuffer(m.bounds_tex.read(), dtype=np.int32).reshape(m.bounds_blocks, m.bounds_blocks, 4).copy()
    return m, m.read_map(), bounds


def block_reach(m, rows, cols) -> set:
    """The map pixels (row, column) the tents of the beams of texels rows x cols touch, wrapped."""
    beams, n = m.read_beams(), m.n
    reach = set()
    for i in rows:
        for j in cols:
            y0, x0 = int(np.floor(beams.dy[i, j])) + i, int(np.floor(beams.dx[i, j])) + j
            reach |= {((y0 + c) % n, (x0 + a) % n) for a in (0, 1) for c in (0, 1)}
    return reach


EMPTY_BOUNDS = np.array([1 << 29, 1 << 29, -(1 << 29), -(1 << 29)], dtype=np.int32)


@pytest.mark.gl43
def test_the_scatter_dispatch_visits_only_the_blocks_the_bounds_keep(gl, rng):
    """With every block's range made empty the scatter dispatch adds nothing; with only the blocks of one
    tile's own texels kept, only beams of those texels reach the map: it follows the bounds, not the window."""
    m, full, bounds = culled_frame(gl, scene_with_displacement(rng, 2.0, 64, 35.0, 27.0), 7, tile="16x8")
    empty = np.tile(EMPTY_BOUNDS, (m.bounds_blocks,) * 2 + (1,))
    m.bounds_tex.write(empty.tobytes())
    m.fused()
    assert full.max() > 0 and not m.read_map().any()
    one = empty.copy()
    one[2, 3] = bounds[2, 3]                       # block (x = 3, y = 2): texels 24-31 across, 16-23 down
    m.bounds_tex.write(one.tobytes())
    m.fused()
    lit = set(zip(*np.nonzero(m.read_map() > 0)))
    reach = block_reach(m, range(16, 24), range(24, 32))
    assert lit and lit <= reach, sorted(lit - reach)[:5]
    m.release()


@pytest.mark.gl43
@pytest.mark.parametrize("bounds,height_reads", [("refract", "auto"), ("interval", "auto"), ("interval", "fetch")])
def test_the_gpus_bounds_pass_is_llvmpipes(gl, rng, bounds, height_reads):
    """The bounds pass a GPU runs (an invocation two columns of a block, their rows' heights gathered in pairs, a
    block's invocations joined in shared memory) stores what llvmpipe's (an invocation a block, each texel's stencil read in turn, by
    gathers or by fetches) does, byte for byte: partial blocks, a map narrower than a group's 256 columns (12^2:
    the gathers wrap), two groups a row (300^2), an odd size (97^2: an invocation's second column off the map),
    a group a row of blocks and a group B / 2 rows of blocks (a map whose rows of blocks are no multiple of it:
    300^2 has 38)."""
    for radius, n in ((7, 50), (3, 12), (15, 64), (7, 300), (3, 97)):
        scene = scene_with_displacement(rng, 3.0, n, 35.0, 27.0)
        m, _, _ = culled_frame(gl, scene, radius, bounds=bounds, height_reads=height_reads)
        for rows in (1, fused.BOUNDS_CLUSTER):
            assert bounds_pass_by_columns(gl, m, scene, rows) == m.bounds_tex.read(), (radius, n, rows)
        m.release()


def test_the_gpus_bounds_groups_take_rows_of_blocks_by_intervals_where_groups_stay_many():
    b, c = fused.CULL_BLOCK, fused.BOUNDS_CLUSTER
    assert fused.bounds_rows(4096 // b, interval=True) == c and fused.bounds_rows(2048 // b, interval=True) == c
    assert fused.bounds_rows(1024 // b, interval=True) == 1 and fused.bounds_rows(4096 // b, interval=False) == 1
    assert fused.ROW_GROUP * c == fused.BOUNDS_LANES
    assert fused.bounds_groups(300 // b + 1, by_rows=True, rows=c) == (1, 10)      # 38 rows of blocks: 10 groups
    assert fused.bounds_groups(65, by_rows=True) == (2, 65)


@pytest.mark.gl43
def test_a_block_whose_bounds_miss_a_tile_adds_nothing_there(gl, rng):
    """One block's bounds moved half the map away: the tiles its beams land in no longer visit it, so just its
    products go (the map never gains, and loses only where that block's beams land); the window test alone
    would have kept them.  The visits counted from the bounds follow: none with no block kept, and at least
    the region's with every block kept whole."""
    m, full, bounds = culled_frame(gl, scene_with_displacement(rng, 2.0, 64, 35.0, 27.0), 7, tile="16x8")
    assert 0 < m.culled_visits() < m.tile.halo_factor(7)
    moved = bounds.copy()
    moved[2, 3, [0, 2]] += 32                      # block (x = 3, y = 2): its x range half the map away
    m.bounds_tex.write(moved.tobytes())
    m.fused()
    lost = full - m.read_map()
    assert lost.min() >= -1e-6 * full.max() and lost.max() > 1e-3 * full.max()
    assert set(zip(*np.nonzero(lost > 1e-6 * full.max()))) <= block_reach(m, range(16, 24), range(24, 32))
    every = np.tile(np.array([-(1 << 20), -(1 << 20), 1 << 20, 1 << 20], dtype=np.int32), (m.bounds_blocks,) * 2 + (1,))
    m.bounds_tex.write(every.tobytes())                  # bounds written here, not by a bounds pass: no flags
    assert m.culled_visits(flagged=False) >= m.tile.halo_factor(7)
    m.bounds_tex.write(np.tile(EMPTY_BOUNDS, (m.bounds_blocks,) * 2 + (1,)).tobytes())
    assert m.culled_visits(flagged=False) == 0
    m.release()


@pytest.mark.gl43
def test_a_tile_that_keeps_no_block_stores_zeros(gl):
    """The culled scatter dispatch leaves a tile that keeps no block at once, storing its zeros: on the benchmark's
    scene at 512^2, R = 1, 16-pixel tiles (the window truncates most beams), some tiles keep none and the rest
    some, and the map is the whole region's to float rounding, zero exactly in the empty tiles; with every block's
    bounds empty the whole map is stored as zeros over the frame before."""
    from experiments.benchmark import bench_scene
    scene = bench_scene(512)
    m, culled, bounds = culled_frame(gl, scene, 1, tile="16x8")
    visits = m.culled_tile_visits(flagged=False)
    assert np.array_equal(m.culled_tile_visits(), visits)      # every tile that lists a block is flagged (512^2: full tiles)
    assert 0.05 < (visits == 0).mean() < 0.95
    whole = render(scene, method="two-pass-fused", radius=1, repeats=1, pool=MethodPool(), form="scatter",
                   region="window").map
    assert np.max(np.abs(culled - whole)) <= 1e-6 * np.max(whole)
    empty = np.kron(visits == 0, np.ones((16, 16), dtype=bool))
    assert not culled[empty].any() and not whole[empty].any() and culled[~empty].any()
    # The bounds pass flagged every tile that keeps a block, and not all of them: the rest leave before their list.
    flagged = m.read_tile_flags()
    assert flagged[visits > 0].all() and not flagged.all()
    m.bounds_tex.write(np.tile(EMPTY_BOUNDS, (m.bounds_blocks,) * 2 + (1,)).tobytes())
    m.fused()
    assert m.culled_visits(flagged=False) == 0 and not m.read_map().any()
    # Flags of an earlier frame: every tile is stored as zeros, whatever its block list would keep.
    m.bounds_tex.write(bounds.tobytes())
    m.fused()
    assert np.array_equal(m.read_map(), culled) or np.max(np.abs(m.read_map() - culled)) <= 1e-6 * np.max(culled)
    m.frame_id += 1
    m.fused_cs["u_frame"].value = m.frame_id
    m.fused()
    assert not m.read_map().any()
    m.release()


@pytest.mark.gl43
def test_tiles_covered_is_the_tiles_of_every_pixel_of_a_range(gl):
    """tile_flags.glsl's tiles_covered against the tiles of each pixel of the range, wrapped: ranges inside the map,
    across its edge (either way, from several periods off), exactly as wide as the map and wider, on maps that
    are and are not multiples of the tile."""
    from caustics.methods.base import shader_source
    cases = []
    for n, t in ((64, 16), (50, 16), (97, 32), (8, 16)):
        for p0 in (-3 * n - 5, -n, -7, -1, 0, 5, n - 3, n, 2 * n + 1):
            for width in (1, 2, 9, t, t + 1, n - 1, n, n + 5, 3 * n):
                cases.append((n, t, p0, p0 + width - 1))
    src = """#version 430
#include "common.glsl"
#define TILE u_tile
uniform int u_tile;
#include "tile_flags.glsl"
layout(local_size_x = 64) in;
layout(std430, binding = 0) readonly buffer Cases { ivec4 cases[]; };
layout(std430, binding = 1) writeonly buffer Out { ivec4 tiles[]; };
uniform int u_count;
void main() {
    int i = int(gl_GlobalInvocationID.x);
    if (i < u_count) tiles[i] = tiles_covered(cases[i].z, cases[i].w, cases[i].x);
}
"""
    import tempfile
    from pathlib import Path
    with tempfile.TemporaryDirectory() as d:
        Path(d, "t.comp.glsl").write_text(src)
        from caustics.methods.base import CORE_SHADERS
        text = shader_source("t.comp.glsl", None, (Path(d), CORE_SHADERS))
    by_tile = {}
    for c in cases:
        by_tile.setdefault(c[1], []).append(c)
    for t, group in by_tile.items():
        cs = gl.compute_shader(text)
        cs["u_tile"].value, cs["u_count"].value = t, len(group)
        data = gl.buffer(np.array(group, dtype=np.int32).tobytes())
        out = gl.buffer(reserve=16 * len(group))
        data.bind_to_storage_buffer(0)
        out.bind_to_storage_buffer(1)
        cs.run(-(-len(group) // 64))
        got = np.frombuffer(out.read(), dtype=np.int32).reshape(-1, 4)
        for (n, _, p0, p1), (x, y, z, w) in zip(group, got):
            want = set((np.arange(p0, p1 + 1) % n // t).tolist())
            assert set(range(x, y + 1)) | set(range(z, w + 1)) == want, (n, t, p0, p1, (x, y, z, w))
        for o in (cs, data, out):
            o.release()


def expected_tile_flags(bounds: np.ndarray, n: int, t: int) -> np.ndarray:
    """The tiles (rows by columns) some block's range reaches on the repeating map, pixel by pixel: the scatter
    dispatch's test of a block against a tile, for every place the block's periods meet it."""
    b, nt = fused.CULL_BLOCK, -(-n // t)
    flags = np.zeros((nt, nt), dtype=bool)
    for by in range(bounds.shape[0]):
        for bx in range(bounds.shape[1]):
            lo_x, lo_y, hi_x, hi_y = bounds[by, bx]
            if lo_x > hi_x or lo_y > hi_y:
                continue
            xs = np.arange(bx * b + lo_x, bx * b + min(b, n - bx * b) - 1 + hi_x + 1) % n // t
            ys = np.arange(by * b + lo_y, by * b + min(b, n - by * b) - 1 + hi_y + 1) % n // t
            flags[np.ix_(np.unique(ys), np.unique(xs))] = True
    return flags


@pytest.mark.gl43
@pytest.mark.parametrize("radius,n,tile,spread", [(3, 64, "16x8", 2.0), (7, 50, "16x8", 6.0), (2, 97, "32x8", 20.0),
                                                  (31, 40, "16x8", 3.0)])
def test_the_bounds_pass_flags_the_tiles_its_blocks_reach(gl, rng, radius, n, tile, spread):
    """The flags are the tiles the blocks' ranges reach, exactly as counted pixel by pixel: maps that are no multiple
    of the tile (partial last tiles and blocks), ranges that wrap the map's edge (a sun far off the zenith) and ones
    wider than the map (R = 31 on 40^2); both bounds kinds on llvmpipe's serial layout and the GPU's columns."""
    scene = scene_with_displacement(rng, spread, n, 35.0, 27.0)
    for bounds_kind in ("interval", "refract"):
        m, _, bounds = culled_frame(gl, scene, radius, tile=tile, bounds=bounds_kind)
        want = expected_tile_flags(bounds, n, m.tile.t)
        assert np.array_equal(m.read_tile_flags(), want), bounds_kind
        assert bounds_pass_by_columns(gl, m, scene) == m.bounds_tex.read()     # the columns' bounds, and their flags:
        assert np.array_equal(m.read_tile_flags(), want), bounds_kind          # (the same frame number, rewritten)
        m.release()


@pytest.mark.gl43
@pytest.mark.parametrize("radius,n,tile,spread", [(1, 120, "8x8", None), (3, 50, "16x8", 3.0), (5, 40, "7x3", 4.0)])
def test_empty_tiles_left_to_a_clear_give_the_stored_zeros_map(gl, rng, radius, n, tile, spread):
    """empty_tiles = clear: the frame clears the map and the scatter dispatch stores only the tiles some block reaches;
    the map is the one with every empty tile's zeros stored, byte for byte, over a map first filled with NaN (so every
    pixel was written in the frame), where a third of the tiles are empty (one steep diagonal wave at R = 1), at a
    partial last tile and with groups that are no multiple of a block (7 x 3)."""
    scene = (scene_with_displacement(rng, spread, n, 35.0, 27.0) if spread else
             make_scene(n, depth=0.5, waves=[(0.1, (1, 1), 0.3)], zenith=35.0, azimuth=27.0))
    maps = {}
    for mode in ("store", "clear"):
        m = REGISTRY["two-pass-fused"](gl, n, MethodParams(radius=radius, options=fused.FusedOptions(
            form="scatter", region="culled", tile=tile, empty_tiles=mode)))
        assert m.tile.cleared == (mode == "clear") and ("MAP_CLEARED" in m.fused_shader[1]) == (mode == "clear")
        assert str(m.tile).endswith(" cleared") == (mode == "clear")
        m.set_scene(scene)
        m.upload(scene.heights())
        for _ in range(2):          # the second frame over the first one's map: the clear is part of every frame
            m.map_tex.write(np.full((n, n), np.nan, dtype=np.float32).tobytes())
            m.frame()
        maps[mode] = m.read_map()
        if spread is None:
            assert 0.2 < m.read_tile_flags().mean() < 0.8, m.read_tile_flags().mean()
        m.release()
    assert np.isfinite(maps["clear"]).all() and maps["clear"].max() > 0
    assert maps["clear"].tobytes() == maps["store"].tobytes()


@pytest.mark.gl43
def test_the_bounds_pass_joins_columns_by_subgroups_only_where_the_driver_shows_its_clusters(gl):
    """llvmpipe has no subgroup operations: subgroup_join says so (without compiling the clustered check), the
    bounds pass keeps its shared-memory join, and the method's config does not name the subgroup join."""
    assert fused.SUBGROUP_EXTENSION not in gl.extensions and not fused.subgroup_join(gl)
    m = REGISTRY["two-pass-fused"](gl, 64, MethodParams(radius=3, options=fused.FusedOptions(form="scatter",
                                                                                           region="culled")))
    assert not m.cluster_join and "CLUSTER_JOIN" not in m.bounds_defines(columns=True)
    assert m.config.endswith("culled interval")
    m.release()


def test_the_block_list_holds_every_region_at_every_start():
    """culled_blocks (the shared list's room) is the most blocks a region meets, by enumeration: every start,
    partial last blocks, regions wider than the map."""
    b = fused.CULL_BLOCK
    for n in (8, 12, 24, 50, 64, 97):
        for w in (1, 7, 8, 9, 30, 70, 126, 200):
            met = max(len({(u // n, (u % n) // b) for u in range(r, r + w)}) for r in range(n))
            assert fused.culled_blocks(n, w) == met, (n, w)
            assert fused.culled_blocks(None, w) >= met or n < b


@pytest.mark.gl43
@pytest.mark.parametrize("method,options", [("two-pass-fused", {"form": "texel", "accumulator": "shared"}),
                                            ("two-pass-fused", {"form": "texel", "accumulator": "global"}),
                                            ("scatter-compute", {}), ("two-pass-footprint-fused", {}),
                                            ("scatter-compute", {"map_writes": "buffer"}),
                                            ("two-pass-footprint-fused", {"map_writes": "buffer"})])
def test_a_frame_that_adds_into_the_map_clears_it_first(gl, rng, method, options):
    """The methods whose products are added into the map (map atomics) clear it inside every frame with a compute
    dispatch (GLMethod.clear_map, or map_buffer.comp.glsl for the buffer, then copied into the map): a frame over a map
    of NaN gives the map a frame over zeros gives (to the float atomics' order), and a second frame does not add onto
    the first."""
    n = 48
    scene = scene_with_displacement(rng, 3.0, n, 35.0, 27.0)
    cls = REGISTRY[method]
    m = cls(gl, n, MethodParams(radius=3, options=cls.Options(**options)))
    m.set_scene(scene)
    m.upload(scene.heights())
    m.frame()
    first = m.read_map()
    m.map_tex.write(np.full((n, n), np.nan, dtype=np.float32).tobytes())
    m.frame()
    again = m.read_map()
    m.release()
    assert np.isfinite(again).all() and first.max() > 0
    np.testing.assert_allclose(again, first, rtol=0, atol=1e-6 * first.max())
