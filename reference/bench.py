"""Throughput of the two estimators and the time they need for a 1% per-pixel standard error.

    python -m reference.bench [--scene scenes/demo.toml] [--res 128 256] [--estimators photon ptracer]
                              [--samples-per-pass 4194304] [--variant V] [--json OUT.json]

For each estimator and resolution: build the Mitsuba scene, run one warm-up pass
(JIT compilation, BVH), then 16 timed passes of about ``--samples-per-pass``
samples each.  Reported: samples (paths or photons) per second over the timed
passes, the per-pixel relative standard error reached (RMS over pixels of
stderr / tile mean, the ``pixels`` criterion of ``--target-of``), and the time a
1% error needs, extrapolated with error ~ 1/sqrt(samples) from the measured
variance and rate (plus the scene build) -- right for ``ptracer``, whose error
falls as 1/sqrt(samples).  The photon loop's stratified passes converge faster,
so for it the time to 1% is measured: ``get_reference`` as shipped (with the
half-density companion mesh of the per-pass extrapolation) with 16 passes of 1, 2, 3,
4, 5, 6, 7, 8, 10, ... photons per pixel until the error is below 1%.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time


def bench_one(scene, name, variant, samples_per_pass, passes=16):
    from caustics.stats import PassAccumulator
    from reference import estimators
    t0 = time.perf_counter()
    est = estimators.make(name, scene, None, variant)
    build = time.perf_counter() - t0
    res = scene.resolution
    spp = max(1, round(samples_per_pass / (res * res)))
    t0 = time.perf_counter()
    est.run_pass(spp, 12345, 0)
    warm = time.perf_counter() - t0
    acc, tile = PassAccumulator(), PassAccumulator()
    t0 = time.perf_counter()
    for k in range(passes):
        img = est.run_pass(spp, 0, k)
        acc.add(img, spp)
        tile.add(img.mean(), spp)
    secs = time.perf_counter() - t0
    mean = float(tile.mean)
    import numpy as np
    e_pix = float(np.sqrt(np.mean(acc.stderr ** 2))) / mean
    total = spp * passes
    rate = total * res * res / secs
    spp_1 = total * (e_pix / 0.01) ** 2
    return {"estimator": name, "resolution": res, "variant": est.choice.variant, "device": est.choice.device,
            "mesh_density": est.mesh_density, "build_s": round(build, 3), "warmup_s": round(warm, 3),
            "spp_measured": total, "seconds": round(secs, 3), "samples_per_s": rate,
            "rel_stderr_pixels": e_pix, "rel_stderr_tile": float(tile.stderr) / mean,
            "spp_for_1pct": math.ceil(spp_1), "seconds_for_1pct": spp_1 * res * res / rate + build}


def photon_to_target(scene, variant, target=0.01, passes=16, max_spp_per_pass=4096):
    """Smallest pass size (1, 2, 3, 4, 5, 6, 7, 8, 10, 12, ...: steps of 2^(1/4), so the time found is at most
    ~19% above the threshold's) whose 16 passes reach ``target`` (pixels), measured, not
    extrapolated: the photon loop's lattice converges faster than 1/sqrt(samples), so an
    extrapolation from a long run would be optimistic.  Each try is a whole ``get_reference``
    as shipped (the mesh and its half-density companion, extrapolated per pass, scenes built
    anew), timed from the call to the result."""
    from reference import get_reference
    get_reference(scene, spp=passes, passes=passes, variant=variant, cache=False, progress=False)  # JIT warm-up
    s, tried = 1, []
    while s <= max_spp_per_pass:
        t0 = time.perf_counter()
        r = get_reference(scene, spp=s * passes, passes=passes, variant=variant, cache=False, progress=False)
        secs = time.perf_counter() - t0
        e = float(r.attributes["rel_stderr_pixels"])
        tried.append({"spp": s * passes, "seconds": round(secs, 3), "render_seconds": round(r.seconds, 3),
                      "rel_stderr_pixels": e})
        if e <= target:
            break
        s = max(s + 1, round(s * 2 ** 0.25))
    return {"estimator": "photon", "resolution": scene.resolution, "mesh_density": r.mesh_density,
            "to_target": tried[-1], "tried": tried}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scene", default="scenes/demo.toml")
    p.add_argument("--res", type=int, nargs="+", default=[128, 256])
    p.add_argument("--estimators", nargs="+", default=["photon", "ptracer"])
    p.add_argument("--samples-per-pass", type=int, default=2**22)
    p.add_argument("--variant", default=None)
    p.add_argument("--no-measure-photon", dest="measure_photon", action="store_false",
                   help="skip the photon loop's measured time to 1%%")
    p.add_argument("--json", default=None)
    a = p.parse_args(argv)
    from caustics.scene import load_scene
    from reference import variants
    choice = variants.select_variant(a.variant)
    base = load_scene(a.scene)
    rows = []
    for res in a.res:
        sc = base.with_(resolution=res)
        for name in a.estimators:
            r = bench_one(sc, name, choice.variant, a.samples_per_pass)
            rows.append(r)
            print(f"{name:8s} {res:5d}^2  {r['samples_per_s'] / 1e6:8.2f} M/s  pixels {r['rel_stderr_pixels']:.4f} "
                  f"at {r['spp_measured']} spp -> 1%: {r['spp_for_1pct']} spp, {r['seconds_for_1pct']:.1f} s "
                  f"(build {r['build_s']:.2f} s, mesh {r['mesh_density']})", flush=True)
            if name == "photon" and a.measure_photon:
                r = photon_to_target(sc, choice.variant)
                rows.append(r)
                t = r["to_target"]
                print(f"photon   {res:5d}^2  measured to 1% as shipped (mesh {r['mesh_density']} + companion): "
                      f"{t['spp']} spp (16 passes) in {t['seconds']:.2f} s, scenes built included "
                      f"(reached {t['rel_stderr_pixels']:.4f})", flush=True)
    load = os.getloadavg() if hasattr(os, "getloadavg") else None
    print(f"variant {choice.variant} on {choice.device}; load average at the end {load}", flush=True)
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"variant": choice.attributes(), "load_average": load, "rows": rows}, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
