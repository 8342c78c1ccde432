"""What the driver compiled each single-dispatch method's compute shader to, counted by instruction kind.

The roofline counts FP32 slots by hand (experiments/benchmark.py); the ablations
(scripts/gpu_fused_ablation.py) time what each cost takes out.  Neither says what the driver
emitted.  This reads each compute shader's program binary back (``glGetProgramBinary``, through
EGL's loader) and, where it carries the driver's assembly as text (NVIDIA's binaries hold the
``!!NVcp5.0`` program of NV_compute_program5 before the machine code), counts its instructions
by kind: FP32 arithmetic, integer arithmetic, conversions, texture fetches, atomics, other memory
and control.  The shaders have no loops but the region's (and the accumulator's clear and store),
so a shader's static count is about what one texel costs; an ablated shader's count less the
method's says what that cost compiled to.  Mesa's binaries (llvmpipe) are serialised NIR, not
text: their rows say so and give the binary's size.
Usage: python scripts/gpu_shader_asm.py OUT.csv [--resolution 1024] [--radii 3,31]
(the assembly texts go beside OUT.csv, as one OUT-asm.tgz).
"""
from __future__ import annotations

import argparse
import csv
import ctypes
import io
import os
import re
import runpy
import sys
import tarfile
import tempfile
from collections import Counter
from pathlib import Path

from caustics.errors import InputError
from caustics.gl import get_context, renderer_info
from caustics.methods import REGISTRY, MethodParams
from experiments.benchmark import bench_scene, int_list

ABLATION = runpy.run_path(str(Path(__file__).with_name("gpu_fused_ablation.py")))
# (label, method, options, ablation): the fused scatter form both ways of reading heights, its ablations
# (fetched heights), its culled region (its bounds pass too), and the two methods that add to the map with
# image atomics.
VARIANTS = [("scatter fetch", "two-pass-fused", {"form": "scatter", "height_reads": "fetch"}, "none"),
            ("scatter gather", "two-pass-fused", {"form": "scatter", "height_reads": "gather"}, "none"),
            *[(f"scatter fetch -{a}", "two-pass-fused", {"form": "scatter", "height_reads": "fetch"}, a)
              for a in ("atomics", "fetches", "optics", "optics+atomics")],
            ("scatter culled", "two-pass-fused", {"form": "scatter", "region": "culled"}, "none"),
            ("scatter culled refract", "two-pass-fused", {"form": "scatter", "region": "culled", "bounds": "refract"}, "none"),
            ("scatter-compute", "scatter-compute", {}, "none"),
            ("footprint-fused tile", "two-pass-footprint-fused", {"refract": "tile"}, "none")]
KINDS = ("fp32", "int", "convert", "texture", "atomic", "memory", "control", "other")
# NV_gpu_program5 declarations and markers: not instructions.
DECLARATIONS = {"TEMP", "PARAM", "ATTRIB", "OUTPUT", "SHARED", "SHARED_MEMORY", "BUFFER", "BUFFER4", "OPTION",
                "GROUP_SIZE", "END", "LONG", "SHORT", "INT", "UINT", "FLOAT", "TEXTURE", "IMAGE", "ADDRESS"}
CONTROL = {"BRA", "IF", "ELSE", "ENDIF", "REP", "ENDREP", "BRK", "CONT", "CAL", "RET", "KIL", "BAR", "MEMBAR",
           "LOOP", "ENDLOOP", "CALL", "JMP"}
TEXTURE = re.compile(r"^(TEX|TXB|TXD|TXF|TXFMS|TXG|TXGO|TXL|TXP|TXQ|TXC|TXFL|LOADIM|STOREIM)$")
PROGRAM_END = re.compile(rb"\nEND[ \t\r]*(?:\n|\x00|$)")
CONVERT = re.compile(r"^(I2F|F2I|I2I|F2F|PK\w+|UP\w+)$")     # FLR, FRC, ROUND...: FP32 arithmetic


def classify(line: str) -> str | None:
    """The kind of one line of NV_gpu_program5 assembly, or None where it is no instruction."""
    line = line.split("#", 1)[0].strip()
    if not line or line.endswith(":") or line.startswith("!!"):
        return None
    token = line.split()[0].rstrip(";")
    op, *suffixes = token.split(".")
    if op in DECLARATIONS:
        return None
    if op in CONTROL:
        return "control"
    if op.startswith("ATOM") or op.startswith("RED"):
        return "atomic"
    if TEXTURE.match(op):
        return "texture"
    if op in ("LOAD", "STORE", "LDS", "STS", "LDC"):
        return "memory"
    if CONVERT.match(op):
        return "convert"
    if op == "MOV":
        return "other"
    types = {s for s in suffixes if s in ("F", "F32", "S", "S32", "U", "U32", "S64", "U64", "F64", "F16")}
    if types & {"S", "S32", "U", "U32", "S64", "U64"}:
        return "int"
    if types & {"F", "F32", "F16"} or not types:      # NV assembly's default type is float
        return "fp32"
    return "other"


def count(text: str) -> Counter:
    """Instructions of an assembly text by kind (KINDS), 'instructions' their sum."""
    kinds = Counter(k for k in map(classify, text.splitlines()) if k)
    kinds["instructions"] = sum(kinds.values())
    return kinds


