"""Run a sweep into a run folder, resumably, locally or on Dask.

Run folder layout::

    RUN/run.json                 resolved sweep, software versions, code revision, provenance columns
    RUN/references/KEY.exr       one reference per distinct scene (cells differing only in method share it)
    RUN/cells/CELL/map.exr       the method's caustic map
    RUN/cells/CELL/row.json      the cell's finished row (written last, atomically)
    RUN/results.parquet, .csv    one row per cell, every axis and metric a column

A cell is finished when its ``row.json`` exists; resuming skips finished cells
and redoes the rest, so an interrupted run loses nothing.  Failed cells are
recorded (status ``failed`` with the error) and the sweep goes on; ``--retry-failed``
redoes them.  Columns that legitimately differ between two runs of the same
sweep (timings, timestamps, worker and GPU ids) are listed in
``run.json["provenance_columns"]``.
"""
from __future__ import annotations

import datetime
import json
import math
import os
import platform
import socket
import time
import traceback
from concurrent.futures import ProcessPoolExecutor, as_completed
from multiprocessing import get_context
from pathlib import Path

import numpy as np
import pandas as pd
from tqdm import tqdm

from caustics.beams import radius_over_displacement
from caustics.errors import InputError

from .sweep import Cell, Sweep, sweep_from_dict

PROVENANCE_COLUMNS = ["frame_ms", "frame_ms_min", "frame_ms_max", "prepass_ms", "pass1_ms", "pass2_ms",
                      "method_wall_s", "reference_wall_s", "reference_build_s", "metrics_wall_s", "started", "finished", "worker",
                      "pid", "gpu", "renderer", "gl_version", "clock", "cpu", "lp_num_threads",
                      "reference_source", "reference_variant"]


def atomic_write_text(path: Path, text: str) -> None:
    from caustics.outputs import atomic_write_text as write
    write(path, text)


