"""What every real-time method shares: the GL context, the height upload, the pre-pass and the map.

A method is a :class:`GLMethod` subclass with its shaders in a ``shaders/`` folder
beside its module, and its options as a dataclass (``Options``, see
:mod:`caustics.methods.options`); ``caustics/methods/README.md`` walks through one.
It allocates its GPU resources once per size (``__init__``), after
:meth:`GLMethod.check_fits` has refused sizes that exceed the context's limits or
the memory budget; a new height field is then one upload and a fixed set of draws
(:meth:`frame`), with no read-back between passes.

``--method`` and a sweep's ``method`` take the name of a method of this package
(:func:`register`), the name an installed package gives one in the entry-point group
``caustics.methods`` (:data:`ENTRY_POINT_GROUP`), or ``package.module:Class``
(:func:`resolve_method`).
"""
from __future__ import annotations

import ctypes
import re
from dataclasses import dataclass
from typing import Literal
from importlib import import_module, resources
from importlib.metadata import entry_points
from pathlib import Path

import numpy as np

from .. import optics
from ..beams import Beams, search_centre
from ..errors import InputError
from ..scene import Scene

from .options import DEFAULTS, MethodOptions, NoOptions

REGISTRY: dict[str, type["GLMethod"]] = {}   # the methods of this package, by name
ENTRY_POINT_GROUP = "caustics.methods"      # installed packages name their methods here: name = "pkg.module:Class"
FLOAT_ATOMICS = "GL_NV_shader_atomic_float"  # float atomics on images (imageAtomicAdd on r32f), buffers and shared memory: NVIDIA's and Mesa's
GL_MAX_COMPUTE_SHARED_MEMORY_SIZE = 0x8262
GL43_MIN_SHARED_BYTES = 32768                # every GL 4.3 context has at least this much shared memory per group


def register(name: str):
    """Class decorator: the method of this package called ``name``."""
    def deco(cls):
        cls.name = name
        REGISTRY[name] = cls
        return cls
    return deco


def _method_entry_points() -> dict:
    return {ep.name: ep for ep in entry_points(group=ENTRY_POINT_GROUP)}


def method_names() -> list[str]:
    """Every method ``--method`` knows by name: this package's, then the installed packages' entry points."""
    return list(REGISTRY) + [n for n in _method_entry_points() if n not in REGISTRY]


def resolve_method(spec: str) -> type["GLMethod"]:
    """The method class ``spec`` names: a registered name, an entry point of ``caustics.methods``,
    or ``package.module:Class`` (imported here).  Anything else is InputError."""
    if not isinstance(spec, str) or not spec:
        raise InputError(f"method: expected a name or package.module:Class, got {spec!r}")
    if spec in REGISTRY:
        return REGISTRY[spec]
    eps = _method_entry_points()
    if spec in eps:
        try:
            cls = eps[spec].load()
        except Exception as e:
            raise InputError(f"method '{spec}': its entry point {eps[spec].value} does not load ({type(e).__name__}: "
                             f"{e})") from None
        where = f"entry point {eps[spec].value}"
    elif ":" in spec:
        module, _, attr = spec.partition(":")
        try:
            mod = import_module(module)
        except Exception as e:   # the researcher's module: whatever stops its import is theirs to fix
            raise InputError(f"method '{spec}': cannot import module '{module}' ({type(e).__name__}: {e})") from None
        cls = getattr(mod, attr, None)
        if cls is None:
            raise InputError(f"method '{spec}': module '{module}' has no '{attr}'")
        where = spec
    else:
        raise InputError(f"unknown method '{spec}' (known: {', '.join(method_names())}; "
                         "or package.module:Class)")
    if not (isinstance(cls, type) and issubclass(cls, GLMethod)):
        raise InputError(f"method '{spec}': {where} is not a caustics.methods.GLMethod subclass")
    if "name" not in cls.__dict__:
        cls.name = spec
    return cls


CORE_SHADERS = resources.files("caustics.methods").joinpath("shaders")
_INCLUDE = re.compile(r'^\s*#include\s+"([^"]+)"\s*$')


