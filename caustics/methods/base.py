"""What every real-time method shares: the GL context, the height upload and the pre-pass.

A method is a class registered under its ``--method`` name.  It allocates its GPU
resources once per size (``__init__``), after :meth:`GLMethod.check_fits` has
refused sizes that exceed the context's limits or the memory budget; a new height
field is then one upload and a fixed set of draws (:meth:`frame`), with no
read-back between passes.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from importlib import resources

import numpy as np

from .. import optics
from ..beams import Beams, search_centre
from ..errors import InputError
from ..scene import Scene

DEFAULT_MEMORY_BUDGET = 4 * 2**30  # bytes of GPU memory a method may allocate
REGISTRY: dict[str, type["GLMethod"]] = {}


def register(name: str):
    def deco(cls):
        cls.name = name
        REGISTRY[name] = cls
        return cls
    return deco


def shader_source(name: str, defines: dict | None = None) -> str:
    """A GLSL file of methods/shaders with ``#define``s inserted after its ``#version`` line."""
    src = resources.files("caustics.methods").joinpath("shaders", name).read_text()
    if not defines:
        return src
    first, rest = src.split("\n", 1)
    lines = "".join(f"#define {k} {v}\n" if v is not None else f"#define {k}\n" for k, v in defines.items())
    return f"{first}\n{lines}{rest}"


@dataclass
class MethodParams:
    radius: int = 7
    weight: str = "physical"
    memory_budget: int = DEFAULT_MEMORY_BUDGET

    def validate(self):
        if isinstance(self.radius, bool) or not isinstance(self.radius, (int, np.integer)):
            raise InputError(f"radius: expected an integer, got {self.radius!r}")
        if self.radius < 0:
            raise InputError(f"radius: must be >= 0, got {self.radius}")
        if self.weight not in ("physical", "unit"):
            raise InputError(f"weight: expected 'physical' or 'unit', got {self.weight!r}")
        if not self.memory_budget > 0:
            raise InputError(f"memory budget: must be > 0 bytes, got {self.memory_budget}")


def idle_framebuffer(ctx):
    """A 1x1 framebuffer that lives as long as the context, bound while others are freed."""
    fbo = getattr(ctx, "_caustics_idle_fbo", None)
    if fbo is None:
        fbo = ctx.framebuffer(color_attachments=[ctx.renderbuffer((1, 1))])
        ctx._caustics_idle_fbo = fbo
    return fbo


class GLMethod:
    """Base: owns the height texture, the pre-pass and its beam texture."""
    name = "?"

    def __init__(self, ctx, resolution: int, params: MethodParams):
        params.validate()
        self.ctx, self.n, self.params = ctx, resolution, params
        self.check_fits(ctx, resolution, params)
        n = resolution
        self.vao = ctx.vertex_array(ctx.program(vertex_shader=shader_source("fullscreen.vert.glsl"),
                                                fragment_shader=shader_source("prepass.frag.glsl", self._prepass_defines())), [])
        self.prepass_prog = self.vao.program
        self.height_tex = ctx.texture((n, n), 1, dtype="f4")
        self.beam_tex = ctx.texture((n, n), 4, dtype="f4")
        for t in (self.height_tex, self.beam_tex):
            t.filter = (ctx.NEAREST, ctx.NEAREST)
        self.beam_fbo = ctx.framebuffer(color_attachments=[self.beam_tex])
        self._empty_vaos = {}

    def _prepass_defines(self):
        return {"WEIGHT_UNIT": None} if self.params.weight == "unit" else {}

    # ----------------------------------------------------------------- sizing
    @classmethod
    def intermediate_bytes(cls, resolution: int, params: MethodParams) -> int:
        """GPU bytes this method allocates at this size (height, beams, map + its own)."""
        return resolution * resolution * (4 + 16 + 4)

    @classmethod
    def check_fits(cls, ctx, resolution: int, params: MethodParams) -> None:
        info = ctx.info
        max_tex = int(info["GL_MAX_TEXTURE_SIZE"])
        if resolution > max_tex:
            raise InputError(f"resolution {resolution} exceeds this context's GL_MAX_TEXTURE_SIZE {max_tex}")
        need = cls.intermediate_bytes(resolution, params)
        if need > params.memory_budget:
            raise InputError(f"{cls.name} at {resolution}^2 with R={params.radius} needs {need / 2**20:.0f} MiB "
                             f"of GPU memory, over the budget of {params.memory_budget / 2**20:.0f} MiB "
                             "(--memory-budget raises it)")

    # ----------------------------------------------------------------- frames
    def program(self, frag: str, defines: dict | None = None):
        prog = self.ctx.program(vertex_shader=shader_source("fullscreen.vert.glsl"),
                                fragment_shader=shader_source(frag, defines))
        return prog, self.ctx.vertex_array(prog, [])

    def set_scene(self, scene: Scene) -> None:
        """Scene constants (light, depth, ior) for the pre-pass; cheap, no allocation."""
        if scene.resolution != self.n:
            raise InputError(f"scene resolution {scene.resolution} differs from the allocated {self.n}")
        self.scene = scene
        p = self.prepass_prog
        p["u_light"].value = tuple(float(v) for v in scene.light.direction)
        p["u_texel"].value = scene.texel
        p["u_depth"].value = scene.depth
        p["u_ior"].value = scene.ior
        if "u_unit_weight" in p:
            p["u_unit_weight"].value = optics.flat_irradiance(scene.light.zenith, scene.ior)
        self.centre = search_centre(scene)

    def upload(self, heights: np.ndarray) -> None:
        self.height_tex.write(np.ascontiguousarray(heights, dtype=np.float32).tobytes())

    def run_prepass(self) -> None:
        self.beam_fbo.use()
        self.ctx.viewport = (0, 0, self.n, self.n)
        self.height_tex.use(0)
        self.prepass_prog["u_height"].value = 0
        self.vao.render(vertices=3)

    def passes(self):
        """The method's own passes after the pre-pass: a list of (name, callable)."""
        raise NotImplementedError

    def frame(self, timer=None) -> None:
        """One frame from the uploaded heights: pre-pass and the method's passes."""
        steps = [("prepass", self.run_prepass)] + list(self.passes())
        for name, fn in steps:
            if timer is None:
                fn()
            else:
                timer.measure(name, fn)

    def read_map(self) -> np.ndarray:
        raise NotImplementedError

    def read_beams(self) -> Beams:
        """The pre-pass output as :class:`Beams` (for tests and statistics, outside timed frames)."""
        a = np.frombuffer(self.beam_tex.read(), dtype=np.float32).reshape(self.n, self.n, 4).astype(np.float64)
        return Beams(a[..., 0], a[..., 1], a[..., 2], int(np.count_nonzero(a[..., 3] > 0.5)))

    def gl_objects(self) -> list:
        """Every GL object this method owns (subclasses add theirs)."""
        return [self.beam_fbo, self.vao, self.prepass_prog, self.height_tex, self.beam_tex]

    def release(self) -> None:
        """Free the GPU resources: framebuffers and vertex arrays before what they reference."""
        # moderngl rebinds "the current framebuffer" after creating others; never let
        # that be one deleted here (GL_INVALID_OPERATION on the next allocation).
        idle_framebuffer(self.ctx).use()
        seen = set()
        for obj in self.gl_objects():
            if id(obj) not in seen:
                seen.add(id(obj))
                obj.release()
