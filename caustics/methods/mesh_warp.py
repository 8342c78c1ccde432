"""The area-ratio method of WebGL Water and Unity HDRP water (``mesh-warp``).

The surface is a grid of ``K`` cells per texel edge (``--mesh-grid K``): lattice
vertex ``(J, I)`` sits at ``(J/K + 0.5, I/K + 0.5)`` pixels, so every K-th vertex is
a texel centre.  Every vertex refracts like a pre-pass beam (``optics.glsl``); every
grid triangle carries the light ``w x a0`` (``w`` the mean of its vertices' beam
weights, ``a0`` its area before refraction) onto the ground, where its irradiance is
``w x a0 / a1`` (the area ratio; ``a1`` its area after).

Coverage (``--coverage``):

* ``exact`` (default, OpenGL 4.3 compute shaders): every triangle adds to every
  pixel it overlaps ``w x a0 x (overlap area) / a1``: the box filter of its
  irradiance, clipped analytically (mesh_cover.comp.glsl).  However thin a triangle
  at a fold or large at a divergence, its light lands where it lands, so the light
  over a tile is the mesh's own light (:func:`mesh_energy`) up to float rounding and
  the map converges to the box-filtered irradiance of the surface as K grows.
  Accumulation is in 64-bit fixed point (``frac_bits(n)`` fractional bits per
  ``E_perp``, integer atomics: deterministic, order-free): each add is rounded to a
  unit, so the tile's light is off by at most ``adds x 2^-(F+1)`` E_perp pixel^2,
  ``adds`` = the ``2 K^2 n^2`` triangles x the pixels each overlaps (1-2 from K = 2,
  up to ~4 at K = 1, fewer triangles per pixel where they are large).  With
  ``F = 57 - 2 ceil(log2 n)`` and ``K n <= MAX_LATTICE = 2^15`` that is a relative
  error below ``~6e-8 / (mean irradiance)`` for every allowed K and n (``1.9e-8``
  at n = 2048, K = 16; ``3e-12`` at 64^2, K = 8), far below float32 rounding of the
  map.  No pixel's sum can overflow: a tile holds at most ``W_MAX n^2`` (triangle
  weights are clamped at ``W_MAX``: slopes steeper than ~89 degrees).
* ``pixel-centre``: the rasteriser's coverage (instanced triangle strips through a
  geometry shader that also handles the periodic wrap): a pixel gets the irradiance
  of the triangles covering its centre.  The sum over a tile is then a pixel-centre
  quadrature of every triangle's light: exact for flat water, with an error that
  shrinks as K grows where the refracted grid is smooth, and luck where it folds
  (a sliver of tiny area and huge irradiance lands on a pixel centre or not).

``--max-gain G`` clamps the area ratio at ``G`` (as WebGL Water and HDRP do): the
irradiance is ``w x a0 / max(a1, a0 / G)``, so a triangle squeezed more than ``G``
times loses the rest of its light.  Without it the exact path needs no clamp; the
pixel-centre path keeps ``PIXEL_CENTRE_GUARD_GAIN`` against a division by zero.

The height field between texels (``--mesh-surface``), a bicubic Hermite patch per
texel cell from per-texel ``(h, h_x, h_y, h_xy)``:

* ``spline`` (default): the periodic interpolating bicubic spline (C2), its knot
  derivatives by the B-spline prefilter as two separable FIR passes (31 taps).
* ``catmull-rom``: bicubic Catmull-Rom, tangents the pre-pass's central
  differences (C1; at texel centres exactly the pre-pass's heights and slopes, so
  ``K = 1`` refracts exactly the pre-pass's beams).  Its curvature jumps at texel
  centres, so the irradiance jumps there; as these sit on pixel centres (shifted by
  the displacement), pixel-centre coverage then has a bias that does not vanish as
  K grows (~ +0.4% of the tile's energy on a gentle 32-texel wave); the C2 surface
  has none (tests/test_peer_methods.py).

Fold modes (``--fold``): ``add`` sums, where the refracted grid folds over itself,
every sheet's light, as physics does; ``overwrite`` (pixel-centre coverage only)
draws without blending, the last triangle drawn winning, as WebGL Water and HDRP
do: light is lost wherever triangles overlap.  Exact coverage has no "last
triangle" of a pixel (its pieces of many triangles add up), so it refuses
``overwrite``.

Periodic wrap: exact coverage takes pixel indices modulo ``n``.  The pixel-centre
geometry shader shifts each triangle by the multiple of ``n`` that brings its lowest
corner into the tile and emits a copy one tile over where it sticks out; raster
positions lie on a 1/256-pixel grid (the rasteriser's 8 subpixel bits), so a copy
covers exactly the shifted pixels of the original.

Passes: the surface data (``spline_x``, ``spline_y``, or ``surface`` for
Catmull-Rom), then ``mesh`` and ``resolve`` (exact: one compute dispatch of
``TILE x TILE`` cells per work group, refracting its ``(TILE+1)^2`` vertices into
shared memory, then the fixed-point sums into the R32F map) or ``mesh`` alone
(pixel-centre: one instanced triangle-strip draw of ``K n`` rows).  The pre-pass's
beams are not used, so the pre-pass is not part of a frame (it runs, untimed, only
when statistics read the beams).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Annotated, Literal

import numpy as np

from .. import optics
from ..errors import InputError
from .base import GLMethod, MethodParams, register
from .options import MethodOptions, Range

PIXEL_CENTRE_GUARD_GAIN = 1e6   # pixel-centre coverage without --max-gain: the area ratio's guard against a1 = 0
W_MAX = 64.0             # exact coverage: triangle weights clamped here, so a tile's fixed-point sum cannot overflow
TILE = 16                # exact coverage: cells per work-group edge
MAX_LATTICE = 1 << 15    # vertices per edge: positions stay exact on the 1/256-pixel grid below 2^15
SPLINE_TAPS = 15         # |D_m| < 1e-8 beyond
MAX_MESH_GRID = 64       # surface grid cells per texel edge at most


@dataclass(frozen=True)
class MeshWarpOptions(MethodOptions):
    """mesh-warp's options (``--mesh-grid``, ``--fold``, ... on the command line; sweep axes by these names)."""
    mesh_grid: Annotated[int, Range(1, MAX_MESH_GRID)] = 4
    """surface grid cells per texel edge, K (the grid is K x the texel grid)"""
    fold: Literal["add", "overwrite"] = "add"
    """where the refracted grid folds: add the triangles' light, or let the last one drawn overwrite (WebGL Water, HDRP)"""
    mesh_surface: Literal["spline", "catmull-rom"] = "spline"
    """height field between texels: the C2 bicubic spline or C1 Catmull-Rom"""
    coverage: Literal["exact", "pixel-centre"] = "exact"
    """each triangle adds light x its overlap with a pixel (OpenGL 4.3), or the rasteriser's pixel-centre coverage"""
    max_gain: Annotated[float, Range(1, None)] | None = None
    """clamp the area ratio (area before / after) at this G >= 1, as WebGL Water and HDRP do; none: no clamp"""

    def check(self):
        if self.fold == "overwrite" and self.coverage != "pixel-centre":
            raise InputError("fold 'overwrite' (the last triangle drawn wins a pixel) needs coverage 'pixel-centre': "
                             "exact coverage adds every triangle's share of a pixel")


