"""A run folder, read for the report: run.json, the results table, completeness, maps, timings.

The results table is ``results.parquet`` (else ``results.csv``); cells whose
``row.json`` exists but that the table does not hold yet (a run interrupted after
they finished) are added from their ``row.json``.  Cells that ``run.json`` lists
but no row records are *missing*; rows with ``status == "failed"`` are *failed*.
"""
from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np
import pandas as pd

from caustics.errors import InputError

from ..thresholds import THRESHOLDS

# Columns the report treats as numbers (a CSV or row.json table may hold them as text or None).
NUMERIC_COLUMNS = [
    "radius_used", "resolution", "depth", "zenith", "azimuth", "time", "amplitude", "cycles_x", "cycles_y",
    "max_cycles", "wavelength_texels", "max_slope", "frame_ms", "frame_ms_min", "frame_ms_max", "prepass_ms",
    "pass1_ms", "pass2_ms", "largest_displacement", "radius_over_displacement", "facing_away", "beam_sum",
    "captured_energy", "captured_energy_bright", "captured_energy_dark", "rel_l1", "rel_rmse", "max_abs_error",
    "mean_signed_error", "psnr", "ssim", "delta_e_mean", "delta_e_p95", "noise_rel_rmse", "pixels_within_noise",
    "captured_energy_stderr", "auto_fraction_predicted", "reference_spp", "axis_frequency", "axis_amplitude",
    "over_fraction", "under_fraction", "worst_pixel_i", "worst_pixel_j", "timed_frames", "firefly_peak_ratio",
    "firefly_light_fraction", "axis_frame", "axis_frames", "axis_period_frames", "axis_fps", "wave_frequency_hz",
]

CORE_COLUMNS = ["radius_used", "resolution", "zenith", "captured_energy", "rel_l1", "frame_ms",
                "largest_displacement", "facing_away"]

# The method under test first, then its peers, each beside its other forms (any other method after them,
# alphabetically).
METHOD_ORDER = ["two-pass", "two-pass-compute", "two-pass-fused", "naive-gather", "naive-gather-compute", "scatter",
                "scatter-compute", "mesh-warp", "two-pass-footprint", "two-pass-footprint-compute",
                "two-pass-footprint-fused"]