def software_versions() -> dict:
    import importlib.metadata as md
    out = {"python": platform.python_version()}
    for pkg in ("caustics-harness", "mitsuba", "drjit", "moderngl", "numpy", "scikit-image", "colour-science",
                "OpenEXR", "dask", "distributed"):
        try:
            out[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            pass
    return out


_SWEEPS: dict = {}


def sweep_of(sweep_dict: dict) -> Sweep:
    """The sweep a cell belongs to, parsed once per process (parsing checks every cell, and a cell
    of a long animated sweep would otherwise re-check all of them)."""
    key = json.dumps(sweep_dict, sort_keys=True, default=str)
    sw = _SWEEPS.get(key)
    if sw is None:
        if len(_SWEEPS) > 8:
            _SWEEPS.clear()
        sw = _SWEEPS[key] = sweep_from_dict(sweep_dict)
    return sw


# --------------------------------------------------------------------------- references
def reference_path(run_dir: Path, key: str) -> Path:
    return run_dir / "references" / f"{key}.exr"


def mask_path(run_dir: Path, key: str) -> Path:
    return run_dir / "references" / f"{key}.noisefree.exr"


def build_reference(sweep_dict: dict, values: dict, run_dir: str) -> dict:
    """Render (or fetch from the cache) the reference of one cell's scene into the run folder."""
    from caustics.exr import write_exr
    from caustics.provenance import scene_attributes
    from .references import noise_free_reference, reference_for

    sweep = sweep_of(sweep_dict)
    cell = sweep.make_cell(values)
    run_dir = Path(run_dir)
    key = cell.reference_key(sweep.reference)
    t0 = time.perf_counter()
    out = reference_path(run_dir, key)
    if not _intact(out):
        ref = reference_for(cell.scene, sweep.reference)
        chans = {"Y": ref["mean"]}
        if ref.get("stderr") is not None:
            chans["Y_stderr"] = ref["stderr"]
        if ref.get("error") is not None:
            chans["Y_error"] = ref["error"]
        write_exr(out, chans, {**scene_attributes(cell.scene), **ref["attributes"],
                               RUN_DIGEST: channels_digest(chans)})
    mp = mask_path(run_dir, key)
    if sweep.reference.estimator != "stratified" and not _intact(mp):
        # The noise-free map of the continuous surface, converged to a fraction of this
        # reference's own noise: the check of the reference (validation) and the mask source.
        from caustics.exr import read_exr
        from .references import NOISE_FREE_FRACTION_OF_STDERR
        se = read_exr(out).channels["Y_stderr"]
        nf = noise_free_reference(cell.scene, sweep.reference.supersample,
                                  tolerance=NOISE_FREE_FRACTION_OF_STDERR * se)
        chans = {"Y": nf["mean"], "Y_error": nf["error"]}
        write_exr(mp, chans, {**scene_attributes(cell.scene), **nf["attributes"], RUN_DIGEST: channels_digest(chans)})
    info = {"key": key, "wall_s": time.perf_counter() - t0, "estimator": sweep.reference.estimator}
    side = out.with_suffix(".json")
    if not side.exists():  # the first build's time is the reference's cost; cache hits don't overwrite it
        atomic_write_text(side, json.dumps(info))
    return info


RUN_DIGEST = "run_data_sha256"   # header attribute: SHA-256 of the channels as stored (float32)


def channels_digest(channels: dict) -> str:
    import hashlib
    h = hashlib.sha256()
    for name in sorted(channels):
        h.update(name.encode())
        h.update(np.ascontiguousarray(np.asarray(channels[name], dtype=np.float32)).tobytes())
    return h.hexdigest()


def _intact(path: Path) -> bool:
    """Whether a run folder's reference can be reused: readable, finite and matching its checksum.

    A damaged one is reported (a warning), removed and so rebuilt; files written before
    checksums were recorded are trusted when they read back.
    """
    if not path.exists():
        return False
    from caustics.exr import read_exr
    from caustics.outputs import file_kind
    problem = None
    if file_kind(path) is not None:
        problem = f"it is {file_kind(path)}"
    else:
        try:
            cm = read_exr(path)
            digest = cm.attributes.get(RUN_DIGEST)
            if not all(np.all(np.isfinite(a)) for a in cm.channels.values()):
                problem = "non-finite values"
            elif digest is not None and digest != channels_digest(cm.channels):
                problem = "its data does not match its checksum"
        except Exception as e:
            problem = " ".join(str(e).split()) or type(e).__name__
    if problem is None:
        return True
    import warnings
    warnings.warn(f"damaged run file {path} ({problem}) is rebuilt")
    if path.is_dir():
        raise InputError(f"run folder file '{path}' is a folder; remove it")
    path.unlink(missing_ok=True)
    return False


# --------------------------------------------------------------------------- cells
def run_cell(sweep_dict: dict, values: dict, run_dir: str) -> dict:
    """Render one cell's method, compare with its reference, write its maps and row."""
    from caustics.exr import read_exr, write_exr
    from caustics.metrics import compare_maps
    from caustics.provenance import map_attributes
    from caustics.render import render

    sweep = sweep_of(sweep_dict)
    cell = sweep.make_cell(values)
    run_dir = Path(run_dir)
    cell_dir = run_dir / "cells" / cell.cell_id
    row = base_row(sweep, cell)
    row["started"] = _now()
    try:
        radius = cell.radius
        if radius == "auto":
            from caustics.auto_radius import auto_radius
            from caustics.render_cli import parse_bytes as _bytes
            a = auto_radius(cell.scene, fraction=cell.energy_fraction, weight=cell.weight,
                            memory_budget=_bytes(sweep.memory_budget), method=cell.method)
            radius = a["radius"]
            row["auto_fraction_predicted"] = a["fraction_predicted"]
        row["radius_used"] = int(radius)
        from caustics.render_cli import parse_bytes
        t0 = time.perf_counter()
        # An animation is timed on its first frame; later frames are rendered once after the warm-up.
        repeats = sweep.repeats if int(cell.values.get("frame", 0)) == 0 else 1
        res = render(cell.scene, method=cell.method, radius=int(radius), weight=cell.weight,
                     repeats=repeats, memory_budget=parse_bytes(sweep.memory_budget), **cell.options)
        row["method_wall_s"] = time.perf_counter() - t0
        write_exr(cell_dir / "map.exr", {"Y": res.map}, map_attributes(cell.scene, res.attributes()))
        row.update(method_columns(res))
        key = cell.reference_key(sweep.reference)
        t1 = time.perf_counter()
        ref_file = reference_path(run_dir, key)
        if not _intact(ref_file):
            build_reference(sweep_dict, values, str(run_dir))
        ref = read_exr(ref_file)
        mask = read_exr(mask_path(run_dir, key)).Y if mask_path(run_dir, key).exists() else None
        row["reference_wall_s"] = time.perf_counter() - t1
        side = ref_file.with_suffix(".json")
        if side.exists():
            row["reference_build_s"] = json.loads(side.read_text()).get("wall_s")
        row["reference_source"] = ref.attributes.get("estimator", sweep.reference.estimator)
        row["reference_variant"] = ref.attributes.get("variant", "")
        t2 = time.perf_counter()
        m = compare_maps(res.map, ref.Y, r_stderr=ref.channels.get("Y_stderr"), mask=mask,
                         mask_source="noise-free reference" if mask is not None else None)
        row["metrics_wall_s"] = time.perf_counter() - t2
        row.update(flatten_metrics(m))
        se = ref.channels.get("Y_stderr")
        if se is not None and np.sum(ref.Y) > 0:
            # Pixel errors are independent, so the tile sum's error adds in quadrature.
            row["captured_energy_stderr"] = float(row["captured_energy"] * np.sqrt(np.sum(se ** 2)) / np.sum(ref.Y))
        row.update(where_wrong(res.map, ref.Y, se))
        nf_attrs = read_exr(mask_path(run_dir, key)).attributes if mask is not None else ref.attributes
        if "valid" in nf_attrs:  # the noise-free reference's model-validity checks (METHOD.md)
            row["model_valid"] = nf_attrs["valid"] == "true"
            v = json.loads(nf_attrs.get("validity", "{}"))
            row["model_problems"] = "; ".join(v.get("problems", []))
            row["facing_away_fraction_ref"] = v.get("facing_away_fraction")
            row["affected_energy_fraction"] = v.get("affected_energy_fraction")
        row["reference_mean"] = float(np.mean(ref.Y))
        row["map_mean"] = float(np.mean(res.map))
        row["finite"] = bool(np.all(np.isfinite(res.map)))
        row["min_value"] = float(np.min(res.map))
        # The same limit the report states: 1 + max(0.1 %, 3 standard errors of the tile sum).
        from .thresholds import THRESHOLDS
        row["overestimate"] = THRESHOLDS.overestimates(row.get("captured_energy"), row.get("captured_energy_stderr"))
        row["status"] = "ok"
    except Exception as e:
        row["status"] = "failed"
        row["error"] = " ".join(f"{type(e).__name__}: {e}".split())[:500]
        row["traceback"] = traceback.format_exc()[-2000:]
    row["finished"] = _now()
    atomic_write_text(cell_dir / "row.json", json.dumps(row, sort_keys=True, default=_json_default))
    return row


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


def _now() -> str:
    return datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="milliseconds")