def spline_derivative_taps(m_max: int = SPLINE_TAPS) -> np.ndarray:
    """D_1..D_M of the periodic interpolating cubic spline's knot slope, ``s_j = sum_m D_m (h_{j+m} - h_{j-m})``.

    The spline's B-spline coefficients are ``c = p * h`` with the prefilter
    ``p_k = sqrt(3) z^|k|``, ``z = sqrt(3) - 2`` (the inverse of ``[1, 4, 1] / 6``);
    its knot slope is ``(c_{j+1} - c_{j-1}) / 2`` per texel.
    """
    z = math.sqrt(3.0) - 2.0
    p = lambda k: math.sqrt(3.0) * z ** abs(k)  # noqa: E731
    return np.array([(p(m - 1) - p(m + 1)) / 2.0 for m in range(1, m_max + 1)])


def frac_bits(resolution: int) -> int:
    """Fractional bits F of exact coverage's 64-bit fixed-point sums at this size.

    A tile holds at most ``W_MAX x n^2`` (E_perp x pixel^2); with ``b = ceil(log2 n)``
    that is below ``2^(6 + 2b)``, so ``F = 57 - 2b`` keeps every sum below ``2^63``.
    """
    return 57 - 2 * math.ceil(math.log2(resolution))


@register("mesh-warp")
class MeshWarp(GLMethod):
    uses_radius = False
    uses_prepass = False
    Options = MeshWarpOptions

    @classmethod
    def intermediate_bytes(cls, resolution, params):
        extra = 8 * resolution * resolution if cls.options_of(params).coverage == "exact" else 0   # the fixed-point sums
        return super().intermediate_bytes(resolution, params) + (16 + 8) * resolution * resolution + extra

    @classmethod
    def check_fits(cls, ctx, resolution, params):
        o = cls.options_of(params)
        if o.coverage == "exact" and ctx.version_code < 430:
            raise InputError(f"mesh-warp --coverage exact needs OpenGL 4.3 (compute shaders); this context is "
                             f"{ctx.version_code // 100}.{ctx.version_code % 100 // 10} ({ctx.info['GL_RENDERER']}); "
                             "--coverage pixel-centre runs on 3.3")
        m = o.mesh_grid * resolution
        if m > MAX_LATTICE:
            raise InputError(f"mesh-warp: grid of {o.mesh_grid} x {resolution} = {m} vertices per edge exceeds "
                             f"{MAX_LATTICE} (lower --mesh-grid)")
        super().check_fits(ctx, resolution, params)

    def __init__(self, ctx, resolution, params: MethodParams):
        super().__init__(ctx, resolution, params)
        o = self.options
        n, k = resolution, o.mesh_grid
        self.k = k
        self.spline = o.mesh_surface == "spline"
        self.exact = o.coverage == "exact"
        self.surface_tex = self.texture((n, n), 4)
        self._textures = [self.surface_tex]
        self._programs = []
        self._spline_cs = []      # the spline's compute shaders, where the context has them
        if self.spline:
            taps = ", ".join(f"{v:.9e}" for v in spline_derivative_taps())
            self.hx_tex = self.texture((n, n), 2)
            self._textures.append(self.hx_tex)
            self.hx_fbo = ctx.framebuffer(color_attachments=[self.hx_tex])
            axes = ({"AXIS_X": None, "M": SPLINE_TAPS, "TAPS": taps}, {"AXIS_Y": None, "M": SPLINE_TAPS, "TAPS": taps})
            # The compute form where there are compute shaders: the full-screen passes were
            # half of the frame on an NVIDIA GPU.
            self.spline_compute = ctx.version_code >= 430
            if self.spline_compute:
                self.sx_cs, self.sy_cs = (ctx.compute_shader(self.shader("mesh_spline.comp.glsl", d)) for d in axes)
                self._spline_cs = [self.sx_cs, self.sy_cs]
                spline = self._spline_cs
            else:
                self.sx_prog, self.sx_vao = self.program("mesh_spline.frag.glsl", axes[0])
                self.sy_prog, self.sy_vao = self.program("mesh_spline.frag.glsl", axes[1])
                self._programs += [(self.sx_prog, self.sx_vao), (self.sy_prog, self.sy_vao)]
                spline = [self.sx_prog, self.sy_prog]
            for p in spline:
                p["u_in"].value = 0
        else:
            self.surface_prog, self.surface_vao = self.program("mesh_surface.frag.glsl")
            self.surface_prog["u_height"].value = 0
            self._programs.append((self.surface_prog, self.surface_vao))
        self.surface_fbo = ctx.framebuffer(color_attachments=[self.surface_tex])
        weight = {"WEIGHT_UNIT": None} if params.weight == "unit" else {}
        defines = {"K": k, **weight}
        self._compute = []
        self.mesh_prog = self.mesh_vao = self.acc = None
        if self.exact:
            self.frac_bits = f = frac_bits(n)
            self.cover_cs = ctx.compute_shader(self.shader("mesh_cover.comp.glsl",
                                                           {"TILE": TILE, "W_MAX": f"{W_MAX:.1f}", **weight}))
            self.resolve_cs = ctx.compute_shader(self.shader("mesh_resolve.comp.glsl"))
            self._compute = [self.cover_cs, self.resolve_cs]
            for cs in self._compute:
                cs["u_n"].value = n
            self.cover_cs["u_surface"].value = 0
            self.cover_cs["K"].value = k
            self.cover_cs["u_hi_unit"].value = 2.0 ** (f - 32)
            a0 = 0.5 / (k * k)
            self.cover_cs["u_least_area"].value = 0.0 if o.max_gain is None else a0 / float(o.max_gain)
            self.resolve_cs["u_hi_value"].value = 2.0 ** (32 - f)
            self.resolve_cs["u_lo_value"].value = 2.0 ** -f
            # Zero once; the resolve pass zeroes the sums it has read, ready for the next frame.
            self.acc = ctx.buffer(data=np.zeros(2 * n * n, dtype=np.uint32).tobytes())
        else:
            gain = PIXEL_CENTRE_GUARD_GAIN if o.max_gain is None else float(o.max_gain)
            defines["MAX_GAIN"] = f"{gain:.9e}"
            self.mesh_prog = ctx.program(vertex_shader=self.shader("mesh.vert.glsl", defines),
                                         geometry_shader=self.shader("mesh.geom.glsl", defines),
                                         fragment_shader=self.shader("mesh.frag.glsl"))
            self.mesh_prog["u_surface"].value = 0
            self.mesh_prog["u_n"].value = n
            self.mesh_vao = ctx.vertex_array(self.mesh_prog, [])

    def set_scene(self, scene):
        super().set_scene(scene)
        for p in [p for p, _ in self._programs] + self._spline_cs:
            if "u_texel" in p:
                p["u_texel"].value = scene.texel
        self.set_optics_uniforms(self.cover_cs if self.exact else self.mesh_prog, scene)
        if self.exact:
            self.cover_cs["u_shift"].value = tuple(int(c) for c in self.centre)

    def _spline_dispatch(self, cs, src, dst):
        src.use(0)
        dst.bind_to_image(0, read=False, write=True)
        groups = (self.n + 15) // 16
        cs.run(groups, groups)
        self.ctx.memory_barrier()

    def spline_x(self):
        if self.spline_compute:
            self._spline_dispatch(self.sx_cs, self.height_tex, self.hx_tex)
        else:
            self.draw(self.sx_vao, self.height_tex, fbo=self.hx_fbo)

    def spline_y(self):
        if self.spline_compute:
            self._spline_dispatch(self.sy_cs, self.hx_tex, self.surface_tex)
        else:
            self.draw(self.sy_vao, self.hx_tex, fbo=self.surface_fbo)

    def surface(self):
        self.draw(self.surface_vao, self.height_tex, fbo=self.surface_fbo)

    def cover(self):
        groups = (self.k * self.n + TILE - 1) // TILE
        self.surface_tex.use(0)
        self.acc.bind_to_storage_buffer(0)
        self.cover_cs.run(groups, groups)
        self.ctx.memory_barrier()

    def resolve(self):
        groups = (self.n + 15) // 16
        self.acc.bind_to_storage_buffer(0)
        self.map_tex.bind_to_image(0, read=False, write=True)
        self.resolve_cs.run(groups, groups)
        self.ctx.memory_barrier()

    def rasterise(self):
        ctx, n, m = self.ctx, self.n, self.k * self.n
        # 'add' blends folded triangles; 'overwrite' draws without blending (the last one drawn wins).
        with self.additive(self.map_fbo) if self.options.fold == "add" else ctx.scope(self.map_fbo, enable=ctx.NOTHING):
            ctx.viewport = (0, 0, n, n)
            self.map_fbo.clear(0.0, 0.0, 0.0, 0.0)
            self.surface_tex.use(0)
            self.mesh_vao.render(mode=ctx.TRIANGLE_STRIP, vertices=2 * (m + 1), instances=m)

    def passes(self):
        surf = [("spline_x", self.spline_x), ("spline_y", self.spline_y)] if self.spline else [("surface", self.surface)]
        return surf + ([("mesh", self.cover), ("resolve", self.resolve)] if self.exact else [("mesh", self.rasterise)])

    def traffic(self):
        n2 = self.n * self.n
        surf = ([("spline_x", 4 * n2, 8 * n2), ("spline_y", 8 * n2, 16 * n2)] if self.spline
                else [("surface", 4 * n2, 16 * n2)])
        if self.exact:   # the sums are written (mesh) and read back (resolve) once each, at least
            return surf + [("mesh", 16 * n2, 8 * n2), ("resolve", 8 * n2, 4 * n2)]
        return surf + [("mesh", 16 * n2, 4 * n2)]

    def gl_objects(self):
        fbos = [self.surface_fbo] + ([self.hx_fbo] if self.spline else [])
        mesh = [self.mesh_vao, self.mesh_prog] if self.mesh_vao is not None else self._compute + [self.acc]
        return (fbos + mesh + self._spline_cs + [v for _, v in self._programs] + [p for p, _ in self._programs]
                + self._textures + super().gl_objects())


