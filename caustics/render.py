"""Render a scene with a real-time method and time its passes."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from .beams import largest_displacement
from .errors import InputError
from .gl import PassTimer, get_context, renderer_info
from .methods import DEFAULTS, MethodParams, resolve_method
from .methods.options import build_options
from .scene import Scene


@dataclass
class RenderResult:
    map: np.ndarray                 # caustic map [i, j], units of E_perp
    method: str
    params: dict
    timings: dict                   # pass -> {median_ms, min_ms, max_ms, iqr_ms, repeats}
    clock: str
    renderer: dict
    facing_away: int                # texels whose weight was clamped to 0
    largest_displacement: float     # pixels, METHOD.md's definition
    beam_sum: float                 # sum of the pre-pass beam weights

    @property
    def frame_ms(self) -> float:
        return float(sum(t["median_ms"] for t in self.timings.values()))

    def attributes(self) -> dict:
        """EXR header attributes describing how this map was made."""
        return {"method": self.method, "method_parameters": self.params, "timings_ms": self.timings,
                "clock": self.clock, "renderer": self.renderer, "facing_away_texels": str(self.facing_away),
                "largest_displacement_px": f"{self.largest_displacement:.6g}"}


class MethodPool:
    """Keeps one allocated method per (name, size, parameters), so sweeps reuse GPU resources."""

    def __init__(self, ctx=None, capacity: int = 4):
        self.ctx = ctx
        self.capacity = capacity   # methods held at once: bounds the GPU memory a long sweep keeps
        self._pool: dict = {}

    def get(self, name: str, resolution: int, params: MethodParams):
        """The method ``name`` (see :func:`caustics.methods.resolve_method`) allocated for this size and parameters."""
        cls = resolve_method(name)
        params.validate()
        options = cls.options_of(params)
        ctx = self.ctx or get_context(cls.gl_require)
        self.ctx = ctx
        key = (cls, resolution, params.radius, params.weight, options)
        m = self._pool.get(key)
        if m is not None:
            cls.check_fits(ctx, resolution, params)  # the budget may differ from when it was made
        else:
            if len(self._pool) >= self.capacity:
                old = self._pool.pop(next(iter(self._pool)))
                old.release()
            m = self._pool[key] = cls(ctx, resolution, params)
        return m

    def release(self) -> None:
        """Free every method held (their GPU resources); the pool stays usable."""
        while self._pool:
            self._pool.popitem()[1].release()


_DEFAULT_POOL = MethodPool()


def render(scene: Scene, method: str = DEFAULTS.method, radius: int = DEFAULTS.radius, weight: str = DEFAULTS.weight,
           repeats: int = 5, memory_budget: int = DEFAULTS.memory_budget, heights: np.ndarray | None = None,
           pool: MethodPool | None = None, options=None, **option_values) -> RenderResult:
    """Render ``scene``; ``repeats`` timed frames follow one warm-up frame (dropped).

    The method's own options are either ``options`` (an instance of its ``Options``) or
    keywords by field name (``render(scene, method="mesh-warp", mesh_grid=2)``), checked
    against its ``Options``: a keyword the method does not have is InputError.
    """
    if repeats < 1:
        raise InputError(f"repeats: must be >= 1, got {repeats}")
    pool = pool or _DEFAULT_POOL
    cls = resolve_method(method)
    if options is None:
        options = build_options(cls.Options, option_values, label=lambda name: f"{cls.name} option {name}")
    elif option_values:
        raise InputError(f"render: give {cls.name}'s options as options= or as keywords, not both")
    params = MethodParams(radius=radius, weight=weight, memory_budget=memory_budget, options=options)
    m = pool.get(method, scene.resolution, params)
    h = scene.heights() if heights is None else heights
    if not np.all(np.isfinite(h)):
        raise InputError("heights: NaN or infinite values")
    m.set_scene(scene)
    timer = PassTimer(m.ctx)
    for _ in range(repeats + 1):
        m.upload(h)
        m.frame(timer)
    out = m.read_map()
    beams = m.read_beams()
    recorded = {"radius": radius, "weight": weight, **dataclasses.asdict(m.options)}
    return RenderResult(map=out, method=method, params=recorded,
                        timings=timer.summary(drop_first=True), clock=timer.clock, renderer=renderer_info(m.ctx),
                        facing_away=beams.facing_away, largest_displacement=largest_displacement(scene, beams),
                        beam_sum=float(np.sum(beams.weight)))