@dataclass
class Run:
    path: Path
    info: dict
    table: pd.DataFrame
    table_source: str
    notes: list[str] = field(default_factory=list)
    firefly_source: str = ""
    derived: set = field(default_factory=set)      # columns the report computed (not in the results table)

    # ------------------------------------------------------------------ identity
    @property
    def name(self) -> str:
        return self.path.resolve().name

    @property
    def sweep_name(self) -> str:
        return str(self.info.get("sweep", {}).get("sweep", {}).get("name", self.name))

    @property
    def sweep_repeats(self) -> float:
        """Timed frames per cell as the sweep asked for them (rows before ``timed_frames`` lack the column)."""
        v = self.info.get("sweep", {}).get("sweep", {}).get("repeats")
        return float(v) if isinstance(v, (int, float)) else float("nan")

    @property
    def axes(self) -> dict:
        return dict(self.info.get("sweep", {}).get("axes", {}) or {})

    @property
    def reference_spec(self) -> dict:
        return dict(self.info.get("sweep", {}).get("reference", {}) or {})

    # ------------------------------------------------------------------ completeness
    @property
    def expected(self) -> list[str]:
        return [str(c) for c in self.info.get("cells", [])]

    @property
    def missing(self) -> list[str]:
        have = set(self.table["cell_id"]) if len(self.table) else set()
        return [c for c in self.expected if c not in have]

    @property
    def ok(self) -> pd.DataFrame:
        """Finished cells, an animated sequence by its first frame only: the still-image analyses (figures,
        R needed, timings, failure kinds other than flicker) see each sequence once; its other frames
        enter through flicker.csv (:attr:`flicker`)."""
        if not len(self.table):
            return self.table
        return self.table[(self.table["status"] == "ok") & ~later_frames(self.table)]

    @property
    def finished(self) -> pd.DataFrame:
        """Every finished cell, every frame of an animated sequence included."""
        return self.table[self.table["status"] == "ok"] if len(self.table) else self.table

    @property
    def failed(self) -> pd.DataFrame:
        return self.table[self.table["status"] != "ok"] if len(self.table) else self.table

    @cached_property
    def cell_values(self) -> dict[str, dict]:
        """Cell id -> its axis values, from the sweep in run.json (so missing cells can be described)."""
        try:
            from experiments.sweep import sweep_from_dict
            cells = sweep_from_dict(self.info["sweep"]).expand()
            return {c.cell_id: dict(c.values) for c in cells}
        except Exception as e:  # an old or foreign run.json: describe cells by id only
            self.notes.append(f"the sweep in run.json could not be expanded ({type(e).__name__}: {e}); "
                              "missing cells are listed by id only")
            return {}

    # ------------------------------------------------------------------ derived columns
    @cached_property
    def frequency_column(self) -> str | None:
        """The column curves are split by: the sweep's frequency axis where every cell with waves has it,
        else the cycles per tile of the scene (explicit cells may leave the axis unset)."""
        return self._axis_or_scene("axis_frequency", "max_cycles")

    @cached_property
    def amplitude_column(self) -> str | None:
        return self._axis_or_scene("axis_amplitude", "amplitude")

    def _axis_or_scene(self, axis: str, scene: str) -> str | None:
        df = self.ok if len(self.ok) else self.table
        has_axis = axis in df.columns and df[axis].notna().any()
        has_scene = scene in df.columns and df[scene].notna().any()
        if has_axis and (not has_scene or df.loc[df[scene].notna(), axis].notna().all()):
            return axis
        if has_scene:
            return scene
        return None

    def other_axes(self, exclude=()) -> list[str]:
        """Axis columns (``axis_*``) that vary among the finished cells, minus ``exclude``."""
        out = []
        df = self.ok
        for c in self.table.columns:
            if not c.startswith("axis_") or c in exclude or c in ("axis_radius",):
                continue
            if c in (self.frequency_column, self.amplitude_column, "axis_frequency", "axis_amplitude"):
                continue
            if df[c].astype(str).nunique() > 1:
                out.append(c)
        return out

    def is_auto(self, df: pd.DataFrame) -> pd.Series:
        return df["radius"].astype(str) == "auto"

    # ------------------------------------------------------------------ files
    def map_path(self, cell_id: str) -> Path:
        return self.path / "cells" / cell_id / "map.exr"

    def reference_path(self, key: str) -> Path:
        return self.path / "references" / f"{key}.exr"

    def read_map(self, cell_id: str):
        return _read_Y(self.map_path(cell_id))

    def read_reference(self, key) -> tuple[np.ndarray | None, np.ndarray | None]:
        if not isinstance(key, str) or not key:
            return None, None
        p = self.reference_path(key)
        if not p.exists():
            return None, None
        from caustics.exr import read_exr
        try:
            r = read_exr(p)
        except InputError:
            return None, None
        return r.Y, r.channels.get("Y_stderr")

    def pass_timings(self, cell_id: str) -> dict:
        """Per-pass {median_ms, min_ms, max_ms, iqr_ms, repeats} from the map's EXR header ({} if unknown)."""
        p = self.map_path(cell_id)
        if not p.exists():
            return {}
        try:
            import OpenEXR
            with OpenEXR.File(str(p), header_only=True) as f:
                t = f.header().get("timings_ms")
            t = json.loads(t) if isinstance(t, str) else (t or {})
            return {k: v for k, v in t.items() if isinstance(v, dict)}
        except Exception:
            return {}

    @cached_property
    def flicker(self) -> pd.DataFrame | None:
        """The runner's flicker.csv (animated sequences), if any."""
        p = self.path / "flicker.csv"
        if not p.is_file():
            return None
        try:
            return pd.read_csv(p)
        except Exception as e:
            self.notes.append(f"flicker.csv is unreadable ({type(e).__name__})")
            return None

    @cached_property
    def sequences(self) -> dict[str, pd.DataFrame]:
        """Animated sequences (cells differing only in time, >= 3 frames): first frame's cell id -> its
        finished frames in time order (the grouping of flicker.csv)."""
        t = self.finished
        if not len(t) or "time" not in t.columns:
            return {}
        from ..rows import sequence_keys
        out = {}
        for _, g in t.groupby(sequence_keys(t), dropna=False, sort=False):
            if g["time"].nunique() >= 3:
                g = g.sort_values("time")
                out[str(g["cell_id"].iloc[0])] = g
        return out

    # ------------------------------------------------------------------ validation
    @cached_property
    def validation(self) -> list[dict] | None:
        p = self.path / "validation.json"
        if not p.exists():
            return None
        try:
            v = json.loads(p.read_text())
        except (OSError, json.JSONDecodeError) as e:
            self.notes.append(f"validation.json is unreadable ({e}); treated as missing")
            return None
        if isinstance(v, dict):  # tolerate {"checks": [...]}
            v = v.get("checks", v.get("results", [v]))
        return [x for x in v if isinstance(x, dict)] if isinstance(v, list) else None


