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

from caustics.errors import InputError

from .sweep import Cell, Sweep, sweep_from_dict

PROVENANCE_COLUMNS = ["frame_ms", "frame_ms_min", "frame_ms_max", "prepass_ms", "pass1_ms", "pass2_ms",
                      "method_wall_s", "reference_wall_s", "reference_build_s", "metrics_wall_s", "started", "finished", "worker",
                      "pid", "gpu", "renderer", "gl_version", "clock", "cpu", "lp_num_threads",
                      "reference_source", "reference_variant"]


def atomic_write_text(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".tmp-{os.getpid()}-{path.name}")
    tmp.write_text(text)
    os.replace(tmp, path)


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

    sweep = sweep_from_dict(sweep_dict)
    cell = sweep.make_cell(values)
    run_dir = Path(run_dir)
    key = cell.reference_key(sweep.reference)
    t0 = time.perf_counter()
    out = reference_path(run_dir, key)
    if not _readable(out):
        ref = reference_for(cell.scene, sweep.reference)
        chans = {"Y": ref["mean"]}
        if ref.get("stderr") is not None:
            chans["Y_stderr"] = ref["stderr"]
        write_exr(out, chans, {**scene_attributes(cell.scene), **ref["attributes"]})
    mp = mask_path(run_dir, key)
    if sweep.reference.estimator != "stratified" and not _readable(mp):
        nf = noise_free_reference(cell.scene, sweep.reference.supersample)
        write_exr(mp, {"Y": nf["mean"]}, {**scene_attributes(cell.scene), **nf["attributes"]})
    info = {"key": key, "wall_s": time.perf_counter() - t0, "estimator": sweep.reference.estimator}
    side = out.with_suffix(".json")
    if not side.exists():  # the first build's time is the reference's cost; cache hits don't overwrite it
        atomic_write_text(side, json.dumps(info))
    return info


def _readable(path: Path) -> bool:
    if not path.exists():
        return False
    from caustics.exr import read_exr
    try:
        read_exr(path)
        return True
    except Exception:
        import warnings
        warnings.warn(f"damaged run file {path} is rebuilt")
        path.unlink(missing_ok=True)
        return False


# --------------------------------------------------------------------------- cells
def run_cell(sweep_dict: dict, values: dict, run_dir: str) -> dict:
    """Render one cell's method, compare with its reference, write its maps and row."""
    from caustics.exr import read_exr, write_exr
    from caustics.metrics import compare_maps
    from caustics.provenance import map_attributes
    from caustics.render import render

    sweep = sweep_from_dict(sweep_dict)
    cell = sweep.make_cell(values)
    run_dir = Path(run_dir)
    cell_dir = run_dir / "cells" / cell.cell_id
    row = base_row(sweep, cell)
    row["started"] = _now()
    try:
        radius = cell.radius
        if radius == "auto":
            from caustics.auto_radius import auto_radius
            a = auto_radius(cell.scene, fraction=cell.energy_fraction, weight=cell.weight)
            radius = a["radius"]
            row["auto_fraction_predicted"] = a["fraction_predicted"]
        row["radius_used"] = int(radius)
        from caustics.render_cli import parse_bytes
        t0 = time.perf_counter()
        res = render(cell.scene, method=cell.method, radius=int(radius), weight=cell.weight,
                     repeats=sweep.repeats, memory_budget=parse_bytes(sweep.memory_budget), **cell.options)
        row["method_wall_s"] = time.perf_counter() - t0
        write_exr(cell_dir / "map.exr", {"Y": res.map}, map_attributes(cell.scene, res.attributes()))
        row.update(method_columns(res))
        key = cell.reference_key(sweep.reference)
        t1 = time.perf_counter()
        ref_file = reference_path(run_dir, key)
        if not _readable(ref_file):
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
    d["radius_over_displacement"] = (int(res.params["radius"]) / D) if D > 0 else float("inf")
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


