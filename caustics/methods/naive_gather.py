"""The ``N x N`` gather in one fragment pass (``naive-gather``): the baseline the
separable split of ``two-pass`` is measured against.

Same window, search centre and tent as :func:`caustics.beams.gather_oracle` and
``two-pass``; it reads ``N^2`` beam texels per pixel where the two passes read
``2N``, and needs no intermediate targets.  ``naive-gather-compute`` is the same gather
(``naive_gather.glsl``) as a compute shader after a compute pre-pass: on GPUs where
only a few units run fragment shaders, the fair speed figure of the naive gather.
"""
from __future__ import annotations

from dataclasses import dataclass

from ..errors import InputError
from .base import ComputePrepass, GLMethod, MethodParams, max_shared_bytes, register
from .options import MethodOptions


class _Gather:
    """Both forms' frame after the pre-pass: one gather pass, the beams in and the map out."""

    def passes(self):
        return [("gather", self.gather)]

    def traffic(self):
        n2 = self.n * self.n
        return super().traffic() + [("gather", 16 * n2, 4 * n2)]


@register("naive-gather")
class NaiveGather(_Gather, GLMethod):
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

    def gl_objects(self):
        return [self.gather_vao, self.gather_prog] + super().gl_objects()


@dataclass(frozen=True)
class NaiveGatherComputeOptions(MethodOptions):
    """naive-gather-compute's options (``--stage-window`` on the command line; a sweep axis by this name)."""
    stage_window: bool = False
    """copy each group's (16 + 2R)^2 window beams to shared memory first (12 bytes each), else fetch every window texel"""


def window_bytes(radius: int) -> int:
    """Shared memory a 16 x 16 group stages with stage_window: dx, dy and weight of (16 + 2R)^2 beams."""
    return 12 * (16 + 2 * radius) ** 2


@register("naive-gather-compute")
class NaiveGatherCompute(_Gather, ComputePrepass):
    """The gather as one compute dispatch, 16 x 16 pixels a group, each window texel fetched or, with
    ``stage_window``, the group's window beams staged in shared memory first."""
    Options = NaiveGatherComputeOptions

    @classmethod
    def check_fits(cls, ctx, resolution, params):
        super().check_fits(ctx, resolution, params)   # the GL version first
        if cls.options_of(params).stage_window:
            need, limit = window_bytes(params.radius), max_shared_bytes(ctx)
            if need > limit:
                raise InputError(f"{cls.name}: stage_window at R={params.radius} needs {need} bytes of shared memory "
                                 f"per work group, over this context's GL_MAX_COMPUTE_SHARED_MEMORY_SIZE {limit}")

    def __init__(self, ctx, resolution, params: MethodParams):
        super().__init__(ctx, resolution, params)
        defines = {"R": params.radius, **({"STAGE_WINDOW": None} if self.options.stage_window else {})}
        self.gather_cs = ctx.compute_shader(self.shader("naive.comp.glsl", defines))

    @property
    def config(self) -> str:
        return "window " + ("staged" if self.options.stage_window else "fetched")

    def set_scene(self, scene):
        super().set_scene(scene)
        self.gather_cs["u_centre"].value = self.centre

    def gather(self):
        self.beam_tex.use(0)
        self.map_tex.bind_to_image(0, read=False, write=True)
        self.gather_cs.run(*self.groups())
        self.ctx.memory_barrier()

    def gl_objects(self):
        return [self.gather_cs] + super().gl_objects()
