"""two-pass-footprint against the two-pass with everything captured (``python -m experiments.footprint_accuracy``).

For every distinct scene of the presets (default: the default preset's frequencies x
amplitudes and the ocean preset's random spectra) both methods render at one R that
holds every beam's footprint (:func:`caustics.footprint.reach`, which for the
two-pass's unit squares is at most the footprint's, or one more), so the window
loses nothing and what is left is each method's own error against the noise-free
reference (``reference.stratified``, footprint deposit, ``--supersample`` 32 by
default).  Writes one CSV row per scene: the scene, its frequency and amplitude (or
spectrum seed and RMS height), R, the captured energy and the relative L1 of each
method, and the ratio footprint / two-pass.

``--flicker`` adds the stability preset's animated sequence (frames differing only
in ``time``, at its own R): per method the spread over frames of the captured energy
and of the relative L1, written to a second CSV (``--flicker-out``).  ``--stability``
adds every other stress case of that preset at its own R (focal lines above the
ground, grazing sun, aliasing, R = 0, shallow and deep water): both methods' relative
L1 and captured energy against its reference (``--stability-out``).

``--timing`` times the fragment and compute forms of both methods with their frames
interleaved (one frame of each in turn, ``--frames`` rounds, the first dropped) on the
benchmark's scene (:func:`experiments.benchmark.bench_scene`), so load from other
processes on a shared machine falls on all of them alike; median frame and passes
per method and the ratio to its two-pass (``--timing-out``).  ``python -m
experiments.benchmark`` times them one after the other, as for every method.
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import sys

import numpy as np

from caustics import footprint
from caustics.outputs import atomic_path, check_output_file
from caustics.render import MethodPool, render

METHODS = ("two-pass", "two-pass-footprint")


def rel_l1(m, r) -> float:
    return float(np.sum(np.abs(m - r)) / np.sum(np.abs(r)))


def preset_scenes(preset: str):
    """(axis values, scene) of each distinct scene of a preset (the radius and method axes dropped)."""
    from experiments.sweep import load_sweep, preset_path
    seen = {}
    for c in load_sweep(preset_path(preset)).expand():
        seen.setdefault(c.scene.identity(), ({k: v for k, v in c.values.items() if k not in ("radius", "method")},
                                             c.scene, c.radius))
    return list(seen.values())


def everything_radius(scene) -> int:
    """An R at which neither method's window loses light: the footprint's reach, or the unit squares' if larger."""
    h = scene.heights().astype(np.float32)
    fb = footprint.beams_from_heights(scene, h)
    unit = footprint.FootprintBeams(fb.dx, fb.dy, fb.weight, fb.facing_away, np.ones_like(fb.wx), np.ones_like(fb.wy))
    return max(footprint.reach(scene, fb), footprint.reach(scene, unit))


def accuracy_rows(presets, supersample: int, pool: MethodPool, log=sys.stderr):
    from reference.stratified import stratified_reference
    rows = []
    for preset in presets:
        for values, scene, _ in preset_scenes(preset):
            ref = stratified_reference(scene, supersample, check=False).mean
            R = everything_radius(scene)
            row = {"preset": preset, "scene": "_".join(f"{k}={v}" for k, v in values.items()),
                   "frequency": values.get("frequency", ""), "amplitude": values.get("amplitude", ""),
                   "spectrum_seed": values.get("spectrum_seed", ""), "rms_height": values.get("rms_height", ""),
                   "resolution": scene.resolution, "radius": R}
            for method, key in zip(METHODS, ("two_pass", "footprint")):
                m = render(scene, method=method, radius=R, repeats=1, pool=pool).map
                row[f"captured_{key}"] = float(np.sum(m) / np.sum(ref))
                row[f"rel_l1_{key}"] = rel_l1(m, ref)
            row["ratio"] = row["rel_l1_footprint"] / row["rel_l1_two_pass"]
            print(f"{preset:8s} {row['scene']:40s} R={R:3d} two-pass {row['rel_l1_two_pass']:.5f} "
                  f"footprint {row['rel_l1_footprint']:.5f} ratio {row['ratio']:.3f}", file=log, flush=True)
            rows.append(row)
    return rows


