"""The ``N x N`` gather in one fragment pass (``naive-gather``): the baseline the
separable split of ``two-pass`` is measured against.

Same window, search centre and tent as :func:`caustics.beams.gather_oracle` and
``two-pass``; it reads ``N^2`` beam texels per pixel where the two passes read
``2N``, and needs no intermediate targets.
"""
from __future__ import annotations

from .base import GLMethod, MethodParams, register


@register("naive-gather")
class NaiveGather(GLMethod):
    """Height, beams and the map only: the base's allocation."""

    def __init__(self, ctx, resolution, params: MethodParams):
        super().__init__(ctx, resolution, params)
        self.gather_prog, self.gather_vao = self.program("naive.frag.glsl", {"R": params.radius})
        self.gather_prog["u_beams"].value = 0

    def set_scene(self, scene):
        super().set_scene(scene)
        self.gather_prog["u_centre"].value = self.centre

    def gather(self):
        self.draw(self.gather_vao, self.beam_tex)

    def passes(self):
        return [("gather", self.gather)]

    def traffic(self):
        n2 = self.n * self.n
        return super().traffic() + [("gather", 16 * n2, 4 * n2)]

    def gl_objects(self):
        return [self.gather_vao, self.gather_prog] + super().gl_objects()