def shader_source(name: str, defines: dict | None = None, dirs=(CORE_SHADERS,)) -> str:
    """A GLSL file with ``#define``s inserted after its ``#version`` line.

    The file and what it includes are looked up in ``dirs`` in order (a method's own
    ``shaders/`` folder first, the core's last, see :meth:`GLMethod.shader_dirs`).  A
    line ``#include "other.glsl"`` is replaced by that file (no ``#version`` line of its
    own), recursively; each file is included once per shader, so helpers such as
    ``common.glsl`` may be included by several of the files one shader pulls in.
    """
    def find(fname: str):
        for d in dirs:
            f = d.joinpath(fname)
            if f.is_file():
                return f
        raise FileNotFoundError(f"shader '{fname}' not found in {', '.join(str(d) for d in dirs)}")

    included: set[str] = set()

    def expand(fname: str) -> list[str]:
        out = []
        for line in find(fname).read_text().split("\n"):
            m = _INCLUDE.match(line)
            if m is None:
                out.append(line)
            elif m.group(1) not in included:
                included.add(m.group(1))
                out += expand(m.group(1))
        return out

    src = "\n".join(expand(name))
    if not defines:
        return src
    first, rest = src.split("\n", 1)
    lines = "".join(f"#define {k} {v}\n" if v is not None else f"#define {k}\n" for k, v in defines.items())
    return f"{first}\n{lines}{rest}"


def module_shader_dir(module_name: str):
    """The ``shaders/`` folder beside a module: in its package, or beside a top-level module's file."""
    import sys
    mod = sys.modules[module_name]
    if mod.__package__:
        return resources.files(mod.__package__).joinpath("shaders")
    return Path(mod.__file__).parent / "shaders"


def max_shared_bytes(ctx) -> int:
    """GL_MAX_COMPUTE_SHARED_MEMORY_SIZE of the current context (moderngl does not report it)."""
    cached = getattr(ctx, "_caustics_max_shared", None)
    if cached is not None:
        return cached
    value = GL43_MIN_SHARED_BYTES
    for lib in ("libOpenGL.so.0", "libGL.so.1"):
        try:
            gl = ctypes.CDLL(lib)
            v = ctypes.c_int(-1)
            gl.glGetIntegerv(GL_MAX_COMPUTE_SHARED_MEMORY_SIZE, ctypes.byref(v))
            if v.value >= GL43_MIN_SHARED_BYTES:
                value = v.value
                break
        except (OSError, AttributeError):
            continue
    try:
        ctx._caustics_max_shared = value
    except AttributeError:
        pass
    return value


@dataclass
class MethodParams:
    """What an allocated method is built for: the resolved R, the beam weight, the memory budget and
    the method's own options (an instance of its ``Options``; None: their defaults)."""
    radius: int = DEFAULTS.radius
    weight: str = DEFAULTS.weight
    memory_budget: int = DEFAULTS.memory_budget
    options: MethodOptions | None = None

    def validate(self):
        if isinstance(self.radius, bool) or not isinstance(self.radius, (int, np.integer)):
            raise InputError(f"radius: expected an integer, got {self.radius!r}")
        if self.radius < 0:
            raise InputError(f"radius: must be >= 0, got {self.radius}")
        if self.weight not in ("physical", "unit"):
            raise InputError(f"weight: expected 'physical' or 'unit', got {self.weight!r}")
        if not self.memory_budget > 0:
            raise InputError(f"memory budget: must be > 0 bytes, got {self.memory_budget}")


def _size(nbytes: int) -> str:
    """Bytes in the largest binary unit that keeps them >= 1 (KiB, MiB, GiB)."""
    for unit, f in (("GiB", 2**30), ("MiB", 2**20), ("KiB", 2**10)):
        if nbytes >= f:
            return f"{nbytes / f:.1f} {unit}"
    return f"{nbytes} B"


def idle_framebuffer(ctx):
    """A 1x1 framebuffer that lives as long as the context, bound while others are freed."""
    fbo = getattr(ctx, "_caustics_idle_fbo", None)
    if fbo is None:
        fbo = ctx.framebuffer(color_attachments=[ctx.renderbuffer((1, 1))])
        ctx._caustics_idle_fbo = fbo
    return fbo


