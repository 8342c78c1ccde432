"""The ``N x N`` gather in one fragment pass (``naive-gather``): the baseline the
separable split of ``two-pass`` is measured against.

Same window, search centre and tent as :func:`caustics.beams.gather_oracle` and
``two-pass``; it reads ``N^2`` beam texels per pixel where the two passes read
``2N``, and needs no intermediate targets.
"""
from __future__ import annotations

import numpy as np

from .base import GLMethod, MethodParams, register


@register("naive-gather")
class NaiveGather(GLMethod):

    @classmethod
    def intermediate_bytes(cls, resolution, params):
        return super().intermediate_bytes(resolution, params)  # height, beams and the map only

    def __init__(self, ctx, resolution, params: MethodParams):
        super().__init__(ctx, resolution, params)
        n = resolution
        self.gather_prog, self.gather_vao = self.program("naive.frag.glsl", {"R": params.radius})
        self.gather_prog["u_beams"].value = 0
        self.map_tex = ctx.texture((n, n), 1, dtype="f4")
        self.map_tex.filter = (ctx.NEAREST, ctx.NEAREST)
        self.map_fbo = ctx.framebuffer(color_attachments=[self.map_tex])

    def set_scene(self, scene):
        super().set_scene(scene)
        self.gather_prog["u_centre"].value = self.centre

    def gather(self):
        self.map_fbo.use()
        self.ctx.viewport = (0, 0, self.n, self.n)
        self.beam_tex.use(0)
        self.gather_vao.render(vertices=3)

    def passes(self):
        return [("gather", self.gather)]

    def traffic(self):
        n2 = self.n * self.n
        return super().traffic() + [("gather", 16 * n2, 4 * n2)]

    def gl_objects(self):
        return [self.map_fbo, self.gather_vao, self.gather_prog, self.map_tex] + super().gl_objects()

    def read_map(self):
        return np.frombuffer(self.map_tex.read(), dtype=np.float32).reshape(self.n, self.n).astype(np.float64)
