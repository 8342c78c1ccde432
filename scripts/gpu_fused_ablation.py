"""Where the single-dispatch compute methods spend their frames: each timed with one cost taken out at a time.

A roofline says how far a kernel is from the device's rates, not why.  This times a method's
shader as it is and with each of its costs removed (``ABLATE_*`` defines; their maps are wrong,
they are never a method), all interleaved in the same rounds as the benchmark's
(:func:`experiments.benchmark.interleave`) beside the empty dispatch.  two-pass-fused's scatter
form (``two_pass_fused_scatter.comp.glsl``):

* ``atomics``: the accumulator's adds without atomics (what the float atomics cost);
* ``int-atomics``: fixed-point integer atomics (whether the native integer atomic is cheaper);
* ``fetches``: the refraction from one height fetch instead of five (what the slopes' fetches cost);
* ``optics``: no refraction (a beam a few flops make from one height): what remains is the
  loop, the tent products and their adds;
* ``optics+atomics``: both: the loop, one fetch, the products and plain adds.

each at the form's default tile for the context and resolution, or at each ``--tiles`` entry.
scatter-compute and two-pass-footprint-fused, whose products go to the map with image float
atomics (``MAP_ADD`` of ``common.glsl``): ``atomics`` stores them instead.
Usage: python scripts/gpu_fused_ablation.py OUT.csv [--methods two-pass-fused,scatter-compute]
       [--resolutions 1024,4096] [--radii 7,31] [--tiles 64x32,32x16]
"""
from __future__ import annotations

import argparse
import csv
import os
import sys
import tempfile

import numpy as np

from caustics.errors import InputError
from caustics.gl import get_context, renderer_info
from caustics.methods import REGISTRY, MethodParams
from caustics.methods.roofline import Roofline
from experiments.benchmark import Timed, bench_scene, interleave, lead_frames, method_frame, spin_up

ABLATIONS = {"none": (), "atomics": ("ABLATE_ATOMICS",), "int-atomics": ("ABLATE_INT_ATOMICS",),
             "fetches": ("ABLATE_FETCHES",), "optics": ("ABLATE_OPTICS",),
             "optics+atomics": ("ABLATE_OPTICS", "ABLATE_ATOMICS")}
# Each method: the shader its ablations apply to, the options it is timed with, the ablations it has.
# two-pass-fused's heights fetched: its FETCHES and OPTICS ablations replace those five fetches.
TARGETS = {"two-pass-fused": ("two_pass_fused_scatter.comp.glsl", {"form": "scatter", "height_reads": "fetch"},
                              list(ABLATIONS)),
           "scatter-compute": ("scatter.comp.glsl", {}, ["none", "atomics"]),
           "two-pass-footprint-fused": ("footprint_fused.comp.glsl", {}, ["none", "atomics"])}


def ablated(method: str, flags: tuple[str, ...]):
    """``method``'s class with its ablated shader compiled with ``flags`` defined."""
    shader_name = TARGETS[method][0]

    class Ablated(REGISTRY[method]):
        def shader(self, name, defines=None):
            if name == shader_name:
                defines = {**(defines or {}), **dict.fromkeys(flags)}
            return super().shader(name, defines)
    Ablated.__module__ = REGISTRY[method].__module__     # its shaders are looked up beside the method's module
    return Ablated