# ---------------------------------------------------------------- float64 mirror
def surface_data(h: np.ndarray, texel: float, surface: str = "spline"):
    """Per texel ``(h, h_x, h_y, h_xy)``: the Hermite data the surface passes compute, in float64."""
    h = np.asarray(h, dtype=np.float64)
    if surface == "catmull-rom":
        hx, hy = optics.central_slopes(h, texel)
        hxy = (np.roll(hx, -1, axis=0) - np.roll(hx, 1, axis=0)) / (2 * texel)
        return h, hx, hy, hxy

    def deriv(a, axis):
        s = np.zeros_like(a)
        for m, d in enumerate(spline_derivative_taps(), start=1):
            s += d * (np.roll(a, -m, axis=axis) - np.roll(a, m, axis=axis))
        return s / texel
    hx = deriv(h, 1)
    return h, hx, deriv(h, 0), deriv(hx, 0)


def lattice_surface(h: np.ndarray, texel: float, k: int, surface: str = "spline"):
    """h, dh/dx, dh/dy at the lattice vertices ``(J, I)``, ``J, I in [0, k n)`` (array [I, J]), in float64:
    the bicubic Hermite patches mesh.vert.glsl evaluates."""
    n = np.shape(h)[0]
    H, HX, HY, HXY = surface_data(h, texel, surface)
    idx = np.arange(k * n)
    t0, f = idx // k, (idx % k) / k
    t1 = (t0 + 1) % n
    A = np.stack([(2 * f - 3) * f * f + 1, (3 - 2 * f) * f * f])          # (2, kn)
    B = np.stack([((f - 2) * f + 1) * f, (f - 1) * f * f])
    dA = np.stack([6 * f * (f - 1), 6 * f * (1 - f)])
    dB = np.stack([(3 * f - 4) * f + 1, (3 * f - 2) * f])
    cells = (t0, t1)
    out_h = np.zeros((k * n, k * n))
    out_x = np.zeros_like(out_h)
    out_y = np.zeros_like(out_h)
    for a in range(2):          # corner along x (columns)
        for b in range(2):      # corner along y (rows)
            sel = np.ix_(cells[b], cells[a])
            P, X, Y, C = H[sel], HX[sel], HY[sel], HXY[sel]
            Au, Bu, dAu, dBu = (v[a][None, :] for v in (A, B, dA, dB))
            Av, Bv, dAv, dBv = (v[b][:, None] for v in (A, B, dA, dB))
            out_h += Au * Av * P + texel * (Bu * Av * X + Au * Bv * Y) + texel ** 2 * Bu * Bv * C
            out_x += dAu * Av * P / texel + dBu * Av * X + dAu * Bv * Y + texel * dBu * Bv * C
            out_y += Au * dAv * P / texel + Bu * dAv * X + Au * dBv * Y + texel * Bu * dBv * C
    return out_h, out_x, out_y


