"""GPU time per frame for methods x resolutions x radii, each beside its roofline (``python -m experiments.benchmark``).

Writes a CSV, one row per method and cell (resolution, R).

Timing.  For each resolution the frames of every method at every R are interleaved
(one frame of each in turn, after one untimed warm-up frame each), so load from other
processes on a shared machine, and a GPU's clock changes, fall on all of them alike,
across methods and across R; the roofline kernels (:mod:`caustics.methods.roofline`)
take their turn in the same rounds.  Each timed frame follows ``--lead-frames`` (default 1)
untimed frames of its own, finished, so that it starts from the state its own frames leave,
not the one the entry before it in the round leaves: a frame is then timed as it would run
frame after frame.  (Without the lead, on an H100 at 4096^2 a configuration read 7% faster
right after two-pass-compute than the identical one after it, and 10% faster than alone in
its rounds: reports/benchmarks/session14/.)  At least ``--min-frames`` rounds; then rounds go
on, for the entries not yet stable, until the 95% interval of each one's median frame
time (``1.58 IQR / sqrt(n)``, the notch of a box plot) is within ``--target-spread`` of
the median, or until the resolution has run ``--budget-s`` seconds or ``--max-frames``
rounds (``converged`` says which).
``frame_ms`` is the median over frames of the frame's total; ``frame_iqr_ms``,
``frame_min_ms`` and ``frame_median_ci`` (relative half-width) its spread;
``vs_two_pass_compute`` the median over rounds of the frame's time over two-pass-compute's
frame of the same round (paired, so robust to load that drifts during a cell);
``<pass>_median_ms`` / ``<pass>_iqr_ms`` per pass.  Clocks: ``clock`` (the timer:
``GL_TIME_ELAPSED`` query on a GPU driver, wall clock around ``ctx.finish()`` on
llvmpipe), the 1-minute load average at the start and end of the rounds, the CPU's
mean MHz, and on an NVIDIA GPU its SM and memory clocks, temperature, power and
throttle reasons (``nvidia-smi``) at both ends; on a GPU the rounds start after half a
second of untimed FMA work, so nothing is timed at idle clocks.  Methods on which R has no effect
(scatter, mesh-warp) are timed in the first R of a resolution and listed under
every R (``radius_applies`` false).  A cell a method refuses (memory budget, GL
version, shared memory) is a row with ``status`` saying why.

Roofline.  ``bytes_min`` is what a frame must move: the height texture in and the
map out, ``8 n^2`` bytes for every method (beams, partial sums and other
intermediates are the method's choice, not a need).  ``flops`` is the method's own
arithmetic (:func:`arithmetic_slots`): every FP32 arithmetic instruction (add, mul,
fma, min/max, floor, conversion) costs one multiply-add issue slot and counts as
2 flops, so ``flops / fma_gflops`` is the time to issue them at the measured FMA
rate; integer index arithmetic, texture fetches and loop control are not counted.
``bandwidth_gbs`` and ``fma_gflops`` are the device's, measured in the same rounds
(copy and FMA kernels of our own, same clock), and ::

    roofline_ms = max(bytes_min / bandwidth, flops / fma rate)
    x_roofline  = frame_ms / roofline_ms           (roofline_limit: which term is larger)

``roofline_dispatch_ms`` is the time of an empty compute dispatch in the same rounds: a frame
of k dispatches cannot take less than about k times that, however few its bytes and flops
(not folded into ``roofline_ms``, so that the roofline stays the device's rates); ``floor_ms =
max(roofline_ms, passes x roofline_dispatch_ms)`` folds it in (``passes``: the frame's timed
dispatches) and ``x_floor = frame_ms / floor_ms`` says how far a method is from what any frame of
that many dispatches can reach here.

FP32 instruction slots per pixel (``N = 2R + 1``; ``P = 60``, the pre-pass's
refraction: central slope 4, normalise 7, Snell 19, hit 8, Fresnel 13, weight 6,
selects 3; hand count of ``optics.glsl``):

==============================  ==================================================
method                          slots per pixel
==============================  ==================================================
two-pass, two-pass-compute      ``P + 13 N + N``.  Pass 1: per window texel ax
                                (3), weight x ax (1), test (1); the receiving-row
                                loop (4 per row: sub, 1 -, max, fma) runs only for
                                texels whose x-tent reaches the pixel, 2 per row on
                                average (each beam's tent covers 2 columns), so
                                ``5 N + 2 * 4 N``.  Pass 2: N adds.
two-pass-fused                  ``P + 9 N + 20 + S``: per window texel ax, w, test
                                (5), clamp, floor, conversion (4); 2 taps of 5 for the
                                ~2 texels per row that reach the pixel; Pass 2 the
                                sum of S slab accumulators.  The tile's halo
                                (Pass 1 redone for 2R rows per tile) is overhead,
                                not need: not counted.
two-pass-fused, scatter and     ``P + 28``: per texel clamp (4), floor (2), fraction
texel forms                     f = d - floor(d) (2), conversion (2); the four tents
                                as 1 - f and f, each admitted by the window (two
                                1 -, four selects: 6); the early out's two sums (2);
                                weight x ax (2); four products (4) and their atomic
                                adds (4); its three compares are not counted, as P's
                                are not.  Its refraction is the pre-pass's P.  The
                                halo (``((T + 2R) / T)^2`` texels per pixel) not
                                counted.  (Until session 13: ``P + 46``, the taps
                                as the texel form still computes them, max(0, 1 -
                                |t - x + d|), each from its own conversion, add, abs,
                                1 - and max; the two are equal (t - x + d is f or
                                f - 1), so the fewer slots are the method's need.)
naive-gather(-compute)          ``P + 8 N^2 + N``: per window texel ax (3), w (1),
                                ay (3), fma (1), no early out.
two-pass-footprint(-compute)    ``P + 30 + 30 N``: five-point slopes and the widths
                                pass (~30); Pass 1 per texel the x box (11), per
                                receiving row the y box (9) for ~2 texels per row;
                                Pass 2 N adds.
two-pass-footprint-fused        ``P + 30 + 66``: slopes and widths (~30); per texel
                                ~2 columns of its box (x box 11 each), each with
                                ~2 rows (y box 9, product and atomic add: 11).
                                With ``refract tile`` each group also refracts a
                                2-texel border (1.56x the refractions): overhead,
                                not need, so not counted (as the scatter form's halo).
scatter                         ``P + 57``: vertex 12, 4 fragments x 10, 4 blend
                                adds, resolve 1.
scatter-compute                 ``P + 22``: the fused scatter form's products
                                without its window (no selects, no early out's sums);
                                the shader still takes 46 (the taps as above).
mesh-warp (grid K)              ``~124 + 150 K^2``: spline or Catmull-Rom surface
                                data ~124 per texel; per lattice vertex (K^2 per
                                texel) bicubic Hermite ~70, refraction ~56, two
                                triangles' area ratio and weight ~24.  Approximate.
==============================  ==================================================

With an OpenGL 4.3 context it also times each method's bytes-moving bound
(:mod:`caustics.methods.bound`: compute passes that only read and write as many
bytes as the method's passes, on the same clock): ``bound_ms`` and ``x_bound`` =
``frame_ms / bound_ms``.  ``reference_implementation`` marks the paper's own form
(the fragment-shader two-pass).  Each method's own options (its ``Options`` fields as flags:
mesh-warp's ``--mesh-grid``, ``--coverage``, ``--fold``, ``--mesh-surface``, ``--max-gain``;
two-pass-fused's ``--form``, ``--accumulator``, ``--stage-heights``, ``--fetch``, ``--tile``) take
comma-separated lists: every valid combination of a method's own lists is timed, interleaved with
the rest of the cell, one row each (the options in columns by their names); an invalid combination
is left out with a note, and a flag none of the methods has is an error.
"""
from __future__ import annotations

