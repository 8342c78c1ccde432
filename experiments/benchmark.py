"""GPU time per frame for methods x resolutions x radii (``python -m experiments.benchmark``).

Writes a CSV with the median and spread of every pass, the clock used, the
renderer and its version, and for llvmpipe the CPU and LP_NUM_THREADS.

With an OpenGL 4.3 context it also times each method's bytes-moving bound
(:mod:`caustics.methods.bound`: compute passes that only read and write as many
bytes as the method's passes, on the same clock): ``bound_ms`` and ``x_bound`` =
``frame_ms / bound_ms``.  Methods on which R has no effect (scatter, mesh-warp)
are timed once per resolution and listed under every R (``radius_applies`` false).
mesh-warp's options (``--mesh-grid``, ``--coverage``, ``--fold``, ``--mesh-surface``,
``--max-gain``) take comma-separated lists, timed over every valid combination.
A cell a method refuses (memory budget, GL version) is a row with ``status`` saying why.
"""
from __future__ import annotations

import argparse
import csv
import itertools
import math
import sys

from caustics.errors import InputError
from caustics.gl import get_context
from caustics.methods import METHOD_NAMES, REGISTRY, MethodParams
from caustics.methods.base import COVERAGES, FOLD_MODES, MESH_SURFACES
from caustics.render import MethodPool, render
from caustics.scene import scene_from_dict


MESH_COLUMNS = ("mesh_grid", "fold", "mesh_surface", "coverage", "max_gain")


def bench_scene(resolution: int):
    return scene_from_dict({"surface": {"size": 1.0, "resolution": resolution, "depth": 0.5, "ior": 1.333,
                                        "waves": [{"amplitude": 0.003, "cycles": [3, 0]},
                                                  {"amplitude": 0.002, "cycles": [1, 4], "phase": 0.4}]},
                            "light": {"zenith": 20.0, "azimuth": 30.0}})


def _ints(text):
    return [int(v) for v in text.split(",") if v.strip()]


