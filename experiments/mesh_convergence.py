"""mesh-warp against its grid K on scenes with folds (``python -m experiments.mesh_convergence``).

For every mesh-warp option (coverage exact / pixel-centre, a clamped area ratio,
overwritten folds) and K = 1, 2, 4, 8, 16, the map's accuracy against the
converged noise-free caustic of the continuous surface
(:func:`reference.stratified.stratified_reference`, ``--supersample`` sub-beams per
texel edge, 64 by default: ~0.05-0.1% relative L1 from its own limit on these
scenes), written as one CSV row per (scene, option, K) with the metrics of
:func:`caustics.metrics.compare_maps` that tell whether refining the grid converges:
``rel_l1``, ``captured_energy``, ``firefly_peak_ratio``, ``firefly_light_fraction``,
plus ``mesh_light`` (the tile's light in the map over the mesh's own light,
:func:`caustics.methods.mesh_warp.mesh_energy`: 1 for exact coverage).

Scenes: ``focusing`` (three waves, oblique sun, caustic peaks ~19x the mean, about
4% of the refracted grid's triangles folded over at K = 4) and ``focal-line``, the
stability preset's first cell (focal lines above the ground: its base waves at
frequency 6, amplitude 0.004).
"""
from __future__ import annotations

import argparse
import csv
import sys

import numpy as np

from caustics.methods.mesh_warp import mesh_energy
from caustics.metrics import compare_maps
from caustics.render import MethodPool, render
from caustics.scene import scene_from_dict

GRIDS = (1, 2, 4, 8, 16)
OPTIONS = {   # name -> render() keywords
    "exact": {},
    "exact max-gain 10": {"max_gain": 10.0},
    "pixel-centre": {"coverage": "pixel-centre"},
    "pixel-centre max-gain 10": {"coverage": "pixel-centre", "max_gain": 10.0},
    "pixel-centre overwrite": {"coverage": "pixel-centre", "fold": "overwrite"},
}
METRICS = ("rel_l1", "captured_energy", "firefly_peak_ratio", "firefly_light_fraction")


def focusing_scene(resolution: int = 64):
    """Three waves under an oblique sun in 2 m of water: focal lines just above the ground."""
    return scene_from_dict({"surface": {"size": 1.0, "resolution": resolution, "depth": 2.0, "ior": 1.333,
                                        "waves": [{"amplitude": 0.004, "cycles": [2, 1], "phase": 0.3},
                                                  {"amplitude": 0.003, "cycles": [-1, 3], "phase": 1.0},
                                                  {"amplitude": 0.002, "cycles": [3, -2], "phase": 2.0}]},
                            "light": {"zenith": 25.0, "azimuth": 40.0}})


def focal_line_scene():
    """The stability preset's first cell: focal lines above the ground (frequency 6, amplitude 0.004)."""
    from experiments.sweep import load_sweep
    sw = load_sweep("stability")
    return next(c.scene for c in sw.expand()
                if c.values.get("frequency") == 6 and c.values.get("radius") == 8 and c.method == "mesh-warp")


def rows_for(name, scene, supersample, grids, options, pool):
    from reference.stratified import stratified_reference
    ref = stratified_reference(scene, supersample=supersample)
    h = scene.heights().astype(np.float32)
    r = ref.mean
    out = []
    for opt in options:
        for k in grids:
            res = render(scene, method="mesh-warp", mesh_grid=k, repeats=1, pool=pool, **OPTIONS[opt])
            m = compare_maps(res.map, r)
            row = {"scene": name, "resolution": scene.resolution, "option": opt, "mesh_grid": k,
                   **{k_: res.params.get(k_) for k_ in ("coverage", "max_gain", "fold")},
                   **{k_: m[k_] for k_ in METRICS},
                   "mesh_light": float(np.sum(res.map)) / mesh_energy(scene, h, k),
                   "reference": f"stratified s={supersample}", "reference_valid": ref.flags.valid,
                   "reference_peak_over_mean": float(np.max(r) / np.mean(r)), "renderer": res.renderer["renderer"]}
            out.append(row)
            print(f"{name:10s} {opt:26s} K={k:2d}: rel L1 {m['rel_l1']:.4f}, light {m['captured_energy']:.5f}, "
                  f"peak x{m['firefly_peak_ratio']:.2f}, firefly light {m['firefly_light_fraction']:.4f}",
                  file=sys.stderr, flush=True)
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--grids", default=",".join(map(str, GRIDS)))
    p.add_argument("--supersample", type=int, default=64, help="noise-free reference sub-beams per texel edge")
    p.add_argument("--options", default=",".join(OPTIONS), help=f"comma-separated of: {', '.join(OPTIONS)}")
    p.add_argument("--out", default="reports/accuracy/mesh-warp-convergence.csv")
    a = p.parse_args(argv)
    grids = [int(v) for v in a.grids.split(",")]
    options = a.options.split(",")
    for o in options:
        if o not in OPTIONS:
            p.error(f"unknown option set '{o}' (known: {', '.join(OPTIONS)})")
    pool = MethodPool()
    rows = []
    for name, scene in (("focusing", focusing_scene()), ("focal-line", focal_line_scene())):
        rows += rows_for(name, scene, a.supersample, grids, options, pool)
    with open(a.out, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    print(a.out)


if __name__ == "__main__":
    main()