import argparse
import csv
import dataclasses
import itertools
import math
import os
import shutil
import subprocess
import sys
import time

import numpy as np

from caustics.errors import InputError
from caustics.gl import PassTimer, get_context, renderer_info
from caustics.methods import METHOD_NAMES, REGISTRY, MethodParams
from caustics.methods.options import build_options, option_fields, parse_text
from caustics.provenance import code_revision
from caustics.scene import scene_from_dict

PREPASS_SLOTS = 60
# A texel's four products as tents 1 - f and f (the module docstring's table): with the window's admission and the
# early out (two-pass-fused's scatter and texel forms), and without (scatter-compute).
FUSED_PRODUCT_SLOTS = 28
SCATTER_PRODUCT_SLOTS = 22


def bench_scene(resolution: int):
    return scene_from_dict({"surface": {"size": 1.0, "resolution": resolution, "depth": 0.5, "ior": 1.333,
                                        "waves": [{"amplitude": 0.003, "cycles": [3, 0]},
                                                  {"amplitude": 0.002, "cycles": [1, 4], "phase": 0.4}]},
                            "light": {"zenith": 20.0, "azimuth": 30.0}})


def int_list(text: str, flag: str, minimum: int | None = None) -> list[int]:
    """A comma-separated list of integers (>= ``minimum`` where given) given to ``--flag``, or a one-line
    InputError."""
    try:
        values = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise InputError(f"--{flag}: expected comma-separated integers, got '{text}'") from None
    if not values or (minimum is not None and min(values) < minimum):
        raise InputError(f"--{flag}: expected integers{f' >= {minimum}' if minimum is not None else ''}, got '{text}'")
    return values


