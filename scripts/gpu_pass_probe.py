"""One pass of two-pass-fused's culled region timed in versions of its shader against the tree's.

``--pass bounds``: the bounds pass (two_pass_fused_bounds.comp.glsl), its versions the shader of commit 281fa32
(reports/benchmarks/bounds-probe-h100/base-281fa32.glsl) and that shader with one thing changed (``variants.toml``
beside it: what, and the text replaced), at R = 3 with each ``bounds``.  ``--pass scatter``: the culled scatter
dispatch (two_pass_fused_scatter.comp.glsl, the bounds computed first), its versions the tree's shader with one
cost taken out (reports/benchmarks/scatter-probe-h100/variants.toml: ablations, their maps wrong), at ``--radii``.
Each version's dispatch alone is timed with GL_TIME_ELAPSED (on a GPU: llvmpipe's queries read about zero for
compute), DISPATCHES_PER_SAMPLE of them back to back a sample, all versions interleaved round by round at each
resolution, after a second of the tree's dispatches to bring the clocks up, the GPU's clocks recorded at both ends; each version's output is compared with the
tree's on the same driver (the bounds byte for byte, the map to 1e-5 of its max).

Each bounds version gets the tree's defines for the GPU layout (an invocation a block's column); a version
whose name has ``staged`` also gets STAGE_BOUNDS (281fa32's staged heights), and ``texel`` (an invocation a
texel) 128 columns a group with its own group count.  The benchmark's scene.
Usage: python scripts/gpu_pass_probe.py OUT.csv [--pass bounds|scatter] [--resolutions 1024,4096]
       [--radii 3,7] [--rounds 40] [--only slide,empty]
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
from caustics.provenance import code_revision                # noqa: E402
from experiments.benchmark import bench_scene, int_list, machine_state      # noqa: E402

BENCHMARKS = Path(__file__).resolve().parents[1] / "reports/benchmarks"
SHADERS = Path(fused.__file__).parent / "shaders"
# Per pass: the shader file, the folder of its versions, the file they change (None: the tree's shader).
PASSES = {"bounds": ("two_pass_fused_bounds.comp.glsl", BENCHMARKS / "bounds-probe-h100", "base-281fa32.glsl"),
          "scatter": ("two_pass_fused_scatter.comp.glsl", BENCHMARKS / "scatter-probe-h100", None)}
WARM_ROUNDS = 3
SPIN_UP_S = 1.0
# Dispatches a timed sample (back to back, the pass's own barrier between them): one dispatch and a readback a
# sample left the GPU idle enough between samples that its SM clock sank to 345-915 MHz in calls 12.3, 12.5 and
# 12.6 at 4096^2 (the versions' times 2-3x their times at 1980 MHz in the benchmark).
DISPATCHES_PER_SAMPLE = 10
MAP_TOLERANCE = 1e-5


def version_sources(which: str, only: set[str] | None = None) -> dict[str, str]:
    """Each version's source: the base file (where the pass has one), and each ``variants.toml`` entry's
    replacements applied to the base."""
    name, folder, base_file = PASSES[which]
    base = (folder / base_file).read_text() if base_file else (SHADERS / name).read_text()
    sources = {Path(base_file).stem: base} if base_file else {}
    for version, entry in tomllib.loads((folder / "variants.toml").read_text()).items():
        text = base
        for old, new in entry["replace"]:
            if text.count(old) != 1:
                raise ValueError(f"{folder.name}/variants.toml [{version}]: a replaced text is not in "
                                 f"{base_file or name} exactly once")
            text = text.replace(old, new)
        sources[version] = text
    return {k: v for k, v in sources.items() if only is None or k in only}


def compiled_versions(ctx, m, scene, which: str, sources: dict) -> dict:
    """The tree's program of the pass and each version's, compiled with the pass's defines:
    name -> (program, groups)."""
    name = PASSES[which][0]
    if which == "bounds":
        versions = {"tree": (m.bounds_cs, m.bounds_groups)}
    else:
        versions = {"tree": (m.fused_cs, m.fused_groups)}
    for version, source in sources.items():
        if which == "bounds":
            # The GPU's layout on any renderer (llvmpipe's own tree is its serial layout: the same bounds).
            # The versions change the frozen base: a column an invocation, COLUMNS / B blocks and one row of them a group.
            base_row = fused.BOUNDS_LANES // fused.CULL_BLOCK
            defines, groups = m.bounds_defines(columns=True), (-(-m.bounds_blocks // base_row), m.bounds_blocks)
            if "staged" in version:
                defines["STAGE_BOUNDS"] = None
            if version == "texel":
                defines["COLUMNS"] = 128
                groups = (-(-m.n // 128), m.bounds_blocks, 1)
        else:
            defines, groups = dict(m.fused_shader[1]), m.fused_groups
        with tempfile.TemporaryDirectory() as d:
            Path(d, name).write_text(source)
            try:
                cs = ctx.compute_shader(shader_source(name, defines, (Path(d), *m.shader_dirs())))
            except Exception as e:   # a version this driver refuses: one line, the rest go on
                print(f"{version}: not compiled: {str(e).strip().splitlines()[-1][:200]}")
                continue
        if "u_centre" in cs:
            cs["u_centre"].value = m.centre
        if "u_frame" in cs:              # the frame whose tiles the bounds pass flagged (its last run)
            cs["u_frame"].value = m.frame_id
        m.set_optics_uniforms(cs, scene)
        versions[version] = (cs, groups)
    return versions


def run_version(m, which: str, cs, groups) -> None:
    """The method's own pass (its bindings, its barrier) with ``cs`` dispatched in place of its program."""
    attr, groups_attr, run = (("bounds_cs", "bounds_groups", m.bounds) if which == "bounds"
                              else ("fused_cs", "fused_groups", m.fused))
    keep = getattr(m, attr), getattr(m, groups_attr)
    setattr(m, attr, cs)
    setattr(m, groups_attr, groups)
    try:
        run()
    finally:
        setattr(m, attr, keep[0])
        setattr(m, groups_attr, keep[1])


