"""The bytes-moving bound: how fast a pass could be that only moves a method's bytes.

Every method lists its passes' traffic (:meth:`GLMethod.traffic`: bytes read and
written, each input and output counted once).  :class:`BytesBound` times, for
each such pass, one compute dispatch that reads that many bytes and writes that
many, coalesced, through shader storage buffers (split into dispatches of at most
``GL_MAX_SHADER_STORAGE_BLOCK_SIZE``), on the same clock as the method's passes
(:class:`caustics.gl.PassTimer`).  The sum over passes is the method's bound; a
method's frame time divided by it says how far it is from moving its bytes at the
speed of memory.  Needs OpenGL 4.3 (compute shaders).
"""
from __future__ import annotations

import math

from ..errors import InputError
from ..gl import PassTimer
from .base import shader_source

GROUP = 256
ALIGN = 256          # chunk offsets: a multiple of every GL_SHADER_STORAGE_BUFFER_OFFSET_ALIGNMENT seen


class BytesBound:
    def __init__(self, ctx):
        if ctx.version_code < 430:
            raise InputError(f"the bytes-moving bound needs OpenGL 4.3 compute shaders; this context is "
                             f"{ctx.version_code // 100}.{ctx.version_code % 100 // 10}")
        self.ctx = ctx
        self.cs = ctx.compute_shader(shader_source("bound.comp.glsl"))
        self.limit = int(ctx.info.get("GL_MAX_SHADER_STORAGE_BLOCK_SIZE", 2**27)) // ALIGN * ALIGN
        self.src = self.dst = None

    def _buffers(self, read: int, write: int):
        for attr, need in (("src", read), ("dst", write)):
            buf = getattr(self, attr)
            if buf is None or buf.size < need:
                if buf is not None:
                    buf.release()
                setattr(self, attr, self.ctx.buffer(reserve=need + ALIGN))

    def _dispatches(self, read: int, write: int):
        """(src offset, bytes read, dst offset, bytes written) per dispatch, each <= the block size limit."""
        k = max(1, math.ceil(read / self.limit), math.ceil(write / self.limit))
        rc = math.ceil(read / k / ALIGN) * ALIGN
        wc = math.ceil(write / k / ALIGN) * ALIGN
        out = []
        for c in range(k):
            r = max(0, min(rc, read - c * rc))
            w = max(0, min(wc, write - c * wc))
            if w > 0:
                out.append((c * rc, r, c * wc, w))
            elif r > 0:   # more chunks of reads than of writes: a few bytes written keep the reads alive
                out.append((c * rc, r, 0, 16))
        return out

    def run(self, read: int, write: int):
        """One pass moving ``read`` bytes in and ``write`` bytes out (issued, not waited for)."""
        cs = self.cs
        for ro, r, wo, w in self._dispatches(read, write):
            r4, w4 = math.ceil(r / 16), math.ceil(w / 16)
            if r4:
                self.src.bind_to_storage_buffer(0, offset=ro, size=r4 * 16)
            else:
                self.src.bind_to_storage_buffer(0, offset=0, size=16)
            self.dst.bind_to_storage_buffer(1, offset=wo, size=w4 * 16)
            groups = math.ceil(w4 / GROUP)
            gx = min(groups, 65535)
            gy = math.ceil(groups / gx)
            cs["u_read"].value = r4
            cs["u_write"].value = w4
            cs["u_row"].value = gx * GROUP
            cs.run(gx, gy, 1)
        self.ctx.memory_barrier()

    def time(self, traffic, repeats: int = 5) -> dict:
        """Median ms per pass of ``traffic`` ([(pass, bytes read, bytes written)]), first frame dropped."""
        self._buffers(max(r for _, r, _ in traffic), max(w for _, _, w in traffic))
        timer = PassTimer(self.ctx)
        for _ in range(repeats + 1):
            for name, r, w in traffic:
                timer.measure(name, lambda r=r, w=w: self.run(r, w))
        return {"clock": timer.clock, "passes": {k: v["median_ms"] for k, v in timer.summary(drop_first=True).items()}}

    def release(self):
        for obj in (self.src, self.dst, self.cs):
            if obj is not None:
                obj.release()
        self.src = self.dst = None