def _json_default(o):
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, np.bool_):
        return bool(o)
    return str(o)


# --------------------------------------------------------------------------- the sweep
def finished_rows(run_dir: Path, cells: list[Cell], retry_failed: bool) -> dict:
    """Rows of cells already done (unreadable rows count as not done and are redone)."""
    done = {}
    for c in cells:
        p = run_dir / "cells" / c.cell_id / "row.json"
        if not p.exists():
            continue
        try:
            row = json.loads(p.read_text())
        except (OSError, json.JSONDecodeError):
            import warnings
            warnings.warn(f"damaged row {p} is redone")
            continue
        if row.get("status") == "failed" and retry_failed:
            continue
        done[c.cell_id] = row
    return done


def previous_run(run_dir: Path, sweep: Sweep) -> dict:
    """The run folder's run.json ({} for a new folder); a folder of another sweep is InputError."""
    path = run_dir / "run.json"
    prev = {}
    if not path.exists():
        from caustics.outputs import RunLock
        other = sorted(p.name for p in run_dir.iterdir() if p.name != RunLock.NAME)
        if other:
            raise InputError(f"--out '{run_dir}': a non-empty folder that is not a run folder (holds "
                             f"'{other[0]}'{' and more' if len(other) > 1 else ''}); choose another")
    else:
        try:
            prev = json.loads(path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError, OSError):
            prev = {}
    if not isinstance(prev, dict):
        prev = {}
    if prev and prev.get("sweep") != json.loads(json.dumps(sweep.to_dict(), default=str)):
        raise InputError(f"run folder '{run_dir}' holds a different sweep; choose another --out")
    return prev