def parse_args(argv):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("out")
    p.add_argument("--methods", default=",".join(TARGETS), help=f"comma-separated of {', '.join(TARGETS)}")
    p.add_argument("--resolutions", default="1024,4096")
    p.add_argument("--radii", default="7,31")
    p.add_argument("--tiles", default="", help="two-pass-fused: comma-separated TxL tiles (default: the form's own per cell)")
    p.add_argument("--ablations", default=",".join(ABLATIONS),
                   help=f"comma-separated of {', '.join(ABLATIONS)} (each method times those it has)")
    p.add_argument("--min-frames", type=int, default=30)
    p.add_argument("--max-frames", type=int, default=200)
    p.add_argument("--budget-s", type=float, default=5.0, help="seconds of rounds per cell at most")
    a = p.parse_args(argv)
    a.ablations = [s for s in a.ablations.split(",") if s]
    a.methods = [s for s in a.methods.split(",") if s]
    for kind, given, known in (("ablation", a.ablations, ABLATIONS), ("method", a.methods, TARGETS)):
        unknown = [s for s in given if s not in known]
        if unknown:
            raise InputError(f"unknown {kind} {', '.join(unknown)} (known: {', '.join(known)})")
    a.resolutions = [int(v) for v in a.resolutions.split(",")]
    a.radii = [int(v) for v in a.radii.split(",")]
    a.tiles = [t for t in a.tiles.split(",") if t] or [None]
    return a


def time_cell(ctx, roof, method: str, n: int, radius: int, tile: str | None, a) -> list[dict]:
    scene = bench_scene(n)
    heights = scene.heights()
    cls = REGISTRY[method]
    options = cls.Options(**TARGETS[method][1], **({"tile": tile} if tile else {}))
    entries, methods = [], []
    # "none" always: the shares are of it.
    for name in ["none"] + [s for s in a.ablations if s in TARGETS[method][2] and s != "none"]:
        m = ablated(method, ABLATIONS[name])(ctx, n, MethodParams(radius=radius, options=options))
        m.set_scene(scene)
        m.upload(heights)
        m.frame()                                         # compile and warm up, untimed
        methods.append(m)
        entries.append(Timed(name, method_frame(m), ctx, lead_frames(m.frame, 1)))   # each from its own state
    entries.append(Timed("dispatch", lambda timer: timer.measure("dispatch", roof.empty), ctx))
    spin_up(roof)
    converged = interleave(entries, a.min_frames, a.max_frames, 0.02, a.budget_s)
    base = float(np.median(entries[0].totals))
    rows = []
    for e in entries:                                   # a frame's total over its passes (a pre-pass too)
        q1, med, q3 = np.percentile(e.totals, [25, 50, 75])
        rows.append({"method": method, "resolution": n, "radius": radius, "config": methods[0].config, "ablation": e.name,
                     "frame_ms": float(med), "frame_iqr_ms": float(q3 - q1), "repeats": len(e.totals),
                     "converged": converged[e.name], "vs_none": float(med) / base})
    for m in methods:
        m.release()
    return rows


def main(argv=None) -> int:
    try:
        a = parse_args(argv)
        ctx = get_context()
        info = renderer_info(ctx)
        roof = Roofline(ctx)
        rows = []
        for method in a.methods:
            if not any(s in TARGETS[method][2] and s != "none" for s in a.ablations):
                continue                                  # none of the asked-for ablations applies to it
            radii = a.radii if REGISTRY[method].uses_radius else a.radii[:1]
            tiles = a.tiles if method == "two-pass-fused" else [None]
            for n in a.resolutions:
                for radius in radii:
                    for tile in tiles:
                        try:
                            cell = time_cell(ctx, roof, method, n, radius, tile, a)
                        except InputError as e:           # a tile over this context's shared memory
                            print(f"{method} {n}^2 R={radius} tile {tile}: refused: {e}", file=sys.stderr)
                            continue
                        for r in cell:
                            r["renderer"] = info["renderer"]
                            print(f"{method:25s} {n:5d}^2 R={radius:3d} {r['config']:>22s} {r['ablation']:15s} "
                                  f"{r['frame_ms']:9.4f} ms (IQR {r['frame_iqr_ms']:.4f}) x{r['vs_none']:.2f}", flush=True)
                        rows += cell
    except InputError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    # Written whole to a temporary file, then renamed: an interrupted run leaves no half-written table.
    fd, tmp = tempfile.mkstemp(dir=os.path.dirname(os.path.abspath(a.out)) or ".", suffix=".csv")
    with os.fdopen(fd, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]) if rows else ["resolution"])
        w.writeheader()
        w.writerows(rows)
    os.chmod(tmp, 0o644)
    os.replace(tmp, a.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