class GLMethod:
    """Base: owns the height texture, the pre-pass, its beam texture and the caustic map."""
    name = "?"
    gl_require = 330                 # OpenGL version the method needs (430: compute shaders)
    uses_radius = True               # False: R has no effect (scatter, mesh-warp)
    uses_prepass = True              # False: the frame does not run the pre-pass (mesh-warp refracts its own grid)
    reference_implementation = False  # True: the paper's own form of the method (marked on the speed chart)
    Options: type[MethodOptions] = NoOptions   # the method's own options (a frozen MethodOptions dataclass)

    def __init__(self, ctx, resolution: int, params: MethodParams):
        params.validate()
        self.options = self.options_of(params)
        self.ctx, self.n, self.params = ctx, resolution, params
        self.check_fits(ctx, resolution, params)
        n = resolution
        self.prepass_prog, self.vao = self.program("prepass.frag.glsl", self._prepass_defines())
        self.height_tex = self.texture((n, n), 1)
        self.beam_tex = self.texture((n, n), 4)
        self.beam_fbo = ctx.framebuffer(color_attachments=[self.beam_tex])
        self.map_tex = self.texture((n, n), 1)
        self.map_fbo = ctx.framebuffer(color_attachments=[self.map_tex])

    @classmethod
    def options_of(cls, params: MethodParams) -> MethodOptions:
        """``params.options``, or this method's defaults where None; options of another method are refused."""
        if params.options is None:
            return cls.Options()
        if not isinstance(params.options, cls.Options):
            raise InputError(f"{cls.name}: options must be {cls.Options.__name__}, got {type(params.options).__name__}")
        return params.options

    def _prepass_defines(self):
        return {"WEIGHT_UNIT": None} if self.params.weight == "unit" else {}

    # ----------------------------------------------------------------- GL helpers
    @classmethod
    def shader_dirs(cls) -> list:
        """Where this method's shaders are looked up: the ``shaders/`` folder beside the module of
        each class it derives from, its own first, the core's (``caustics/methods/shaders``) last."""
        dirs = []
        for c in cls.__mro__:
            if isinstance(c, type) and issubclass(c, GLMethod):
                d = module_shader_dir(c.__module__)
                if str(d) not in {str(x) for x in dirs}:
                    dirs.append(d)
        return dirs

    def shader(self, name: str, defines: dict | None = None) -> str:
        """The source of shader ``name`` from :meth:`shader_dirs`, with ``defines``."""
        return shader_source(name, defines, self.shader_dirs())

    def texture(self, size, components: int = 1):
        """A float32 texture read texel by texel (nearest filtering)."""
        t = self.ctx.texture(size, components, dtype="f4")
        t.filter = (self.ctx.NEAREST, self.ctx.NEAREST)
        return t

    def additive(self, fbo, enable: int = 0):
        """moderngl's scope for a pass that adds into ``fbo``: binds it and turns on blending (ONE, ONE)
        plus ``enable`` for the block; the flags and framebuffer in force before come back after it."""
        self.ctx.blend_func = self.ctx.ONE, self.ctx.ONE
        return self.ctx.scope(fbo, enable=self.ctx.BLEND | enable)

    # ----------------------------------------------------------------- sizing
    @classmethod
    def intermediate_bytes(cls, resolution: int, params: MethodParams) -> int:
        """GPU bytes this method allocates at this size (height, beams, map + its own)."""
        return resolution * resolution * (4 + 16 + 4)

    @classmethod
    def check_fits(cls, ctx, resolution: int, params: MethodParams) -> None:
        if ctx.version_code < cls.gl_require:
            raise InputError(f"{cls.name} needs OpenGL {cls.gl_require // 100}.{cls.gl_require % 100 // 10} "
                             f"(compute shaders); this context is {ctx.version_code // 100}.{ctx.version_code % 100 // 10} "
                             f"({ctx.info['GL_RENDERER']})")
        info = ctx.info
        max_tex = int(info["GL_MAX_TEXTURE_SIZE"])
        if resolution > max_tex:
            raise InputError(f"resolution {resolution} exceeds this context's GL_MAX_TEXTURE_SIZE {max_tex}")
        need = cls.intermediate_bytes(resolution, params)
        if need > params.memory_budget:
            raise InputError(f"{cls.name} at {resolution}^2 with R={params.radius} needs {_size(need)} "
                             f"of GPU memory, over the budget of {_size(params.memory_budget)} "
                             "(--memory-budget raises it)")

    # ----------------------------------------------------------------- frames
    def program(self, frag: str, defines: dict | None = None):
        """A full-screen fragment pass: its program and the vertex array that draws it (``vertices=3``)."""
        prog = self.ctx.program(vertex_shader=self.shader("fullscreen.vert.glsl"),
                                fragment_shader=self.shader(frag, defines))
        return prog, self.ctx.vertex_array(prog, [])

    def draw(self, vao, *textures, fbo=None) -> None:
        """Run a full-screen pass of :meth:`program` into ``fbo`` (the map by default), over the
        whole n x n grid, with ``textures`` bound to units 0, 1, ..."""
        (fbo or self.map_fbo).use()
        self.ctx.viewport = (0, 0, self.n, self.n)
        for unit, t in enumerate(textures):
            t.use(unit)
        vao.render(vertices=3)

    def set_scene(self, scene: Scene) -> None:
        """Scene constants (light, depth, ior) for the pre-pass; cheap, no allocation."""
        if scene.resolution != self.n:
            raise InputError(f"scene resolution {scene.resolution} differs from the allocated {self.n}")
        self.scene = scene
        self.set_optics_uniforms(self.prepass_prog, scene)
        self.centre = search_centre(scene)

    @staticmethod
    def set_optics_uniforms(p, scene: Scene) -> None:
        """The pre-pass's scene constants (light, texel, depth, ior, unit weight) on any program declaring them."""
        for name, value in (("u_light", tuple(float(v) for v in scene.light.direction)), ("u_texel", scene.texel),
                            ("u_depth", scene.depth), ("u_ior", scene.ior),
                            ("u_unit_weight", optics.flat_irradiance(scene.light.zenith, scene.ior))):
            if name in p:
                p[name].value = value

    @property
    def config(self) -> str:
        """What the method chose for this context and R where its options left it free (a tile, a form), in
        words for benchmark rows (``method_config``); empty where there is no such choice."""
        return ""

    def groups(self, tx: int = 16, ty: int | None = None) -> tuple[int, int]:
        """Compute work groups of ``tx x ty`` texels (``ty``: ``tx``) that cover the ``n x n`` grid."""
        ty = tx if ty is None else ty
        return (self.n + tx - 1) // tx, (self.n + ty - 1) // ty

    def upload(self, heights: np.ndarray) -> None:
        self.height_tex.write(np.ascontiguousarray(heights, dtype=np.float32).tobytes())

    def run_prepass(self) -> None:
        self.prepass_prog["u_height"].value = 0
        self.draw(self.vao, self.height_tex, fbo=self.beam_fbo)

    def passes(self):
        """The method's own passes after the pre-pass: a list of (name, callable)."""
        raise NotImplementedError

    def frame(self, timer=None) -> None:
        """One frame from the uploaded heights: pre-pass and the method's passes."""
        steps = ([("prepass", self.run_prepass)] if self.uses_prepass else []) + list(self.passes())
        for name, fn in steps:
            if timer is None:
                fn()
            else:
                timer.measure(name, fn)

    def read_map(self) -> np.ndarray:
        """The caustic map ``[i, j]`` in float64 (what the last frame wrote to ``map_tex``)."""
        return np.frombuffer(self.map_tex.read(), dtype=np.float32).reshape(self.n, self.n).astype(np.float64)

    def traffic(self) -> list[tuple[str, int, int]]:
        """(pass, bytes read, bytes written) of every pass of a frame, each input and output counted once.

        What the bytes-moving bound (:mod:`caustics.methods.bound`) moves: the least
        memory traffic a pass with these inputs and outputs can have.
        """
        n2 = self.n * self.n
        return [("prepass", 4 * n2, 16 * n2)]

    clear_cs = None    # clear_map's compute shader, made on first use (a GL 4.3 context: the compute methods')

    def clear_map(self) -> None:
        """Zeros into the map by a compute dispatch (``clear_map.comp.glsl``), for a compute frame that then adds
        into it.  Not the framebuffer's clear: on an H100 that added 1.2 ms at 4096^2 and 0.30 ms at 2048^2 to a frame
        of compute dispatches (reports/benchmarks/session14/call8-h100/), where the map's bytes take 0.03 and 0.007 ms."""
        if self.clear_cs is None:
            self.clear_cs = self.ctx.compute_shader(self.shader("clear_map.comp.glsl"))
        self.map_tex.bind_to_image(0, read=False, write=True)
        self.clear_cs.run(*self.groups())
        self.ctx.memory_barrier()

    def map_clear_traffic(self) -> list[tuple[str, int, int]]:
        """The bytes of a clear of the map or of a map-sized buffer (:meth:`traffic`'s entry): n^2 floats written."""
        return [("map_clear", 0, 4 * self.n * self.n)]

    def read_beams(self) -> Beams:
        """The pre-pass output as :class:`Beams` (for tests and statistics, outside timed frames)."""
        if not self.uses_prepass:
            self.run_prepass()
        a = np.frombuffer(self.beam_tex.read(), dtype=np.float32).reshape(self.n, self.n, 4).astype(np.float64)
        return Beams(a[..., 0], a[..., 1], a[..., 2], int(np.count_nonzero(a[..., 3] > 0.5)))

    def gl_objects(self) -> list:
        """Every GL object this method owns (subclasses add theirs)."""
        return ([self.clear_cs] if self.clear_cs is not None else []) + [
            self.map_fbo, self.beam_fbo, self.vao, self.prepass_prog, self.height_tex, self.beam_tex, self.map_tex]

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