# ------------------------------------------------------------------ roofline accounting
def bytes_min(resolution: int) -> int:
    """Bytes a frame must move: the R32F heights in and the R32F map out."""
    return 8 * resolution * resolution


def arithmetic_slots(method: str, resolution: int, radius: int, mesh_grid: int = 4, slabs: int = 1,
                     form: str = "rows") -> float:
    """FP32 instruction slots per frame of ``method`` (the module docstring's table)."""
    N, P = 2 * radius + 1, PREPASS_SLOTS
    if method == "two-pass-fused" and form in ("scatter", "texel"):
        return float(P + FUSED_PRODUCT_SLOTS) * resolution * resolution
    per_pixel = {
        "two-pass": P + 14 * N,
        "two-pass-compute": P + 14 * N,
        "two-pass-fused": P + 9 * N + 20 + slabs,
        "naive-gather": P + 8 * N * N + N,
        "naive-gather-compute": P + 8 * N * N + N,
        "two-pass-footprint": P + 30 + 30 * N,
        "two-pass-footprint-compute": P + 30 + 30 * N,
        "two-pass-footprint-fused": P + 30 + 66,
        "scatter": P + 57,
        "scatter-compute": P + SCATTER_PRODUCT_SLOTS,
        "mesh-warp": 124 + 150 * mesh_grid ** 2,
    }
    if method not in per_pixel:
        raise KeyError(f"no arithmetic count for method '{method}': add it to experiments/benchmark.py's table")
    return float(per_pixel[method]) * resolution * resolution


def method_flops(m) -> float:
    """``flops`` of an allocated method (2 per instruction slot)."""
    tile = getattr(m, "tile", None)
    return 2.0 * arithmetic_slots(m.name, m.n, m.params.radius, mesh_grid=getattr(m.options, "mesh_grid", 4),
                                  slabs=getattr(tile, "s", 1), form=getattr(tile, "form", "rows"))


def roofline(frame_ms: float, nbytes: float, flops: float, bandwidth_gbs: float, fma_gflops: float) -> dict:
    """``roofline_ms = max(bytes / bandwidth, flops / fma rate)`` and ``x_roofline = frame_ms / roofline_ms``."""
    t_bytes = nbytes / (bandwidth_gbs * 1e9) * 1e3
    t_flops = flops / (fma_gflops * 1e9) * 1e3
    r = max(t_bytes, t_flops)
    return {"roofline_ms": r, "x_roofline": frame_ms / r if r > 0 else math.nan,
            "roofline_bytes_ms": t_bytes, "roofline_flops_ms": t_flops,
            "roofline_limit": "bandwidth" if t_bytes >= t_flops else "arithmetic"}


