"""The two-pass gather with each beam landing as its refracted footprint (``two-pass-footprint``).

Same structure as ``two-pass`` (pre-pass, Pass 1 over x, Pass 2 over y, the same
``N = 2R+1`` window, the same intermediates and the same Pass 2 shaders), with the
one-texel square each beam lands as replaced by a box the size of its refracted
image.  ``two-pass-footprint-compute`` is the same arithmetic as compute shaders, and
``two-pass-footprint-fused`` the same products added straight to the map (each texel's
box covers ~(W + 1)^2 pixels, so the N sums per pixel are never formed).
Float64 mirror: :mod:`caustics.footprint`.

Derivation
----------
*What the two-pass gets wrong.*  Texel ``t`` is a beam of weight ``w_t`` whose hit is
``H(t) = t + 1/2 + d_t`` (pixels).  The two-pass adds to pixel ``p`` the overlap of a
unit square at the hit with the pixel, ``tent(H_x - p_x) tent(H_y - p_y)``: every beam
is the texel's own square, undistorted.  The light of the texel really lands on the
image of its cell, to first order the parallelogram spanned by the hit's steps to
its neighbours, ``a = dH/dj`` and ``b = dH/di`` (area ``|det|``, irradiance
``w / |det|``).  Where the surface focuses, that parallelogram is a sliver and the
square smears it over a pixel; where it diverges, the square concentrates it.  A
focal line narrower than a pixel cannot come out right, whatever R.

*The box.*  The pixel is separable, so what it first sees of a beam are the
marginals of its image along x and along y.  The x-marginal of the uniform
parallelogram ``u a + v b`` (``u, v`` uniform on ``[-1/2, 1/2]``) has mean ``H_x`` and
variance ``(a_x^2 + b_x^2) / 12``; a box of width ``W`` has ``W^2 / 12``.  So the beam
lands as the axis-aligned box of widths ::

    wx = hypot(dX/dj, dX/di),    wy = hypot(dY/dj, dY/di)

centred at its hit, and pixel ``p`` receives ``w * fx * fy`` with
``f = box_overlap(H - p, W) / W``, ``box_overlap(e, W) = clamp((1 + W)/2 - |e|, 0,
min(1, W))`` (the overlap of ``[e - W/2, e + W/2]`` with ``[-1/2, 1/2]``).  This is the
deposit that made the noise-free reference converge ~45x faster than a fixed square
(``reference.stratified``, ``deposit="footprint"``).  Against the first-order image it
loses nothing where that image is an axis-aligned rectangle (flat water, a beam
focused or stretched along x or y only); otherwise it drops the marginals' shape
beyond their variance (a trapezoid, not a box) and the parallelogram's shear (its
x-y covariance), which only beams straddling a pixel edge (a corner, for the shear) see.

*Where the widths come from.*  The pre-pass's first draw refracts every texel
(:file:`optics.glsl`) with the slope by the five-point central difference
``(8 (h[+1] - h[-1]) - (h[+2] - h[-2])) / 12``: at 8 texels per wavelength (16 cycles
on 128^2) the three-point difference underestimates the slope by ``sin(kh)/kh`` =
10%, which moves every focal line; the five-point one by 1.2%.  (Measured on the
default preset at 16 cycles, boxes on three-point slopes have 0.73 of the
two-pass's error, on five-point slopes 0.21.)  Its second draw takes
``dH/dj = (1 + D_j dx, D_j dy)`` and ``dH/di = (D_i dx, 1 + D_i dy)`` by the same
five-point difference of the neighbours' hits (periodic wrap, hits relative to their
own texels, so the differences are unwrapped) and stores ``(wx, wy)``, at least
``MIN_WIDTH = 1/16`` px: a focal line has width 0, and a box that narrow lands it
in the same pixel unless it straddles an edge, and it bounds the float32 rounding of
the fraction, ``~ulp(e) / W`` (the GL passes match the float64 gather to 1e-5 of the max).

*Still separable.*  ``fx`` depends only on the x-distance ``k - cx + dx`` and ``wx``,
``fy`` only on ``dy - jo`` and ``wy``.  Pass 1 (pixel column x, texel row r) walks the
row's N texels exactly as the two-pass does, and for each receiving-row offset
``jo`` adds ``w * fx * fy(jo)``: both factors per beam, as the two-pass applies
``ax * ay_j``, so the widths never need to reach Pass 2 and the intermediate is the
same ``N`` sums per pixel.  Pass 2 is the two-pass's own shader.  Together they are
the ``N x N`` gather :func:`caustics.footprint.gather_oracle`.

*Energy and flat water.*  A box's fractions over all pixels sum to 1 for any width,
so once the window holds every box (``R >= |d - c| + W/2 - 1/2`` per axis,
:func:`caustics.footprint.reach`) each beam's weight lands whole, and ``--radius
auto`` counts the part of each box inside the window
(:func:`caustics.footprint.captured_fraction`).  On flat water every difference is
exactly 0, so ``wx = wy = 1`` and ``f`` is the tent: the two-pass's exact answer.

*Why one beam per texel, not S x S sub-beams.*  ``S x S`` sub-beams on the
interpolated surface multiply Pass 1's work by ``S^2`` (``S N`` sub-beams in each of
``S`` sub-rows per texel row).  Measured with the reference's own footprint deposit
on the analytic surface, S = 2 cuts the error a further ~4x at 8-16 cycles, for ~4x
the Pass 1 time; S = 1 already meets the accuracy goal at about the two-pass's cost,
so S = 1 it is.

*Why the widths have their own float texture.*  Packing both into the beam's fourth
channel as 12-bit fixed point (so Pass 1 would read 16 bytes) was tried and
measured: at low frequencies the caustic is carried by ``W - 1 ~ 1e-3``, which 1/64 px
steps erase (relative L1 at 1 cycle 2e-4, worse than the two-pass; 1/1024 px
steps still 1e-4).  So the widths are a float32 RG texture.

*Cost.*  Pass 1 reads 24 bytes per beam (the beam and its two widths) instead of
16, and its inner loop is one ``clamp`` per receiving row where the tent had a
``max``; the pre-pass reads 8 heights per texel instead of 4 and adds a draw that
reads 8 neighbouring beams.  Measured on llvmpipe at 512^2, R = 7: 1.2-1.3x the
fragment two-pass's frame.

*Measured* (``experiments/footprint_accuracy.py``, noise-free reference s = 32,
everything captured): relative L1 against the two-pass's 0.005-0.034 at 1-4 cycles
per tile, 0.09 at 8, 0.21-0.22 at 16 on the default preset; 0.035-0.059 on the
``ocean`` spectra.  Least gain where focal lines cross above the ground (the stability
preset's folds: 0.32) or the waves near Nyquist (4 texels per period: 0.35; at 2
both are the same), and no gain at R = 0, where the window, not the deposit, sets the error.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from .. import footprint
from ..gl import renderer_kind
from .base import AddsToMap, ComputePrepass, MapWritesOptions, MethodParams, register
from .two_pass import TwoPass
from .two_pass_compute import TwoPassCompute

BEAM_BYTES = 16 + 8   # (dx, dy, weight, facing_away) RGBA32F + (wx, wy) RG32F


class _Footprint:
    """What both forms add to their two-pass: the five-point pre-pass, the widths texture and its
    read-back, Pass 1's box deposit (FOOTPRINT) and the window model."""
    window_model = footprint   # --radius auto: how this method's window captures light
    reference_implementation = False   # the paper's structure with another deposit: not the paper's method
    pass1_defines = {"FOOTPRINT": None}

    @classmethod
    def intermediate_bytes(cls, resolution, params):
        return super().intermediate_bytes(resolution, params) + resolution * resolution * 8

    def _prepass_defines(self):
        return {**super()._prepass_defines(), "FIVE_POINT_SLOPE": None}

    def read_footprint_beams(self) -> footprint.FootprintBeams:
        """The pre-pass output with the box widths (for tests and statistics, outside timed frames)."""
        b = self.read_beams()
        self.fill_widths()
        wd = np.frombuffer(self.widths_tex.read(), dtype=np.float32).reshape(self.n, self.n, 2).astype(np.float64)
        return footprint.FootprintBeams(b.dx, b.dy, b.weight, b.facing_away, wd[..., 0], wd[..., 1])

    def fill_widths(self) -> None:
        """Make ``widths_tex`` hold the widths of the beams just read (the pre-pass writes them already)."""

    def pass1(self):
        self.widths_tex.use(1)
        super().pass1()

    def traffic(self):
        n2 = self.n * self.n
        (_, r0, w0), (_, r1, w1), pass2 = super().traffic()
        return [("prepass", r0 + 16 * n2, w0 + 8 * n2), ("pass1", r1 + 8 * n2, w1), pass2]


