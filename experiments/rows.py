"""What a row is: the columns one cell of a sweep records in ``RUN/cells/CELL/row.json``.

A row is a flat JSON object (``results.parquet`` has one per cell, a column per key):

* what the cell is (:func:`base_row`): its id, sweep, method, R, weight, the scene's
  fields, its first wave and the fastest wave's frequency, the reference's key and
  settings, and every axis value as ``axis_<name>``;
* what the method did (:func:`method_columns`): frame times, renderer, clock, the
  largest beam displacement and R over it;
* how it compares with its reference (:func:`comparison_columns`): every metric of
  ``caustics compare``, the captured energy's standard error, where the map over- or
  underestimates (:func:`where_wrong`), the reference's and map's means and the
  ``overestimate`` verdict of :mod:`experiments.thresholds`;
* the noise-free reference's model-validity checks (:func:`model_columns`);
* ``status`` (``ok`` or ``failed`` with ``error`` and ``traceback``:
  :func:`failure_columns`), ``started`` and ``finished``.

Columns that legitimately differ between two runs of the same sweep (timings,
timestamps, worker and GPU ids) are :data:`PROVENANCE_COLUMNS`, which ``run.json``
records.  Animated sequences are told apart by :func:`sequence_keys`.
"""
from __future__ import annotations

import datetime
import json
import math
import os
import socket
import traceback

import numpy as np
import pandas as pd

from caustics.beams import radius_over_displacement

from .sweep import Cell, Sweep

PROVENANCE_COLUMNS = ["frame_ms", "frame_ms_min", "frame_ms_max", "prepass_ms", "pass1_ms", "pass2_ms",
                      "method_wall_s", "reference_wall_s", "reference_build_s", "metrics_wall_s", "started", "finished", "worker",
                      "pid", "gpu", "renderer", "gl_version", "clock", "cpu", "lp_num_threads",
                      "reference_source", "reference_variant"]


def now() -> str:
    """A row's timestamp: UTC, ISO 8601 to the millisecond."""
    return datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="milliseconds")


def base_row(sweep: Sweep, cell: Cell) -> dict:
    sc = cell.scene
    row = {"cell_id": cell.cell_id, "sweep": sweep.name, "method": cell.method, "radius": str(cell.radius),
           "weight": cell.weight, "resolution": sc.resolution, "size": sc.size, "depth": sc.depth, "ior": sc.ior,
           "zenith": sc.light.zenith, "azimuth": sc.light.azimuth, "time": sc.time,
           "n_waves": len(sc.waves), "scene_id": sc.identity(),
           "reference_key": cell.reference_key(sweep.reference),
           "reference_estimator": sweep.reference.estimator, "reference_spp": sweep.reference.spp,
           "reference_seed": sweep.reference.seed,
           "worker": socket.gethostname(), "pid": os.getpid(), "gpu": os.environ.get("CAUSTICS_GPU", "")}
    if sc.waves:
        w0 = sc.waves[0]
        row["amplitude"] = w0.amplitude
        row["cycles_x"], row["cycles_y"] = w0.cycles
        row["max_cycles"] = max(math.hypot(*w.cycles) for w in sc.waves)
        row["wavelength_texels"] = sc.shortest_wavelength_texels()
        row["max_slope"] = float(sum(abs(w.amplitude) * 2 * math.pi * math.hypot(*w.cycles) / sc.size for w in sc.waves))
        row["wave_frequency_hz"] = max(sc.wave_omega(w) for w in sc.waves) / (2 * math.pi)  # the fastest wave
    for k, v in cell.values.items():
        row[f"axis_{k}"] = v if isinstance(v, (int, float, str, bool)) else json.dumps(v)
    return row


def method_columns(res) -> dict:
    """A :class:`caustics.render.RenderResult`'s timings, renderer and beam statistics."""
    r = res.renderer
    d = {"frame_ms": res.frame_ms,
         "frame_ms_min": float(sum(t["min_ms"] for t in res.timings.values())),
         "frame_ms_max": float(sum(t["max_ms"] for t in res.timings.values())),
         "renderer": r["renderer"], "gl_version": r["gl_version"], "clock": res.clock,
         "cpu": r.get("cpu", ""), "lp_num_threads": str(r.get("lp_num_threads", "")),
         "largest_displacement": res.largest_displacement, "facing_away": res.facing_away,
         "beam_sum": res.beam_sum}
    for name, t in res.timings.items():
        d[f"{name}_ms"] = t["median_ms"]
    d["timed_frames"] = min((int(t.get("repeats", 0)) for t in res.timings.values()), default=0)
    D = res.largest_displacement
    d["radius_over_displacement"] = radius_over_displacement(int(res.params["radius"]), D)
    return d