def roofline_columns(frame_ms: float, nbytes: float, flops: float, bandwidth_gbs: float, fma_gflops: float,
                     passes: int, dispatch_ms: float) -> dict:
    """A row's roofline and dispatch-floor columns as the benchmark writes them (floats to 5 decimals)."""
    rl = roofline(frame_ms, nbytes, flops, bandwidth_gbs, fma_gflops)
    rl.update(dispatch_floor(frame_ms, rl["roofline_ms"], passes, dispatch_ms))
    return {k: (round(v, 5) if isinstance(v, float) else v) for k, v in rl.items()}


def config_form(method_config: str) -> tuple[str, int]:
    """two-pass-fused's form and slab count from a row's ``method_config`` ("tile scatter 64x32 ...", "tile texel
    32x16 shared", "tile 32x64x4"): what :func:`method_flops` reads from the allocated method's tile."""
    words = str(method_config).split()
    if len(words) >= 2 and words[0] == "tile" and words[1] in ("scatter", "texel"):
        return words[1], 1
    if len(words) >= 2 and words[0] == "tile" and words[1].count("x") == 2:
        return "rows", int(words[1].split("x")[2])
    return "rows", 1


def dispatch_floor(frame_ms: float, roofline_ms: float, passes: int, dispatch_ms: float) -> dict:
    """``floor_ms = max(roofline_ms, passes x dispatch_ms)``: what a frame of ``passes`` timed dispatches can
    reach on this device, and ``x_floor = frame_ms / floor_ms`` (equal to ``x_roofline`` wherever the bytes
    or the flops outweigh the dispatches)."""
    floor = max(roofline_ms, passes * dispatch_ms)
    return {"passes": passes, "floor_ms": floor, "x_floor": frame_ms / floor if floor > 0 else math.nan}


# ------------------------------------------------------------------ clocks and load
def machine_state() -> dict:
    """Load average, CPU MHz, and an NVIDIA GPU's clocks where nvidia-smi answers."""
    d = {"load_avg_1m": round(os.getloadavg()[0], 2)}
    try:
        with open("/proc/cpuinfo") as f:
            mhz = [float(line.split(":")[1]) for line in f if line.startswith("cpu MHz")]
        if mhz:
            d["cpu_mhz"] = round(float(np.mean(mhz)), 0)
    except OSError:
        pass
    if shutil.which("nvidia-smi"):
        q = "clocks.sm,clocks.mem,clocks.max.sm,temperature.gpu,power.draw,clocks_throttle_reasons.active"
        gpu = os.environ.get("CUDA_VISIBLE_DEVICES", "0").split(",")[0] or "0"
        try:
            out = subprocess.run(["nvidia-smi", f"--query-gpu={q}", "--format=csv,noheader,nounits", "-i", gpu],
                                 capture_output=True, text=True, timeout=10).stdout.strip().splitlines()
            if out:
                vals = [v.strip() for v in out[0].split(",")]
                for k, v in zip(("gpu_sm_mhz", "gpu_mem_mhz", "gpu_max_sm_mhz", "gpu_temp_c", "gpu_power_w",
                                 "gpu_throttle"), vals):
                    d[k] = v
        except (OSError, subprocess.SubprocessError):
            pass
    return d


# ------------------------------------------------------------------ timing
def median_ci(samples) -> float:
    """Relative half-width of the ~95% interval of the median (box-plot notch, 1.58 IQR / sqrt(n))."""
    a = np.asarray(samples, dtype=float)
    if a.size < 2:
        return math.inf
    q1, med, q3 = np.percentile(a, [25, 50, 75])
    return float(1.58 * (q3 - q1) / math.sqrt(a.size) / med) if med > 0 else math.inf