class ComputePrepass(GLMethod):
    """Base of the methods whose passes are compute shaders: the pre-pass is one too
    (``prepass.comp.glsl``: the same ``optics.glsl``, beams written by imageStore, 16 x 16
    invocations a group), so a frame never switches pipelines."""
    gl_require = 430

    def __init__(self, ctx, resolution: int, params: MethodParams):
        super().__init__(ctx, resolution, params)
        self.prepass_cs = ctx.compute_shader(self.shader("prepass.comp.glsl", self._prepass_defines()))

    def set_scene(self, scene: Scene) -> None:
        super().set_scene(scene)
        self.set_optics_uniforms(self.prepass_cs, scene)

    def run_prepass(self) -> None:
        self.height_tex.use(0)
        self.beam_tex.bind_to_image(0, read=False, write=True)
        self.prepass_cs.run(*self.groups())
        self.ctx.memory_barrier()

    def gl_objects(self) -> list:
        return [self.prepass_cs] + super().gl_objects()


@dataclass(frozen=True)
class MapWritesOptions(MethodOptions):
    """The options of a method that adds its products to the map with float atomics (``--map-writes``)."""
    map_writes: Literal["auto", "image", "buffer"] = "auto"
    """where the products are added: the map image (imageAtomicAdd), or a storage buffer (atomicAdd) copied into the map after the dispatch; auto: by method and renderer (MAP_WRITES: the buffer for scatter-compute on a GPU, else the image)"""