def assembly_text(blob: bytes) -> str | None:
    """The driver's assembly inside a program binary: the ``!!NV...`` program through its ``END``."""
    start = blob.find(b"!!NV")
    if start < 0:
        return None
    end = PROGRAM_END.search(blob, start)                # END alone on its line, not ENDREP or ENDIF
    stop = len(blob) if end is None else end.start() + 4
    return blob[start:stop].decode("ascii", errors="replace")


class ProgramBinaries:
    """glGetProgramBinary and glGetProgramiv through eglGetProcAddress (moderngl does not expose them)."""
    PROGRAM_BINARY_LENGTH = 0x8741

    def __init__(self):
        egl = ctypes.CDLL("libEGL.so.1")
        egl.eglGetProcAddress.restype = ctypes.c_void_p
        egl.eglGetProcAddress.argtypes = [ctypes.c_char_p]

        def proc(name, *args):
            address = egl.eglGetProcAddress(name.encode())
            if not address:
                raise InputError(f"this GL has no {name}")
            return ctypes.CFUNCTYPE(None, *args)(address)
        self._getiv = proc("glGetProgramiv", ctypes.c_uint, ctypes.c_uint, ctypes.POINTER(ctypes.c_int))
        self._binary = proc("glGetProgramBinary", ctypes.c_uint, ctypes.c_int, ctypes.POINTER(ctypes.c_int),
                            ctypes.POINTER(ctypes.c_uint), ctypes.c_void_p)

    def __call__(self, program: int) -> tuple[bytes, int]:
        """(the binary, its format) of linked program object ``program``."""
        size = ctypes.c_int(0)
        self._getiv(program, self.PROGRAM_BINARY_LENGTH, ctypes.byref(size))
        buf = ctypes.create_string_buffer(max(size.value, 1))
        length, fmt = ctypes.c_int(0), ctypes.c_uint(0)
        self._binary(program, size.value, ctypes.byref(length), ctypes.byref(fmt), buf)
        return buf.raw[:length.value], fmt.value


def compute_shaders(m) -> list[tuple[str, object]]:
    """The method's compute shaders, each with the attribute that holds it (fused_cs, prepass_cs, ...)."""
    import moderngl
    names = {id(v): k for k, v in vars(m).items()}
    return [(names.get(id(o), "?"), o) for o in m.gl_objects() if isinstance(o, moderngl.ComputeShader)]


def parse_args(argv):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("out")
    p.add_argument("--resolution", type=int, default=1024)
    p.add_argument("--radii", default="3,31")
    a = p.parse_args(argv)
    a.radii = int_list(a.radii, "radii", 0)
    if a.resolution < 1:
        raise InputError(f"--resolution: expected an integer >= 1, got {a.resolution}")
    return a


def main(argv=None) -> int:
    try:
        a = parse_args(argv)
        ctx = get_context()
        binaries = ProgramBinaries()
        renderer = renderer_info(ctx)["renderer"]
        rows, texts = [], {}
        for label, method, options, ablation in VARIANTS:
            radii = a.radii if REGISTRY[method].uses_radius else a.radii[:1]
            for radius in radii:
                cls = ABLATION["ablated"](method, ABLATION["ABLATIONS"][ablation]) if ablation != "none" else REGISTRY[method]
                m = cls(ctx, a.resolution, MethodParams(radius=radius, options=REGISTRY[method].Options(**options)))
                m.set_scene(bench_scene(a.resolution))
                for shader, cs in compute_shaders(m):
                    blob, fmt = binaries(cs.glo)
                    text = assembly_text(blob)
                    kinds = count(text) if text else Counter()
                    name = f"{label.replace(' ', '_').replace('+', '_')}-R{radius}-{shader}"
                    if text:
                        texts[name] = text
                    rows.append({"variant": label, "method": method, "radius": radius, "resolution": a.resolution,
                                 "config": m.config, "shader": shader, "binary_bytes": len(blob), "binary_format": hex(fmt),
                                 "assembly": bool(text), "instructions": kinds["instructions"],
                                 **{k: kinds[k] for k in KINDS}, "renderer": renderer})
                    print(f"{label:29s} R={radius:3d} {shader:12s} {len(blob):7d} bytes "
                          + (" ".join(f"{k} {kinds[k]}" for k in ("instructions", *KINDS)) if text
                             else "(no assembly text in the binary)"), flush=True)
                m.release()
    except InputError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    out = Path(a.out)
    # Written whole to temporary files, then renamed: an interrupted run leaves no half-written file.
    fd, tmp = tempfile.mkstemp(dir=out.parent, suffix=".csv")
    with os.fdopen(fd, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    os.chmod(tmp, 0o644)
    os.replace(tmp, out)
    if texts:
        fd, tmp = tempfile.mkstemp(dir=out.parent, suffix=".tgz")
        with os.fdopen(fd, "wb") as f, tarfile.open(fileobj=f, mode="w:gz") as tar:
            for name, text in texts.items():
                data = text.encode()
                info = tarfile.TarInfo(f"{name}.asm")
                info.size = len(data)
                tar.addfile(info, io.BytesIO(data))
        os.chmod(tmp, 0o644)
        os.replace(tmp, out.with_name(out.stem + "-asm.tgz"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