class Timed:
    """One method (or the roofline kernels) in an interleaved cell: its timer and per-frame totals.

    ``lead``: untimed work run (and finished) right before each timed frame, its own frames
    (``--lead-frames``), so that each timed frame starts from the state its own last frame leaves
    (the GPU's L2 holding its map's writes, not another method's), whatever ran before it in the round.
    """

    def __init__(self, name, frame_fn, ctx, lead=None):
        self.name, self.frame_fn, self.lead, self.ctx = name, frame_fn, lead, ctx
        self.timer = PassTimer(ctx)
        self.totals: list[float] = []

    def run(self):
        if self.lead is not None:
            self.lead()
            self.ctx.finish()
        before = {k: len(v) for k, v in self.timer.samples.items()}
        self.frame_fn(self.timer)
        self.totals.append(sum(v[-1] for k, v in self.timer.samples.items() if len(v) > before.get(k, 0)))

    def summary(self) -> dict:
        return self.timer.summary(drop_first=False)


def interleave(entries: list[Timed], min_frames: int, max_frames: int, target: float, budget_s: float, log=None):
    """Rounds of one frame each until every entry is stable (see the module docstring) or the cap is hit."""
    t0 = time.perf_counter()
    rounds = 0
    active = list(entries)
    while active:
        for e in active:
            e.run()
        rounds += 1
        elapsed = time.perf_counter() - t0
        if rounds < min_frames:
            if budget_s and elapsed > budget_s and rounds >= 3:
                break
            continue
        active = [e for e in active if median_ci(e.totals) > target and len(e.totals) < max_frames]
        if budget_s and elapsed > budget_s:
            break
    if log:
        print(f"  {rounds} rounds in {time.perf_counter() - t0:.1f} s", file=log, flush=True)
    return {e.name: median_ci(e.totals) <= target for e in entries}


def spin_up(roof, seconds: float = 0.5) -> None:
    """Keep a GPU busy before a cell so it leaves its idle clocks first (the FMA kernel, untimed).

    A GPU left idle while the next cell's shaders compile drops to idle clocks, and short
    frames each followed by a blocking timer read-back may not bring it back up.
    """
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        roof.fma()
        roof.ctx.finish()


def lead_frames(frame, count: int):
    """``count`` untimed calls of ``frame`` (a Timed entry's lead), or None for none."""
    if count <= 0:
        return None

    def lead():
        for _ in range(count):
            frame()
    return lead


