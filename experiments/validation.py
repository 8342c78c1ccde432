"""The checks that make a run's references trustworthy, written to ``RUN/validation.json``.

For every distinct reference of the run:
* energy conservation: its tile mean against the closed-form surface sum
  (:func:`caustics.optics.surface_tile_mean`), within 3 standard errors (t-test,
  :class:`caustics.stats.MeanTest`) and 0.5%;
* agreement with the continuous surface (Mitsuba references): per pixel against the
  noise-free footprint reference of the same scene, converged to a quarter of the
  Mitsuba reference's own standard error (``{key}.noisefree.exr``, built with the
  reference; its remaining error estimate ``Y_error`` is added in quadrature).  It
  passes when the project's :class:`caustics.stats.PixelTest` passes and the fractions
  of pixels within 2 and 3 standard errors are at least 90% and 97% (the t-law with
  15 degrees of freedom predicts 94% and 99%).  This is the check that can catch an
  error both Mitsuba estimators share (a ray offset, the mesh): the noise-free
  reference shares no code with Mitsuba.  Where the scene is outside the model the
  noise-free map is not the physical answer and the check is reported as not made;
* noise-free references (``estimator = "stratified"`` runs): converged to
  :data:`experiments.references.NOISE_FREE_TOLERANCE` of the tile mean per pixel.

Every entry names its reference (``reference_key``); :func:`reference_status` turns
the failed ones into the ``reference_converged`` / ``reference_note`` columns of the
results table, so a cell whose reference failed is never shown as the method's error.
Once per run, flat water under the sweep's sun against ``cos(zenith) * T(zenith)``
(0.3% and 3 standard errors), rendered with the run's reference settings at 32^2.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from caustics import optics, stats
from caustics.exr import read_exr
from caustics.outputs import atomic_write_text
from caustics.scene import scene_from_dict

from .references import NOISE_FREE_TOLERANCE, reference_for
from .run_folder import mask_path, reference_path
from .sweep import Sweep


#: Fractions of pixels that must lie within 2 and 3 combined standard errors of the
#: noise-free reference (Student-t with 15 dof predicts 0.936 and 0.991).
COVERAGE_REQUIRED = {2.0: 0.90, 3.0: 0.97}


def _entry(check, value, expected, tolerance, passed, detail, scope="", key=None):
    return {"check": check, "scope": scope, "reference_key": key, "value": value, "expected": expected,
            "tolerance": tolerance, "passed": bool(passed), "detail": detail}


def agreement_entry(ref_Y, ref_se, dof, nf_Y, nf_error, nf_attrs: dict, scope: str = "", key=None) -> dict:
    """Per pixel, a Mitsuba reference against the converged noise-free one (see the module docstring)."""
    check = "agreement with the continuous surface (Mitsuba vs noise-free, per pixel)"
    validity = nf_attrs.get("validity")
    if isinstance(validity, str):
        validity = json.loads(validity)
    if validity and not validity.get("valid", True):
        return _entry(check, None, None, "not made", False,
                      "not checked: the scene is outside the model, so the noise-free map is not the physical "
                      "answer (" + "; ".join(validity.get("problems", [])) + ")", scope, key)
    err = np.zeros_like(ref_Y) if nf_error is None else np.where(np.isfinite(nf_error), nf_error, 0.0)
    pt = stats.PixelTest(ref_Y, ref_se, dof, nf_Y, se_b=err)
    ok = pt.run()
    se = np.sqrt(ref_se ** 2 + err ** 2)
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.abs(ref_Y - nf_Y) / np.where(se > 0, se, np.inf)
    cover = {k: float(np.mean(z < k)) for k in COVERAGE_REQUIRED}
    ok_cover = all(cover[k] >= v for k, v in COVERAGE_REQUIRED.items())
    conv = nf_attrs.get("convergence")
    if isinstance(conv, str):
        conv = json.loads(conv)
    conv_note = ""
    if conv is not None:
        last = conv["steps"][-1] if conv.get("steps") else {}
        conv_note = (f"; noise-free {'converged' if conv.get('converged') else 'NOT converged'} at s = "
                     f"{last.get('supersample', '?')} (its error estimate is in the standard errors)")
    detail = (f"{cover[2.0]:.1%} within 2 s.e., {cover[3.0]:.1%} within 3 (need 90%, 97%; t-law 94%, 99%); "
              + pt.message + conv_note)
    return {**_entry(check, cover[2.0], COVERAGE_REQUIRED[2.0], "PixelTest and 2/3 s.e. coverage",
                     ok and ok_cover, detail, scope, key), "coverage": cover}


def validate_run(run_dir: Path, sweep: Sweep, cells) -> list[dict]:
    out = []
    spec = sweep.reference
    seen = set()
    for c in cells:
        key = c.reference_key(spec)
        path = reference_path(run_dir, key)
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
            out.append(_entry("energy conservation", got, want, "3 standard errors and 0.5%", ok, t.message, scope, key))
            nf = mask_path(run_dir, key)
            if nf.exists():
                m = read_exr(nf)
                out.append(agreement_entry(ref.Y, se, dof, m.Y, m.channels.get("Y_error"), m.attributes, scope, key))
        else:
            rel = got / want - 1
            out.append(_entry("energy conservation", got, want, "1e-6 relative", abs(rel) <= 1e-6,
                              f"noise-free tile mean {got:.9g} vs closed form {want:.9g} ({rel:+.2e})", scope, key))
            conv = ref.attributes.get("convergence")
            if conv is not None:
                conv = json.loads(conv) if isinstance(conv, str) else conv
                last = conv["steps"][-1] if conv.get("steps") else {}
                out.append(_entry("noise-free reference converged", last.get("ratio_quantile"), 1.0,
                                  f"error estimate within {NOISE_FREE_TOLERANCE:g} of the tile mean at "
                                  f"{conv.get('quantile', 0.995):.1%} of the pixels", bool(conv.get("converged")),
                                  f"supersample {last.get('supersample', '?')}: error estimate / tolerance "
                                  f"{last.get('ratio_quantile', float('nan')):.3g} at the quantile, "
                                  f"{last.get('ratio_max', float('nan')):.3g} at most", scope, key))
    base = sweep.base_scene
    light = base.get("light", {})
    flat = scene_from_dict({"surface": {"size": 1.0, "resolution": 32, "depth": float(base["surface"]["depth"]),
                                        "ior": float(base["surface"]["ior"])}, "light": dict(light)})
    want = optics.flat_irradiance(flat.light.zenith, flat.ior)
    r = reference_for(flat, spec)
    got = float(np.mean(r.mean))
    scope = f"flat water, zenith {flat.light.zenith:g}, azimuth {flat.light.azimuth:g}"
    if r.stderr is not None:
        dof = float(r.attributes.get("stderr_dof", 15))
        t = stats.MeanTest(got, float(np.sqrt(np.sum(r.stderr ** 2))) / r.stderr.size, dof, want,
                           rel_tolerance=3e-3)
        out.append(_entry("flat water = cos(zenith) T(zenith)", got, want, "3 standard errors and 0.3%", t.run(),
                          t.message, scope))
    else:
        err = float(np.max(np.abs(r.mean - want)) / want)
        out.append(_entry("flat water = cos(zenith) T(zenith)", got, want, "1e-9 per pixel", err <= 1e-9,
                          f"largest pixel deviation {err:.2e}", scope))
    return out


def reference_status(entries: list[dict]) -> dict:
    """``{reference_key: note}`` for every reference with a failed check (the note names them)."""
    out: dict = {}
    for e in entries:
        k = e.get("reference_key")
        if k and not e.get("passed", True):
            out.setdefault(k, []).append(f"{e['check']}: {e.get('detail', '')}")
    return {k: " | ".join(v) for k, v in out.items()}


def write_validation(run_dir: Path, sweep: Sweep, cells) -> list[dict]:
    entries = validate_run(run_dir, sweep, cells)
    atomic_write_text(run_dir / "validation.json", json.dumps(entries, indent=2, default=float))
    return entries