def flicker_rows(pool: MethodPool, log=sys.stderr):
    """The stability preset's animated frames under both methods: spread of captured energy and rel. L1 over time."""
    from experiments.sweep import load_sweep, preset_path
    from experiments.references import reference_for
    sw = load_sweep(preset_path("stability"))
    frames = sorted({(c.values["time"], c.radius): c.scene for c in sw.expand() if "time" in c.values}.items())
    out = []
    for method in METHODS:
        ce, l1 = [], []
        for (_, radius), scene in frames:
            ref = reference_for(scene, sw.reference).mean
            m = render(scene, method=method, radius=radius, repeats=1, pool=pool).map
            ce.append(float(np.sum(m) / np.sum(ref)))
            l1.append(rel_l1(m, ref))
        row = {"method": method, "frames": len(frames), "radius": frames[0][0][1],
               "captured_energy_mean": float(np.mean(ce)), "captured_energy_spread": float(np.std(ce, ddof=1)),
               "captured_energy_mean_jump": float(np.mean(np.abs(np.diff(ce)))),
               "rel_l1_mean": float(np.mean(l1)), "rel_l1_spread": float(np.std(l1, ddof=1))}
        print(f"flicker {method:20s} " + " ".join(f"{k}={v:.5g}" for k, v in row.items() if isinstance(v, float)),
              file=log, flush=True)
        out.append(row)
    return out


def stability_rows(pool: MethodPool, log=sys.stderr):
    """The stability preset's stress cells (the animated frames but the first left out), both methods at the cell's R."""
    from experiments.sweep import load_sweep, preset_path
    from experiments.references import reference_for
    sw = load_sweep(preset_path("stability"))
    cells = {}
    for c in sw.expand():
        if c.values.get("time", 0.0) != 0.0:
            continue
        values = {k: v for k, v in c.values.items() if k != "method"}
        cells.setdefault(json.dumps(values, sort_keys=True, default=str), (values, c.scene, c.radius))
    out = []
    for values, scene, radius in cells.values():
        ref = reference_for(scene, sw.reference)
        row = {"case": " ".join(f"{k}={v}" for k, v in values.items()), "radius": radius,
               "reference_valid": ref.attributes.get("valid", "")}
        for method, key in zip(METHODS, ("two_pass", "footprint")):
            m = render(scene, method=method, radius=radius, repeats=1, pool=pool).map
            row[f"captured_{key}"] = float(np.sum(m) / np.sum(ref.mean))
            row[f"rel_l1_{key}"] = rel_l1(m, ref.mean)
        row["ratio"] = row["rel_l1_footprint"] / row["rel_l1_two_pass"]
        print(f"stability {row['case']:60s} two-pass {row['rel_l1_two_pass']:.4f} footprint "
              f"{row['rel_l1_footprint']:.4f} ratio {row['ratio']:.3f}", file=log, flush=True)
        out.append(row)
    return out


TIMED = (("two-pass", "two-pass"), ("two-pass-footprint", "two-pass"),
         ("two-pass-compute", "two-pass-compute"), ("two-pass-footprint-compute", "two-pass-compute"),
         ("two-pass-footprint-fused", "two-pass-compute"))