def method_frame(m):
    """One timed frame from the heights uploaded at allocation.  (Uploading them again every
    frame, untimed, left a GPU idle most of the wall time where frames are short: the 2048^2
    and 4096^2 cells of one H200 run fell to its 345 MHz idle clock mid-rounds.)"""
    def frame(timer):
        m.frame(timer)
    return frame


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--methods", default="two-pass", help=f"comma-separated, or 'all' ({', '.join(METHOD_NAMES)})")
    p.add_argument("--resolutions", default="256,512")
    p.add_argument("--radii", default="3,7,15")
    p.add_argument("--min-frames", type=int, default=20, help="timed frames per method at least (default 20)")
    p.add_argument("--max-frames", type=int, default=200, help="timed frames per method at most (default 200)")
    p.add_argument("--repeats", type=int, default=None, help="exactly this many timed frames per method (no adaptive stop)")
    p.add_argument("--lead-frames", type=int, default=1,
                   help="untimed frames of the same method right before each timed one (default 1: each frame timed from "
                        "the state its own last frame leaves, not the one the method before it in the round leaves)")
    p.add_argument("--target-spread", type=float, default=0.03,
                   help="stop adding frames once the median's 95%% interval is within this fraction (default 0.03)")
    add_option_list_flags(p)
    p.add_argument("--budget-s", type=float, default=120.0,
                   help="seconds of interleaved rounds per resolution at most (default 120; 0: no limit)")
    p.add_argument("--no-bound", action="store_true", help="skip the bytes-moving bound")
    p.add_argument("--no-roofline", action="store_true", help="skip the roofline kernels")
    p.add_argument("--out", default="-")
    a = p.parse_args(argv)
    if a.repeats is not None:
        a.min_frames = a.max_frames = a.repeats
    if a.min_frames < 1 or a.max_frames < a.min_frames or not a.target_spread > 0 or a.lead_frames < 0:
        p.error("--min-frames must be >= 1, --max-frames >= --min-frames, --target-spread > 0, --lead-frames >= 0")
    methods = list(METHOD_NAMES) if a.methods == "all" else a.methods.split(",")
    for m in methods:
        if m not in REGISTRY:
            p.error(f"unknown method '{m}' (known: {', '.join(METHOD_NAMES)})")
    try:
        radii, resolutions = int_list(a.radii, "radii"), int_list(a.resolutions, "resolutions")
    except InputError as e:
        p.error(str(e))
    ctx = get_context()
    info = {**renderer_info(ctx), "code_revision": code_revision()}
    bound = roof = None
    if not a.no_bound:
        from caustics.methods.bound import BytesBound
        try:
            bound = BytesBound(ctx)
        except InputError as e:
            print(f"no bytes-moving bound: {e}", file=sys.stderr)
    if not a.no_roofline:
        from caustics.methods.roofline import Roofline
        try:
            roof = Roofline(ctx)
        except InputError as e:
            print(f"no roofline: {e}", file=sys.stderr)
    try:
        variants = option_variants(methods, given_option_lists(a))
    except InputError as e:
        p.error(str(e))
    columns = [f.name for m in methods for f in option_fields(REGISTRY[m].Options)]
    columns = [c for i, c in enumerate(columns) if c not in columns[:i]]
    rows = []
    for n in resolutions:
        rows += time_resolution(ctx, info, n, methods, variants, radii, a, roof, bound, columns)
    fields = []
    for r in rows:
        fields += [k for k in r if k not in fields]
    f = sys.stdout if a.out == "-" else open(a.out, "w", newline="")
    w = csv.DictWriter(f, fieldnames=fields)
    w.writeheader()
    w.writerows(rows)
    if f is not sys.stdout:
        f.close()
    for obj in (bound, roof):
        if obj is not None:
            obj.release()


def add_option_list_flags(p) -> None:
    """A flag per option field of every registered method (``--mesh-grid``, ``--form``, ...), taking a
    comma-separated list; absent: the method's default."""
    seen = set()
    for name in METHOD_NAMES:
        for f in option_fields(REGISTRY[name].Options):
            if f.name in seen:
                continue
            seen.add(f.name)
            choices = f" ({' | '.join(str(c) for c in f.choices)})" if f.choices else ""
            p.add_argument(f.flag, dest=f"option_{f.name}", default=None, metavar="LIST",
                           help=f"{name}: {f.doc}{choices}; comma-separated (default {f.default})")


def given_option_lists(a) -> dict[str, list[str]]:
    """The option lists given on the command line, by field name."""
    return {k[len("option_"):]: [v.strip() for v in text.split(",")]
            for k, text in vars(a).items() if k.startswith("option_") and text is not None}


def option_variants(methods, lists: dict[str, list[str]]) -> dict[str, list[dict]]:
    """Each method's option combinations to time: the product of its own fields' lists (checked by its
    ``Options``: a bad value is InputError, a combination its ``check`` refuses is left out with a note);
    one combination, its defaults, for a method none of the lists reach.  A list that no method has is
    InputError."""
    own = {m: {f.name for f in option_fields(REGISTRY[m].Options)} for m in methods}
    stray = sorted(set(lists) - set().union(*own.values()))
    if stray:
        raise InputError(f"--{stray[0].replace('_', '-')}: not an option of {', '.join(methods)}")
    out = {}
    for m in methods:
        cls = REGISTRY[m]
        fields = {f.name: f for f in option_fields(cls.Options)}
        # Each value parsed on its own first: a typo is an error, not a left-out combination.
        parsed = {n: [parse_text(fields[n], v, f"--{n.replace('_', '-')}") for v in vs]
                  for n, vs in lists.items() if n in own[m]}
        out[m] = []
        for combo in itertools.product(*parsed.values()):
            values = dict(zip(parsed, combo))
            try:
                opts = build_options(cls.Options, values, label=lambda k: f"--{k.replace('_', '-')}")
            except InputError as e:
                print(f"{m} {values}: left out ({e})", file=sys.stderr)
                continue
            out[m].append(opts)
        if not out[m]:
            raise InputError(f"{m}: no valid combination of its options given")
        for n, vs in parsed.items():      # a value in no valid combination (a tile's typo, say) is an error too
            used = {getattr(o, n) for o in out[m]}
            for text, v in zip(lists[n], vs):
                if v not in used:
                    raise InputError(f"--{n.replace('_', '-')} {text}: in no valid combination of {m}'s options")
    return out