def later_frames(df: pd.DataFrame) -> pd.Series:
    """Cells that are frame 1, 2, ... of an animated sequence (``frames`` cells of a sweep)."""
    if "axis_frame" not in df.columns:
        return pd.Series(False, index=df.index)
    return pd.to_numeric(df["axis_frame"], errors="coerce").fillna(0) > 0


def _read_Y(path: Path):
    if not path.exists():
        return None
    from caustics.exr import read_exr
    try:
        return read_exr(path).Y
    except InputError:
        return None


def load_run(run_dir) -> Run:
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise InputError(f"run folder '{run_dir}': no such directory")
    rj = run_dir / "run.json"
    if not rj.is_file():
        raise InputError(f"run folder '{run_dir}': no run.json (not a run folder made by 'caustics sweep')")
    try:
        info = json.loads(rj.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise InputError(f"'{rj}': unreadable JSON ({e})")
    if not isinstance(info, dict) or "cells" not in info:
        raise InputError(f"'{rj}': not a run description (no 'cells' list)")

    notes: list[str] = []
    table, source = None, ""
    for name, reader in (("results.parquet", pd.read_parquet), ("results.csv", pd.read_csv)):
        p = run_dir / name
        if p.is_file():
            try:
                table, source = reader(p), name
                break
            except Exception as e:
                notes.append(f"{name} is unreadable ({type(e).__name__}); ")
    if table is None or not len(table.columns):
        table = pd.DataFrame()
    # Rows finished after the table was assembled (or without any table at all).
    have = set(table["cell_id"].astype(str)) if "cell_id" in table.columns else set()
    extra = []
    for cid in info["cells"]:
        if str(cid) in have:
            continue
        p = run_dir / "cells" / str(cid) / "row.json"
        if p.is_file():
            try:
                extra.append(json.loads(p.read_text()))
            except (OSError, json.JSONDecodeError):
                notes.append(f"cell {cid}: damaged row.json ignored")
    if extra:
        notes.append(f"{len(extra)} finished cell(s) not yet in the results table were read from their row.json")
        ex = pd.DataFrame(extra).drop(columns=["traceback"], errors="ignore")
        table = pd.concat([table, ex], ignore_index=True) if len(table) else ex
        source = (source + " + " if source else "") + "cells/*/row.json"
    if not source:
        source = "none (no results table and no finished cell)"
    if len(table) and "cell_id" not in table.columns:
        raise InputError(f"run folder '{run_dir}': results table has no 'cell_id' column")
    table = _normalise(table, info)
    run = Run(run_dir, info, table, source, notes)
    derive_columns(run)
    return run


def _normalise(df: pd.DataFrame, info: dict) -> pd.DataFrame:
    df = df.copy()
    if not len(df):
        df = pd.DataFrame({"cell_id": pd.Series(dtype=str), "status": pd.Series(dtype=str)})
    df["cell_id"] = df["cell_id"].astype(str)
    if "status" not in df.columns:
        df["status"] = "ok"
    df["status"] = df["status"].fillna("failed").astype(str)
    if "error" not in df.columns:
        df["error"] = ""
    df["error"] = df["error"].fillna("").astype(str)
    if "radius" not in df.columns:
        df["radius"] = df.get("radius_used", pd.Series([""] * len(df)))
    df["radius"] = df["radius"].astype(str)
    for c in CORE_COLUMNS:  # an empty or foreign table still has what the figures look up
        if c not in df.columns:
            df[c] = np.nan
    if "reference_key" not in df.columns:
        df["reference_key"] = ""
    for c in NUMERIC_COLUMNS:
        if c in df.columns:
            df[c] = pd.to_numeric(df[c], errors="coerce")
    # An axis that only explicit [[cells]] set is empty in the factorial cells: they have the base
    # scene's value, which the scene column records.
    for c in [c for c in df.columns if c.startswith("axis_")]:
        base = c[5:]
        if base in df.columns and df[c].isna().any():
            df[c] = df[c].where(df[c].notna(), df[base])
    for c in ("renderer", "clock", "method", "weight", "gl_version", "cpu", "lp_num_threads", "gpu"):
        if c in df.columns:
            df[c] = df[c].fillna("").astype(str)
    if "method" not in df.columns:
        df["method"] = ""
    df["method"] = df["method"].replace("", "method not recorded")
    # Keep run.json's cell order.
    order = {str(c): i for i, c in enumerate(info.get("cells", []))}
    df["_order"] = df["cell_id"].map(order).fillna(len(order)).astype(int)
    return df.sort_values(["_order", "cell_id"]).drop(columns="_order").reset_index(drop=True)


def finite(x) -> bool:
    try:
        return x is not None and math.isfinite(float(x))
    except (TypeError, ValueError):
        return False


def truthy(v) -> bool | None:
    """A boolean column's value from Parquet, CSV or JSON (True/False, 'true', 1.0 ...); None if unknown."""
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return None
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    s = str(v).strip().lower()
    if s in ("true", "1", "1.0", "yes"):
        return True
    if s in ("false", "0", "0.0", "no"):
        return False
    return None


# --------------------------------------------------------------------------- methods
def method_order(methods) -> list[str]:
    """The run's methods, the method under test (two-pass) first, its peers in METHOD_ORDER, then the rest."""
    ms = sorted({str(m) for m in methods if str(m)})
    known = [m for m in METHOD_ORDER if m in ms]
    return known + [m for m in ms if m not in known]


def uses_radius(method: str) -> bool:
    """False for methods that R does not affect (scatter, mesh-warp); unknown methods are assumed windowed."""
    from caustics.errors import InputError
    from caustics.methods import resolve_method
    try:
        return bool(resolve_method(method).uses_radius)
    except InputError:
        return True


def renderer_kind(renderer: str) -> str:
    """'CPU rasteriser' for Mesa's software renderers (llvmpipe, softpipe, swrast), else 'GPU'."""
    r = str(renderer).lower()
    return "CPU rasteriser" if any(k in r for k in ("llvmpipe", "softpipe", "swrast", "lavapipe")) else "GPU"


def renderer_label(renderer: str) -> str:
    r = str(renderer) or "unknown renderer"
    return f"{r} (a CPU rasteriser)" if renderer_kind(r) == "CPU rasteriser" else f"{r} (GPU)"


def repo_root() -> Path:
    return Path(__file__).resolve().parents[2]


def display_path(path: Path) -> str:
    """The run folder relative to the repository when it lies inside it, else as given (absolute)."""
    p = Path(path).resolve()
    try:
        return str(p.relative_to(repo_root()))
    except ValueError:
        return f"{p} (outside the repository)"


# --------------------------------------------------------------------------- derived columns
_SCOPE_KEY = re.compile(r"reference ([0-9a-f]{8,})")


def derive_columns(run: "Run") -> None:
    """Columns the report adds where the runner did not record them.

    * ``reference_converged`` / ``reference_note``: False where the runner marked the cell, or
      where its reference key is named in the scope of a failed check of validation.json.
    * ``rel_l1_noise_dominated``: the metrics' ``noise_dominated`` list holds ``rel_l1``.
    * ``firefly_peak_ratio`` / ``firefly_light_fraction``: computed from the maps where the
      row lacks them and both maps are in the run folder.
    """
    df = run.table
    if not len(df):
        for c in ("reference_converged", "reference_note", "rel_l1_noise_dominated"):
            df[c] = pd.Series(dtype=object)
        return
    failed: dict[str, list[str]] = {}
    for x in run.validation or []:
        if x.get("passed") is False:
            m = _SCOPE_KEY.search(str(x.get("scope", "")))
            if m:
                detail = str(x.get("detail", "")).split(" -> ")[0].split("; worst")[0]
                failed.setdefault(m.group(1), []).append(f"{x.get('check', 'check')} failed: {detail}")
    have = df["reference_converged"].map(truthy) if "reference_converged" in df.columns else pd.Series(
        [None] * len(df), index=df.index)
    notes = df["reference_note"].fillna("").astype(str) if "reference_note" in df.columns else pd.Series(
        [""] * len(df), index=df.index)
    conv, note = [], []
    for i, r in df.iterrows():
        key = str(r.get("reference_key", ""))
        if have[i] is not None:
            # The runner's mark, and any failed check validation.json holds now (it may be newer).
            ok = bool(have[i]) and key not in failed
            conv.append(ok)  # a Python bool: the report tests it with 'is False'
            note.append(notes[i] or "; ".join(failed.get(key, [])) or
                        ("" if have[i] else "the runner marked the reference not converged"))
        elif r["status"] != "ok":
            conv.append(None)
            note.append("")
        else:
            conv.append(key not in failed)
            note.append("; ".join(failed.get(key, [])))
    df["reference_converged"] = pd.Series(conv, index=df.index, dtype=object)
    df["reference_note"] = note
    nd = df["noise_dominated"] if "noise_dominated" in df.columns else pd.Series([None] * len(df), index=df.index)
    df["rel_l1_noise_dominated"] = [("rel_l1" in _as_list(v)) for v in nd]
    for c in ("firefly_peak_ratio", "firefly_light_fraction"):
        if c not in df.columns:
            df[c] = np.nan
            run.derived.add(c)
    todo = df.index[(df["status"] == "ok") & df["firefly_peak_ratio"].isna()]
    run.firefly_source = "the runner's metrics" if len(todo) < (df["status"] == "ok").sum() else ""
    computed = 0
    for i in todo:
        m = run.read_map(str(df.at[i, "cell_id"]))
        ref, _ = run.read_reference(df.at[i, "reference_key"])
        if m is None or ref is None or m.shape != ref.shape or not np.max(ref) > 0:
            continue
        peak = float(np.max(ref))
        df.at[i, "firefly_peak_ratio"] = float(np.max(m)) / peak
        hot = m > THRESHOLDS.firefly_peak_ratio * peak
        df.at[i, "firefly_light_fraction"] = float(np.sum(m[hot]) / np.sum(m)) if np.sum(m) > 0 else 0.0
        computed += 1
    if computed:
        run.firefly_source = (run.firefly_source + " and " if run.firefly_source else "") + \
            f"the maps in the run folder ({computed} cell(s), computed by the report)"
    missing = int(((df["status"] == "ok") & df["firefly_peak_ratio"].isna()).sum())
    if missing:
        run.notes.append(f"fireflies not assessed for {missing} cell(s): their rows lack firefly_peak_ratio and "
                         "their maps are not in the run folder")


def _as_list(v) -> list:
    if isinstance(v, (list, tuple, np.ndarray)):
        return list(v)
    if isinstance(v, str) and v.startswith("["):
        try:
            return list(json.loads(v))
        except json.JSONDecodeError:
            return []
    return []


def scene_column(df: pd.DataFrame) -> str:
    return "reference_key" if "reference_key" in df.columns and df["reference_key"].astype(str).str.len().gt(0).any() \
        else "scene_id"


def n_scenes(df: pd.DataFrame) -> int:
    return int(df[scene_column(df)].nunique()) if len(df) else 0


def _setting_cols(df: pd.DataFrame) -> list[str]:
    """What makes a (scene, method) setting apart from R: the scene, method, weight and the other axes."""
    cols = [scene_column(df), "method"] + [c for c in ("weight",) if c in df.columns]
    cols += [c for c in df.columns if c.startswith("axis_") and c not in ("axis_radius", "axis_method")
             and c not in cols]
    return cols


def final_cells(run: "Run") -> pd.DataFrame:
    """The cells where the user is done choosing R: per setting, the largest fixed R swept, and every 'auto' cell."""
    ok = run.ok
    if not len(ok):
        return ok
    auto = ok[run.is_auto(ok)]
    fixed = ok[~run.is_auto(ok) & ok["radius_used"].notna()]
    keys = _setting_cols(ok)
    idx = []
    if len(fixed):
        filled = fixed[keys].astype(str)
        idx = list(fixed.groupby([filled[c] for c in keys], sort=False)["radius_used"].idxmax())
    return pd.concat([ok.loc[idx], auto]).sort_index()


# --------------------------------------------------------------------------- failure cases
FAILURE_KINDS = ["failed", "non-finite", "underestimation", "distribution error", "overestimation", "fireflies",
                 "flicker", "outside the model", "reference not converged"]
# Verdicts on accuracy rest on the reference; where it did not converge they are listed but not counted.
ACCURACY_KINDS = ("underestimation", "distribution error", "overestimation", "fireflies", "flicker")


def failure_cases(run: Run) -> pd.DataFrame:
    """Cells where the method breaks, by kind (``FAILURE_KINDS``), against ``THRESHOLDS``.

    Returns the rows of ``run.table`` concerned with columns ``kinds`` (the kinds counted),
    ``unconfirmed`` (accuracy kinds a cell would have but its reference did not converge) and
    ``reasons`` (one sentence per kind, with the numbers)."""
    df = run.table
    if not len(df):
        return df.assign(kinds=[], unconfirmed=[], reasons=[])
    # An animated sequence is judged as a still by its first frame, and over all its frames for flicker.
    df = df[~(later_frames(df) & (df["status"] == "ok"))]
    T = THRESHOLDS
    final = set(final_cells(run).index)
    flick = flicker_verdicts(run)
    kinds, unconf, reasons = [], [], []
    for i, r in df.iterrows():
        k, why = [], []
        if r["status"] != "ok":
            k.append("failed")
            why.append(f"failed: {r.get('error', '') or 'no error recorded'}")
            kinds.append(k), unconf.append([]), reasons.append(why)
            continue
        bad = [c for c in ("captured_energy", "rel_l1") if c in df.columns and not finite(r.get(c))]
        if truthy(r.get("finite")) is False:
            bad.insert(0, "map")
        if bad:
            k.append("non-finite")
            why.append("non-finite: " + ", ".join(bad))
        acc = []
        ce, l1 = r.get("captured_energy"), r.get("rel_l1")
        R = r.get("radius_used")
        at = (f"at R = auto → {fmt_int(R)}" if str(r["radius"]) == "auto" else f"at R = {fmt_int(R)}, the largest "
              "swept") if uses_radius(str(r.get("method", ""))) else "(R does not apply)"
        if i in final and finite(ce) and float(ce) < T.capture_fraction:
            acc.append(("underestimation", f"underestimation: captured energy {float(ce):.4f} < "
                                           f"{T.capture_fraction:g} {at}"))
        if (i in final and finite(ce) and float(ce) >= T.capture_fraction and finite(l1)
                and float(l1) > T.distribution_rel_l1 and not bool(r.get("rel_l1_noise_dominated"))):
            acc.append(("distribution error", f"distribution error: rel L1 {float(l1):.3g} > "
                                              f"{T.distribution_rel_l1:g} with {float(ce):.4f} of the light {at}"))
        se = r.get("captured_energy_stderr")
        if T.overestimates(ce, se if finite(se) else None):
            acc.append(("overestimation", f"overestimation: captured energy {float(ce):.4f} > "
                                          f"{T.overestimate_limit(se if finite(se) else None):.4g} "
                                          f"(1 + max({T.overestimate_tolerance:g}, {T.overestimate_sigmas:g} s.e.))"))
        fp = r.get("firefly_peak_ratio")
        if finite(fp) and float(fp) > T.firefly_peak_ratio:
            lf = r.get("firefly_light_fraction")
            acc.append(("fireflies", f"fireflies: brightest pixel {float(fp):.3g}x the reference's brightest"
                                     + (f", {float(lf):.2%} of the light above {T.firefly_peak_ratio:g}x it"
                                        if finite(lf) else "")))
        fl = flick.get(str(r["cell_id"]))
        if fl is not None:
            acc.append(("flicker", f"flicker over its {fl['frames']} frames: {fl['reasons']}"))
        converged = r.get("reference_converged") is not False and (fl is None or fl["references_converged"])
        u = []
        for kind, text in acc:
            if converged:
                k.append(kind)
                why.append(text)
            else:
                u.append(kind)
                why.append(f"unconfirmed {text}")
        if truthy(r.get("model_valid")) is False:
            k.append("outside the model")
            why.append("outside the model: " + (str(r.get("model_problems") or "") or
                                                 "flagged by the noise-free reference's validity checks"))
        fa = r.get("facing_away")
        if finite(fa) and float(fa) > 0:
            if "outside the model" not in k:
                k.append("outside the model")
            why.append(f"{int(fa)} texel(s) face away from the sun (weight clamped to 0)")
        if not converged:
            k.append("reference not converged")
            why.append("reference not converged: " + (str(r.get("reference_note", "")) or "validation failed"))
        kinds.append(k), unconf.append(u), reasons.append(why)
    out = df.assign(kinds=kinds, unconfirmed=unconf, reasons=reasons)
    return out[out["kinds"].map(len) > 0]


def flicker_verdicts(run: Run) -> dict[str, dict]:
    """First-frame cell id -> {frames, reasons, references_converged} of every sequence of flicker.csv that
    flickers (its ``flicker`` column, judged by the runner against the thresholds of
    :mod:`experiments.thresholds`; re-judged here from its measures where the column is missing)."""
    fl = run.flicker
    if fl is None or not len(fl) or "cell_id_first" not in fl.columns:
        return {}
    from ..flicker import flickers
    conv = {cid: not any(v is False for v in g["reference_converged"]) for cid, g in run.sequences.items()}
    out = {}
    for _, r in fl.iterrows():
        reasons = str(r.get("flicker_reasons", "") or "") if "flicker" in fl.columns else "; ".join(flickers(r))
        if "flicker" in fl.columns and truthy(r.get("flicker")) is not True:
            continue
        if not reasons:
            continue
        cid = str(r["cell_id_first"])
        out[cid] = {"frames": int(r["frames"]), "reasons": reasons, "references_converged": conv.get(cid, True)}
    return out


def fmt_int(v) -> str:
    return str(int(v)) if finite(v) else "?"


def kind_counts(run: Run, cases: pd.DataFrame) -> dict[str, tuple[int, int]]:
    """kind -> (cells, scenes) over the failure cases."""
    out = {}
    col = scene_column(run.table) if len(run.table) else "reference_key"
    for kind in FAILURE_KINDS:
        g = cases[cases["kinds"].map(lambda ks: kind in ks)] if len(cases) else cases
        out[kind] = (len(g), int(g[col].nunique()) if len(g) and col in g.columns else 0)
    return out


# --------------------------------------------------------------------------- R needed, per scene
def radius_table(run: Run) -> pd.DataFrame:
    """Per scene and windowed method: R for 99 % of the light, rel L1 there and with all the light captured."""
    ok = run.ok
    if not len(ok):
        return pd.DataFrame()
    fixed = ok[~run.is_auto(ok) & ok["radius_used"].notna() & ok["captured_energy"].notna()]
    fixed = fixed[[uses_radius(m) for m in fixed["method"]]]
    if not len(fixed):
        return pd.DataFrame()
    keys = _setting_cols(fixed)
    rows = []
    T = THRESHOLDS
    order = {m: i for i, m in enumerate(method_order(fixed["method"]))}
    for _, g in fixed.groupby([fixed[c].astype(str) for c in keys], sort=False):
        g = g.sort_values("radius_used")
        r0 = g.iloc[0]
        hit = g[g["captured_energy"] >= T.capture_fraction]
        allin = g[g["captured_energy"] >= 1 - T.overestimate_tolerance]
        row = {"scene": r0[scene_column(g)], "method": r0["method"], "cells": len(g),
               "radii_swept": f"{int(g['radius_used'].min())}–{int(g['radius_used'].max())}",
               "r99": float(hit["radius_used"].iloc[0]) if len(hit) else np.nan,
               "rel_l1_at_r99": float(hit["rel_l1"].iloc[0]) if len(hit) else np.nan,
               "cell_at_r99": hit["cell_id"].iloc[0] if len(hit) else "",
               "r_all": float(allin["radius_used"].iloc[0]) if len(allin) else np.nan,
               "rel_l1_all_captured": float(allin["rel_l1"].iloc[0]) if len(allin) else np.nan,
               "cell_all_captured": allin["cell_id"].iloc[0] if len(allin) else "",
               "largest_displacement": float(g["largest_displacement"].max()),
               "wavelength_texels": float(r0.get("wavelength_texels", np.nan)) if finite(r0.get("wavelength_texels"))
               else np.nan,
               "reference_converged": r0.get("reference_converged"),
               "_order": order.get(r0["method"], 99)}
        for c in keys[2:]:
            row[c] = r0[c]
        rows.append(row)
    return pd.DataFrame(rows).sort_values(["_order", "largest_displacement"], kind="stable").drop(columns="_order")


# --------------------------------------------------------------------------- timing spread
def timing_groups(run: Run) -> pd.DataFrame:
    """Per method x R x resolution x renderer: cells, frames, the median and spread of the cells' frame times."""
    ok = run.ok
    if not len(ok) or not ok["frame_ms"].notna().any():
        return pd.DataFrame()
    df = ok[ok["frame_ms"].notna()].copy()
    df["R"] = np.where([uses_radius(m) for m in df["method"]], df["radius_used"], np.nan)
    keys = ["method", "R", "resolution", "renderer"]
    for c in keys:
        if c not in df.columns:
            df[c] = ""
    rows = []
    for key, g in df.groupby(keys, dropna=False, sort=False):
        f = g["frame_ms"].astype(float)
        frames = g["timed_frames"].min() if "timed_frames" in g.columns and g["timed_frames"].notna().any() else \
            run.sweep_repeats
        med = float(f.median())
        spread = float((f.max() - f.min()) / med) if med > 0 else np.nan
        lo = g["frame_ms_min"].min() if "frame_ms_min" in g.columns else np.nan
        hi = g["frame_ms_max"].max() if "frame_ms_max" in g.columns else np.nan
        warn = []
        if finite(frames) and frames < THRESHOLDS.min_timed_frames:
            warn.append(f"{int(frames)} timed frames per cell (< {THRESHOLDS.min_timed_frames})")
        if len(g) > 1 and finite(spread) and spread > THRESHOLDS.timing_spread:
            warn.append(f"cells of this workload spread {spread:.0%} of their median ({f.min():.3g}–{f.max():.3g} ms)")
        rows.append(dict(zip(keys, key), cells=len(g), frames=frames, frame_ms=med, frame_ms_lo=float(f.min()),
                         frame_ms_hi=float(f.max()), frame_ms_min=lo, frame_ms_max=hi, spread=spread,
                         warning="; ".join(warn)))
    out = pd.DataFrame(rows)
    order = {m: i for i, m in enumerate(method_order(out["method"]))}
    return out.sort_values(["renderer", "method", "resolution", "R"], key=lambda s: s.map(order) if s.name == "method"
                           else s).reset_index(drop=True)
