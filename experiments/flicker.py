"""Flicker of an animated sequence: what a method's map does from frame to frame that the reference's does not.

A sequence is ``T`` frames of the method's maps ``M_t`` and the noise-free references
``R_t`` of the same instants (arrays ``(T, n, n)``), at a fixed frame interval.  The
reference moves as the waves do; everything below is measured against that motion, so
a caustic that moves is not flicker, and neither is an error that stays put.

``invented_change``
    Per frame step, ``|| (M_t+1 - M_t) - (R_t+1 - R_t) ||_1 / mean_t ||R_t||_1``: the part
    of the map's change that the reference does not make.  Zero for a method equal to the
    reference and for one whose error is static (``M_t = R_t + E``), whatever the waves do.
    Reported as its mean and largest over the steps (``invented_change_mean`` / ``_max``),
    beside the reference's own change (``reference_change_mean``, same norm) and the map's
    (``map_change_mean``, ``||M_t+1 - M_t||_1 / mean_t ||R_t||_1``): a map whose error travels
    with the waves changes about as much as the reference, one that shimmers more, a frozen
    one not at all.
``error high-frequency power``
    The error ``e_t = M_t - R_t`` per pixel, as a time series, Fourier-transformed over the
    frames (rectangular window when the sequence holds a whole number of the waves' periods,
    so every component sits on a bin; else a Hann window, with a guard of two bins against
    its leakage).  ``error_hf_rms``: the RMS over pixels and frames of the part above the
    waves' highest frequency, over the reference's tile mean; ``error_hf_fraction``: that
    part's share of the error's time-varying power.  A smooth error follows the waves (their
    frequency and its first harmonics); a pop puts power at every frequency.
``captured energy``
    ``sum M_t / sum R_t`` per frame: mean, spread (standard deviation), min, max, and the RMS
    of its part above the waves' frequency (``captured_energy_hf``).
``pops``
    A pixel pops at step ``t`` when the map's jump ``|M_t+1 - M_t|`` exceeds ``pop_factor``
    times the reference's largest jump at that pixel or its 8 neighbours over the whole
    sequence (a caustic misplaced by a pixel moves like the truth: not a pop), plus
    ``pop_floor`` of the reference's tile mean (so a pixel the truth leaves still cannot
    pop on rounding).  ``pop_pixels``: pixels that pop at least once; ``pop_events``:
    (pixel, step) pairs; ``pop_ratio_max``: the largest jump over its allowance (> 1: a pop).

:func:`flicker_table` finds the sequences among a run's rows (cells that differ only in
``time``), reads their maps and references from the run folder and measures each: the
run's ``flicker.csv``.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.ndimage import maximum_filter

from caustics.beams import radius_over_displacement
from caustics.errors import InputError

from .rows import sequence_keys
from .run_folder import map_path, reference_path
from .thresholds import THRESHOLDS

HANN_GUARD_BINS = 2


def _stack(frames, name: str) -> np.ndarray:
    a = np.asarray(frames, dtype=np.float64)
    if a.ndim != 3 or a.shape[0] < 2:
        raise ValueError(f"{name}: expected frames as an array (T >= 2, n, n), got shape {a.shape}")
    return a


def high_pass(series: np.ndarray, dt: float, cutoff_hz: float | None, periodic: bool) -> np.ndarray:
    """The part of ``series`` (time on axis 0) above ``cutoff_hz``, mean removed; all of its
    time-varying part where there is no cutoff (a still surface: any change is above it)."""
    T = series.shape[0]
    x = series - series.mean(axis=0, keepdims=True)
    win = np.ones(T) if periodic else np.hanning(T + 2)[1:-1]
    shape = (T,) + (1,) * (series.ndim - 1)
    X = np.fft.rfft(x * win.reshape(shape), axis=0)
    f = np.fft.rfftfreq(T, dt)
    if cutoff_hz is None or not math.isfinite(cutoff_hz) or cutoff_hz <= 0:
        keep = f > 0
    else:
        guard = 0 if periodic else HANN_GUARD_BINS * (f[1] if T > 1 else 0.0)
        keep = f > cutoff_hz * (1 + 1e-9) + guard
    X[~keep] = 0
    # Undo the window's average gain so the RMS is comparable between the two cases.
    return np.fft.irfft(X, n=T, axis=0) / (np.sqrt(np.mean(win ** 2)) if not periodic else 1.0)


def flicker_measures(M, R, dt: float, wave_hz: float | None = None, periodic: bool = False,
                     pop_factor: float | None = None, pop_floor: float | None = None) -> dict:
    """Every measure of the module docstring for one sequence (``M``, ``R``: ``(T, n, n)``; ``dt``: seconds
    between frames; ``wave_hz``: the waves' highest frequency; ``periodic``: the frames hold a whole number
    of the waves' periods).  Also ``worst_step`` (the step of the largest invented change) and ``pop_map``
    (per pixel, the number of steps at which it pops)."""
    M, R = _stack(M, "map"), _stack(R, "reference")
    if M.shape != R.shape:
        raise ValueError(f"map frames {M.shape} and reference frames {R.shape} differ in shape")
    k = THRESHOLDS.pop_factor if pop_factor is None else pop_factor
    floor = THRESHOLDS.pop_floor if pop_floor is None else pop_floor
    T = M.shape[0]
    light = float(np.mean(np.sum(np.abs(R), axis=(1, 2))))
    mean_R = float(np.mean(R))
    scale = light if light > 0 else 1.0
    dM, dR = np.diff(M, axis=0), np.diff(R, axis=0)
    invented = np.sum(np.abs(dM - dR), axis=(1, 2)) / scale
    ref_change = np.sum(np.abs(dR), axis=(1, 2)) / scale
    map_change = np.sum(np.abs(dM), axis=(1, 2)) / scale

    err = M - R
    hf = high_pass(err, dt, wave_hz, periodic)
    ac = err - err.mean(axis=0, keepdims=True)
    ac_power = float(np.mean(ac ** 2))
    hf_power = float(np.mean(hf ** 2))

    sm, sr = M.sum(axis=(1, 2)), R.sum(axis=(1, 2))
    ce = np.where(sr > 0, sm / np.where(sr > 0, sr, 1.0), np.nan)
    ce_hf = high_pass(ce, dt, wave_hz, periodic) if np.all(np.isfinite(ce)) else np.full(T, np.nan)

    ref_jump = maximum_filter(np.max(np.abs(dR), axis=0), size=3, mode="wrap")
    allowance = k * ref_jump + floor * max(mean_R, 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.abs(dM) / np.where(allowance > 0, allowance, np.inf)
    pops = ratio > 1.0
    pop_map = pops.sum(axis=0)
    return {
        "frames": int(T),
        "invented_change_mean": float(invented.mean()), "invented_change_max": float(invented.max()),
        "reference_change_mean": float(ref_change.mean()), "map_change_mean": float(map_change.mean()),
        "error_hf_rms": math.sqrt(hf_power) / mean_R if mean_R > 0 else float("nan"),
        "error_hf_fraction": hf_power / ac_power if ac_power > 0 else 0.0,
        "captured_energy_min": float(np.nanmin(ce)), "captured_energy_max": float(np.nanmax(ce)),
        "captured_energy_hf": float(np.sqrt(np.mean(ce_hf ** 2))),
        "pop_pixels": int(np.count_nonzero(pop_map)), "pop_events": int(pops.sum()),
        "pop_pixel_fraction": float(np.count_nonzero(pop_map) / pop_map.size),
        "pop_ratio_max": float(np.max(ratio)) if np.isfinite(np.max(ratio)) else float("inf"),
        "worst_step": int(np.argmax(invented)),
        "pop_map": pop_map,
    }


def flickers(row) -> list[str]:
    """The reasons a sequence (a row of flicker.csv) counts as flickering, against ``THRESHOLDS`` (empty: steady):
    pops; light popping in and out (the captured energy's range); a map that changes between frames by more than
    ``flicker_change_ratio`` times the reference does (it shimmers).  The invented change is not a verdict: a
    frozen map (a wave too short for the height field, flat to the method) invents all of the reference's
    change while nothing on screen moves."""
    T = THRESHOLDS
    out = []
    pops = _num(row.get("pop_pixels"))
    if pops is not None and pops > 0:
        ratio = _num(row.get("pop_ratio_max"))
        out.append(f"{int(pops)} pixel(s) pop (a jump > {T.pop_factor:g}x the reference's largest there + "
                   f"{T.pop_floor:g} of the tile mean" + (f"; worst {ratio:.3g}x that" if ratio is not None else "")
                   + ")")
    lo, hi = _num(row.get("captured_energy_min")), _num(row.get("captured_energy_max"))
    if lo is not None and hi is not None and hi - lo > T.flicker_energy_swing:
        out.append(f"captured energy swings {lo:.4g}-{hi:.4g} over the frames (> {T.flicker_energy_swing:g})")
    ch, ref = _num(row.get("map_change_mean")), _num(row.get("reference_change_mean"))
    if ch is not None and ref is not None and ch > T.flicker_change_ratio * ref:
        out.append(f"the map changes {ch:.3g} of the light per frame, {ch / ref:.3g}x the reference's own change "
                   f"{ref:.3g} (> {T.flicker_change_ratio:g}x)")
    return out


def _num(v):
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


# --------------------------------------------------------------------------- over a run's rows
def flicker_table(df: pd.DataFrame, run_dir: Path | None = None) -> pd.DataFrame:
    """Frame-to-frame flicker of the error over animated sequences (cells differing only in ``time``).

    Per sequence of >= 3 frames: the spread (standard deviation) over frames of the
    captured energy and of the relative L1 error, the mean frame-to-frame jump of the
    captured energy, and, for scale, the relative spread of the reference's own tile
    mean (the light that really changes between frames).  With ``run_dir`` (its maps and
    references), the per-pixel measures above (:func:`flicker_measures`) against the
    reference's own motion and the verdict against the thresholds (``flicker``,
    ``flicker_reasons``).
    """
    if "time" not in df.columns or "captured_energy" not in df.columns:
        return pd.DataFrame()
    ok = df[df["status"] == "ok"]
    keys = sequence_keys(ok)
    out = []
    refs: dict = {}
    for key, g in ok.groupby(keys, dropna=False, sort=False):
        if g["time"].nunique() < 3:
            continue
        g = g.sort_values("time")
        ce = g["captured_energy"].to_numpy(dtype=float)
        ref_mean = g["reference_mean"].to_numpy(dtype=float)
        row = {**dict(zip(keys, key)), "frames": len(g), "time_first": g["time"].min(), "time_last": g["time"].max(),
               "captured_energy_mean": float(ce.mean()), "captured_energy_spread": float(ce.std(ddof=1)),
               "captured_energy_mean_jump": float(np.mean(np.abs(np.diff(ce)))),
               "rel_l1_mean": float(g["rel_l1"].mean()), "rel_l1_spread": float(g["rel_l1"].std(ddof=1)),
               "reference_mean_rel_spread": float(ref_mean.std(ddof=1) / ref_mean.mean())}
        row.update(_sequence_columns(g))
        if run_dir is not None:
            row.update(_pixel_measures(Path(run_dir), g, refs))
        out.append(row)
    return pd.DataFrame(out)


def _sequence_columns(g: pd.DataFrame) -> dict:
    """What the sequence is: its first frame's cell, frame interval, R against the largest displacement
    over its frames, the waves' frequency and texels per wave."""
    t = g["time"].to_numpy(dtype=float)
    dt = np.diff(t)
    D = pd.to_numeric(g.get("largest_displacement"), errors="coerce")
    R = pd.to_numeric(g.get("radius_used"), errors="coerce")
    d_max = float(D.max()) if D is not None and D.notna().any() else float("nan")
    r = float(R.iloc[0]) if R is not None and R.notna().any() else float("nan")
    first = g.iloc[0]
    return {"cell_id_first": first["cell_id"], "radius_used": r,
            "frame_interval_s": float(np.median(dt)), "fps": float(1.0 / np.median(dt)) if np.median(dt) > 0 else
            float("nan"), "uniform_frames": bool(np.allclose(dt, np.median(dt), rtol=1e-6, atol=1e-12)),
            "largest_displacement_max": d_max,
            "radius_over_displacement": radius_over_displacement(r, d_max),
            "wave_frequency_hz": float(first.get("wave_frequency_hz", float("nan"))),
            "wavelength_texels": float(first.get("wavelength_texels", float("nan"))),
            "rel_l1_max": float(g["rel_l1"].max())}


def _pixel_measures(run_dir: Path, g: pd.DataFrame, refs: dict) -> dict:
    """The per-pixel measures of one sequence from the run folder's maps and references ({} where any is missing)."""
    from caustics.exr import read_exr
    M, R = [], []
    try:
        for _, r in g.iterrows():
            M.append(read_exr(map_path(run_dir, str(r["cell_id"]))).Y)
            k = str(r["reference_key"])
            if k not in refs:
                refs[k] = read_exr(reference_path(run_dir, k)).Y
            R.append(refs[k])
    except (OSError, InputError, KeyError):
        return {}
    t = g["time"].to_numpy(dtype=float)
    dt = float(np.median(np.diff(t)))
    uniform = bool(np.allclose(np.diff(t), dt, rtol=1e-6, atol=1e-12))
    P = pd.to_numeric(g.get("axis_period_frames"), errors="coerce") if "axis_period_frames" in g.columns else None
    periodic = bool(P is not None and P.notna().all() and P.nunique() == 1 and len(g) % int(P.iloc[0]) == 0)
    hz = float(g["wave_frequency_hz"].iloc[0]) if "wave_frequency_hz" in g.columns else float("nan")
    m = flicker_measures(np.stack(M), np.stack(R), dt, hz if math.isfinite(hz) else None, periodic and uniform)
    m.pop("pop_map")
    m.pop("frames")
    m["periodic"] = periodic and uniform
    m["worst_time"] = float(t[m["worst_step"]])
    if not uniform:  # a spectrum needs evenly spaced frames
        m["error_hf_rms"] = m["error_hf_fraction"] = m["captured_energy_hf"] = float("nan")
    why = flickers(m)
    m["flicker"] = bool(why)
    m["flicker_reasons"] = "; ".join(why)
    return m