@register("two-pass-footprint")
class TwoPassFootprint(_Footprint, TwoPass):
    def __init__(self, ctx, resolution, params: MethodParams):
        super().__init__(ctx, resolution, params)
        self.widths_prog, self.widths_vao = self.program("footprint_widths.frag.glsl")
        self.widths_prog["u_beams"].value = 0
        self.widths_tex = self.texture((self.n, self.n), 2)
        self.widths_fbo = ctx.framebuffer(color_attachments=[self.widths_tex])
        for s in self.slices:
            s["p1"]["u_widths"].value = 1

    def run_prepass(self):
        super().run_prepass()          # hits and weights into beam_tex
        self.draw(self.widths_vao, self.beam_tex, fbo=self.widths_fbo)

    def gl_objects(self):
        return [self.widths_fbo, self.widths_vao, self.widths_prog, self.widths_tex] + super().gl_objects()


@register("two-pass-footprint-compute")
class TwoPassFootprintCompute(_Footprint, TwoPassCompute):
    beam_bytes = BEAM_BYTES

    def __init__(self, ctx, resolution, params: MethodParams):
        super().__init__(ctx, resolution, params)
        self.widths_cs = ctx.compute_shader(self.shader("footprint_widths.comp.glsl"))
        self.widths_tex = self.texture((self.n, self.n), 2)

    def run_prepass(self):
        super().run_prepass()          # hits and weights into beam_tex, then a barrier
        self.beam_tex.use(0)
        self.widths_tex.bind_to_image(0, read=False, write=True)
        self.widths_cs.run(*self.groups())
        self.ctx.memory_barrier()

    def gl_objects(self):
        return [self.widths_cs, self.widths_tex] + super().gl_objects()


