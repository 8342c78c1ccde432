"""``caustics compare MAP.exr REFERENCE.exr [--mask-from FILE] [--diff DIFF.exr|DIFF.png]``.

Prints the metrics of :func:`caustics.metrics.compare_maps` as one JSON object.
The maps must have the same size and, where both headers carry a ``scene_id``
(CONTRACT.md's scene identity), the same scene; maps from other tools, without
our header, compare fine.  ``--diff`` writes the signed difference ``map - reference``:
an EXR (channel ``Y``, same orientation as caustic maps) or a PNG (a diverging
colour map, symmetric about 0 at +-max|map - reference|, seen from above).  Bad
input exits 2 with one line, before anything is written.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .errors import InputError
from .exr import CausticMap, read_exr, write_exr
from .metrics import compare_maps, difference

DIFF_SUFFIXES = (".exr", ".png")
PNG_COLORMAP = "RdBu_r"


def add_arguments(p):
    p.add_argument("map", help="the method's caustic map (OpenEXR, channel Y)")
    p.add_argument("reference", help="the reference map (OpenEXR, channel Y, optional Y_stderr)")
    p.add_argument("--mask-from", metavar="FILE",
                   help="choose the brightest/dimmest 5%% of pixels from this map (e.g. a noise-free reference) "
                        "instead of REFERENCE")
    p.add_argument("--diff", metavar="DIFF", help="write the signed difference map - reference (.exr or .png)")


def _check_same(a: CausticMap, a_name: str, b: CausticMap, b_name: str) -> None:
    if a.Y.shape != b.Y.shape:
        raise InputError(f"'{a_name}' is {a.Y.shape[0]}x{a.Y.shape[1]} but '{b_name}' is "
                         f"{b.Y.shape[0]}x{b.Y.shape[1]}: maps must have the same size")
    ia, ib = a.attributes.get("scene_id"), b.attributes.get("scene_id")
    if ia is not None and ib is not None and ia != ib:
        raise InputError(f"'{a_name}' and '{b_name}' are of different scenes (scene_id {ia[:12]}... vs {ib[:12]}...)")


def write_diff_png(path: Path, d: np.ndarray) -> None:
    """The difference as a PNG seen from above (file row 0 is y = size), atomically."""
    import matplotlib
    import matplotlib.image
    scale = float(np.max(np.abs(d))) or 1.0
    cmap = matplotlib.colormaps[PNG_COLORMAP]
    rgba = cmap(0.5 + 0.5 * d[::-1, :] / scale)
    from .outputs import atomic_path
    with atomic_path(path, suffix=".png") as tmp:
        matplotlib.image.imsave(tmp, rgba, format="png",
                                metadata={"Description": f"map - reference, {PNG_COLORMAP} at +-{scale:.6g} (E_perp)"})


def run(args) -> int:
    diff_path = Path(args.diff) if args.diff else None
    if args.diff is not None:
        from .outputs import check_output_file
        check_output_file(args.diff, [("map", args.map), ("reference", args.reference),
                                      ("--mask-from map", args.mask_from)], label="--diff")
    if diff_path is not None and diff_path.suffix.lower() not in DIFF_SUFFIXES:
        raise InputError(f"--diff: '{args.diff}' must end in .exr or .png")
    mp = read_exr(args.map)
    ref = read_exr(args.reference)
    _check_same(mp, args.map, ref, args.reference)
    mask = None
    if args.mask_from:
        mask = read_exr(args.mask_from)
        _check_same(mask, args.mask_from, ref, args.reference)
    result = {"map": args.map, "reference": args.reference}
    result.update(compare_maps(mp.Y, ref.Y, r_stderr=ref.channels.get("Y_stderr"),
                               mask=None if mask is None else mask.Y,
                               mask_source=args.mask_from or "reference"))
    sid = ref.attributes.get("scene_id") or mp.attributes.get("scene_id")
    if sid:
        result["scene_id"] = sid
    text = json.dumps(result, allow_nan=False)
    if diff_path is not None:
        d = difference(mp.Y, ref.Y)
        if diff_path.suffix.lower() == ".exr":
            attrs = {"method": "difference", "difference": "map - reference",
                     "difference_of": {"map": args.map, "reference": args.reference}}
            if sid:
                attrs["scene_id"] = sid
            write_exr(diff_path, {"Y": d}, attrs)
        else:
            write_diff_png(diff_path, d)
    print(text)
    return 0