def write_run_json(run_dir: Path, sweep: Sweep, cells: list[Cell], backend: str, workers: int) -> None:
    from caustics.provenance import code_revision
    path = run_dir / "run.json"
    prev = {}
    if path.exists():
        try:
            prev = json.loads(path.read_text())
        except json.JSONDecodeError:
            prev = {}
    if prev and prev.get("sweep") != json.loads(json.dumps(sweep.to_dict(), default=str)):
        raise InputError(f"run folder '{run_dir}' holds a different sweep; choose another --out")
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
    write_flicker(run_dir, df)
    tmp = run_dir / ".tmp-results.parquet"
    df.to_parquet(tmp, index=False)
    os.replace(tmp, run_dir / "results.parquet")
    tmp = run_dir / ".tmp-results.csv"
    df.to_csv(tmp, index=False)
    os.replace(tmp, run_dir / "results.csv")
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


def flicker_table(df: pd.DataFrame) -> pd.DataFrame:
    """Frame-to-frame flicker of the error over animated sequences (cells differing only in ``time``).

    Per sequence of >= 3 frames: the spread (standard deviation) over frames of the
    captured energy and of the relative L1 error, the mean frame-to-frame jump of the
    captured energy, and, for scale, the relative spread of the reference's own tile
    mean (the light that really changes between frames).
    """
    if "time" not in df.columns or "captured_energy" not in df.columns:
        return pd.DataFrame()
    ok = df[df["status"] == "ok"]
    keys = [k for k in FRAME_KEYS if k in ok.columns]
    out = []
    for key, g in ok.groupby(keys, dropna=False):
        if g["time"].nunique() < 3:
            continue
        g = g.sort_values("time")
        ce = g["captured_energy"].to_numpy(dtype=float)
        ref_mean = g["reference_mean"].to_numpy(dtype=float)
        out.append({**dict(zip(keys, key)), "frames": len(g), "time_first": g["time"].min(), "time_last": g["time"].max(),
                    "captured_energy_mean": float(ce.mean()), "captured_energy_spread": float(ce.std(ddof=1)),
                    "captured_energy_mean_jump": float(np.mean(np.abs(np.diff(ce)))),
                    "rel_l1_mean": float(g["rel_l1"].mean()), "rel_l1_spread": float(g["rel_l1"].std(ddof=1)),
                    "reference_mean_rel_spread": float(ref_mean.std(ddof=1) / ref_mean.mean())})
    return pd.DataFrame(out)


def write_flicker(run_dir: Path, df: pd.DataFrame) -> None:
    fl = flicker_table(df) if len(df) else pd.DataFrame()
    if len(fl):
        tmp = run_dir / ".tmp-flicker.csv"
        fl.to_csv(tmp, index=False)
        os.replace(tmp, run_dir / "flicker.csv")


def run_sweep(sweep: Sweep, run_dir: str | Path, workers: int = 1, backend: str = "local",
              scheduler: str | None = None, retry_failed: bool = False, progress: bool = True,
              validate: bool = True) -> pd.DataFrame:
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    cells = sweep.expand()
    write_run_json(run_dir, sweep, cells, backend, workers)
    done = finished_rows(run_dir, cells, retry_failed)
    todo = [c for c in cells if c.cell_id not in done]
    sweep_dict = sweep.to_dict()
    # References first, one per distinct scene, so cells that share one never race to build it.
    ref_jobs, seen = [], set()
    for c in todo:
        k = c.reference_key(sweep.reference)
        if k not in seen:
            seen.add(k)
            ref_jobs.append(c)
    engine = _engine(backend, workers, scheduler)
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
        from .validation import write_validation
        try:
            write_validation(run_dir, sweep, cells)
        except Exception as e:  # a failed check is data; a crash here must not lose the table
            atomic_write_text(run_dir / "validation.json", json.dumps(
                [{"check": "validation", "passed": False, "detail": f"{type(e).__name__}: {e}"}]))
    df = assemble_table(run_dir, cells)
    record_devices(run_dir, df)
    return df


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
        self.ex = ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn"))

    def map(self, fn, items):
        futs = [self.ex.submit(fn, it) for it in items]
        for f in as_completed(futs):
            yield f.result()

    def close(self):
        self.ex.shutdown(wait=True, cancel_futures=True)


def _engine(backend: str, workers: int, scheduler: str | None):
    if backend == "dask":
        from .dask_backend import DaskEngine
        return DaskEngine(workers=workers, scheduler=scheduler)
    if backend != "local":
        raise InputError(f"--backend: expected 'local' or 'dask', got '{backend}'")
    if workers < 1:
        raise InputError(f"--workers: must be >= 1, got {workers}")
    return _InProcess() if workers == 1 else _LocalPool(workers)
