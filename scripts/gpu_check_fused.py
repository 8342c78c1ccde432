"""two-pass-fused's maps on this context against the float64 N x N gather (every form), as JSON.

The pytest suite proves the fused two-pass on llvmpipe; this is the same check where the
timings are taken (a GPU driver compiles the shaders, and orders float atomics, its own way).
Usage: python scripts/gpu_check_fused.py OUT.json
"""
from __future__ import annotations

import json
import os
import sys

import numpy as np

from caustics.beams import gather_oracle, search_centre
from caustics.errors import InputError
from caustics.gl import get_context, renderer_info
from caustics.methods import MethodParams
from caustics.methods import two_pass_fused as fused
from caustics.render import MethodPool, render
from caustics.scene import scene_from_dict

CASES = [(97, 0), (256, 7), (256, 31), (64, 64), (1024, 7)]
if os.environ.get("QUICK"):
    CASES = CASES[:3]


def focusing_scene(n: int):
    """Steep short waves and a deep floor: displacements of several pixels, folds, an oblique sun."""
    return scene_from_dict({"surface": {"size": 1.0, "resolution": n, "depth": 2.0, "ior": 1.333,
                                        "waves": [{"amplitude": 0.004, "cycles": [5, 1]},
                                                  {"amplitude": 0.003, "cycles": [-2, 6], "phase": 0.7}]},
                            "light": {"zenith": 35.0, "azimuth": 27.0}})


# Each form's default tile as two-pass-fused's options, and the staged heights the tile sweep times.
VARIANTS = [{"form": "scatter"}, {"form": "scatter", "stage_heights": True, "tile": "32x16"},
            {"form": "texel", "accumulator": "shared"}, {"form": "texel", "accumulator": "global"}, {"form": "rows"}]


def main(out: str) -> int:
    rows = []
    for options in VARIANTS:
        for n, radius in CASES:
            pool = MethodPool()             # one method at a time, freed after its case
            scene = focusing_scene(n)
            try:
                res = render(scene, method="two-pass-fused", radius=radius, repeats=1, pool=pool, **options)
            except InputError as e:         # e.g. staged heights over this context's shared memory at large R
                rows.append({**options, "resolution": n, "radius": radius, "refused": " ".join(str(e).split())})
                print(rows[-1], flush=True)
                continue
            m = pool.get("two-pass-fused", n, MethodParams(radius=radius, options=fused.FusedOptions(**options)))
            oracle = gather_oracle(m.read_beams(), radius, search_centre(scene))
            again = render(scene, method="two-pass-fused", radius=radius, repeats=1, pool=pool, **options).map
            rows.append({**options, "tile": str(m.tile), "resolution": n, "radius": radius,
                         "largest_displacement_px": res.largest_displacement,
                         "max_err_over_max": float(np.max(np.abs(res.map - oracle)) / np.max(oracle)),
                         "run_to_run_max_over_max": float(np.max(np.abs(again - res.map)) / np.max(oracle))})
            print(rows[-1], flush=True)
            m.release()
    doc = {"renderer": renderer_info(get_context()), "tolerance": 1e-5, "cases": rows,
           "passed": any("refused" not in r for r in rows)
                     and all(r["max_err_over_max"] <= 1e-5 for r in rows if "refused" not in r),
           "refused": sum("refused" in r for r in rows)}
    with open(out, "w") as f:
        json.dump(doc, f, indent=1)
    print("fused check:", "passed" if doc["passed"] else "FAILED")
    return 0 if doc["passed"] else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