def write_run_json(run_dir: Path, sweep: Sweep, cells: list[Cell], backend: str, workers: int) -> None:
    from caustics.provenance import code_revision
    path = run_dir / "run.json"
    prev = previous_run(run_dir, sweep)
    info = {"sweep": sweep.to_dict(), "source": sweep.source, "cells": [c.cell_id for c in cells],
            "axes_order": list(sweep.axes), "software": software_versions(), "code_revision": code_revision(),
            "host": socket.gethostname(), "platform": platform.platform(), "backend": backend, "workers": workers,
            "provenance_columns": PROVENANCE_COLUMNS,
            "started": prev.get("started", _now()), "resumed": prev.get("resumed", []) + ([_now()] if prev else [])}
    atomic_write_text(path, json.dumps(info, indent=2, sort_keys=True, default=str))


def assemble_table(run_dir: Path, cells: list[Cell]) -> pd.DataFrame:
    rows = []
    for c in cells:
        p = run_dir / "cells" / c.cell_id / "row.json"
        if p.exists():
            try:
                rows.append(json.loads(p.read_text()))
            except json.JSONDecodeError:
                pass
    df = pd.DataFrame(rows)
    if len(df):
        df = df.drop(columns=[c for c in ("traceback",) if c in df.columns])
        order = {c.cell_id: i for i, c in enumerate(cells)}
        df = df.sort_values("cell_id", key=lambda s: s.map(order)).reset_index(drop=True)
        df = _uniform_object_columns(df)
        df = with_reference_status(run_dir, df)
    from caustics.outputs import atomic_path
    write_flicker(run_dir, df)
    with atomic_path(run_dir / "results.parquet") as tmp:
        df.to_parquet(tmp, index=False)
    with atomic_path(run_dir / "results.csv") as tmp:
        df.to_csv(tmp, index=False)
    return df


def with_reference_status(run_dir: Path, df: pd.DataFrame) -> pd.DataFrame:
    """Columns ``reference_converged`` and ``reference_note`` from ``validation.json``: a
    cell whose reference failed a check is marked, so its error is not read as the method's."""
    from .validation import reference_status
    path = run_dir / "validation.json"
    if "reference_key" not in df.columns or not path.exists():
        return df
    try:
        failed = reference_status(json.loads(path.read_text()))
    except (json.JSONDecodeError, TypeError, KeyError):
        return df
    df = df.copy()
    df["reference_converged"] = [k not in failed for k in df["reference_key"]]
    df["reference_note"] = [failed.get(k, "") for k in df["reference_key"]]
    return df


def _uniform_object_columns(df: pd.DataFrame) -> pd.DataFrame:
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


def flicker_table(df: pd.DataFrame, run_dir: Path | None = None) -> pd.DataFrame:
    """Frame-to-frame flicker of the error over animated sequences (cells differing only in ``time``).

    Per sequence of >= 3 frames: the spread (standard deviation) over frames of the
    captured energy and of the relative L1 error, the mean frame-to-frame jump of the
    captured energy, and, for scale, the relative spread of the reference's own tile
    mean (the light that really changes between frames).  With ``run_dir`` (its maps and
    references), the per-pixel measures of :mod:`experiments.flicker` against the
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
    from caustics.errors import InputError as _Bad
    from .flicker import flicker_measures, flickers
    M, R = [], []
    try:
        for _, r in g.iterrows():
            M.append(read_exr(run_dir / "cells" / str(r["cell_id"]) / "map.exr").Y)
            k = str(r["reference_key"])
            if k not in refs:
                refs[k] = read_exr(reference_path(run_dir, k)).Y
            R.append(refs[k])
    except (OSError, _Bad, KeyError):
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


def write_flicker(run_dir: Path, df: pd.DataFrame) -> None:
    fl = flicker_table(df, run_dir) if len(df) else pd.DataFrame()
    if len(fl):
        from caustics.outputs import atomic_path
        with atomic_path(run_dir / "flicker.csv") as tmp:
            fl.to_csv(tmp, index=False)


def check_run_options(workers, backend: str, scheduler: str | None) -> None:
    """The engine's options, before anything is written."""
    if backend not in ("local", "dask"):
        raise InputError(f"--backend: expected 'local' or 'dask', got '{backend}'")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise InputError(f"--workers: must be an integer >= 1, got {workers!r}")
    if scheduler is not None and backend != "dask":
        raise InputError("--scheduler: only with --backend dask (the local backend starts its own processes)")
    if scheduler is not None and not str(scheduler).strip():
        raise InputError("--scheduler: empty address")