def mesh_energy(scene, h: np.ndarray, k: int, weight: str = "physical", surface: str = "spline") -> float:
    """The light the mesh sends to the ground: sum over triangles of weight x area before (pixel^2, float64).

    What the map's sum would be with exact (area) coverage; the map's pixel-centre
    coverage differs from it by the quadrature error.
    """
    _, hx, hy = lattice_surface(h, scene.texel, k, surface)
    w = optics.beam_weight(scene.light.direction, hx, hy, scene.ior, weight, scene.light.zenith)
    # Every vertex of the periodic grid is in six triangles with weight 1/3 each; a triangle's area is 1/(2 k^2).
    return float(np.sum(w)) / (k * k)


def lattice_ground(scene, h: np.ndarray, k: int, weight: str = "physical", surface: str = "spline"):
    """Ground hits (pixels, unwrapped) and beam weights of the lattice vertices ``(J, I)``, ``J, I in [0, k n]``
    (arrays [I, J] of ``k n + 1`` per edge; the last row and column are the first ones one tile over), float64."""
    n = scene.resolution
    H, hx, hy = lattice_surface(h, scene.texel, k, surface)
    idx = np.r_[np.arange(k * n), 0]
    sel = np.ix_(idx, idx)
    H, hx, hy = H[sel], hx[sel], hy[sel]
    ox, oy = optics.ground_offset(scene.light.direction, hx, hy, scene.depth + H, scene.ior)
    w = optics.beam_weight(scene.light.direction, hx, hy, scene.ior, weight, scene.light.zenith)
    lat = np.arange(k * n + 1) / k + 0.5
    return lat[None, :] + ox / scene.texel, lat[:, None] + oy / scene.texel, w


