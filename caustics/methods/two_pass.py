"""Yuksel & Keyser's two-pass separable gather (fragment shaders).

Pass 1 writes, per texel row r and column x, N = 2R+1 partial sums (one per
receiving-row offset) into RGBA32F targets, 4 offsets per target and up to 8
targets per draw, so ``ceil(N/32)`` draws ("slices").  Pass 2 gathers each
slice's targets (one draw per slice, additive blending into the map).  Together
they compute exactly the ``N x N`` gather of :func:`caustics.beams.gather_oracle`.
"""
from __future__ import annotations

import math

from ..errors import InputError
from .base import GLMethod, MethodParams, register


def slices(radius: int, per_draw: int = 8):
    """(J0, NJ) per Pass 1 draw: offsets indexed 0..N-1, 4 per target, ``per_draw`` targets."""
    N = 2 * radius + 1
    step = 4 * per_draw
    return [(j0, min(step, N - j0)) for j0 in range(0, N, step)]


@register("two-pass")
class TwoPass(GLMethod):
    """The paper's reference implementation: its two passes as fragment shaders into colour targets."""
    TARGETS_PER_DRAW = 8
    reference_implementation = True
    pass1_defines: dict = {}   # beyond the slice's (two-pass-footprint: FOOTPRINT, its box deposit)

    @classmethod
    def intermediate_bytes(cls, resolution, params):
        targets = math.ceil((2 * params.radius + 1) / 4)
        return super().intermediate_bytes(resolution, params) + resolution * resolution * 16 * targets

    @classmethod
    def check_fits(cls, ctx, resolution, params):
        per_draw = cls.targets_per_draw(ctx)
        units = int(ctx.info["GL_MAX_TEXTURE_IMAGE_UNITS"])
        if per_draw < 1 or units < per_draw:
            raise InputError(f"this context allows {per_draw} draw buffers and {units} texture units; two-pass needs 1 and as many")
        super().check_fits(ctx, resolution, params)

    @classmethod
    def targets_per_draw(cls, ctx):
        info = ctx.info
        return min(cls.TARGETS_PER_DRAW, int(info["GL_MAX_DRAW_BUFFERS"]), int(info["GL_MAX_COLOR_ATTACHMENTS"]))

    def __init__(self, ctx, resolution, params: MethodParams):
        super().__init__(ctx, resolution, params)
        n, R = resolution, params.radius
        self.slices = []
        for j0, nj in slices(R, self.targets_per_draw(ctx)):
            nt = math.ceil(nj / 4)
            defines = {"R": R, "J0": j0, "NJ": nj, "NT": nt}
            targets = [self.texture((n, n), 4) for _ in range(nt)]
            p1, vao1 = self.program("pass1.frag.glsl", {**defines, **self.pass1_defines})
            p2, vao2 = self.program("pass2.frag.glsl", defines)
            p1["u_beams"].value = 0
            p2["u_rows"].value = list(range(nt)) if nt > 1 else 0
            self.slices.append({"targets": targets, "fbo": ctx.framebuffer(color_attachments=targets),
                                "p1": p1, "vao1": vao1, "p2": p2, "vao2": vao2})

    def set_scene(self, scene):
        super().set_scene(scene)
        for s in self.slices:
            s["p1"]["u_centre"].value = self.centre
            s["p2"]["u_centre"].value = self.centre

    def pass1(self):
        self.ctx.viewport = (0, 0, self.n, self.n)
        self.beam_tex.use(0)
        for s in self.slices:
            s["fbo"].use()
            s["vao1"].render(vertices=3)

    def pass2(self):
        with self.additive(self.map_fbo):
            self.ctx.viewport = (0, 0, self.n, self.n)
            self.map_fbo.clear(0.0, 0.0, 0.0, 0.0)
            for s in self.slices:
                for unit, t in enumerate(s["targets"]):
                    t.use(unit)
                s["vao2"].render(vertices=3)

    def passes(self):
        return [("pass1", self.pass1), ("pass2", self.pass2)]

    def traffic(self):
        n2, targets = self.n * self.n, sum(len(s["targets"]) for s in self.slices)
        return super().traffic() + [("pass1", 16 * n2, 16 * targets * n2), ("pass2", 16 * targets * n2, 4 * n2)]

    def gl_objects(self):
        objs = [s["fbo"] for s in self.slices] + [s[k] for s in self.slices for k in ("vao1", "vao2")]
        objs += [s[k] for s in self.slices for k in ("p1", "p2")] + [t for s in self.slices for t in s["targets"]]
        return objs + super().gl_objects()
