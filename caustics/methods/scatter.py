"""Every beam splatted with the tent by additive blending (``scatter``): no window.

Each beam draws one point of size 2: a pixel-aligned 2x2-pixel square over the
only pixels its tent ``weight * max(0,1-|dx|) * max(0,1-|dy|)`` can reach (one
vertex per beam); the fragment computes the tent with the same arithmetic as
Pass 1, and blending (ONE, ONE) adds it into an R32F target.  Periodic wrap: a
square's corner is wrapped into ``[0, n)``, so it reaches at most pixel ``n``; the
target is ``(n+1)^2`` and a resolve pass folds its last row and column onto row
and column 0.  Nothing is
lost to R (R has no effect), so it equals ``two-pass`` once R covers every
displacement (``R >= D + 1.5`` with the search centre's rounding).

``scatter-compute`` is the same splat as one compute dispatch (``scatter.comp.glsl``):
each invocation refracts its texel and adds the four tent products to the map with
float atomics (``GL_NV_shader_atomic_float``; the map image, or with ``map_writes = buffer``
a storage buffer copied into it, :class:`~caustics.methods.base.AddsToMap`).  No rasteriser, no blending, no
padded target and no resolve, and the refraction is in the same dispatch, so a frame
moves only the heights in and the map out.  The map is scatter's up to the order of
the float sums.
"""
from __future__ import annotations

from .base import AddsToMap, GLMethod, MapWritesOptions, MethodParams, register


@register("scatter")
class Scatter(GLMethod):
    uses_radius = False

    @classmethod
    def intermediate_bytes(cls, resolution, params):
        return super().intermediate_bytes(resolution, params) + 4 * (resolution + 1) ** 2

    def __init__(self, ctx, resolution, params: MethodParams):
        super().__init__(ctx, resolution, params)
        n = resolution
        self.splat_prog = ctx.program(vertex_shader=self.shader("scatter.vert.glsl"),
                                      fragment_shader=self.shader("scatter.frag.glsl"))
        self.splat_prog["u_beams"].value = 0
        self.splat_vao = ctx.vertex_array(self.splat_prog, [])
        self.padded_tex = self.texture((n + 1, n + 1), 1)
        self.padded_fbo = ctx.framebuffer(color_attachments=[self.padded_tex])
        self.fold_prog, self.fold_vao = self.program("fold_edges.frag.glsl")
        self.fold_prog["u_padded"].value = 0

    def splat(self):
        ctx, n = self.ctx, self.n
        with self.additive(self.padded_fbo, ctx.PROGRAM_POINT_SIZE):
            ctx.viewport = (0, 0, n + 1, n + 1)
            self.padded_fbo.clear(0.0, 0.0, 0.0, 0.0)
            self.beam_tex.use(0)
            self.splat_vao.render(mode=ctx.POINTS, vertices=n * n)

    def resolve(self):
        self.draw(self.fold_vao, self.padded_tex)

    def passes(self):
        return [("splat", self.splat), ("resolve", self.resolve)]

    def traffic(self):
        n2, p2 = self.n * self.n, (self.n + 1) ** 2
        return super().traffic() + [("splat", 16 * n2, 4 * p2), ("resolve", 4 * p2, 4 * n2)]

    def gl_objects(self):
        return ([self.padded_fbo, self.splat_vao, self.fold_vao, self.splat_prog, self.fold_prog, self.padded_tex]
                + super().gl_objects())


@register("scatter-compute")
class ScatterCompute(AddsToMap, GLMethod):
    gl_require = 430
    uses_radius = False
    uses_prepass = False     # the splat refracts its own texels (the pre-pass stays for read_beams)
    Options = MapWritesOptions

    def __init__(self, ctx, resolution, params: MethodParams):
        super().__init__(ctx, resolution, params)
        self.splat_cs = ctx.compute_shader(self.shader("scatter.comp.glsl", {**self._prepass_defines(),
                                                                              **self.map_defines()}))

    @property
    def config(self) -> str:
        return "map buffer" if self.map_in_buffer else ""

    def set_scene(self, scene):
        super().set_scene(scene)
        self.set_optics_uniforms(self.splat_cs, scene)

    def splat(self):
        self.add_to_map(self.splat_cs, self.height_tex)

    def passes(self):
        return [("splat", self.splat)]

    def traffic(self):
        n2 = self.n * self.n
        return [("splat", 4 * n2, 4 * n2)] + self.map_write_traffic()

    def gl_objects(self):
        return [self.splat_cs] + super().gl_objects()