# Where map_writes = auto sends each method's products, by renderer kind.  With the buffer cleared and copied into the
# map by compute dispatches (session 14; before, a buffer copy and a texture upload made it 1.5-1.9x the image's frame,
# reports/benchmarks/map-writes-h100/), on an H100 (methods-gpu-h100.csv, call 14.11) scatter-compute's frame with the
# buffer is 0.86 / 0.77 of the image's at 1024^2 / 2048^2 and 1.03x at 512^2 (an H200, call 14.10: 0.86 / 0.76 / 1.05x),
# two-pass-footprint-fused's 1.02-1.28x in every cell (its products, more a texel, are the slower in the buffer).  On
# llvmpipe (512^2) the buffer was 0.96 of the image's for both, noise: the image.
MAP_WRITES = {"scatter-compute": {"software": "image", "gpu": "buffer"},
              "two-pass-footprint-fused": {"software": "image", "gpu": "image"}}
MAP_WRITES_OTHERWISE = {"software": "image", "gpu": "image"}     # a method MAP_WRITES does not name (a plugin's)


def map_writes_rule(method: str) -> dict:
    """Where ``map_writes = auto`` sends ``method``'s products, by renderer kind (MAP_WRITES, else the image)."""
    return MAP_WRITES.get(method, MAP_WRITES_OTHERWISE)