def timing_rows(resolution: int, radius: int, frames: int, pool: MethodPool, log=sys.stderr):
    """Median frame time of each method of :data:`TIMED`, frames interleaved across the methods."""
    from caustics.gl import PassTimer, renderer_info
    from caustics.methods import MethodParams
    from experiments.benchmark import bench_scene
    scene = bench_scene(resolution)
    h = scene.heights()
    timers, methods = {}, {}
    own = MethodPool(pool.ctx, capacity=len(TIMED))   # every timed method held at once, interleaved
    for name, _ in TIMED:
        m = own.get(name, resolution, MethodParams(radius=radius))
        m.set_scene(scene)
        methods[name], timers[name] = m, PassTimer(m.ctx)
    for _ in range(frames + 1):
        for name, m in methods.items():
            m.upload(h)
            m.frame(timers[name])
    rows = []
    info = renderer_info(own.ctx)
    own.release()
    for name, base in TIMED:
        t = timers[name].summary(drop_first=True)
        frame = sum(v["median_ms"] for v in t.values())
        rows.append({"method": name, "resolution": resolution, "radius": radius, "frames": frames,
                     "frame_ms": frame, **{f"{k}_median_ms": v["median_ms"] for k, v in t.items()},
                     "baseline": base, "clock": timers[name].clock,
                     **{k: info.get(k, "") for k in ("renderer", "gl_version", "cpu", "lp_num_threads")}})
    for r in rows:
        r["ratio_to_baseline"] = r["frame_ms"] / next(x["frame_ms"] for x in rows if x["method"] == r["baseline"])
        print(f"timing {r['method']:28s} {r['frame_ms']:9.2f} ms  x{r['ratio_to_baseline']:.2f} of {r['baseline']}",
              file=log, flush=True)
    return rows


def write_csv(path, rows) -> None:
    fields = []
    for r in rows:
        fields += [k for k in r if k not in fields]
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields)
        w.writeheader()
        w.writerows(rows)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--presets", default="default,ocean", help="comma-separated presets (default: default,ocean)")
    p.add_argument("--supersample", type=int, default=32, help="noise-free reference's sub-beams per texel edge (default 32)")
    p.add_argument("--out", default="reports/accuracy/footprint-accuracy.csv")
    p.add_argument("--flicker", action="store_true", help="also the stability preset's animated sequence")
    p.add_argument("--flicker-out", default="reports/accuracy/footprint-flicker.csv")
    p.add_argument("--stability", action="store_true", help="also the stability preset's stress cases")
    p.add_argument("--stability-out", default="reports/accuracy/footprint-stability.csv")
    p.add_argument("--timing", action="store_true", help="also time both methods, frames interleaved")
    p.add_argument("--timing-resolution", type=int, default=512)
    p.add_argument("--timing-radius", type=int, default=7)
    p.add_argument("--frames", type=int, default=30, help="timed frames per method (default 30)")
    p.add_argument("--timing-out", default="reports/benchmarks/footprint-llvmpipe.csv")
    a = p.parse_args(argv)
    if a.supersample < 1:
        p.error(f"--supersample: must be >= 1, got {a.supersample}")
    check_output_file(a.out)
    if a.flicker:
        check_output_file(a.flicker_out, label="--flicker-out")
    if a.stability:
        check_output_file(a.stability_out, label="--stability-out")
    if a.timing:
        check_output_file(a.timing_out, label="--timing-out")
        if a.frames < 1 or a.timing_resolution < 2 or a.timing_radius < 0:
            p.error("--frames must be >= 1, --timing-resolution >= 2, --timing-radius >= 0")
    pool = MethodPool()
    rows = accuracy_rows([s for s in a.presets.split(",") if s], a.supersample, pool)
    if rows:
        write_csv(a.out, rows)
    for preset in sorted({r["preset"] for r in rows}):
        rs = [r for r in rows if r["preset"] == preset]
        keys = sorted({r["frequency"] for r in rs if r["frequency"] != ""}) or [""]
        for f in keys:
            sel = [r["ratio"] for r in rs if r["frequency"] == f]
            print(f"{preset} {'frequency ' + str(f) if f != '' else 'all'}: ratio footprint / two-pass "
                  f"{min(sel):.3f} .. {max(sel):.3f} (geometric mean {math.exp(np.mean(np.log(sel))):.3f})")
    if a.flicker:
        write_csv(a.flicker_out, flicker_rows(pool))
    if a.stability:
        write_csv(a.stability_out, stability_rows(pool))
    if a.timing:
        write_csv(a.timing_out, timing_rows(a.timing_resolution, a.timing_radius, a.frames, pool))
    return 0


if __name__ == "__main__":
    sys.exit(main())
