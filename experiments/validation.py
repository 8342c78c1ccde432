"""The checks that make a run's references trustworthy, written to ``RUN/validation.json``.

For every distinct reference of the run:
* energy conservation: its tile mean against the closed-form surface sum
  (:func:`caustics.optics.surface_tile_mean`), within 3 standard errors (t-test,
  :class:`caustics.stats.MeanTest`) and 0.5%;
* estimator agreement (Mitsuba references): per pixel against the noise-free
  stratified reference of the same scene (:class:`caustics.stats.PixelTest`, with a
  floor of 1% of the tile mean for the noise-free side's discretisation).
Once per run, flat water under the sweep's sun against ``cos(zenith) * T(zenith)``
(0.3% and 3 standard errors), rendered with the run's reference settings at 32^2.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from caustics import optics, stats
from caustics.exr import read_exr
from caustics.scene import scene_from_dict

from .references import reference_for
from .sweep import Sweep


def _entry(check, value, expected, tolerance, passed, detail, scope=""):
    return {"check": check, "scope": scope, "value": value, "expected": expected, "tolerance": tolerance,
            "passed": bool(passed), "detail": detail}


def validate_run(run_dir: Path, sweep: Sweep, cells) -> list[dict]:
    out = []
    spec = sweep.reference
    seen = set()
    for c in cells:
        key = c.reference_key(spec)
        path = run_dir / "references" / f"{key}.exr"
        if key in seen or not path.exists():
            continue
        seen.add(key)
        ref = read_exr(path)
        scope = f"reference {key} ({', '.join(f'{k}={v}' for k, v in c.values.items() if k not in ('radius', 'weight', 'method'))})"
        want = optics.surface_tile_mean(c.scene)
        got = float(np.mean(ref.Y))
        se = ref.channels.get("Y_stderr")
        if se is not None:
            dof = float(ref.attributes.get("stderr_dof", 15))
            t = stats.MeanTest(got, float(np.sqrt(np.sum(se ** 2))) / se.size, dof, want, rel_tolerance=5e-3)
            ok = t.run()
            out.append(_entry("energy conservation", got, want, "3 standard errors and 0.5%", ok, t.message, scope))
            nf = run_dir / "references" / f"{key}.noisefree.exr"
            if nf.exists():
                b = read_exr(nf).Y
                pt = stats.PixelTest(ref.Y, se, dof, b, stderr_floor=0.01 * want)
                ok = pt.run()
                out.append(_entry("estimator agreement (Mitsuba vs noise-free, per pixel)", pt.pass_rate,
                                  stats.PIXEL_SUCCESS_RATE, "stated pass rate", ok, pt.message, scope))
        else:
            rel = got / want - 1
            out.append(_entry("energy conservation", got, want, "1e-6 relative", abs(rel) <= 1e-6,
                              f"noise-free tile mean {got:.9g} vs closed form {want:.9g} ({rel:+.2e})", scope))
    base = sweep.base_scene
    light = base.get("light", {})
    flat = scene_from_dict({"surface": {"size": 1.0, "resolution": 32, "depth": float(base["surface"]["depth"]),
                                        "ior": float(base["surface"]["ior"])}, "light": dict(light)})
    want = optics.flat_irradiance(flat.light.zenith, flat.ior)
    r = reference_for(flat, spec)
    got = float(np.mean(r["mean"]))
    scope = f"flat water, zenith {flat.light.zenith:g}, azimuth {flat.light.azimuth:g}"
    if r.get("stderr") is not None:
        dof = float(r["attributes"].get("stderr_dof", 15))
        t = stats.MeanTest(got, float(np.sqrt(np.sum(r["stderr"] ** 2))) / r["stderr"].size, dof, want,
                           rel_tolerance=3e-3)
        out.append(_entry("flat water = cos(zenith) T(zenith)", got, want, "3 standard errors and 0.3%", t.run(),
                          t.message, scope))
    else:
        err = float(np.max(np.abs(r["mean"] - want)) / want)
        out.append(_entry("flat water = cos(zenith) T(zenith)", got, want, "1e-9 per pixel", err <= 1e-9,
                          f"largest pixel deviation {err:.2e}", scope))
    return out


def write_validation(run_dir: Path, sweep: Sweep, cells) -> list[dict]:
    from .runner import atomic_write_text
    entries = validate_run(run_dir, sweep, cells)
    atomic_write_text(run_dir / "validation.json", json.dumps(entries, indent=2, default=float))
    return entries