class AddsToMap:
    """For a compute method that adds its products to the map with float atomics
    (``GL_NV_shader_atomic_float``): a context without them is refused in one line, and
    :meth:`add_to_map` clears the map inside the frame (:meth:`GLMethod.clear_map`) and runs the dispatch
    that adds into it.
    Put it before the method's GLMethod base (``class M(AddsToMap, ComputePrepass)``).

    Where the products go is the method's option ``map_writes`` (where it has one): ``image``, the map
    texture itself (``imageAtomicAdd`` on an r32f image, what the methods always did), or ``buffer``, a
    shader storage buffer of ``n^2`` floats in row order (``atomicAdd`` on buffer memory, the GPU's
    plain global atomics rather than its image path), cleared before the dispatch and copied into the
    map texture after it, both by compute dispatches inside the frame.  The shader sees the choice as
    ``MAP_BUFFER`` (``map_defines``) and adds through ``MAP_ADD`` of ``common.glsl`` either way."""

    def __init__(self, ctx, resolution: int, params: MethodParams):
        super().__init__(ctx, resolution, params)
        writes = getattr(self.options, "map_writes", "image")
        if writes == "auto":
            from ..gl import renderer_kind
            writes = map_writes_rule(self.name)[renderer_kind(ctx)]
        self.map_in_buffer = writes == "buffer"       # chosen once: the shader's defines follow it
        size = 4 * resolution * resolution
        self.map_buffers = (ctx.buffer(reserve=size),) if self.map_in_buffer else ()
        # The buffer cleared and copied into the map by compute dispatches (map_buffer.comp.glsl), not by a buffer
        # copy and a texture upload: the frame's pipeline unswitched (as GLMethod.clear_map).
        self.map_buffer_cs = (tuple(ctx.compute_shader(self.shader("map_buffer.comp.glsl", d))
                                    for d in ({"CLEAR_BUFFER": None}, {})) if self.map_in_buffer else ())
        for c in self.map_buffer_cs:
            c["u_map_width"].value = resolution

    def map_defines(self) -> dict:
        """The defines of the shader that adds to the map (``MAP_BUFFER`` where it adds into the buffer)."""
        return {"MAP_BUFFER": None} if self.map_in_buffer else {}

    def map_write_traffic(self) -> list[tuple[str, int, int]]:
        """The frame's extra passes over memory: the clear (n^2 floats written, of the map or of the buffer) and,
        with ``map_writes = buffer``, the copy into the map texture (n^2 floats read and written)."""
        n2 = self.n * self.n
        return self.map_clear_traffic() + ([("map_copy", 4 * n2, 4 * n2)] if self.map_in_buffer else [])

    @classmethod
    def intermediate_bytes(cls, resolution: int, params) -> int:
        """The method's, plus the buffer where the options ask for it (``auto``: where
        MAP_WRITES picks the buffer for some renderer, since this is judged before a context is at hand)."""
        writes = getattr(params.options, "map_writes", "image") if params.options is not None else "auto"
        buffer = writes == "buffer" or (writes == "auto" and "buffer" in map_writes_rule(cls.name).values())
        return super().intermediate_bytes(resolution, params) + (4 * resolution ** 2 if buffer else 0)

    @classmethod
    def check_fits(cls, ctx, resolution, params):
        super().check_fits(ctx, resolution, params)   # the GL version first
        if FLOAT_ATOMICS not in ctx.extensions:
            raise InputError(f"{cls.name} needs {FLOAT_ATOMICS} (float atomics), which this context "
                             f"({ctx.info['GL_RENDERER']}) lacks")

    def add_to_map(self, cs, source) -> None:
        """Clear the map, then run ``cs`` (one invocation a texel, 16 x 16 a group) with ``source`` on texture
        unit 0 and the map as image 0 (or as storage buffer 0, then copied into the map texture)."""
        source.use(0)
        if self.map_in_buffer:
            (buf,), (clear_cs, copy_cs) = self.map_buffers, self.map_buffer_cs
            buf.bind_to_storage_buffer(0)
            cs["u_map_width"].value = self.n
            clear_cs.run(*self.groups())
            self.ctx.memory_barrier()
            cs.run(*self.groups())
            self.ctx.memory_barrier()
            self.map_tex.bind_to_image(0, read=False, write=True)
            copy_cs.run(*self.groups())
            self.ctx.memory_barrier()
            return
        self.clear_map()
        self.map_tex.bind_to_image(0, read=True, write=True)
        cs.run(*self.groups())
        self.ctx.memory_barrier()

    def gl_objects(self) -> list:
        return list(self.map_buffer_cs) + list(self.map_buffers) + super().gl_objects()
