"""Which Mitsuba variant renders the reference, chosen once per process.

Order of preference: ``cuda_ad_mono`` where an NVIDIA GPU is usable,
else ``llvm_ad_mono``, else ``scalar_rgb``.  Mono variants are enough (the
caustic map is one luminance channel); ``scalar_rgb`` is the last resort
because it runs one path at a time.

The LLVM variants need a libLLVM >= 16: Dr.Jit 1.5 aborts inside the code
generator with LLVM 15 ("Cannot select ... fminimum", METHOD.md), and Debian
ships 14, 15 and 19 side by side.  :func:`find_libllvm` looks for the newest
one itself and exports ``DRJIT_LIBLLVM_PATH`` *before* Mitsuba (and so Dr.Jit)
is imported: Dr.Jit reads that variable when it first initialises its LLVM
backend.  A user-set ``DRJIT_LIBLLVM_PATH`` is respected when it names a usable
library of a new enough version.

Call :func:`select_variant` (or :func:`mitsuba`) before anything else touches
``mitsuba``; it returns a :class:`VariantChoice` that is recorded in every
reference's header.
"""
from __future__ import annotations

import ctypes
import glob
import os
import re
from dataclasses import dataclass

from caustics.errors import InputError

KNOWN = ("cuda_ad_mono", "llvm_ad_mono", "scalar_rgb")
# Variants a user may name; any other Mitsuba variant would change units or
# colour handling this package does not test.
ALLOWED = KNOWN + ("cuda_ad_rgb", "llvm_ad_rgb", "scalar_mono")
MIN_LLVM = 16

_LLVM_GLOBS = (
    "/usr/lib/*/libLLVM*.so*",
    "/usr/lib/llvm-*/lib/libLLVM*.so*",
    "/usr/lib64/libLLVM*.so*",
    "/usr/local/lib/libLLVM*.so*",
    "/opt/homebrew/opt/llvm/lib/libLLVM*.dylib",
    "/usr/local/opt/llvm/lib/libLLVM*.dylib",
)


class VariantError(InputError):
    """A requested variant that does not exist or cannot run here (exit 2)."""


@dataclass(frozen=True)
class VariantChoice:
    variant: str
    reason: str                 # why this one (recorded in the header)
    libllvm: str | None = None  # the library the LLVM backend uses, if any
    device: str | None = None   # GPU name for CUDA variants, CPU model otherwise

    def attributes(self) -> dict:
        d = {"variant": self.variant, "variant_reason": self.reason}
        if self.libllvm:
            d["libllvm"] = self.libllvm
        if self.device:
            d["device"] = self.device
        return d


def _llvm_version(path: str) -> int | None:
    """Major version from the file name (libLLVM-19.so, libLLVM.so.19.1, libLLVM-14.0.6.so.1)."""
    name = os.path.basename(path)
    m = re.match(r"libLLVM-(\d+)", name) or re.match(r"libLLVM\.so\.(\d+)", name) \
        or re.match(r"libLLVM\.(\d+)", name)
    if m:
        return int(m.group(1))
    m = re.search(r"llvm-(\d+)", path)  # /usr/lib/llvm-19/lib/libLLVM.so
    return int(m.group(1)) if m else None