def time_resolution(ctx, info, n, methods, variants, radii, a, roof, bound, columns=()) -> list[dict]:
    """Every (method, R) of one resolution, frames interleaved in one set of rounds; one row each."""
    scene = bench_scene(n)
    h = scene.heights()
    cell, allocated, once = [], [], {}      # once: R-independent (method, options) -> its entry's index
    for R in radii:
        for method in methods:
            cls = REGISTRY[method]
            for options in variants.get(method, [cls.Options()]):
                key = (method, options)
                values = dataclasses.asdict(options)
                base = {"method": method, "resolution": n, "radius": R, "radius_applies": cls.uses_radius,
                        **{k: "" if values.get(k) is None else values.get(k, "") for k in columns},
                        "reference_implementation": bool(getattr(cls, "reference_implementation", False))}
                if not cls.uses_radius and key in once:
                    cell.append((base, None, None, once[key]))    # timed at the first R, listed here too
                    continue
                try:
                    m = cls(ctx, n, MethodParams(radius=R, options=options))
                except InputError as e:
                    msg = " ".join(str(e).split())
                    print(f"{method:28s} {n:5d}^2 R={R:3d}: refused: {msg}", file=sys.stderr)
                    cell.append(({**base, "status": f"refused: {msg}"}, None, None, None))
                    continue
                m.set_scene(scene)
                m.upload(h)
                m.frame()           # warm-up: shader compilation / JIT, first-touch allocation
                allocated.append(m)
                if not cls.uses_radius:
                    once[key] = len(cell)
                cell.append((base, Timed(f"{method}{values} R={R}", method_frame(m), ctx, lead_frames(m.frame, a.lead_frames)),
                             m, None))
    entries = [c[1] for c in cell if c[1] is not None]
    if roof is not None and entries:
        roof.reset()
        roof.frame()            # warm-up
        roof.reset()
        entries.append(Timed("roofline", lambda timer: roof.frame(timer), ctx, lead_frames(roof.run, a.lead_frames)))
    if roof is not None and entries and not info["software"]:
        spin_up(roof)
    state0 = machine_state()
    print(f"{n}^2: {len(entries)} interleaved | {state0}", file=sys.stderr, flush=True)
    converged = interleave(entries, a.min_frames, a.max_frames, a.target_spread, a.budget_s, log=sys.stderr) \
        if entries else {}
    state1 = machine_state()
    rates = {}
    if roof is not None and entries:
        rt = next(e for e in entries if e.name == "roofline").summary()
        copy_ms, fma_ms = rt["copy"]["median_ms"], rt["fma"]["median_ms"]
        rates = {"bandwidth_gbs": roof.bytes_moved / (copy_ms * 1e-3) / 1e9,
                 "fma_gflops": roof.fma_flops / (fma_ms * 1e-3) / 1e9,
                 "dispatch_ms": rt["dispatch"]["median_ms"],
                 "copy_ms": copy_ms, "copy_iqr_ms": rt["copy"]["iqr_ms"],
                 "fma_ms": fma_ms, "fma_iqr_ms": rt["fma"]["iqr_ms"]}
    paired = {c[0]["radius"]: c[1] for c in cell if c[1] is not None and c[0]["method"] == "two-pass-compute"}
    rows: list[dict] = []
    timed_rows: dict[int, dict] = {}
    for i, (base, timed, m, first) in enumerate(cell):
        if first is not None:
            rows.append({**timed_rows[first], "radius": base["radius"]})
            continue
        if timed is None:
            rows.append(base)
            continue
        row = {**base, **cell_row(m, timed, converged[timed.name], info, rates, bound, a.min_frames),
               **{f"{k}_start": v for k, v in state0.items()}, **{f"{k}_end": v for k, v in state1.items()},
               "interleaved_with": len(entries) - 1, "lead_frames": a.lead_frames}
        ref = paired.get(base["radius"])
        if ref is not None:
            k = min(len(timed.totals), len(ref.totals))
            row["vs_two_pass_compute"] = round(float(np.median(np.asarray(timed.totals[:k])
                                                               / np.asarray(ref.totals[:k]))), 4)
        timed_rows[i] = row
        rows.append(row)
        label = base["method"] + (f" ({row['method_config']})" if row.get("method_config") else "")
        print(f"{label:44s} {n:5d}^2 R={base['radius']:3d}: frame {row['frame_ms']:9.3f} ms "
              f"(n={row['repeats']}, IQR {row['frame_iqr_ms']:.3f}, ci {row['frame_median_ci']:.3f})"
              + (f" | roofline {row['roofline_ms']:.3f} ms x{row['x_roofline']:.1f} ({row['roofline_limit']})"
                 if "roofline_ms" in row else "")
              + (f" | vs compute {row['vs_two_pass_compute']:.2f}" if "vs_two_pass_compute" in row else "")
              + (f" | bound x{row['x_bound']:.1f}" if "x_bound" in row else ""), file=sys.stderr, flush=True)
    for m in allocated:
        m.release()
    return rows


