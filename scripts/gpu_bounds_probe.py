"""The culled region's bounds pass (two_pass_fused_bounds.comp.glsl), other versions of its shader against the
tree's: the shader of commit 281fa32 (reports/benchmarks/bounds-probe-h100/base-281fa32.glsl), and that shader
with one thing changed (``variants.toml`` beside it: what, and the text replaced).  Each version's dispatch
alone is timed with GL_TIME_ELAPSED (on a GPU: llvmpipe's queries read about zero for compute), all versions
interleaved round by round at each resolution and ``bounds``, and each one's bounds are compared byte for byte
with the tree's on the same driver (a version that leaves out work on purpose, such as ``empty``, differs).

Each version gets the tree's defines for the GPU layout (an invocation a block's column); a version whose name
has ``staged`` also gets STAGE_BOUNDS (281fa32's staged heights), and ``texel`` (an invocation a texel) 128
columns a group with its own group count.  The benchmark's scene at R = 3.
Usage: python scripts/gpu_bounds_probe.py OUT.csv [--resolutions 1024,4096] [--rounds 40] [--only slide,empty]
"""
from __future__ import annotations

import argparse
import csv
import sys
import tempfile
import time
import tomllib
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from caustics.gl import get_context, renderer_info          # noqa: E402
from caustics.methods import REGISTRY, MethodParams          # noqa: E402
from caustics.methods import two_pass_fused as fused         # noqa: E402
from caustics.methods.base import shader_source              # noqa: E402
from experiments.benchmark import bench_scene, int_list, machine_state      # noqa: E402

NAME = "two_pass_fused_bounds.comp.glsl"
PROBE = Path(__file__).resolve().parents[1] / "reports/benchmarks/bounds-probe-h100"
WARM_ROUNDS = 3
SPIN_UP_S = 1.0


def version_sources(only: set[str] | None = None) -> dict[str, str]:
    """Each version's source: the base file, and each ``variants.toml`` entry's replacements applied to it."""
    base = (PROBE / "base-281fa32.glsl").read_text()
    sources = {"base-281fa32": base}
    for name, entry in tomllib.loads((PROBE / "variants.toml").read_text()).items():
        text = base
        for old, new in entry["replace"]:
            if text.count(old) != 1:
                raise ValueError(f"variants.toml [{name}]: a replaced text is not in the base exactly once")
            text = text.replace(old, new)
        sources[name] = text
    return {k: v for k, v in sources.items() if only is None or k in only}


def compiled_versions(ctx, m, scene, variants) -> dict:
    """The tree's bounds pass of ``m`` and each variant file's, compiled with its defines: name -> (program, groups)."""
    versions = {"tree": (m.bounds_cs, m.bounds_groups)}
    for stem, source in variants.items():
        defines = m.bounds_defines(columns=True)
        groups = m.bounds_groups
        if "staged" in stem:
            defines["STAGE_BOUNDS"] = None
        if stem == "texel":
            defines["COLUMNS"] = 128
            groups = (-(-m.n // 128), m.bounds_blocks, 1)
        with tempfile.TemporaryDirectory() as d:
            Path(d, NAME).write_text(source)
            try:
                cs = ctx.compute_shader(shader_source(NAME, defines, (Path(d), *m.shader_dirs())))
            except Exception as e:   # a version this driver refuses: one line, the rest go on
                print(f"{stem}: not compiled: {str(e).strip().splitlines()[-1][:200]}")
                continue
        for name, value in (("u_centre", m.centre),):
            if name in cs:
                cs[name].value = value
        m.set_optics_uniforms(cs, scene)
        versions[stem] = (cs, groups)
    return versions


def time_versions(ctx, m, versions: dict, rounds: int) -> tuple[dict, dict]:
    """Each version's dispatch times (ms) over ``rounds`` interleaved rounds after the warm ones, and whether its
    bounds equal the tree's."""
    times = {k: [] for k in versions}
    same, ref = {}, None
    # The clocks up first: a GPU fresh from idle ran the first resolution's dispatches 2-3x slower (call 12.3).
    cs, groups = versions["tree"]
    start = time.perf_counter()
    while time.perf_counter() - start < SPIN_UP_S:
        cs.run(*groups)
        ctx.finish()
    for r in range(rounds + WARM_ROUNDS):
        for k, (cs, groups) in versions.items():
            m.height_tex.use(0)
            m.bounds_tex.bind_to_image(1, read=False, write=True)
            q = ctx.query(time=True)
            with q:
                cs.run(*groups)
            ctx.memory_barrier()
            ctx.finish()
            if r == 0:
                data = m.bounds_tex.read()
                ref = data if k == "tree" else ref
                same[k] = data == ref
            if r >= WARM_ROUNDS:
                times[k].append(q.elapsed / 1e6)
    return times, same


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("out")
    p.add_argument("--only", default=None, help="comma-separated version names (default: every one)")
    p.add_argument("--resolutions", default="1024,2048,4096")
    p.add_argument("--rounds", type=int, default=40)
    a = p.parse_args(argv)
    ctx = get_context(430)
    info = renderer_info(ctx)
    print(info)
    variants = version_sources(set(a.only.split(",")) if a.only else None)
    rows = []
    for n in int_list(a.resolutions, "--resolutions", minimum=8):
        scene = bench_scene(n)
        for bounds in ("refract", "interval"):
            m = REGISTRY["two-pass-fused"](ctx, n, MethodParams(radius=3, options=fused.FusedOptions(
                form="scatter", region="culled", bounds=bounds)))
            m.set_scene(scene)
            m.upload(scene.heights())
            versions = compiled_versions(ctx, m, scene, variants)
            before = machine_state()
            times, same = time_versions(ctx, m, versions, a.rounds)
            after = machine_state()
            clocks = {f"{k}_{end}": state.get(k, "") for end, state in (("start", before), ("end", after))
                      for k in ("gpu_sm_mhz", "gpu_throttle")}
            tree_ms = float(np.median(times["tree"]))
            for k, t in times.items():
                q1, med, q3 = np.percentile(t, [25, 50, 75])
                rows.append({"resolution": n, "bounds": bounds, "variant": k, "median_ms": round(float(med), 5),
                             "q25_ms": round(float(q1), 5), "q75_ms": round(float(q3), 5), "frames": len(t),
                             "ratio_to_tree": round(float(med) / tree_ms, 3) if tree_ms > 0 else "",
                             "same_bounds": same[k], "renderer": info["renderer"], **clocks})
                print(" ".join(str(rows[-1][c]) for c in ("resolution", "bounds", "variant", "median_ms", "ratio_to_tree", "same_bounds")))
            for k, (cs, _) in versions.items():
                if k != "tree":
                    cs.release()
            m.release()
    with open(a.out, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