def _loaded_llvm_version(path: str) -> int:
    """Major version of the libLLVM at ``path``, asked from the library itself; VariantError if it is none.

    ``LLVMGetVersion`` exists from LLVM 16 on, the version Dr.Jit needs, so a library
    that has ``LLVMContextCreate`` but not it is an older LLVM.
    """
    try:
        lib = ctypes.CDLL(path, mode=getattr(os, "RTLD_LOCAL", 0))
    except OSError as e:
        raise VariantError(f"DRJIT_LIBLLVM_PATH='{path}': not a loadable shared library "
                           f"({str(e).splitlines()[0]}); unset it or point it at libLLVM >= {MIN_LLVM}")
    if not hasattr(lib, "LLVMContextCreate"):
        raise VariantError(f"DRJIT_LIBLLVM_PATH='{path}': not a libLLVM (no LLVMContextCreate); unset it or "
                           f"point it at libLLVM >= {MIN_LLVM}")
    if not hasattr(lib, "LLVMGetVersion"):
        raise VariantError(f"DRJIT_LIBLLVM_PATH='{path}': an LLVM older than 16 (Dr.Jit needs >= {MIN_LLVM} and "
                           "aborts with older ones); point it at a newer libLLVM")
    major, minor, patch = ctypes.c_uint(), ctypes.c_uint(), ctypes.c_uint()
    lib.LLVMGetVersion(ctypes.byref(major), ctypes.byref(minor), ctypes.byref(patch))
    return int(major.value)


def check_libllvm_env(min_version: int = MIN_LLVM) -> str | None:
    """A user-set ``DRJIT_LIBLLVM_PATH`` checked before Dr.Jit sees it: the path, or None when unset.

    Dr.Jit turns a wrong library into an ImportError or an abort (LLVM 15), so a
    path that does not exist, is not a regular file, is not libLLVM or is older than
    ``min_version`` is bad input (VariantError: exit 2).  The version comes from the
    file name where it has one, else from the library itself.
    """
    env = os.environ.get("DRJIT_LIBLLVM_PATH", "").strip()
    if not env:
        return None
    if not os.path.exists(env):
        raise VariantError(f"DRJIT_LIBLLVM_PATH='{env}': no such file; unset it or point it at libLLVM >= {min_version}")
    if not os.path.isfile(env):
        raise VariantError(f"DRJIT_LIBLLVM_PATH='{env}': not a regular file; point it at libLLVM >= {min_version}")
    v = _llvm_version(os.path.realpath(env)) or _llvm_version(env)
    if v is None:
        v = _loaded_llvm_version(env)
    if v < min_version:
        raise VariantError(f"DRJIT_LIBLLVM_PATH='{env}': LLVM {v}, but Dr.Jit needs >= {min_version} (it aborts "
                           "with older ones); point it at a newer libLLVM")
    return env


def find_libllvm(min_version: int = MIN_LLVM) -> str | None:
    """Path of the newest libLLVM >= ``min_version`` on this machine, or None.

    A user-set ``DRJIT_LIBLLVM_PATH`` wins, and must be usable (:func:`check_libllvm_env`).
    """
    env = check_libllvm_env(min_version)
    if env:
        return env
    found = []
    for pattern in _LLVM_GLOBS:
        for p in glob.glob(pattern):
            v = _llvm_version(p)
            if v is not None and v >= min_version and os.path.isfile(p):
                found.append((v, len(os.path.basename(p)), p))
    if not found:
        return None
    found.sort(key=lambda t: (-t[0], t[1], t[2]))
    return found[0][2]


def cuda_gpu_name() -> str | None:
    """Name of the first NVIDIA GPU the CUDA driver reports, or None (no driver, no device)."""
    for lib in ("libcuda.so.1", "libcuda.so", "nvcuda.dll"):
        try:
            cuda = ctypes.CDLL(lib)
            break
        except OSError:
            continue
    else:
        return None
    try:
        if cuda.cuInit(0) != 0:
            return None
        n = ctypes.c_int(0)
        if cuda.cuDeviceGetCount(ctypes.byref(n)) != 0 or n.value < 1:
            return None
        dev = ctypes.c_int(0)
        if cuda.cuDeviceGet(ctypes.byref(dev), 0) != 0:
            return None
        buf = ctypes.create_string_buffer(256)
        if cuda.cuDeviceGetName(buf, 256, dev) != 0:
            return "NVIDIA GPU"
        return buf.value.decode(errors="replace")
    except Exception:
        return None


def cpu_name() -> str:
    from caustics.gl import cpu_model
    return f"{cpu_model()} ({os.cpu_count()} logical cores)"