def flatten_metrics(m: dict) -> dict:
    out = {}
    for k, v in m.items():
        if isinstance(v, dict):
            continue  # parameters: recorded once in run.json
        if isinstance(v, (list, tuple)):
            out[k] = json.dumps(v)
        else:
            out[k] = v
    return out


def where_wrong(m: np.ndarray, r: np.ndarray, se: np.ndarray | None) -> dict:
    """How far and where the map over- or underestimates: pixel fractions and the worst pixel.

    A pixel counts as over (under) when it exceeds (falls short of) the reference by
    more than 5% of the tile mean plus 3 standard errors, so noise alone rarely counts.
    """
    tol = 0.05 * float(np.mean(r)) + (3 * se if se is not None else 0.0)
    d = m - r
    i, j = np.unravel_index(int(np.argmax(np.abs(d))), d.shape)
    bright = r >= np.quantile(r, 0.95)
    return {"over_fraction": float(np.mean(d > tol)), "under_fraction": float(np.mean(d < -tol)),
            "worst_pixel_i": int(i), "worst_pixel_j": int(j), "worst_signed_error": float(d[i, j]),
            "worst_in_bright": bool(bright[i, j])}


def comparison_columns(m: np.ndarray, r: np.ndarray, r_stderr: np.ndarray | None, metrics: dict) -> dict:
    """The map ``m`` against the reference ``r``: the metrics of ``caustics compare`` and what follows from them."""
    from .thresholds import THRESHOLDS
    d = flatten_metrics(metrics)
    if r_stderr is not None and np.sum(r) > 0:
        # Pixel errors are independent, so the tile sum's error adds in quadrature.
        d["captured_energy_stderr"] = float(d["captured_energy"] * np.sqrt(np.sum(r_stderr ** 2)) / np.sum(r))
    d.update(where_wrong(m, r, r_stderr))
    d["reference_mean"] = float(np.mean(r))
    d["map_mean"] = float(np.mean(m))
    d["finite"] = bool(np.all(np.isfinite(m)))
    d["min_value"] = float(np.min(m))
    # The same limit the report states: 1 + max(0.1 %, 3 standard errors of the tile sum).
    d["overestimate"] = THRESHOLDS.overestimates(d.get("captured_energy"), d.get("captured_energy_stderr"))
    return d


def model_columns(attributes: dict) -> dict:
    """The noise-free reference's model-validity checks (METHOD.md), from its header ({} where it has none)."""
    if "valid" not in attributes:
        return {}
    v = json.loads(attributes.get("validity", "{}"))
    return {"model_valid": attributes["valid"] == "true", "model_problems": "; ".join(v.get("problems", [])),
            "facing_away_fraction_ref": v.get("facing_away_fraction"),
            "affected_energy_fraction": v.get("affected_energy_fraction")}


def failure_columns(error: BaseException) -> dict:
    """A failed cell's status, its one-line error and the end of its traceback (call inside ``except``)."""
    return {"status": "failed", "error": " ".join(f"{type(error).__name__}: {error}".split())[:500],
            "traceback": traceback.format_exc()[-2000:]}


def _json_default(o):
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, np.bool_):
        return bool(o)
    return str(o)


def row_json(row: dict) -> str:
    """A row as stored in ``row.json`` (keys sorted, numpy scalars as plain numbers)."""
    return json.dumps(row, sort_keys=True, default=_json_default)


def uniform_object_columns(df: pd.DataFrame) -> pd.DataFrame:
    """Columns mixing value types (an axis ``radius = [0, 2, "auto"]``) as strings, so Parquet can hold them."""
    for col in df.columns:
        if df[col].dtype != object:
            continue
        kinds = {type(v) for v in df[col] if v is not None and not (isinstance(v, float) and math.isnan(v))}
        if len(kinds) > 1:
            df[col] = [None if v is None or (isinstance(v, float) and math.isnan(v)) else str(v) for v in df[col]]
    return df


FRAME_KEYS = ["method", "radius", "weight", "resolution", "size", "depth", "ior", "zenith", "azimuth",
              "n_waves", "amplitude", "cycles_x", "cycles_y", "reference_estimator"]


SEQUENCE_EXCLUDED_AXES = ("axis_time", "axis_frame")


def sequence_keys(df: pd.DataFrame) -> list[str]:
    """The columns that tell animated sequences apart: the scene and method fields of ``FRAME_KEYS`` and
    every axis but time and the frame index (the sweep's case)."""
    return [k for k in FRAME_KEYS if k in df.columns] + [
        c for c in df.columns if c.startswith("axis_") and c not in SEQUENCE_EXCLUDED_AXES]
