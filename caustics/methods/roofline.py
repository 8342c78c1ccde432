"""The device's roofline: its measured copy bandwidth and FP32 multiply-add throughput.

Two compute kernels of our own, timed on the same clock as the methods' passes
(:class:`caustics.gl.PassTimer`: ``GL_TIME_ELAPSED`` on a GPU driver, the wall clock
around ``ctx.finish()`` on llvmpipe):

* copy (``roofline_copy.comp.glsl``): one buffer into another, coalesced; larger than
  any cache it might sit in (256 MiB each on a GPU, an H100's L2 is 50 MB; 64 MiB on
  llvmpipe), so the rate is memory's.  Bandwidth = (read + written bytes) / time.
* FMA (``roofline_fma.comp.glsl``): 8 independent vec4 multiply-add chains per
  invocation over enough invocations to fill the device.  Rate = 2 flops per FMA.
* empty (``roofline_empty.comp.glsl``): one work group that does nothing: the time of a
  dispatch itself, a floor under any frame of compute dispatches that no byte or flop
  count sees (where a roofline of a few microseconds is not reachable, this says why).

A method's roofline time is then ``max(bytes / bandwidth, flops / fma rate)``
(:mod:`experiments.benchmark` says what bytes and flops each method needs).
:meth:`Roofline.frame` runs one timed copy and one timed FMA dispatch, so a benchmark
can interleave them with the methods' frames (a shared machine's load falls on all).
Needs OpenGL 4.3 (compute shaders).
"""
from __future__ import annotations

import numpy as np

from ..errors import InputError
from ..gl import PassTimer, is_software
from .base import shader_source

GROUP = 256
COPY_VPI = 4                 # vec4s each copy invocation moves
FMA_PER_ROUND = 8 * 4        # 8 vec4 chains


class Roofline:
    def __init__(self, ctx, copy_bytes: int | None = None, fma_invocations: int | None = None,
                 fma_iterations: int | None = None):
        if ctx.version_code < 430:
            raise InputError(f"the roofline kernels need OpenGL 4.3 compute shaders; this context is "
                             f"{ctx.version_code // 100}.{ctx.version_code % 100 // 10}")
        self.ctx = ctx
        software = is_software(ctx)
        limit = int(ctx.info.get("GL_MAX_SHADER_STORAGE_BLOCK_SIZE", 2**27))
        want = copy_bytes or (64 if software else 256) * 2**20
        per_dispatch = GROUP * COPY_VPI * 16
        self.copy_bytes = max(per_dispatch, min(want, limit) // per_dispatch * per_dispatch)
        self.copy_groups = self.copy_bytes // per_dispatch
        self.fma_invocations = fma_invocations or (64 * 1024 if software else 1024 * 1024)
        self.fma_invocations = max(GROUP, self.fma_invocations // GROUP * GROUP)
        self.fma_iterations = fma_iterations or (128 if software else 1024)
        self.copy_cs = ctx.compute_shader(shader_source("roofline_copy.comp.glsl", {"VPI": COPY_VPI}))
        self.fma_cs = ctx.compute_shader(shader_source("roofline_fma.comp.glsl"))
        self.fma_cs["u_iterations"].value = self.fma_iterations
        self.fma_cs["u_a"].value = 0.999999
        self.fma_cs["u_b"].value = 1e-6
        self.empty_cs = ctx.compute_shader(shader_source("roofline_empty.comp.glsl"))
        self.src = ctx.buffer(reserve=self.copy_bytes)
        self.src.write(np.arange(self.copy_bytes // 4, dtype=np.float32).tobytes())
        self.dst = ctx.buffer(reserve=self.copy_bytes)
        self.out = ctx.buffer(reserve=self.fma_invocations * 16)
        self.timer = PassTimer(ctx)

    @property
    def bytes_moved(self) -> int:
        return 2 * self.copy_bytes

    @property
    def fma_flops(self) -> int:
        return 2 * FMA_PER_ROUND * self.fma_iterations * self.fma_invocations

    def copy(self):
        self.src.bind_to_storage_buffer(0)
        self.dst.bind_to_storage_buffer(1)
        self.copy_cs.run(self.copy_groups)
        self.ctx.memory_barrier()

    def fma(self):
        self.out.bind_to_storage_buffer(0)
        self.fma_cs.run(self.fma_invocations // GROUP)
        self.ctx.memory_barrier()

    def empty(self):
        self.empty_cs.run(1)

    def run(self) -> None:
        """The copy, FMA and empty dispatch, untimed (a benchmark's lead frame)."""
        self.copy()
        self.fma()
        self.empty()

    def frame(self, timer: PassTimer | None = None) -> None:
        """One timed copy, FMA and empty dispatch (into this object's timer unless one is given)."""
        t = timer or self.timer
        t.measure("copy", self.copy)
        t.measure("fma", self.fma)
        t.measure("dispatch", self.empty)

    def rates(self, drop_first: bool = True) -> dict:
        """Median copy and FMA times so far and the rates they give: ``bandwidth_gbs``, ``fma_gflops``."""
        s = self.timer.summary(drop_first=drop_first)
        copy_ms, fma_ms = s["copy"]["median_ms"], s["fma"]["median_ms"]
        return {"copy_ms": copy_ms, "fma_ms": fma_ms, "copy_iqr_ms": s["copy"]["iqr_ms"], "fma_iqr_ms": s["fma"]["iqr_ms"],
                "bandwidth_gbs": self.bytes_moved / (copy_ms * 1e-3) / 1e9,
                "fma_gflops": self.fma_flops / (fma_ms * 1e-3) / 1e9, "frames": s["copy"]["repeats"],
                "dispatch_ms": s["dispatch"]["median_ms"],
                "clock": self.timer.clock}

    def reset(self) -> None:
        self.timer = PassTimer(self.ctx)

    def release(self):
        for obj in (self.src, self.dst, self.out, self.copy_cs, self.fma_cs, self.empty_cs):
            obj.release()
