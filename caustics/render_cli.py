"""``caustics render SCENE.toml --radius R --out MAP.exr [--method NAME] [method options]``.

The common flags read their defaults and help from
:class:`caustics.methods.options.RenderOptions`; every known method's own options
(its ``Options`` dataclass) are flags too, grouped by method, parsed and checked by
the method chosen.  A method given as ``package.module:Class`` brings its options
along: they are read from the rest of the command line once its class is imported.
"""
from __future__ import annotations

import argparse
import math

from .errors import InputError
from .exr import write_exr
from .gl import GLUnavailable
from .methods import DEFAULTS, RenderOptions, method_names, resolve_method
from .methods.options import add_option_flags, build_options, field_doc, format_bytes, option_fields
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
    doc = lambda name: field_doc(RenderOptions, name)  # noqa: E731
    weights = next(f.choices for f in option_fields(RenderOptions) if f.name == "weight")
    p.add_argument("scene", help="scene file (TOML, see CONTRACT.md)")
    p.add_argument("--radius", "-R", default=str(DEFAULTS.radius), help=f"{doc('radius')} (default {DEFAULTS.radius})")
    p.add_argument("--out", "-o", required=True, help="caustic map to write (OpenEXR, channel Y)")
    p.add_argument("--method", default=DEFAULTS.method,
                   help=f"{doc('method')}: {', '.join(method_names())} (default {DEFAULTS.method})")
    p.add_argument("--weight", default=DEFAULTS.weight, choices=weights, help=f"{doc('weight')} (default {DEFAULTS.weight})")
    p.add_argument("--repeats", type=int, default=10, help="timed frames after one warm-up frame (default 10)")
    p.add_argument("--memory-budget", default=format_bytes(DEFAULTS.memory_budget),
                   help=f"{doc('memory_budget')} (default {format_bytes(DEFAULTS.memory_budget)})")
    p.add_argument("--energy-fraction", type=float, default=DEFAULTS.energy_fraction,
                   help=f"{doc('energy_fraction')} (default {DEFAULTS.energy_fraction})")
    for name in method_names():
        try:
            cls = resolve_method(name)
        except InputError:
            continue   # an installed method that does not load is refused when it is asked for
        add_option_flags(p, cls.Options, f"options of {name}")
    p.set_defaults(_takes_method_options=True)


class _OptionsParser(argparse.ArgumentParser):
    def error(self, message):
        raise InputError(message)


def method_options(cls, args, extra: list[str]):
    """The chosen method's options from the flags given (its ``Options``, checked once); a flag of
    another method, or one nobody knows, is InputError."""
    own = {f.name for f in option_fields(cls.Options)}
    given = {k[len("option_"):]: v for k, v in vars(args).items() if k.startswith("option_")}
    if extra:   # e.g. a package.module:Class method's own flags
        op = _OptionsParser(prog=f"caustics render --method {cls.name}", add_help=False)
        add_option_flags(op, cls.Options, cls.name)
        ns, rest = op.parse_known_args(extra)
        if rest:
            raise InputError(f"unrecognized arguments: {' '.join(rest)}")
        given.update({k[len("option_"):]: v for k, v in vars(ns).items() if k.startswith("option_")})
    for name in given:
        if name not in own:
            raise InputError(f"--{name.replace('_', '-')}: not an option of {cls.name} "
                             f"(its options: {', '.join('--' + o.replace('_', '-') for o in sorted(own)) or 'none'})")
    return build_options(cls.Options, given, label=lambda name: "--" + name.replace("_", "-"), text=True)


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
    cls = resolve_method(args.method)
    options = method_options(cls, args, getattr(args, "_extra", []))
    MethodParams(radius=0 if radius == "auto" else radius, weight=args.weight, memory_budget=budget).validate()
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
                     repeats=args.repeats, memory_budget=budget, options=options)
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
