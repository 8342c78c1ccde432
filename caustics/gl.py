"""The headless OpenGL context (moderngl on EGL), renderer facts and pass timers.

One context per process is shared (:func:`get_context`).  On Mesa's llvmpipe,
GL timer queries are not trustworthy (METHOD.md), so passes are timed by the
wall clock around ``ctx.finish()``; on a GPU driver by one ``GL_TIME_ELAPSED``
query per pass.  Every timing records which clock it came from.
"""
from __future__ import annotations

import os
import platform
import time
from dataclasses import dataclass

import numpy as np

_CTX = None
PREFERRED_GL = 430   # compute shaders (two-pass-compute, the bytes-moving bound)


class GLUnavailable(RuntimeError):
    """No usable EGL/OpenGL 3.3 context (the message says what to install)."""


def egl_device_from_env() -> int | None:
    """``CAUSTICS_EGL_DEVICE`` as an EGL device index (None when unset); anything else is bad input."""
    from .errors import InputError
    text = os.environ.get("CAUSTICS_EGL_DEVICE", "").strip()
    if not text:
        return None
    if not text.isdigit():
        raise InputError(f"CAUSTICS_EGL_DEVICE='{text}': expected an EGL device index (0, 1, ...) or unset")
    return int(text)


def get_context(require: int = 330):
    """The process's shared standalone EGL context (created on first use)."""
    global _CTX
    if _CTX is not None and _CTX.version_code >= require:
        return _CTX
    try:
        import moderngl
    except ImportError as e:  # pragma: no cover - the venv has it
        raise GLUnavailable(f"moderngl is not installed ({e}); run scripts/bootstrap.sh") from e
    kwargs = {}
    if not os.environ.get("CAUSTICS_EGL_DEVICE") and os.environ.get("CAUSTICS_BIND_GPU") == "auto":
        from .devices import egl_index_for_visible_gpu
        idx = egl_index_for_visible_gpu()
        if idx is not None:
            os.environ["CAUSTICS_EGL_DEVICE"] = str(idx)
    device = egl_device_from_env()
    if device is not None:
        # EGL ignores CUDA_VISIBLE_DEVICES: bind the GL context to the worker's own GPU.
        kwargs["device_index"] = device
    ctx = None
    if require < PREFERRED_GL:
        # Ask for 4.3 first where the driver has it (an NVIDIA EGL context is 3.3 unless asked), so
        # compute-shader methods share the one context with the others; else what was required.
        try:
            ctx = moderngl.create_standalone_context(backend="egl", require=PREFERRED_GL, **kwargs)
        except Exception:
            ctx = None
    try:
        if ctx is None:
            ctx = moderngl.create_standalone_context(backend="egl", require=require, **kwargs)
    except Exception as e:
        first = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise GLUnavailable(
            f"no usable EGL OpenGL {require // 100}.{require % 100 // 10} context ({first}); "
            "install the Debian packages libegl1 and libgl1-mesa-dri (Mesa llvmpipe) or a GPU driver with EGL"
        ) from e
    _CTX = ctx
    return ctx


def cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def renderer_info(ctx) -> dict:
    """The facts every timing carries: renderer, its version, and the CPU where it is llvmpipe."""
    info = ctx.info
    renderer = info["GL_RENDERER"]
    d = {"renderer": renderer, "gl_version": info["GL_VERSION"], "gl_vendor": info["GL_VENDOR"],
         "software": is_software(ctx), "egl_device": os.environ.get("CAUSTICS_EGL_DEVICE", "default")}
    if d["software"]:
        d["cpu"] = cpu_model()
        d["lp_num_threads"] = os.environ.get("LP_NUM_THREADS", f"default ({os.cpu_count()})")
    return d


def is_software(ctx) -> bool:
    r = ctx.info["GL_RENDERER"].lower()
    return "llvmpipe" in r or "softpipe" in r or "swrast" in r


def renderer_kind(ctx) -> str:
    """"software" (a CPU rasteriser) or "gpu": the key of the per-renderer defaults that measurements set."""
    return "software" if is_software(ctx) else "gpu"


@dataclass
class PassTimer:
    """Times named passes of repeated frames: GPU timer queries, or wall clock on llvmpipe."""
    ctx: object
    clock: str = ""

    def __post_init__(self):
        if not self.clock:
            self.clock = "wall-clock around ctx.finish()" if is_software(self.ctx) else "GL_TIME_ELAPSED query"
        self._queries = {}
        self.samples: dict[str, list[float]] = {}

    def measure(self, name: str, fn):
        """Run ``fn`` (issuing GL commands) and record its time in milliseconds."""
        if self.clock.startswith("wall"):
            self.ctx.finish()
            t0 = time.perf_counter()
            fn()
            self.ctx.finish()
            ms = (time.perf_counter() - t0) * 1e3
        else:
            q = self._queries.get(name)
            if q is None:
                q = self._queries[name] = self.ctx.query(time=True)
            with q:
                fn()
            ms = q.elapsed / 1e6
        self.samples.setdefault(name, []).append(ms)

    def summary(self, drop_first: bool = True) -> dict:
        """Median and spread (min, max, IQR) per pass, the first (warm-up) frame dropped."""
        out = {}
        for name, v in self.samples.items():
            a = np.array(v[1:] if drop_first and len(v) > 1 else v)
            q1, med, q3 = np.percentile(a, [25, 50, 75])
            out[name] = {"median_ms": float(med), "min_ms": float(a.min()), "max_ms": float(a.max()),
                         "iqr_ms": float(q3 - q1), "repeats": int(a.size)}
        return out
