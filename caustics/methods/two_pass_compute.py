"""Yuksel & Keyser's two passes as OpenGL 4.3 compute shaders (``two-pass-compute``).

The same numbers as ``two-pass`` (fragment shaders) up to float rounding: the
pre-pass, Pass 1 and Pass 2 are the fragment shaders' arithmetic in compute
shaders.  Pass 1 works on tiles of ``TX x TY`` pixels whose ``TX + 2R`` beams per
row are first copied to shared memory; its ``N = 2R+1`` partial sums per pixel go
to the ``N`` layers of an R32F texture array (the same ``4 N`` bytes per pixel as
the fragment path's RGBA32F targets for ``N`` a multiple of 4), which Pass 2 reads
in one dispatch for every ``N``.  On GPUs where only a few units run fragment
shaders (an NVIDIA H100 is one) this is the fair speed figure of the algorithm.
"""
from __future__ import annotations

from ..errors import InputError
from .base import GL43_MIN_SHARED_BYTES as MIN_SHARED_BYTES, ComputePrepass, MethodParams, register

TX, TY = 64, 4                 # Pass 1 tile; Pass 2 and the pre-pass use the same or 16 x 16


def tile_rows(radius: int, beam_bytes: int = 16) -> int:
    """Rows per Pass 1 tile that keep its shared beams (``beam_bytes`` each) within 32 KiB (0: none fit)."""
    return min(TY, MIN_SHARED_BYTES // ((TX + 2 * radius) * beam_bytes))


@register("two-pass-compute")
class TwoPassCompute(ComputePrepass):
    beam_bytes = 16        # what Pass 1 stages in shared memory per beam: (dx, dy, weight, facing_away)
    pass1_defines: dict = {}   # beyond R and the tile (two-pass-footprint-compute: FOOTPRINT)

    @classmethod
    def intermediate_bytes(cls, resolution, params):
        return super().intermediate_bytes(resolution, params) + resolution * resolution * 4 * (2 * params.radius + 1)

    @classmethod
    def check_fits(cls, ctx, resolution, params):
        super().check_fits(ctx, resolution, params)   # the GL version first
        N = 2 * params.radius + 1
        layers = int(ctx.info["GL_MAX_ARRAY_TEXTURE_LAYERS"])
        if N > layers:
            raise InputError(f"{cls.name}: N = 2R+1 = {N} exceeds this context's GL_MAX_ARRAY_TEXTURE_LAYERS {layers}")
        if tile_rows(params.radius, cls.beam_bytes) < 1:
            raise InputError(f"{cls.name}: R={params.radius} needs {(TX + 2 * params.radius) * cls.beam_bytes} bytes "
                             f"of shared memory per tile row, over the {MIN_SHARED_BYTES} every GL 4.3 context has")

    def __init__(self, ctx, resolution, params: MethodParams):
        super().__init__(ctx, resolution, params)
        n, R = resolution, params.radius
        self.ty = tile_rows(R, self.beam_bytes)
        self.pass1_cs = ctx.compute_shader(self.shader("pass1.comp.glsl",
                                                       {"R": R, "TX": TX, "TY": self.ty, **self.pass1_defines}))
        self.pass2_cs = ctx.compute_shader(self.shader("pass2.comp.glsl", {"R": R, "TX": TX, "TY": TY}))
        self.rows_tex = ctx.texture_array((n, n, 2 * R + 1), 1, dtype="f4")
        self.rows_tex.filter = (ctx.NEAREST, ctx.NEAREST)

    def set_scene(self, scene):
        super().set_scene(scene)
        self.pass1_cs["u_centre"].value = self.centre
        self.pass2_cs["u_centre"].value = self.centre

    def pass1(self):
        self.beam_tex.use(0)
        self.rows_tex.bind_to_image(0, read=False, write=True)
        self.pass1_cs.run(*self.groups(TX, self.ty))
        self.ctx.memory_barrier()

    def pass2(self):
        self.rows_tex.use(0)
        self.map_tex.bind_to_image(0, read=False, write=True)
        self.pass2_cs.run(*self.groups(TX, TY))
        self.ctx.memory_barrier()

    def passes(self):
        return [("pass1", self.pass1), ("pass2", self.pass2)]

    def traffic(self):
        n2, N = self.n * self.n, 2 * self.params.radius + 1
        return super().traffic() + [("pass1", 16 * n2, 4 * N * n2), ("pass2", 4 * N * n2, 4 * n2)]

    def gl_objects(self):
        return [self.pass1_cs, self.pass2_cs, self.rows_tex] + super().gl_objects()