def output_of(m, which: str):
    return m.bounds_tex.read() if which == "bounds" else m.read_map()


def same_output(which: str, got, ref) -> bool:
    if which == "bounds":
        return got == ref
    return bool(np.abs(got - ref).max() <= MAP_TOLERANCE * max(np.abs(ref).max(), 1e-30))


def time_versions(ctx, m, which: str, versions: dict, rounds: int) -> tuple[dict, dict]:
    """Each version's dispatch times (ms) over ``rounds`` interleaved rounds after the warm ones, and whether its
    output is the tree's."""
    times = {k: [] for k in versions}
    same, ref = {}, None
    # The clocks up first (in call 12.3 every version read 2-3x slow at one resolution, the clocks unrecorded).
    start = time.perf_counter()
    while time.perf_counter() - start < SPIN_UP_S:
        run_version(m, which, *versions["tree"])
        ctx.finish()
    out = m.bounds_tex if which == "bounds" else m.map_tex
    zeros = bytes(len(out.read()))
    for r in range(rounds + WARM_ROUNDS):
        for k, (cs, groups) in versions.items():
            if r == 0:
                out.write(zeros)      # what a version leaves unwritten reads as zeros, not as the last one's
            q = ctx.query(time=True)
            with q:
                for _ in range(1 if r == 0 else DISPATCHES_PER_SAMPLE):
                    run_version(m, which, cs, groups)
            ctx.finish()
            if r == 0:
                got = output_of(m, which)
                ref = got if k == "tree" else ref
                same[k] = same_output(which, got, ref)
            if r >= WARM_ROUNDS:
                times[k].append(q.elapsed / 1e6 / DISPATCHES_PER_SAMPLE)
    return times, same


def at_max_clock(state: dict) -> bool | str:
    """Whether the GPU's SM clock was within 5% of its maximum ("" where nvidia-smi gave none)."""
    try:
        return float(state["gpu_sm_mhz"]) >= 0.95 * float(state["gpu_max_sm_mhz"])
    except (KeyError, ValueError):
        return ""


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("out")
    p.add_argument("--pass", dest="which", choices=sorted(PASSES), default="bounds")
    p.add_argument("--only", default=None, help="comma-separated version names (default: every one)")
    p.add_argument("--resolutions", default="1024,2048,4096")
    p.add_argument("--radii", default="3", help="the scatter pass's radii (the bounds pass: R = 3)")
    p.add_argument("--rounds", type=int, default=40)
    a = p.parse_args(argv)
    ctx = get_context(430)
    info = renderer_info(ctx)
    print(info)
    sources = version_sources(a.which, set(a.only.split(",")) if a.only else None)
    cases = ([(3, b) for b in ("refract", "interval")] if a.which == "bounds"
             else [(r, "auto") for r in int_list(a.radii, "--radii", minimum=0)])
    rows = []
    for n in int_list(a.resolutions, "--resolutions", minimum=8):
        scene = bench_scene(n)
        for radius, bounds in cases:
            m = REGISTRY["two-pass-fused"](ctx, n, MethodParams(radius=radius, options=fused.FusedOptions(
                form="scatter", region="culled", bounds=bounds)))
            m.set_scene(scene)
            m.upload(scene.heights())
            m.bounds()
            versions = compiled_versions(ctx, m, scene, a.which, sources)
            before = machine_state()
            times, same = time_versions(ctx, m, a.which, versions, a.rounds)
            after = machine_state()
            clocks = {f"{k}_{end}": state.get(k, "") for end, state in (("start", before), ("end", after))
                      for k in ("gpu_sm_mhz", "gpu_throttle")}
            clocks["clocks_at_max"] = at_max_clock(before) and at_max_clock(after)
            if clocks["clocks_at_max"] is False:
                # Seen in calls 12.3 and 12.6: the SM clock at 345-510 MHz through one resolution's rounds (every
                # version 2-3x slow); such rows compare versions only with each other, never with other files.
                print(f"WARNING {n}^2 R={radius}: SM clock {before.get('gpu_sm_mhz')} -> {after.get('gpu_sm_mhz')} MHz,"
                      f" below its maximum {before.get('gpu_max_sm_mhz')}")
            tree_ms = float(np.median(times["tree"]))
            for k, t in times.items():
                q1, med, q3 = np.percentile(t, [25, 50, 75])
                rows.append({"pass": a.which, "resolution": n, "radius": radius, "bounds": m.tile.interval and "interval" or "refract",
                             "config": m.config, "variant": k, "median_ms": round(float(med), 5),
                             "q25_ms": round(float(q1), 5), "q75_ms": round(float(q3), 5), "frames": len(t),
                             "ratio_to_tree": round(float(med) / tree_ms, 3) if tree_ms > 0 else "",
                             "same_output": same[k], "renderer": info["renderer"], "code_revision": code_revision(),
                             **clocks})
                print(" ".join(str(rows[-1][c]) for c in ("resolution", "radius", "bounds", "variant", "median_ms",
                                                          "ratio_to_tree", "same_output")))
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