def check_environment(sweep: Sweep) -> None:
    """Environment overrides the cells would hand to EGL and Dr.Jit, checked once before any cell."""
    import warnings
    from caustics.gl import egl_device_from_env
    egl_device_from_env()
    if sweep.reference.estimator != "stratified":
        from reference.cache import check_cache_dir
        from reference.variants import check_libllvm_env
        check_libllvm_env()
        with warnings.catch_warnings():  # a read-only cache is the reference's own warning
            warnings.simplefilter("ignore")
            check_cache_dir()


def _remove_stale_temporaries(run_dir: Path) -> None:
    """Temporary files of writers that died (only the lock holder writes, so any left are theirs)."""
    for folder in [run_dir, run_dir / "references", *(run_dir / "cells").glob("*")]:
        if folder.is_dir():
            for p in folder.glob(".tmp-*"):
                if p.is_file():
                    p.unlink(missing_ok=True)


def references_to_build(run_dir: Path, sweep: Sweep, cells: list[Cell], todo: list[Cell]) -> list[Cell]:
    """One cell per distinct reference that a cell still to run needs, or that a finished cell's
    reference needs rebuilt (missing or damaged: a resumed run re-verifies what it reuses)."""
    todo_ids = {c.cell_id for c in todo}
    jobs, seen = [], set()
    for c in cells:
        k = c.reference_key(sweep.reference)
        if k in seen:
            continue
        needed = c.cell_id in todo_ids
        if not needed:
            files = [reference_path(run_dir, k)]
            if sweep.reference.estimator != "stratified":
                files.append(mask_path(run_dir, k))
            needed = not all(_intact(f) for f in files)
        if needed:
            seen.add(k)
            jobs.append(c)
    # Keep the references of cells still to run first, in cell order.
    return sorted(jobs, key=lambda c: c.cell_id not in todo_ids)


def run_sweep(sweep: Sweep, run_dir: str | Path, workers: int = 1, backend: str = "local",
              scheduler: str | None = None, retry_failed: bool = False, progress: bool = True,
              validate: bool = True, scheduler_timeout: float = 60.0) -> pd.DataFrame:
    """Run (or resume) ``sweep`` into ``run_dir``, holding the folder's lock throughout.

    Everything that can be refused is refused before anything is written: the engine
    options, the environment, the folder itself (another sweep's, or held by another
    writer) and the engine's start (an unreachable scheduler).  A folder this call
    created is removed again when that happens.
    """
    from caustics.outputs import RunLock, check_output_dir
    check_run_options(workers, backend, scheduler)
    run_dir = Path(run_dir)
    check_output_dir(run_dir, [("sweep file", sweep.source or None)])
    cells = sweep.expand()
    check_environment(sweep)
    created = not run_dir.exists()
    new_dirs = []  # folders this call creates, deepest first (removed again if it is refused)
    p = run_dir.absolute()
    while not p.exists():
        new_dirs.append(p)
        p = p.parent
    if not created:
        previous_run(run_dir, sweep)  # refused before even the lock file is made
    lock = RunLock(run_dir)
    had_lock_file = lock.path.exists()
    run_dir.mkdir(parents=True, exist_ok=True)
    engine = None
    try:
        lock.acquire()
        previous_run(run_dir, sweep)  # again, now that no one else can change it
        engine = _engine(backend, workers, scheduler, scheduler_timeout)
    except BaseException:
        if engine is not None:
            engine.close()
        held = lock.fd is not None
        lock.release()
        if held and not had_lock_file:  # nothing of this run may stay behind: only the lock file was made
            lock.path.unlink(missing_ok=True)
        for d in new_dirs:
            try:
                d.rmdir()
            except OSError:
                break
        raise
    try:
        _remove_stale_temporaries(run_dir)
        write_run_json(run_dir, sweep, cells, backend, workers)
        done = finished_rows(run_dir, cells, retry_failed)
        todo = [c for c in cells if c.cell_id not in done]
        sweep_dict = sweep.to_dict()
        # References first, one per distinct scene, so cells that share one never race to build it.
        ref_jobs = references_to_build(run_dir, sweep, cells, todo)
        try:
            with tqdm(total=len(ref_jobs), desc=f"{sweep.name}: references", unit="ref", disable=not progress,
                      dynamic_ncols=True) as bar:
                for _ in engine.map(build_reference_safe, [(sweep_dict, c.values, str(run_dir)) for c in ref_jobs]):
                    bar.update(1)
            with tqdm(total=len(cells), initial=len(done), desc=f"{sweep.name}: cells", unit="cell",
                      disable=not progress, dynamic_ncols=True) as bar:
                for row in engine.map(run_cell_packed, [(sweep_dict, c.values, str(run_dir)) for c in todo]):
                    bar.update(1)
                    if row.get("status") == "failed":
                        bar.write(f"cell {row['cell_id']} failed: {row.get('error')}")
        finally:
            engine.close()
        if validate:
            run_validation(run_dir, sweep, cells)
        df = assemble_table(run_dir, cells)
        record_devices(run_dir, df)
        return df
    finally:
        lock.release()


