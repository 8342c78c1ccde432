"""The compute methods' maps on this context against what they must equal, as JSON.

The pytest suite proves them on llvmpipe; this is the same check where the timings are taken
(a GPU driver compiles the shaders, and orders float atomics, its own way):

* two-pass-fused (every form) and naive-gather-compute: the float64 N x N gather
  (:func:`caustics.beams.gather_oracle`) on the method's own beams;
* two-pass-footprint-fused: the float64 footprint gather (:func:`caustics.footprint.gather_oracle`);
* scatter-compute: the raster scatter on the same driver (proved against the two-pass in pytest).

Usage: python scripts/gpu_check_maps.py OUT.json
"""
from __future__ import annotations

import json
import os
import sys

import numpy as np

from caustics import footprint
from caustics.beams import gather_oracle, search_centre
from caustics.errors import InputError
from caustics.gl import get_context, renderer_info
from caustics.methods import REGISTRY, MethodParams
from caustics.render import MethodPool, render
from caustics.scene import scene_from_dict

CASES = [(97, 0), (256, 7), (256, 31), (64, 64), (1024, 7)]
if os.environ.get("QUICK"):
    CASES = CASES[:3]
TOLERANCE = 1e-5


def focusing_scene(n: int):
    """Steep short waves and a deep floor: displacements of several pixels, folds, an oblique sun."""
    return scene_from_dict({"surface": {"size": 1.0, "resolution": n, "depth": 2.0, "ior": 1.333,
                                        "waves": [{"amplitude": 0.004, "cycles": [5, 1]},
                                                  {"amplitude": 0.003, "cycles": [-2, 6], "phase": 0.7}]},
                            "light": {"zenith": 35.0, "azimuth": 27.0}})


def expected(method: str, m, scene, radius: int, pool: MethodPool) -> np.ndarray:
    """What ``method``'s map must equal (module docstring)."""
    centre = search_centre(scene)
    if method == "two-pass-footprint-fused":
        return footprint.gather_oracle(m.read_footprint_beams(), radius, centre)
    if method == "scatter-compute":
        return render(scene, method="scatter", repeats=1, pool=pool).map
    return gather_oracle(m.read_beams(), radius, centre)


# (method, options): each form of two-pass-fused at its default tile (the scatter form's heights fetched and
# gathered, its region culled), the staged heights the tile sweep times, and the other compute methods whose
# sums are their own.
VARIANTS = [("two-pass-fused", {"form": "scatter", "height_reads": "fetch"}),
            ("two-pass-fused", {"form": "scatter", "height_reads": "gather"}),
            ("two-pass-fused", {"form": "scatter", "region": "culled"}),
            ("two-pass-fused", {"form": "scatter", "region": "culled", "bounds": "refract"}),
            ("two-pass-fused", {"form": "scatter", "region": "culled", "empty_tiles": "clear"}),
            ("two-pass-fused", {"form": "scatter", "stage_heights": True, "tile": "32x16"}),
            ("two-pass-fused", {"form": "texel", "accumulator": "shared"}),
            ("two-pass-fused", {"form": "texel", "accumulator": "global"}), ("two-pass-fused", {"form": "rows"}),
            ("naive-gather-compute", {}), ("naive-gather-compute", {"stage_window": True}),
            ("scatter-compute", {"map_writes": "image"}), ("scatter-compute", {"map_writes": "buffer"}),
            ("two-pass-footprint-fused", {"refract": "prepass"}), ("two-pass-footprint-fused", {"refract": "tile"}),
            ("two-pass-footprint-fused", {"refract": "tile", "map_writes": "buffer"})]


def main(out: str) -> int:
    rows, variants_checked = [], set()
    for v, (method, options) in enumerate(VARIANTS):
        cls = REGISTRY[method]
        for n, radius in CASES:
            if not cls.uses_radius and radius != CASES[1][1]:
                continue                    # R has no effect: one case per size is enough
            pool = MethodPool()             # one method at a time, freed after its case
            scene = focusing_scene(n)
            label = {"method": method, **options, "resolution": n, "radius": radius}
            try:
                res = render(scene, method=method, radius=radius, repeats=1, pool=pool, **options)
            except InputError as e:         # e.g. staged heights over this context's shared memory at large R
                rows.append({**label, "refused": " ".join(str(e).split())})
                print(rows[-1], flush=True)
                continue
            m = pool.get(method, n, MethodParams(radius=radius, options=cls.Options(**options)))
            want = expected(method, m, scene, radius, pool)
            again = render(scene, method=method, radius=radius, repeats=1, pool=pool, **options).map
            rows.append({**label, **({"tile": str(m.tile)} if hasattr(m, "tile") else {}),
                         "largest_displacement_px": res.largest_displacement,
                         "max_err_over_max": float(np.max(np.abs(res.map - want)) / np.max(want)),
                         "run_to_run_max_over_max": float(np.max(np.abs(again - res.map)) / np.max(want))})
            print(rows[-1], flush=True)
            variants_checked.add(v)
            pool.release()
    checked = [r for r in rows if "refused" not in r]
    # Passed: every variant checked at some size (a variant refused everywhere is a failure) and within tolerance.
    doc = {"renderer": renderer_info(get_context()), "tolerance": TOLERANCE, "cases": rows,
           "passed": len(variants_checked) == len(VARIANTS)
                     and all(r["max_err_over_max"] <= TOLERANCE for r in checked),
           "refused": len(rows) - len(checked)}
    with open(out, "w") as f:
        json.dump(doc, f, indent=1)
    print("map check:", "passed" if doc["passed"] else "FAILED")
    return 0 if doc["passed"] else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