def time_cell(scene, method, radius, options, repeats, budget_s, pool):
    """render() with ``repeats`` timed frames, fewer where one frame would overrun ``budget_s``."""
    probe = render(scene, method=method, radius=radius, repeats=1, pool=pool, **options)
    r = repeats
    if budget_s and probe.frame_ms > 0:
        r = max(1, min(repeats, int(budget_s * 1e3 / probe.frame_ms)))
    res = probe if r == 1 else render(scene, method=method, radius=radius, repeats=r, pool=pool, **options)
    return res, r


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--methods", default="two-pass", help=f"comma-separated, or 'all' ({', '.join(METHOD_NAMES)})")
    p.add_argument("--resolutions", default="256,512")
    p.add_argument("--radii", default="3,7,15")
    p.add_argument("--repeats", type=int, default=10)
    p.add_argument("--mesh-grid", default="4", help="mesh-warp grid factors K, comma-separated (default 4)")
    p.add_argument("--fold", default="add", help="mesh-warp fold modes, comma-separated: add, overwrite")
    p.add_argument("--mesh-surface", default="spline", help="mesh-warp surfaces, comma-separated: spline, catmull-rom")
    p.add_argument("--coverage", default="exact", help="mesh-warp coverages, comma-separated: exact, pixel-centre")
    p.add_argument("--max-gain", default="none", help="mesh-warp clamped area ratios, comma-separated ('none': no clamp)")
    p.add_argument("--budget-s", type=float, default=60.0,
                   help="timed seconds per cell at most: fewer repeats for slow cells (default 60; 0: no limit)")
    p.add_argument("--no-bound", action="store_true", help="skip the bytes-moving bound")
    p.add_argument("--out", default="-")
    a = p.parse_args(argv)
    methods = list(METHOD_NAMES) if a.methods == "all" else a.methods.split(",")
    for m in methods:
        if m not in REGISTRY:
            p.error(f"unknown method '{m}' (known: {', '.join(METHOD_NAMES)})")
    radii = _ints(a.radii)
    mesh_lists = {"fold": a.fold.split(","), "mesh_surface": a.mesh_surface.split(","), "coverage": a.coverage.split(",")}
    for name, allowed in (("fold", FOLD_MODES), ("mesh_surface", MESH_SURFACES), ("coverage", COVERAGES)):
        for v in mesh_lists[name]:
            if v not in allowed:
                p.error(f"--{name.replace('_', '-')}: unknown '{v}' (known: {', '.join(allowed)})")
    try:
        gains = [None if v.strip() == "none" else float(v) for v in a.max_gain.split(",")]
    except ValueError:
        p.error(f"--max-gain: expected numbers or 'none', got '{a.max_gain}'")
    mesh_variants = []
    for k, cov, fold, surf, gain in itertools.product(_ints(a.mesh_grid), mesh_lists["coverage"], mesh_lists["fold"],
                                                      mesh_lists["mesh_surface"], gains):
        opts = {"mesh_grid": k, "coverage": cov, "fold": fold, "mesh_surface": surf, "max_gain": gain}
        try:
            MethodParams(**opts).validate()
        except InputError as e:
            print(f"skipped mesh-warp {opts}: {e}", file=sys.stderr)
            continue
        mesh_variants.append(opts)
    pool = MethodPool(get_context())
    bound = None
    if not a.no_bound:
        from caustics.methods.bound import BytesBound
        try:
            bound = BytesBound(pool.ctx)
        except InputError as e:
            print(f"no bytes-moving bound: {e}", file=sys.stderr)
    rows = []
    for method in methods:
        cls = REGISTRY[method]
        variants = mesh_variants if cls.option_names else [{}]
        for options in variants:
            for n in _ints(a.resolutions):
                scene = bench_scene(n)
                timed = None
                for R in radii:
                    base = {"method": method, "resolution": n, "radius": R, "radius_applies": cls.uses_radius,
                            **{k: options.get(k, "") for k in MESH_COLUMNS}}
                    if timed is None or cls.uses_radius:
                        try:
                            res, reps = time_cell(scene, method, R, options, a.repeats, a.budget_s, pool)
                        except InputError as e:
                            msg = " ".join(str(e).split())
                            rows.append({**base, "status": f"refused: {msg}"})
                            print(f"{method:16s} {n:5d}^2 R={R:3d}: refused: {msg}", file=sys.stderr)
                            timed = None
                            continue
                        row = {"status": "ok", "frame_ms": round(res.frame_ms, 4), "repeats": reps,
                               "clock": res.clock, "renderer": res.renderer["renderer"],
                               "gl_version": res.renderer["gl_version"], "cpu": res.renderer.get("cpu", ""),
                               "lp_num_threads": res.renderer.get("lp_num_threads", "")}
                        for name, t in res.timings.items():
                            row[f"{name}_median_ms"] = round(t["median_ms"], 4)
                            row[f"{name}_iqr_ms"] = round(t["iqr_ms"], 4)
                        m = pool.get(method, n, MethodParams(radius=R, **options))
                        traffic = m.traffic()
                        row["read_mb"] = round(sum(t[1] for t in traffic) / 1e6, 3)
                        row["write_mb"] = round(sum(t[2] for t in traffic) / 1e6, 3)
                        if bound is not None:
                            b = bound.time(traffic, repeats=max(3, min(reps, 10)))
                            bms = sum(b["passes"].values())
                            row["bound_ms"] = round(bms, 4)
                            row["x_bound"] = round(res.frame_ms / bms, 3) if bms > 0 else math.nan
                            row["bound_clock"] = b["clock"]
                            for name, v in b["passes"].items():
                                row[f"bound_{name}_ms"] = round(v, 4)
                        timed = row
                        print(f"{method:16s} {n:5d}^2 R={R:3d}{''.join(f' {k}={v}' for k, v in options.items())}: "
                              f"frame {res.frame_ms:9.3f} ms (n={reps}) "
                              + " ".join(f"{k}={v['median_ms']:.3f}" for k, v in res.timings.items())
                              + (f" | bound {row['bound_ms']:.3f} ms, x{row['x_bound']:.1f}" if "bound_ms" in row else ""),
                              file=sys.stderr)
                    rows.append({**base, **timed})
    fields = []
    for r in rows:
        fields += [k for k in r if k not in fields]
    f = sys.stdout if a.out == "-" else open(a.out, "w", newline="")
    w = csv.DictWriter(f, fieldnames=fields)
    w.writeheader()
    w.writerows(rows)
    if f is not sys.stdout:
        f.close()
    if bound is not None:
        bound.release()


if __name__ == "__main__":
    main()