def run_validation(run_dir: Path, sweep: Sweep, cells: list[Cell]) -> None:
    """Write validation.json; if the checks themselves crash, keep the previous entries and add the failure."""
    from .validation import write_validation
    try:
        write_validation(run_dir, sweep, cells)
    except Exception as e:  # a failed check is data; a crash here must not lose the table
        import warnings
        path = run_dir / "validation.json"
        previous = []
        try:
            previous = json.loads(path.read_text()) if path.exists() else []
        except (OSError, ValueError):
            previous = []
        if not isinstance(previous, list):
            previous = []
        previous = [p for p in previous if not (isinstance(p, dict) and p.get("check") == "validation")]
        detail = " ".join(f"{type(e).__name__}: {e}".split())[:500]
        warnings.warn(f"validating the run's references failed ({detail}); validation.json keeps the "
                      f"{len(previous)} earlier entries")
        atomic_write_text(path, json.dumps(previous + [
            {"check": "validation", "scope": "this run", "passed": False,
             "detail": detail + (" (entries above are from an earlier pass over the same references)"
                                 if previous else "")}], indent=2, default=float))


def record_devices(run_dir: Path, df: pd.DataFrame) -> None:
    """Add the renderers (GL_RENDERER, version, clock), GPUs and Mitsuba variants the cells ran on to run.json."""
    path = run_dir / "run.json"
    info = json.loads(path.read_text())
    for col, key in (("renderer", "renderers"), ("gl_version", "gl_versions"), ("clock", "clocks"),
                     ("gpu", "gpus"), ("cpu", "cpus"), ("reference_variant", "reference_variants")):
        if col in df.columns:
            info[key] = sorted({str(v) for v in df[col].dropna() if str(v)})
    atomic_write_text(path, json.dumps(info, indent=2, sort_keys=True, default=str))


def build_reference_safe(args):
    try:
        return build_reference(*args)
    except Exception as e:  # the cell that needs it records the failure
        return {"error": f"{type(e).__name__}: {e}"}


def run_cell_packed(args):
    return run_cell(*args)


# --------------------------------------------------------------------------- engines
class _InProcess:
    def map(self, fn, items):
        for it in items:
            yield fn(it)

    def close(self):
        pass


class _LocalPool:
    """Worker processes started with spawn, each with its own GL context (created on first use)."""

    def __init__(self, workers: int):
        self.ex = ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn"),
                                      initializer=die_with_parent, initargs=(os.getpid(),))

    def map(self, fn, items):
        futs = [self.ex.submit(fn, it) for it in items]
        for f in as_completed(futs):
            yield f.result()

    def close(self):
        self.ex.shutdown(wait=True, cancel_futures=True)


def die_with_parent(parent_pid: int, poll_s: float = 0.5) -> None:
    """Worker start-up: end this process when the sweep's main process ends, however it ends.

    On Linux the kernel sends SIGKILL when the parent dies (``PR_SET_PDEATHSIG``); a
    thread watching the parent's pid covers other systems and the moment before the
    prctl.  Otherwise a worker of a killed sweep would go on writing rows and then idle.
    """
    import threading
    try:
        import ctypes
        import signal
        libc = ctypes.CDLL(None, use_errno=True)
        PR_SET_PDEATHSIG = 1
        libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
    except (OSError, AttributeError):
        pass
    if os.getppid() != parent_pid:
        os._exit(1)

    def watch():
        while True:
            time.sleep(poll_s)
            if os.getppid() != parent_pid:
                os._exit(1)

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def _engine(backend: str, workers: int, scheduler: str | None, scheduler_timeout: float = 60.0):
    if backend == "dask":
        from .dask_backend import DaskEngine
        return DaskEngine(workers=workers, scheduler=scheduler, timeout_s=scheduler_timeout)
    if backend != "local":
        raise InputError(f"--backend: expected 'local' or 'dask', got '{backend}'")
    if workers < 1:
        raise InputError(f"--workers: must be >= 1, got {workers}")
    return _InProcess() if workers == 1 else _LocalPool(workers)
