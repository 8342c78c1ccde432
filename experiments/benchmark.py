"""GPU time per frame for methods x resolutions x radii (``python -m experiments.benchmark``).

Writes a CSV with the median and spread of every pass, the clock used, the
renderer and its version, and for llvmpipe the CPU and LP_NUM_THREADS.
"""
from __future__ import annotations

import argparse
import csv
import sys

from caustics.render import MethodPool, render
from caustics.scene import scene_from_dict


def bench_scene(resolution: int):
    return scene_from_dict({"surface": {"size": 1.0, "resolution": resolution, "depth": 0.5, "ior": 1.333,
                                        "waves": [{"amplitude": 0.003, "cycles": [3, 0]},
                                                  {"amplitude": 0.002, "cycles": [1, 4], "phase": 0.4}]},
                            "light": {"zenith": 20.0, "azimuth": 30.0}})


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--methods", default="two-pass")
    p.add_argument("--resolutions", default="256,512")
    p.add_argument("--radii", default="3,7,15")
    p.add_argument("--repeats", type=int, default=10)
    p.add_argument("--out", default="-")
    a = p.parse_args(argv)
    rows = []
    pool = MethodPool()
    for method in a.methods.split(","):
        for n in map(int, a.resolutions.split(",")):
            scene = bench_scene(n)
            for R in map(int, a.radii.split(",")):
                res = render(scene, method=method, radius=R, repeats=a.repeats, pool=pool)
                row = {"method": method, "resolution": n, "radius": R, "frame_ms": round(res.frame_ms, 4),
                       "clock": res.clock, "renderer": res.renderer["renderer"], "gl_version": res.renderer["gl_version"],
                       "cpu": res.renderer.get("cpu", ""), "lp_num_threads": res.renderer.get("lp_num_threads", "")}
                for name, t in res.timings.items():
                    row[f"{name}_median_ms"] = round(t["median_ms"], 4)
                    row[f"{name}_iqr_ms"] = round(t["iqr_ms"], 4)
                rows.append(row)
                print(f"{method:10s} {n:5d}^2 R={R:3d}: frame {res.frame_ms:9.3f} ms "
                      + " ".join(f"{k}={v['median_ms']:.3f}" for k, v in res.timings.items()), file=sys.stderr)
    f = sys.stdout if a.out == "-" else open(a.out, "w", newline="")
    w = csv.DictWriter(f, fieldnames=list(rows[0]))
    w.writeheader()
    w.writerows(rows)
    if f is not sys.stdout:
        f.close()


if __name__ == "__main__":
    main()