@dataclass(frozen=True)
class FootprintFusedOptions(MapWritesOptions):
    """two-pass-footprint-fused's options (``--refract``, ``--map-writes`` on the command line; sweep axes by these names)."""
    refract: Literal["auto", "prepass", "tile"] = "auto"
    """where the beams are refracted: a pre-pass dispatch (beams through memory), or in the deposit's dispatch, each group its tile and the 2 texels around it in shared memory; auto: TILE_REFRACTION"""


# Where refract = auto refracts, by renderer kind.  llvmpipe, 512^2, interleaved (frame ms, R = 3 / 7): prepass
# 17.9 / 22.0, tile 23.8 / 27.8 (its shared-memory accesses with per-invocation addresses cost more than texel
# fetches, as for two-pass-fused's staging).  On an H100 (512^2-2048^2, R = 3-15, methods-gpu-h100.csv of session
# 14's call 11) tile takes 0.49-0.73 of prepass's frame: one dispatch, and no beams through memory.
TILE_REFRACTION = {"software": False, "gpu": True}


@register("two-pass-footprint-fused")
class TwoPassFootprintFused(AddsToMap, _Footprint, ComputePrepass):
    """The footprint two-pass's passes in one dispatch (``footprint_fused.comp.glsl``): each texel computes its
    box widths from its neighbours' hits and adds the products of its box with the pixels it covers,
    inside its window, to the map with float atomics (``GL_NV_shader_atomic_float``; the map image or a storage
    buffer, option ``map_writes``); the beams refracted by a pre-pass or in the same dispatch (option ``refract``)."""
    Options = FootprintFusedOptions

    def __init__(self, ctx, resolution, params: MethodParams):
        super().__init__(ctx, resolution, params)
        refract = self.options.refract
        self.in_tile = refract == "tile" or (refract == "auto"
                                             and TILE_REFRACTION[renderer_kind(ctx)])
        self.uses_prepass = not self.in_tile   # the pre-pass stays for read_beams
        defines = {"R": params.radius, "FOOTPRINT": None}
        if self.in_tile:
            defines.update({"REFRACT_IN_TILE": None, **self._prepass_defines()})
        self.deposit_cs = ctx.compute_shader(self.shader("footprint_fused.comp.glsl", {**defines, **self.map_defines()}))
        # Widths for read_footprint_beams only (tests, statistics): the frame computes them in the deposit.
        self.widths_cs = ctx.compute_shader(self.shader("footprint_widths.comp.glsl"))
        self.widths_tex = self.texture((self.n, self.n), 2)

    @property
    def config(self) -> str:
        return "refract " + ("tile" if self.in_tile else "prepass") + (", map buffer" if self.map_in_buffer else "")

    def set_scene(self, scene):
        super().set_scene(scene)
        self.deposit_cs["u_centre"].value = self.centre
        self.set_optics_uniforms(self.deposit_cs, scene)

    def deposit(self):
        self.add_to_map(self.deposit_cs, self.height_tex if self.in_tile else self.beam_tex)

    def passes(self):
        return [("deposit", self.deposit)]

    def fill_widths(self) -> None:
        self.beam_tex.use(0)   # the frame computes them inside the deposit: here only for read_footprint_beams
        self.widths_tex.bind_to_image(0, read=False, write=True)
        self.widths_cs.run(*self.groups())
        self.ctx.memory_barrier()

    def traffic(self):
        n2 = self.n * self.n
        if self.in_tile:
            return [("deposit", 4 * n2, 4 * n2)] + self.map_write_traffic()
        return [("prepass", 4 * n2, 16 * n2), ("deposit", 16 * n2, 4 * n2)] + self.map_write_traffic()

    def gl_objects(self):
        return [self.deposit_cs, self.widths_cs, self.widths_tex] + super().gl_objects()
