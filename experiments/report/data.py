"""A run folder, read for the report: run.json, the results table, completeness, maps, timings.

The results table is ``results.parquet`` (else ``results.csv``); cells whose
``row.json`` exists but that the table does not hold yet (a run interrupted after
they finished) are added from their ``row.json``.  Cells that ``run.json`` lists
but no row records are *missing*; rows with ``status == "failed"`` are *failed*.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np
import pandas as pd

from caustics.errors import InputError

# Columns the report treats as numbers (a CSV or row.json table may hold them as text or None).
NUMERIC_COLUMNS = [
    "radius_used", "resolution", "depth", "zenith", "azimuth", "time", "amplitude", "cycles_x", "cycles_y",
    "max_cycles", "wavelength_texels", "max_slope", "frame_ms", "frame_ms_min", "frame_ms_max", "prepass_ms",
    "pass1_ms", "pass2_ms", "largest_displacement", "radius_over_displacement", "facing_away", "beam_sum",
    "captured_energy", "captured_energy_bright", "captured_energy_dark", "rel_l1", "rel_rmse", "max_abs_error",
    "mean_signed_error", "psnr", "ssim", "delta_e_mean", "delta_e_p95", "noise_rel_rmse", "pixels_within_noise",
    "captured_energy_stderr", "auto_fraction_predicted", "reference_spp", "axis_frequency", "axis_amplitude",
]

CORE_COLUMNS = ["radius_used", "resolution", "zenith", "captured_energy", "rel_l1", "frame_ms",
                "largest_displacement", "facing_away"]

# Tolerance above 1 before a captured energy counts as an overestimate: float32 rounding of the
# two maps' sums reaches ~1e-5, so 0.1 % (or 3 standard errors of a Monte Carlo reference).
OVERESTIMATE_TOLERANCE = 1e-3


@dataclass
class Run:
    path: Path
    info: dict
    table: pd.DataFrame
    table_source: str
    notes: list[str] = field(default_factory=list)

    # ------------------------------------------------------------------ identity
    @property
    def name(self) -> str:
        return self.path.resolve().name

    @property
    def sweep_name(self) -> str:
        return str(self.info.get("sweep", {}).get("sweep", {}).get("name", self.name))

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
    return Run(run_dir, info, table, source, notes)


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
    # Keep run.json's cell order.
    order = {str(c): i for i, c in enumerate(info.get("cells", []))}
    df["_order"] = df["cell_id"].map(order).fillna(len(order)).astype(int)
    return df.sort_values(["_order", "cell_id"]).drop(columns="_order").reset_index(drop=True)


def finite(x) -> bool:
    try:
        return x is not None and math.isfinite(float(x))
    except (TypeError, ValueError):
        return False


def failure_cases(run: Run) -> pd.DataFrame:
    """Cells where the method breaks: failed, overestimating, texels facing away, non-finite, or a stability sweep's.

    Returns the rows of ``run.table`` concerned with a column ``reasons`` (a list of strings)."""
    df = run.table
    if not len(df):
        return df.assign(reasons=[])
    stability = "stability" in run.sweep_name.lower()
    reasons = []
    for _, r in df.iterrows():
        why = []
        if r["status"] != "ok":
            why.append(f"failed: {r.get('error', '') or 'no error recorded'}")
        else:
            ce = r.get("captured_energy")
            se = r.get("captured_energy_stderr")
            tol = max(OVERESTIMATE_TOLERANCE, 3 * float(se) if finite(se) else 0.0)
            if finite(ce) and float(ce) > 1 + tol:
                why.append(f"overestimates: captured energy {float(ce):.4f} > 1 + {tol:.2g}")
            mv = r.get("model_valid") if "model_valid" in df.columns else None
            if mv is not None and str(mv).lower() in ("false", "0", "0.0"):
                why.append("outside the model: " + (str(r.get("model_problems") or "") or
                                                     "flagged by the noise-free reference's validity checks"))
            fa = r.get("facing_away")
            if finite(fa) and float(fa) > 0:
                why.append(f"{int(fa)} texel(s) face away from the sun (weight clamped to 0)")
            bad = [c for c in ("captured_energy", "rel_l1") if c in df.columns and not finite(r.get(c))]
            if ("finite" in df.columns and r.get("finite") is not None and r.get("finite") is not np.nan
                    and str(r.get("finite")).lower() == "false"):
                bad.insert(0, "map")
            if bad:
                why.append("non-finite: " + ", ".join(bad))
        if stability and not why:
            why.append("stability sweep cell")
        reasons.append(why)
    out = df.assign(reasons=reasons)
    return out[out["reasons"].map(len) > 0]