_CHOICE: VariantChoice | None = None   # the variant Mitsuba is set to now
_AUTO: VariantChoice | None = None     # the automatic choice, made once per process


def select_variant(requested: str | None = None) -> VariantChoice:
    """Set the Mitsuba variant: ``requested``, or (None) the automatic choice, made once.

    Mitsuba may switch variants within a process; an explicit request switches to
    it, and a later call with None switches back to the automatic choice.
    """
    global _AUTO
    if requested is not None and requested not in ALLOWED:
        raise VariantError(f"--variant: unknown '{requested}' (known: {', '.join(ALLOWED)})")
    if _CHOICE is not None and requested is not None and requested == _CHOICE.variant:
        return _CHOICE
    if requested is None and _AUTO is not None:
        if _CHOICE is not _AUTO:
            import mitsuba as mi
            _set(mi, _AUTO)
        return _AUTO
    llvm = find_libllvm()
    if llvm:
        os.environ["DRJIT_LIBLLVM_PATH"] = llvm
    import mitsuba as mi  # only now: Dr.Jit reads DRJIT_LIBLLVM_PATH on first LLVM use

    available = set(mi.variants())
    if requested is not None:
        if requested not in available:
            raise VariantError(f"--variant: '{requested}' is not compiled into this Mitsuba "
                               f"(available: {', '.join(sorted(available))})")
        if requested.startswith("cuda"):
            gpu = cuda_gpu_name()
            if gpu is None:
                raise VariantError(f"--variant: '{requested}' needs an NVIDIA GPU and its driver; none is usable here")
            choice = VariantChoice(requested, "requested", None, gpu)
        elif requested.startswith("llvm"):
            if llvm is None:
                raise VariantError(f"--variant: '{requested}' needs libLLVM >= {MIN_LLVM}; none found "
                                   f"(set DRJIT_LIBLLVM_PATH)")
            choice = VariantChoice(requested, "requested", llvm, cpu_name())
        else:
            choice = VariantChoice(requested, "requested", None, cpu_name())
        _set(mi, choice)
        return choice

    gpu = cuda_gpu_name()
    if gpu is not None and "cuda_ad_mono" in available:
        choice = VariantChoice("cuda_ad_mono", f"NVIDIA GPU usable ({gpu})", None, gpu)
        try:
            _set(mi, choice)
            _AUTO = choice
            return choice
        except Exception as e:  # driver present but unusable (e.g. too old): fall through
            gpu_failure = f"cuda_ad_mono failed ({type(e).__name__}); "
    else:
        gpu_failure = "no usable NVIDIA GPU; "
    if llvm is not None and "llvm_ad_mono" in available:
        choice = VariantChoice("llvm_ad_mono", gpu_failure + f"libLLVM {_llvm_version(llvm)} found", llvm, cpu_name())
    else:
        choice = VariantChoice("scalar_rgb", gpu_failure + f"no libLLVM >= {MIN_LLVM}", None, cpu_name())
    _set(mi, choice)
    _AUTO = choice
    return choice


def _set(mi, choice: VariantChoice) -> None:
    global _CHOICE
    mi.set_variant(choice.variant)
    if choice.variant.startswith(("llvm", "cuda")):
        import drjit as dr
        # Touch the backend now so a broken LLVM/CUDA fails here, not mid-render.
        x = mi.Float(1.0) + 1.0
        dr.eval(x)
    _CHOICE = choice


def current() -> VariantChoice | None:
    return _CHOICE


def mitsuba(requested: str | None = None):
    """The ``mitsuba`` module with the chosen variant set."""
    select_variant(requested)
    import mitsuba as mi
    return mi


def is_vectorized(variant: str) -> bool:
    return variant.startswith(("llvm", "cuda"))


def mitsuba_version() -> str:
    import mitsuba as mi
    import drjit as dr
    return f"mitsuba {mi.__version__}, drjit {dr.__version__}"
