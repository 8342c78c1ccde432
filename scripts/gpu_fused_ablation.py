"""Where the fused two-pass's scatter form spends its frame: the form timed with one cost taken out at a time.

A roofline says how far a kernel is from the device's rates, not why.  This times the
scatter form's shader as it is and with each of its costs removed (the ``ABLATE_*``
defines of ``two_pass_fused_scatter.comp.glsl``; their maps are wrong, they are never a
method), all interleaved in the same rounds as the benchmark's (:func:`experiments.benchmark.interleave`)
beside the empty dispatch:

* ``atomics``: the accumulator's adds without atomics (what the float atomics cost);
* ``int-atomics``: fixed-point integer atomics (whether the native integer atomic is cheaper);
* ``fetches``: the refraction from one height fetch instead of five (what the slopes' fetches cost);
* ``optics``: no refraction (a beam a few flops make from one height): what remains is the
  loop, the tent products and their adds;
* ``optics+atomics``: both: the loop, one fetch, the products and plain adds.

Each at the form's default tile for the context, or at each ``--tiles`` entry.
Usage: python scripts/gpu_fused_ablation.py OUT.csv [--resolutions 1024,4096] [--radii 7,31] [--tiles 64x32,32x16]
"""
from __future__ import annotations

import argparse
import csv
import os
import sys
import tempfile

from caustics.errors import InputError
from caustics.gl import get_context, renderer_info
from caustics.methods import MethodParams
from caustics.methods.roofline import Roofline
from caustics.methods.two_pass_fused import FusedOptions, TwoPassFused
from experiments.benchmark import Timed, bench_scene, interleave, method_frame, spin_up

ABLATIONS = {"none": (), "atomics": ("ABLATE_ATOMICS",), "int-atomics": ("ABLATE_INT_ATOMICS",),
             "fetches": ("ABLATE_FETCHES",), "optics": ("ABLATE_OPTICS",),
             "optics+atomics": ("ABLATE_OPTICS", "ABLATE_ATOMICS")}
SCATTER_SHADER = "two_pass_fused_scatter.comp.glsl"


def ablated(flags: tuple[str, ...]):
    """TwoPassFused whose scatter shader is compiled with ``flags`` defined."""
    class Ablated(TwoPassFused):
        def shader(self, name, defines=None):
            if name == SCATTER_SHADER:
                defines = {**(defines or {}), **{f: None for f in flags}}
            return super().shader(name, defines)
    return Ablated


def parse_args(argv):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("out")
    p.add_argument("--resolutions", default="1024,4096")
    p.add_argument("--radii", default="7,31")
    p.add_argument("--tiles", default="", help="comma-separated TxL tiles (default: the form's own per cell)")
    p.add_argument("--ablations", default=",".join(ABLATIONS), help=f"comma-separated of {', '.join(ABLATIONS)}")
    p.add_argument("--min-frames", type=int, default=30)
    p.add_argument("--max-frames", type=int, default=200)
    p.add_argument("--budget-s", type=float, default=5.0, help="seconds of rounds per cell at most")
    a = p.parse_args(argv)
    a.ablations = [s for s in a.ablations.split(",") if s]
    unknown = [s for s in a.ablations if s not in ABLATIONS]
    if unknown:
        raise InputError(f"unknown ablation {', '.join(unknown)} (known: {', '.join(ABLATIONS)})")
    a.resolutions = [int(v) for v in a.resolutions.split(",")]
    a.radii = [int(v) for v in a.radii.split(",")]
    a.tiles = [t for t in a.tiles.split(",") if t] or [None]
    return a


def time_cell(ctx, roof, n: int, radius: int, tile: str | None, a) -> list[dict]:
    scene = bench_scene(n)
    heights = scene.heights()
    options = FusedOptions(form="scatter", tile=tile)
    entries, methods = [], []
    for name in a.ablations:
        m = ablated(ABLATIONS[name])(ctx, n, MethodParams(radius=radius, options=options))
        m.set_scene(scene)
        m.upload(heights)
        m.frame()                                         # compile and warm up, untimed
        methods.append(m)
        entries.append(Timed(name, method_frame(m), ctx))
    entries.append(Timed("dispatch", lambda timer: timer.measure("dispatch", roof.empty), ctx))
    spin_up(roof)
    converged = interleave(entries, a.min_frames, a.max_frames, 0.02, a.budget_s)
    base = entries[0].summary()
    rows = []
    for e in entries:
        s = next(iter(e.summary().values()))
        rows.append({"resolution": n, "radius": radius, "tile": str(methods[0].tile), "ablation": e.name,
                     "frame_ms": s["median_ms"], "frame_iqr_ms": s["iqr_ms"], "repeats": s["repeats"],
                     "converged": converged[e.name],
                     "vs_none": s["median_ms"] / next(iter(base.values()))["median_ms"]})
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
        for n in a.resolutions:
            for radius in a.radii:
                for tile in a.tiles:
                    try:
                        cell = time_cell(ctx, roof, n, radius, tile, a)
                    except InputError as e:           # a tile over this context's shared memory
                        print(f"{n}^2 R={radius} tile {tile}: refused: {e}", file=sys.stderr)
                        continue
                    for r in cell:
                        r["renderer"] = info["renderer"]
                        print(f"{n:5d}^2 R={radius:3d} {r['tile']:>14s} {r['ablation']:15s} {r['frame_ms']:9.4f} ms "
                              f"(IQR {r['frame_iqr_ms']:.4f}) x{r['vs_none']:.2f}", flush=True)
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
    os.replace(tmp, a.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
