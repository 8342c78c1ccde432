"""``caustics render SCENE.toml --radius R --out MAP.exr``."""
from __future__ import annotations

import math

from .errors import InputError
from .exr import write_exr
from .gl import GLUnavailable
from .methods import DEFAULT_MEMORY_BUDGET, METHOD_NAMES
from .provenance import map_attributes
from .render import render
from .scene import load_scene


def parse_bytes(text, label: str = "--memory-budget") -> int:
    """'4GiB', '512MiB', '1e9' -> bytes; anything else (a word, inf, nan, <= 0) is InputError."""
    if isinstance(text, bool) or not isinstance(text, (str, int, float)):
        raise InputError(f"{label}: expected a size such as '4GiB', got {text!r}")
    t = str(text).strip()
    units = {"kib": 2**10, "mib": 2**20, "gib": 2**30, "tib": 2**40, "kb": 1e3, "mb": 1e6, "gb": 1e9, "b": 1}
    for u, f in units.items():
        if t.lower().endswith(u):
            num = t[: -len(u)]
            break
    else:
        num, f = t, 1
    try:
        x = float(num) * f
    except ValueError:
        raise InputError(f"{label}: cannot read '{text}' (examples: 4GiB, 512MiB)")
    if not math.isfinite(x):
        raise InputError(f"{label}: must be a finite size, got '{text}'")
    if x > 2**60:
        raise InputError(f"{label}: '{text}' is more memory than any machine has (at most 1 EiB)")
    v = int(x)
    if v <= 0:
        raise InputError(f"{label}: must be > 0, got '{text}'")
    return v


def parse_radius(text: str):
    if text == "auto":
        return "auto"
    try:
        r = int(text)
    except ValueError:
        raise InputError(f"--radius: expected an integer or 'auto', got '{text}'")
    if r < 0:
        raise InputError(f"--radius: must be >= 0, got {r}")
    return r


def add_arguments(p):
    p.add_argument("scene", help="scene file (TOML, see CONTRACT.md)")
    p.add_argument("--radius", "-R", default="7", help="search radius R in pixels (N = 2R+1), or 'auto' (default 7)")
    p.add_argument("--out", "-o", required=True, help="caustic map to write (OpenEXR, channel Y)")
    p.add_argument("--method", default="two-pass", choices=METHOD_NAMES, help="real-time method (default two-pass)")
    p.add_argument("--weight", default="physical", choices=("physical", "unit"),
                   help="beam weight: physical = T * (-l.N), unit = the talk's equal beams (default physical)")
    p.add_argument("--repeats", type=int, default=10, help="timed frames after one warm-up frame (default 10)")
    p.add_argument("--memory-budget", default="4GiB", help="largest GPU memory the method may allocate (default 4GiB)")
    p.add_argument("--energy-fraction", type=float, default=0.99,
                   help="with --radius auto: fraction of the energy the chosen R must capture (default 0.99)")
    p.add_argument("--mesh-grid", type=int, default=4, metavar="K",
                   help="mesh-warp: surface grid cells per texel edge, 1..64 (default 4)")
    p.add_argument("--fold", default="add", choices=("add", "overwrite"),
                   help="mesh-warp: where the refracted grid folds, add the triangles' light (default) "
                        "or let the last one drawn overwrite (WebGL Water, HDRP)")
    p.add_argument("--mesh-surface", default="spline", choices=("spline", "catmull-rom"),
                   help="mesh-warp: height field between texels, the C2 bicubic spline (default) or C1 Catmull-Rom")
    p.add_argument("--coverage", default="exact", choices=("exact", "pixel-centre"),
                   help="mesh-warp: each triangle adds light x its overlap with a pixel (default; OpenGL 4.3) "
                        "or the rasteriser's pixel-centre coverage")
    p.add_argument("--max-gain", type=float, default=None, metavar="G",
                   help="mesh-warp: clamp the area ratio (area before / after) at G >= 1, as WebGL Water and HDRP "
                        "do (default: no clamp)")


def run(args) -> int:
    from .gl import egl_device_from_env
    from .methods import MethodParams
    from .outputs import check_output_file

    check_output_file(args.out, [("scene file", args.scene)])
    radius = parse_radius(args.radius)
    budget = parse_bytes(args.memory_budget)
    if args.repeats < 1:
        raise InputError(f"--repeats: must be >= 1, got {args.repeats}")
    if not 0 < args.energy_fraction <= 1:
        raise InputError(f"--energy-fraction: must be in (0, 1], got {args.energy_fraction}")
    MethodParams(radius=0 if radius == "auto" else radius, weight=args.weight, memory_budget=budget,
                 mesh_grid=args.mesh_grid, fold=args.fold, mesh_surface=args.mesh_surface).validate()
    egl_device_from_env()
    scene = load_scene(args.scene)
    if scene.heightmap_source is not None:
        check_output_file(args.out, [("scene's height map", scene.heightmap_source)])
    auto = None
    if radius == "auto":
        from .auto_radius import auto_radius
        auto = auto_radius(scene, fraction=args.energy_fraction, weight=args.weight, memory_budget=budget,
                           method=args.method)
        radius = auto["radius"]
    try:
        res = render(scene, method=args.method, radius=radius, weight=args.weight,
                     repeats=args.repeats, memory_budget=budget, mesh_grid=args.mesh_grid, fold=args.fold,
                     mesh_surface=args.mesh_surface, coverage=args.coverage, max_gain=args.max_gain)
    except GLUnavailable as e:
        raise InputError(str(e))
    attrs = map_attributes(scene, res.attributes())
    if auto is not None:
        attrs["auto_radius"] = auto
    write_exr(args.out, {"Y": res.map}, attrs)
    r = res.renderer
    extra = "".join(f" {k}={v}" for k, v in res.params.items() if k not in ("radius", "weight"))
    print(f"{res.method} R={radius} weight={args.weight}{extra} {scene.resolution}^2 on {r['renderer']} "
          f"({r['gl_version']}); clock: {res.clock}" + (f"; CPU {r['cpu']}, LP_NUM_THREADS={r['lp_num_threads']}" if r.get("software") else ""))
    for name, t in res.timings.items():
        print(f"  {name:8s} median {t['median_ms']:9.3f} ms  [min {t['min_ms']:.3f}, max {t['max_ms']:.3f}, n={t['repeats']}]")
    print(f"  frame    median {res.frame_ms:9.3f} ms")
    print(f"  largest displacement {res.largest_displacement:.2f} px; texels facing away from the sun: {res.facing_away}")
    print(f"wrote {args.out}")
    return 0