def cell_row(m, timed: Timed, converged: bool, info: dict, rates: dict, bound, min_frames: int) -> dict:
    s = timed.summary()
    tot = np.asarray(timed.totals)
    q1, med, q3 = np.percentile(tot, [25, 50, 75])
    row = {"status": "ok", "frame_ms": round(float(med), 4), "frame_iqr_ms": round(float(q3 - q1), 4),
           "frame_min_ms": round(float(tot.min()), 4), "frame_median_ci": round(median_ci(tot), 4),
           "repeats": int(tot.size), "converged": converged, "clock": timed.timer.clock,
           "renderer": info["renderer"], "gl_version": info["gl_version"], "cpu": info.get("cpu", ""),
           "lp_num_threads": info.get("lp_num_threads", ""), "code_revision": info.get("code_revision", ""),
           "method_config": m.config}
    for name, t in s.items():
        row[f"{name}_median_ms"] = round(t["median_ms"], 4)
        row[f"{name}_iqr_ms"] = round(t["iqr_ms"], 4)
    traffic = m.traffic()
    row["read_mb"] = round(sum(t[1] for t in traffic) / 1e6, 3)
    row["write_mb"] = round(sum(t[2] for t in traffic) / 1e6, 3)
    row["bytes_min"] = bytes_min(m.n)
    row["flops"] = method_flops(m)
    if rates:
        row["bandwidth_gbs"] = round(rates["bandwidth_gbs"], 3)
        row["fma_gflops"] = round(rates["fma_gflops"], 3)
        for k in ("copy_ms", "copy_iqr_ms", "fma_ms", "fma_iqr_ms", "dispatch_ms"):
            row[f"roofline_{k}"] = round(rates[k], 5)
        row.update(roofline_columns(float(med), row["bytes_min"], row["flops"], rates["bandwidth_gbs"],
                                    rates["fma_gflops"], len(s), rates["dispatch_ms"]))
    if bound is not None:
        b = bound.time(traffic, repeats=max(3, min(min_frames, 10)))
        bms = sum(b["passes"].values())
        row["bound_ms"] = round(bms, 4)
        row["x_bound"] = round(float(med) / bms, 3) if bms > 0 else math.nan
        row["bound_clock"] = b["clock"]
        for name, v in b["passes"].items():
            row[f"bound_{name}_ms"] = round(v, 4)
    return row


if __name__ == "__main__":
    main()