def _clip(poly, axis: int, c: float, keep_below: bool):
    """Sutherland-Hodgman: the part of convex polygon ``poly`` (list of (x, y)) on one side of ``coord[axis] = c``."""
    out = []
    for i, a in enumerate(poly):
        b = poly[(i + 1) % len(poly)]
        da, db = a[axis] - c, b[axis] - c
        if (da <= 0) if keep_below else (da >= 0):     # a is kept
            out.append(a)
        if (da < 0 < db) or (db < 0 < da):
            t = da / (da - db)
            out.append((a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])))
    return out


def _area(poly) -> float:
    return 0.5 * abs(sum(a[0] * b[1] - a[1] * b[0] for a, b in zip(poly, poly[1:] + poly[:1])))


def exact_coverage_oracle(scene, h: np.ndarray, k: int, weight: str = "physical", surface: str = "spline",
                          max_gain: float | None = None) -> np.ndarray:
    """What exact coverage computes, in float64 by polygon clipping: every triangle adds
    ``light x (overlap with the pixel) / (its ground area)`` to each pixel (wrapped), with the area ratio
    clamped at ``max_gain`` when given.  For tests at small sizes (a Python loop over triangles)."""
    n = scene.resolution
    X, Y, w = lattice_ground(scene, h, k, weight, surface)
    a0 = 0.5 / (k * k)
    out = np.zeros((n, n))
    for I in range(k * n):
        for J in range(k * n):
            for tri in (((J, I), (J, I + 1), (J + 1, I)), ((J, I + 1), (J + 1, I), (J + 1, I + 1))):
                wt = min(sum(w[i, j] for j, i in tri) / 3.0, W_MAX)
                if not wt > 0:
                    continue
                pts = [(X[i, j], Y[i, j]) for j, i in tri]
                area = _area(pts)
                light = wt * a0 * (1.0 if max_gain is None else area / max(area, a0 / max_gain))
                if area == 0:
                    continue
                xs, ys = [p[0] for p in pts], [p[1] for p in pts]
                for px in range(math.floor(min(xs)), math.floor(max(xs)) + 1):
                    col = _clip(_clip(pts, 0, px, False), 0, px + 1, True)
                    if len(col) < 3:
                        continue
                    for py in range(math.floor(min(ys)), math.floor(max(ys)) + 1):
                        piece = _clip(_clip(col, 1, py, False), 1, py + 1, True)
                        if len(piece) >= 3:
                            out[py % n, px % n] += light * _area(piece) / area
    return out
