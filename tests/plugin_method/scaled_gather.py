"""``scaled-gather``: the ``N x N`` gather (caustics.beams.gather_oracle) times ``gain``, in one fragment pass."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, Literal

from caustics.methods import GLMethod, MethodOptions, Range


@dataclass(frozen=True)
class ScaledGatherOptions(MethodOptions):
    gain: Annotated[float, Range(0, 100)] = 1.0
    """factor on every beam's light"""
    order: Literal["rows", "columns"] = "rows"
    """which loop of the gather is outer (the sum is the same either way)"""


class ScaledGather(GLMethod):
    Options = ScaledGatherOptions

    def __init__(self, ctx, resolution, params):
        super().__init__(ctx, resolution, params)   # heights, pre-pass, beams, the map and its framebuffer
        defines = {"R": params.radius, **({"COLUMNS_OUTER": None} if self.options.order == "columns" else {})}
        self.gather_prog, self.gather_vao = self.program("scaled_gather.frag.glsl", defines)  # found in ./shaders
        self.gather_prog["u_beams"].value = 0
        self.gather_prog["u_gain"].value = self.options.gain

    def set_scene(self, scene):
        super().set_scene(scene)                     # the pre-pass's uniforms and self.centre
        self.gather_prog["u_centre"].value = self.centre

    def gather(self):
        self.draw(self.gather_vao, self.beam_tex)      # a full-screen pass into the map

    def passes(self):
        return [("gather", self.gather)]

    def gl_objects(self):
        return [self.gather_vao, self.gather_prog] + super().gl_objects()
