"""How many texels two-pass-fused's scatter form visits per map pixel, with its whole region and culled.

The whole region is ``((T + 2R) / T)^2`` texels a pixel (ScatterTile.halo_factor; more where tiles overhang
the map's edge, as the column counts); ``region = culled``
visits only the 8 x 8 blocks whose beams can land in the tile, which depends on the scene: this runs
one frame of the benchmark's scene (experiments.benchmark.bench_scene) per cell and counts the blocks
each tile lists from the bounds pass's output (TwoPassFused.culled_visits).  A count, not a timing:
the same on any driver up to the bounds' one-texel widening, so llvmpipe can say it for a GPU's tiles.
Usage: python scripts/culled_visits.py OUT.csv [--resolutions 512,1024,4096] [--radii 3,7,15,31]
       [--tiles 32x8,64x8]
"""
from __future__ import annotations

import argparse
import csv
import os
import sys
import tempfile

from caustics.errors import InputError
from caustics.gl import get_context, renderer_info
from caustics.methods import REGISTRY, MethodParams
from caustics.provenance import code_revision
from experiments.benchmark import bench_scene, int_list


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("out")
    p.add_argument("--resolutions", default="512,1024,4096")
    p.add_argument("--radii", default="3,7,15,31")
    p.add_argument("--tiles", default="32x8,64x8", help="scatter tiles TxL (the count depends on T only)")
    a = p.parse_args(argv)
    rows = []
    try:
        resolutions, radii = int_list(a.resolutions, "resolutions", 1), int_list(a.radii, "radii", 0)
        ctx = get_context()
        cls = REGISTRY["two-pass-fused"]
        for n in resolutions:
            scene = bench_scene(n)
            heights = scene.heights()
            for tile in [t for t in a.tiles.split(",") if t]:
                for radius in radii:
                    options = cls.Options(form="scatter", region="culled", tile=tile)
                    m = cls(ctx, n, MethodParams(radius=radius, options=options))
                    m.set_scene(scene)
                    m.upload(heights)
                    m.frame()
                    t = m.tile.t             # the whole region: W^2 texels a tile, partial tiles too
                    rows.append({"resolution": n, "radius": radius, "tile": t,
                                 "region_texels_per_pixel": round((-(-n // t) * (t + 2 * radius) / n) ** 2, 4),
                                 "culled_texels_per_pixel": round(m.culled_visits(), 4)})
                    m.release()
                    print(", ".join(f"{k} {v}" for k, v in rows[-1].items()), flush=True)
        renderer = renderer_info(ctx)["renderer"]
    except InputError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    revision = code_revision()
    fd, tmp = tempfile.mkstemp(dir=os.path.dirname(os.path.abspath(a.out)) or ".", suffix=".csv")
    with os.fdopen(fd, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=[*rows[0], "renderer", "code_revision"])
        w.writeheader()
        w.writerows({**r, "renderer": renderer, "code_revision": revision} for r in rows)
    os.chmod(tmp, 0o644)
    os.replace(tmp, a.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
