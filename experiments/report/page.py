"""The report's tables and the two pages written from them: index.html and summary.md.

Tables are built once (:class:`Table`) and rendered both ways.  In the HTML every
number from the results table carries ``data-cell`` (its row's cell id),
``data-col`` (its column in results.parquet) and ``data-value`` (the full-precision
value) so a reader or a test can check the page against the table; the headline's
counts carry ``data-count`` and the thresholds ``data-threshold``.
"""
from __future__ import annotations

import datetime
import html
import json
import math
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from ..thresholds import THRESHOLDS
from .data import (ACCURACY_KINDS, Run, display_path, finite, kind_counts, later_frames, method_order, n_scenes,
                   radius_table, renderer_kind, renderer_label, scene_column, timing_groups, uses_radius)
from .figures import FLICKER_CASE_EXCLUDED, FigureOut, fmt_value


# --------------------------------------------------------------------------- tables
@dataclass
class C:
    """One table cell: its text and, for numbers from the results table, where it came from."""
    text: str
    value: object = None
    col: str | None = None
    cell: str | None = None
    cls: str = ""
    spans: list | None = None      # several numbers in one cell, each with its own provenance


# Significant digits shown per column (captured energy sits near 1, where 4 digits hide the loss).
SIG = {"captured_energy": 6, "captured_energy_bright": 6, "captured_energy_dark": 6, "captured_energy_stderr": 3}


def num(row, col: str, unit: str = "") -> C:
    v = row.get(col) if hasattr(row, "get") else None
    try:
        fv = float(v)
    except (TypeError, ValueError):
        fv = float("nan")
    return C(fmt_value(fv, unit, SIG.get(col, 4)) if not math.isnan(fv) else "n/a", fv, col,
             str(row.get("cell_id", "")) or None)


def _attrs(c: C) -> str:
    attrs = ""
    if c.col:
        attrs += f' data-col="{esc(c.col)}"'
    if c.cell:
        attrs += f' data-cell="{esc(c.cell)}"'
    if c.value is not None and isinstance(c.value, (int, float, np.number)) and not isinstance(c.value, bool):
        attrs += f' data-value="{float(c.value)!r}"'
    return attrs


@dataclass
class Table:
    id: str
    title: str
    columns: list[str]
    rows: list[list]
    caption: str = ""
    empty: str = "(none)"
    collapsed: bool = False        # HTML: inside <details>, opened by a click

    def html(self) -> str:
        h = [f'<section class="table" id="{self.id}">']
        if self.collapsed:
            h.append(f"<details><summary><b>{esc(self.title)}</b> (click to open)</summary>")
        else:
            h.append(f"<h3>{esc(self.title)}</h3>")
        if self.caption:
            h.append(f'<p class="caption">{esc(self.caption)}</p>')
        if not self.rows:
            h.append(f'<p class="empty">{esc(self.empty)}</p>')
        else:
            h.append('<div class="scroll"><table><thead><tr>' + "".join(f"<th>{esc(c)}</th>" for c in self.columns)
                     + "</tr></thead><tbody>")
            for r in self.rows:
                tds = []
                for c in r:
                    c = c if isinstance(c, C) else C(str(c))
                    numeric = c.value is not None and isinstance(c.value, (int, float, np.number))
                    cls = c.cls or ("" if numeric or c.spans else "txt")
                    inner = esc(c.text) if not c.spans else " · ".join(
                        f"<span{_attrs(s)}>{esc(s.text)}</span>" for s in c.spans)
                    tds.append(f"<td{_attrs(c) if not c.spans else ''}{f' class={chr(34)}{cls}{chr(34)}' if cls else ''}"
                               f">{inner}</td>")
                h.append("<tr>" + "".join(tds) + "</tr>")
            h.append("</tbody></table></div>")
        if self.collapsed:
            h.append("</details>")
        h.append("</section>")
        return "\n".join(h)

    def markdown(self) -> str:
        out = [f"### {self.title}", ""]
        if self.caption:
            out += [self.caption, ""]
        if not self.rows:
            return "\n".join(out + [self.empty, ""])
        out.append("| " + " | ".join(md(c) for c in self.columns) + " |")
        out.append("|" + "---|" * len(self.columns))
        for r in self.rows:
            out.append("| " + " | ".join(md(_text(c)) for c in r) + " |")
        return "\n".join(out + [""])


def _text(c) -> str:
    if not isinstance(c, C):
        return str(c)
    return " · ".join(s.text for s in c.spans) if c.spans else c.text


def esc(s) -> str:
    return html.escape(str(s), quote=True)


def md(s) -> str:
    return str(s).replace("|", "\\|").replace("\n", " ")


def _axis_cols(run: Run) -> list[str]:
    return [c for c in run.table.columns if c.startswith("axis_")]


def _row_axes(run: Run, r) -> str:
    return ", ".join(f"{c[5:]}={fmt_value(r[c], sig=6)}" for c in _axis_cols(run) if pd.notna(r.get(c)))


def _axes_text(values: dict) -> str:
    return ", ".join(f"{k}={v}" for k, v in values.items())


def _scene_text(run: Run, r) -> str:
    return ", ".join(f"{c[5:]}={fmt_value(r[c], sig=6)}" for c in _axis_cols(run)
                     if c not in ("axis_radius", "axis_method") and pd.notna(r.get(c))) or "base scene"


def _mark(r) -> str:
    bits = []
    if r.get("reference_converged") is False:
        bits.append("reference not converged")
    if bool(r.get("rel_l1_noise_dominated")):
        bits.append("rel L1 noise-dominated")
    return "; ".join(bits)


def completeness_tables(run: Run) -> list[Table]:
    vals = run.cell_values if run.missing else {}
    missing_rows = [[C(cid, cell=cid), _axes_text(vals.get(cid, {})) or "(axis values unknown)"]
                    for cid in run.missing]
    failed_rows = []
    for _, r in run.failed.iterrows():
        failed_rows.append([C(r["cell_id"], cell=r["cell_id"]),
                            _row_axes(run, r),
                            C(r.get("error", "") or "(no error recorded)", col="error", cell=r["cell_id"], cls="wrap")])
    return [
        Table("table-missing", f"Missing cells ({len(run.missing)} of {len(run.expected)})",
              ["cell", "axis values"], missing_rows,
              "Cells that run.json lists but that have no row: never run, or interrupted; "
              "resume the sweep (caustics sweep … --out RUN) to fill them in.",
              empty=f"None: all {len(run.expected)} cells listed in run.json have a row."),
        Table("table-failed", f"Failed cells ({len(failed_rows)})", ["cell", "axis values", "error"],
              failed_rows, "Cells the runner recorded with status 'failed' and the error it caught; "
              "'caustics sweep … --retry-failed' redoes them.", empty="None: no cell failed."),
    ]


RESULT_COLUMNS = [("radius_used", "R used"), ("captured_energy", "captured energy"),
                  ("captured_energy_stderr", "± stderr"), ("rel_l1", "rel L1"), ("rel_rmse", "rel RMSE"),
                  ("ssim", "SSIM"), ("psnr", "PSNR (dB)"), ("delta_e_mean", "ΔE mean"),
                  ("noise_rel_rmse", "noise rel RMSE"), ("pixels_within_noise", "within 3σ"),
                  ("firefly_peak_ratio", "peak / ref. peak"),
                  ("frame_ms", "frame (ms)"), ("largest_displacement", "D (px)"), ("facing_away", "facing away")]


def results_table(run: Run) -> Table:
    axes = _axis_cols(run)
    cols = [c for c, _ in RESULT_COLUMNS if c in run.table.columns and run.table[c].notna().any()]
    rows = []
    # An animated sequence by its first frame (its other finished frames: flicker table and results.parquet).
    shown = run.table[~(later_frames(run.table) & (run.table["status"] == "ok"))] if len(run.table) else run.table
    hidden = len(run.table) - len(shown)
    for _, r in shown.iterrows():
        cid = r["cell_id"]
        mark = _mark(r)
        row = [C(cid, cell=cid), C(r["status"], col="status", cell=cid, cls="bad" if r["status"] != "ok" else ""),
               C(r.get("method", ""), col="method", cell=cid)]
        row += [C(fmt_value(r.get(a), sig=6), col=a, cell=cid) for a in axes]
        for c in cols:
            x = num(r, c)
            if c in run.derived:  # computed by the report: no results-table column to point at
                x.col = None
            if c in ("rel_l1", "rel_rmse", "ssim", "psnr", "delta_e_mean") and r.get("reference_converged") is False:
                x.cls = "unconv"
            if c == "rel_l1" and bool(r.get("rel_l1_noise_dominated")):
                x.cls = "noise"
            row.append(x)
        row.append(C(mark, cls="mark" if mark else "txt"))
        rows.append(row)
    head = ["cell", "status", "method"] + [a[5:] for a in axes] + [dict(RESULT_COLUMNS)[c] for c in cols] + ["marks"]
    return Table("table-results", f"Every cell ({len(rows)} rows" + (f"; {hidden} later frames of animated "
                 "sequences are in results.parquet" if hidden else "") + ")", head, rows,
                 f"The results table ({run.table_source}), one row per cell; the metrics are those of 'caustics "
                 "compare' (captured energy = Σmap/Σreference; rel L1 = Σ|m−r|/Σr; D = largest displacement in "
                 "pixels). Errors of cells whose reference did not converge are struck through and marked; a rel L1 "
                 "the reference's noise dominates is dotted.", empty="No cell has finished.", collapsed=True)


def _agg_keys(df: pd.DataFrame) -> pd.DataFrame:
    df = df.copy()
    df["R"] = [fmt_value(r) if uses_radius(m) else "any (no effect)" for m, r in zip(df["method"], df["radius_used"])]
    df.loc[df["radius"].astype(str) == "auto", "R"] = "auto"
    return df


def aggregate_table(run: Run) -> Table:
    """Per method x R x resolution: how many cells and scenes, and the spread of their accuracy and time."""
    ok = run.ok
    head = ["method", "R", "resolution", "cells", "scenes", "references not converged", "captured energy min–max",
            "rel L1 median (converged)", "rel L1 max (converged)", "rel L1 median (all)", "frame median (ms)"]
    if not len(ok):
        return Table("table-aggregate", "Accuracy and time per method, R and resolution", head, [],
                     empty="No cell has finished.")
    df = _agg_keys(ok)
    order = {m: i for i, m in enumerate(method_order(df["method"]))}
    rows = []
    keys = ["method", "R", "resolution"]
    groups = sorted(df.groupby(keys, dropna=False), key=lambda kv: (order.get(kv[0][0], 99), kv[0][2],
                                                                    float(kv[0][1]) if kv[0][1][:1].isdigit() else 1e9))
    for (m, R, res), g in groups:
        conv = g[[v is not False for v in g["reference_converged"]]]
        ce = g["captured_energy"].dropna()
        unc = len(g) - len(conv)
        rows.append([m, R, fmt_value(res), str(len(g)), str(n_scenes(g)),
                     C(str(unc), cls="unconv-count" if unc else ""),
                     f"{ce.min():.6g}–{ce.max():.6g}" if len(ce) else "n/a",
                     fmt_value(conv["rel_l1"].median()) if len(conv) else "n/a (none converged)",
                     fmt_value(conv["rel_l1"].max()) if len(conv) else "n/a",
                     C(fmt_value(g["rel_l1"].median()), cls="unconv" if unc else ""),
                     fmt_value(g["frame_ms"].median())])
    return Table("table-aggregate", "Accuracy and time per method, R and resolution", head, rows,
                 "Every finished cell, aggregated over the scenes (frequencies, amplitudes and other axes) of each "
                 "method, R and resolution; methods that R does not affect are aggregated over every R. 'converged': "
                 "only cells whose reference passed its validation; 'all' includes the others (struck through when "
                 "any is among them). The per-cell table is at the end of the page.")


def timings_tables(run: Run) -> list[Table]:
    tg = timing_groups(run)
    ok = run.ok
    head = ["method", "R", "resolution", "renderer", "cells", "frames per cell", "frame median (ms)",
            "cell medians min–max (ms)", "frames min–max (ms)", "pass medians (ms)", "warning"]
    rows = []
    for _, g in tg.iterrows():
        cells = ok[(ok["method"] == g["method"]) & (ok["resolution"] == g["resolution"])]
        if finite(g["R"]):
            cells = cells[cells["radius_used"] == g["R"]]
        passes = [c for c in ("prepass_ms", "pass1_ms", "pass2_ms") if c in cells.columns] + sorted(
            c for c in cells.columns if c.endswith("_ms") and c not in ("prepass_ms", "pass1_ms", "pass2_ms")
            and not c.startswith("frame"))
        ptxt = ", ".join(f"{p[:-3]} {cells[p].median():.3g}" for p in passes if cells[p].notna().any())
        rows.append([g["method"], fmt_value(g["R"]) if finite(g["R"]) else "any (no effect)", fmt_value(g["resolution"]),
                     f"{renderer_kind(g['renderer'])}", str(g["cells"]), fmt_value(g["frames"]),
                     fmt_value(g["frame_ms"]), f"{g['frame_ms_lo']:.4g}–{g['frame_ms_hi']:.4g}",
                     f"{fmt_value(g['frame_ms_min'])}–{fmt_value(g['frame_ms_max'])}", C(ptxt, cls="wrap"),
                     C(g["warning"], cls="bad" if g["warning"] else "txt")])
    renderers = sorted({x for x in ok.get("renderer", []) if x}) if len(ok) else []
    n_warn = int((tg["warning"] != "").sum()) if len(tg) else 0
    shared = shared_timing_note(run)
    agg = Table("table-timings", "Frame and pass times per method, R and resolution", head, rows,
                "Per workload (method, R, resolution, renderer): the median over its cells of each cell's median frame "
                "time (the warm-up frame dropped), the range of the cells' medians (the same workload timed in several "
                "cells: timing noise), the fastest and slowest single frame, and each pass's median. Renderer: "
                + ("; ".join(renderer_label(r) for r in renderers) or "unknown") + ". On a CPU rasteriser the clock "
                "is the wall clock around ctx.finish() (GL timer queries are not trustworthy there); on a GPU "
                f"driver, GL timer queries. {n_warn} workload(s) carry a spread warning (fewer than "
                f"{THRESHOLDS.min_timed_frames} frames per cell, or cell medians spread by more than "
                f"{THRESHOLDS.timing_spread:.0%})."
                + (f" Cells were {shared}." if shared else ""),
                empty="No finished cell, so no timings.")
    return [agg, per_cell_timings_table(run)]


def shared_timing_note(run: Run) -> str:
    """Said wherever timings are shown when several worker processes ran cells at once: their frames
    contended for the same GPU or CPU cores, so a cell's time is not the method's alone."""
    try:
        workers = int(run.info.get("workers") or 1)
    except (TypeError, ValueError):
        return ""
    if workers <= 1:
        return ""
    return (f"timed by {workers} worker processes at once on one machine (they share its GPU or CPU cores, so "
            "frame times contend; reports/benchmarks/ has single-process, interleaved timings)")


def per_cell_timings_table(run: Run) -> Table:
    ok = run.ok
    rows = []
    for _, r in ok.iterrows():
        cid = r["cell_id"]
        t = run.pass_timings(cid)
        reps = next((v.get("repeats") for v in t.values() if isinstance(v, dict) and "repeats" in v),
                    r.get("timed_frames") if finite(r.get("timed_frames")) else None)
        passes = [p for p in t] or [c[:-3] for c in ("prepass_ms", "pass1_ms", "pass2_ms", "gather_ms", "splat_ms",
                                                     "resolve_ms", "spline_x_ms", "spline_y_ms", "mesh_ms")
                                    if c in ok.columns and finite(r.get(c))]
        spans = []
        for p in passes:
            x = num(r, f"{p}_ms")
            tp = t.get(p, {})
            x.text = f"{p} {x.text}" + (f" ({tp.get('min_ms', float('nan')):.4g}–{tp.get('max_ms', float('nan')):.4g})"
                                        if tp else "")
            spans.append(x)
        rows.append([C(cid, cell=cid), r.get("method", ""), C(str(r["radius"]), col="radius", cell=cid),
                     num(r, "resolution"), C(str(int(reps)) if reps is not None else "?"), num(r, "frame_ms"),
                     C(f"{fmt_value(r.get('frame_ms_min'))}–{fmt_value(r.get('frame_ms_max'))}"),
                     C("", spans=spans) if spans else C("n/a"), C(r.get("clock", ""), cls="wrap")])
    return Table("table-timings-cells", f"Per-pass times of every cell ({len(rows)})",
                 ["cell", "method", "R", "resolution", "frames", "frame median (ms)", "frame min–max (ms)",
                  "pass medians (ms; min–max over frames)", "clock"], rows,
                 "Each pass's median (and range over the timed frames) from the map's EXR header; only the passes "
                 "a method has.", empty="No finished cell, so no timings.", collapsed=True)


def validation_table(run: Run) -> Table:
    v = run.validation
    title = "Validation results that make the reference trustworthy"
    head = ["check", "scope", "value", "expected", "tolerance", "passed", "detail"]
    if v is None:
        return Table("table-validation", title, head, [],
                     empty="validation.json is missing from the run folder: no check of the reference (flat "
                           "water, energy conservation, estimator agreement) was recorded for this run, so its "
                           "accuracy figures rest on an unverified reference.")
    rows = []
    for x in v:
        passed = x.get("passed")
        rows.append([C(str(x.get("check", "?")), cls="wrap"), C(str(x.get("scope", "")), cls="wrap"),
                     _vtext(x.get("value")), _vtext(x.get("expected")), C(str(x.get("tolerance", "")), cls="wrap")
                     if not isinstance(x.get("tolerance"), (int, float)) else _vtext(x.get("tolerance")),
                     C("yes" if passed is True else "NO" if passed is False else str(passed),
                       cls="" if passed is True else "bad"), C(str(x.get("detail", "")), cls="wrap")])
    n_pass = sum(1 for x in v if x.get("passed") is True)
    return Table("table-validation", title, head, rows,
                 f"From the run's validation.json: {n_pass} of {len(v)} checks passed. Energy conservation: each "
                 "reference's tile mean against the closed-form surface sum; estimator agreement: a Monte Carlo "
                 "reference against the noise-free one, per pixel; flat water: against cos(zenith) T(zenith). A "
                 "reference with a failed check is 'not converged' throughout this report.")


def _vtext(v) -> C:
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        return C(fmt_value(v, sig=9), float(v))
    return C("" if v is None else (json.dumps(v) if isinstance(v, (list, dict)) else str(v)), cls="wrap")


def _uniq(df: pd.DataFrame, col: str) -> str:
    if col not in df.columns:
        return "n/a"
    vals = sorted({str(x) for x in df[col].dropna() if str(x)})
    return "; ".join(vals) if vals else "none recorded"


def revision_text(run: Run) -> str:
    rev = str(run.info.get("code_revision", "") or "unknown")
    return rev if rev != "unknown" else "unknown (run.json records none: the run was made on a copy without .git)"


def environment_table(run: Run) -> Table:
    info, df = run.info, run.table
    from caustics.provenance import code_revision
    ref = run.reference_spec
    rends = sorted({str(x) for x in df.get("renderer", pd.Series(dtype=str)).dropna() if str(x)})
    rows = [
        ["run folder", display_path(run.path)],
        ["sweep", f"{run.sweep_name} ({info.get('source', '') or 'no source file'})"],
        ["code revision (run)", revision_text(run)],
        ["code revision (report)", code_revision()],
        ["run started", str(info.get("started", "unknown"))],
        ["run resumed", "; ".join(info.get("resumed", [])) or "never"],
        ["report generated", datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")],
        ["host", str(info.get("host", "unknown"))],
        ["platform", str(info.get("platform", "unknown"))],
        ["backend, workers", f"{info.get('backend', '?')}, {info.get('workers', '?')}"],
        ["renderer (GL_RENDERER)", "; ".join(renderer_label(r) for r in rends) or "none recorded"],
        ["GL version", _uniq(df, "gl_version")],
        ["timing clock", _uniq(df, "clock")],
        ["CPU", _uniq(df, "cpu")],
        ["LP_NUM_THREADS (llvmpipe)", _uniq(df, "lp_num_threads")],
        ["GPU ids (CAUSTICS_GPU)", _uniq(df, "gpu") if _uniq(df, "gpu") not in ("none recorded", "n/a") else
         "none (single device or CPU rasteriser)"],
        ["reference", ", ".join(f"{k}={v}" for k, v in sorted(ref.items())) or "unknown"],
        ["reference variant (Mitsuba)", _uniq(df, "reference_variant")],
        ["fireflies assessed from", run.firefly_source or "nothing (see the notes)"],
    ]
    for k, v in sorted((info.get("software") or {}).items()):
        rows.append([f"version: {k}", str(v)])
    return Table("table-environment", "Environment", ["", "value"], [[a, C(b, cls="wrap")] for a, b in rows],
                 "Where and with what the run was made (run.json and the results table), and when this report was "
                 "written.")


def thresholds_table() -> Table:
    rows = [[C(name, cls="txt"), C(fmt_value(v, sig=6), v, col=None), C(text, cls="wrap")]
            for name, v, text in THRESHOLDS.describe()]
    return Table("table-thresholds", "Thresholds (experiments/thresholds.py)", ["name", "value", "what it decides"],
                 rows, "Every threshold the failure cases, marks and warnings of this report use, from one place; "
                       "the runner's 'overestimate' column uses the same limit. A rel L1 is 'noise-dominated' when "
                       "caustics compare lists it in noise_dominated (at most twice the reference noise's own floor).")


def stability_table(run: Run, cases: pd.DataFrame) -> Table:
    rows = []
    for _, r in cases.iterrows():
        cid = r["cell_id"]
        z = r.get("zenith")
        cot = 1 / math.tan(math.radians(float(z))) if finite(z) and float(z) > 0 else float("inf")
        rows.append([C(cid, cell=cid), C(r.get("method", ""), cls="txt"), C(_scene_text(run, r), cls="wrap"),
                     C(", ".join(r["kinds"]), cls="bad"), C("; ".join(r["reasons"]), cls="why"),
                     num(r, "radius_used"), num(r, "captured_energy"), num(r, "rel_l1"),
                     num(r, "largest_displacement"), num(r, "max_slope"),
                     C(fmt_value(cot) if math.isfinite(cot) else "∞", cot if math.isfinite(cot) else None)])
    return Table("table-stability", f"Failure cases ({len(rows)} cells)",
                 ["cell", "method", "scene", "kinds", "why", "R used", "captured energy", "rel L1", "D (px)",
                  "max slope", "cot(zenith)"], rows,
                 "Every cell with a failure of some kind, against the thresholds above: failed; non-finite; "
                 "underestimation and distribution error at the R where the user is done (the largest R swept for "
                 "the scene, or 'auto'); overestimation and fireflies at any R; outside the model (texels facing "
                 "away from the sun, crest shadows, rays meeting the surface again: the model holds while the slope "
                 "along the sun's azimuth stays below cot(zenith)); reference not converged. Verdicts on accuracy "
                 "over a reference that did not converge are listed as 'unconfirmed' and not counted as the "
                 "method's.", empty="None: no cell has a failure of any kind.")


def radius_needed_table(run: Run) -> Table:
    rt = radius_table(run)
    head = ["method", "scene", "radii swept", "R for 99 %", "rel L1 at that R", "R with all the light",
            "rel L1 with all the light", "D (px)", "texels per wave", "reference"]
    rows = []
    ok = run.ok.set_index("cell_id") if len(run.ok) else None
    for _, r in rt.iterrows():
        scene = _scene_text(run, ok.loc[r["cell_at_r99"] or r["cell_all_captured"]]) if ok is not None and (
            r["cell_at_r99"] or r["cell_all_captured"]) else str(r["scene"])
        if ok is not None and not (r["cell_at_r99"] or r["cell_all_captured"]):
            g = run.ok[(run.ok[scene_column(run.ok)] == r["scene"]) & (run.ok["method"] == r["method"])]
            scene = _scene_text(run, g.iloc[0]) if len(g) else scene
        conv = r["reference_converged"] is not False
        l1 = C(fmt_value(r["rel_l1_at_r99"]), r["rel_l1_at_r99"] if finite(r["rel_l1_at_r99"]) else None,
               "rel_l1" if r["cell_at_r99"] else None, r["cell_at_r99"] or None, "" if conv else "unconv")
        l1b = C(fmt_value(r["rel_l1_all_captured"]),
                r["rel_l1_all_captured"] if finite(r["rel_l1_all_captured"]) else None,
                "rel_l1" if r["cell_all_captured"] else None, r["cell_all_captured"] or None, "" if conv else "unconv")
        rows.append([r["method"], C(scene, cls="wrap"), r["radii_swept"],
                     C(fmt_value(r["r99"]) if finite(r["r99"]) else "not reached", cls="" if finite(r["r99"]) else "bad"),
                     l1, fmt_value(r["r_all"]) if finite(r["r_all"]) else "not reached", l1b,
                     fmt_value(r["largest_displacement"]), fmt_value(r["wavelength_texels"]),
                     C("converged" if conv else "NOT converged", cls="" if conv else "mark")])
    return Table("table-radius", "R needed per scene", head, rows,
                 f"Per scene and windowed method: the smallest swept R that captures {THRESHOLDS.capture_fraction:g} of "
                 f"the light, the rel L1 there, the smallest R that captures all of it (within "
                 f"{THRESHOLDS.overestimate_tolerance:g}) and the rel L1 there: capturing the light is not being right. "
                 "D is the largest beam displacement (pixels), texels per wave the shortest wavelength in texels.",
                 empty="No windowed method at fixed radii in this run.")


def flicker_table(run: Run) -> Table | None:
    fl = run.flicker
    if fl is None or not len(fl):
        return None
    pixel = "invented_change_mean" in fl.columns
    case_cols = [c for c in fl.columns if c.startswith("axis_") and c not in FLICKER_CASE_EXCLUDED]
    keys = [c for c in fl.columns if c not in FLICKER_VALUES and c not in case_cols and c not in FLICKER_HIDDEN
            and fl[c].astype(str).nunique() > 1]
    cols = [c for c in FLICKER_VALUES if c in fl.columns]
    order = {m: i for i, m in enumerate(method_order(fl["method"]))} if "method" in fl.columns else {}
    fl = fl.assign(_o=[order.get(m, 99) for m in fl.get("method", [""] * len(fl))]).sort_values("_o", kind="stable")
    rows = []
    for _, r in fl.iterrows():
        cid = str(r.get("cell_id_first", "")) or None
        case = ", ".join(f"{c[5:]}={fmt_value(r[c], sig=4)}" for c in case_cols if pd.notna(r.get(c))) or "base scene"
        row = [C(case, cls="wrap")] if case_cols else []
        row += [C(str(r[c]), cls="txt") if isinstance(r[c], str) else C(fmt_value(r[c]), r[c] if isinstance(
            r[c], (int, float, np.number)) else None) for c in keys]
        for c in cols:
            v = r[c]
            if c == "flicker":
                row.append(C("FLICKERS" if str(v).lower() == "true" else "steady",
                             cls="bad" if str(v).lower() == "true" else ""))
            elif c == "flicker_reasons":
                row.append(C("" if pd.isna(v) else str(v), cls="why"))
            else:
                row.append(C(fmt_value(v), float(v) if isinstance(v, (int, float, np.number)) and not isinstance(
                    v, bool) else None, None, cid))
        rows.append(row)
    head = (["case"] if case_cols else []) + keys + [FLICKER_LABELS.get(c, c) for c in cols]
    n_fl = int(fl["flicker"].astype(str).str.lower().eq("true").sum()) if "flicker" in fl.columns else 0
    cap = ("From the run's flicker.csv: one row per animated sequence (cells that differ only in time, >= 3 frames), "
           "the spread (standard deviation over frames) of captured energy and rel L1 and the mean frame-to-frame "
           "jump of captured energy, with the relative spread of the reference's own tile mean for scale.")
    if pixel:
        cap += (" Against the reference's own motion (experiments/flicker.py): the invented change per frame "
                "||ΔM − ΔR||₁ / ||R||₁ (mean and largest step) beside the map's and the reference's own change; the "
                "error's RMS "
                "above the waves' highest frequency over the tile mean (error HF) and its share of the error's "
                "time-varying power; the captured energy's range; pixels that pop. A sequence flickers when a pixel "
                f"pops, its captured energy ranges by more than {THRESHOLDS.flicker_energy_swing:g}, or its map "
                f"changes between frames by more than {THRESHOLDS.flicker_change_ratio:g}x the reference's own "
                f"change (thresholds above): {n_fl} of {len(fl)} do.")
    return Table("table-flicker", f"Flicker over animated sequences ({len(fl)})", head, rows, cap,
                 collapsed=len(rows) > 30)


FLICKER_VALUES = ["radius_used", "radius_over_displacement", "wavelength_texels", "frames", "fps", "time_first",
                  "time_last", "captured_energy_mean", "captured_energy_spread", "captured_energy_min",
                  "captured_energy_max", "captured_energy_mean_jump", "rel_l1_mean", "rel_l1_spread",
                  "reference_mean_rel_spread", "map_change_mean", "invented_change_mean", "invented_change_max",
                  "reference_change_mean", "error_hf_rms", "error_hf_fraction", "pop_pixels", "pop_ratio_max",
                  "flicker", "flicker_reasons"]
FLICKER_LABELS = {"radius_used": "R", "radius_over_displacement": "R / D", "wavelength_texels": "texels per wave",
                  "captured_energy_mean": "captured energy mean", "captured_energy_spread": "captured energy spread",
                  "captured_energy_min": "captured energy min", "captured_energy_max": "captured energy max",
                  "captured_energy_mean_jump": "captured energy mean jump", "rel_l1_mean": "rel L1 mean",
                  "rel_l1_spread": "rel L1 spread", "reference_mean_rel_spread": "reference mean rel. spread",
                  "map_change_mean": "map change mean", "invented_change_mean": "invented change mean", "invented_change_max": "invented change max",
                  "reference_change_mean": "reference change mean", "error_hf_rms": "error HF (of mean)",
                  "error_hf_fraction": "error HF fraction", "pop_pixels": "pixels that pop",
                  "pop_ratio_max": "worst jump / allowance", "flicker": "verdict", "flicker_reasons": "why"}
# Columns of flicker.csv that identify or describe a sequence but are not shown (the case and the values are).
FLICKER_HIDDEN = {"cell_id_first", "radius", "size", "depth", "amplitude", "cycles_x", "cycles_y", "n_waves",
                  "frame_interval_s", "uniform_frames", "largest_displacement_max", "wave_frequency_hz",
                  "rel_l1_max", "captured_energy_hf", "pop_events", "pop_pixel_fraction",
                  "worst_step", "worst_time", "periodic", "reference_estimator", "weight", "resolution", "ior",
                  "azimuth", "zenith"}


# --------------------------------------------------------------------------- at a glance
@dataclass
class Count:
    """A number of the headline, tagged so the page can be checked against results.parquet."""
    key: str
    value: float
    text: str


def _count(key: str, value, text: str | None = None) -> Count:
    return Count(key, value, text if text is not None else fmt_value(value))


def _plural(n: int, word: str) -> str:
    return f"{word}{'' if n == 1 else 's'}"


def glance(run: Run, cases: pd.DataFrame) -> list[list]:
    """The headline: lists of parts (text, or :class:`Count`)."""
    ok, out = run.ok, []
    methods = method_order(ok["method"]) if len(ok) else []
    S = n_scenes(ok)
    out.append([_count("cells", len(run.expected)), " cells in the sweep: ", _count("finished", len(run.finished)),
                " finished, ", _count("failed", len(run.failed)), " failed, ", _count("missing", len(run.missing)),
                " missing; ", _count("scenes", S), f" {_plural(S, 'scene')} under ", _count("methods", len(methods)),
                f" {_plural(len(methods), 'method')} (" + ", ".join(methods) + ")."])
    if len(ok) and ok["frame_ms"].notna().any():
        tg = timing_groups(run)
        for rend, g in tg.groupby("renderer", sort=True):
            parts = [f"How fast on {renderer_label(rend)}: "]
            bits = []
            for m in method_order(g["method"]):
                gm = g[g["method"] == m]
                lo, hi = gm["frame_ms"].min(), gm["frame_ms"].max()
                bits.append(f"{m} {lo:.3g}–{hi:.3g} ms" if f"{lo:.3g}" != f"{hi:.3g}" else f"{m} {lo:.3g} ms")
            parts.append("; ".join(bits) + " per frame (median of each method, R and resolution); ")
            within = int((g["frame_ms"] <= THRESHOLDS.frame_budget_ms).sum())
            parts += [_count(f"within_budget.{rend}", within), f" of {len(g)} workloads fit the "
                      f"{THRESHOLDS.frame_budget_ms:.1f} ms budget of 60 Hz"]
            nw = int((g["warning"] != "").sum())
            if nw:
                parts += ["; timing spread warning on ", _count(f"timing_warnings.{rend}", nw), " (see Speed)"]
            shared = shared_timing_note(run)
            if shared:
                parts += ["; ", shared]
            out.append(parts + ["."])
    if len(ok) and ok["captured_energy"].notna().any():
        conv = ok[[v is not False for v in ok["reference_converged"]]]
        unc = len(ok) - len(conv)
        parts = ["How wrong (cells with a converged reference): "]
        if len(conv):
            ce, l1 = conv["captured_energy"].dropna(), conv["rel_l1"].dropna()
            parts.append(f"captured energy {ce.min():.6g}–{ce.max():.6g}, relative L1 {l1.min():.3g}–{l1.max():.3g} "
                         f"over {len(conv)} cells")
        else:
            parts.append("none: no cell's reference converged")
        if unc:
            ns = n_scenes(ok[[v is False for v in ok["reference_converged"]]])
            parts += ["; ", _count("reference_not_converged_cells", unc), f" {_plural(unc, 'cell')} over ",
                      _count("reference_not_converged_scenes", ns),
                      f" {_plural(ns, 'scene')} have a reference that did not converge (marked throughout)"]
        nd = int(ok["rel_l1_noise_dominated"].sum())
        if nd:
            parts += ["; the reference's noise dominates the rel L1 of ", _count("noise_dominated", nd), " cells"]
        out.append(parts + ["."])
        rt = radius_table(run)
        if len(rt):
            parts = [f"R needed to capture {THRESHOLDS.capture_fraction:.0%} of the light: "]
            bits = []
            for m in method_order(rt["method"]):
                g = rt[rt["method"] == m]
                got = g["r99"].dropna()
                b = [f"{m} "]
                if len(got):
                    b.append(f"{int(got.min())}–{int(got.max())} px" if got.min() != got.max()
                             else f"{int(got.min())} px")
                    b += [" over ", _count(f"r99_scenes.{m}", int(g.loc[g['r99'].notna(), 'scene'].nunique())),
                          f" of {g['scene'].nunique()} scenes"]
                else:
                    b.append(f"never within the radii swept (0 of {g['scene'].nunique()} scenes)")
                never = int(g["r99"].isna().sum())
                if never and len(got):
                    b.append(f" ({never} never within R ≤ {g['radii_swept'].iloc[0].split('–')[-1]})")
                bits.append(b)
            for k, b in enumerate(bits):
                parts += (["; "] if k else []) + b
            nr = [m for m in methods if not uses_radius(m)]
            if nr:
                parts.append("; R does not apply to " + ", ".join(nr))
            out.append(parts + ["."])
    fl = run.flicker
    if fl is not None and len(fl) and "invented_change_mean" in fl.columns:
        out.append(flicker_glance(run, fl))
    counts = kind_counts(run, cases)
    n_cells = len(cases)
    nsc = n_scenes(cases) if len(cases) else 0
    parts = ["Where it breaks: ", _count("failure_cells", n_cells), f" {_plural(n_cells, 'cell')} over ",
             _count("failure_scenes", nsc), f" {_plural(nsc, 'scene')}"]
    nz = [(k, c) for k, c in counts.items() if c[0]]
    if nz:
        parts.append(": ")
        for j, (k, (c, s)) in enumerate(nz):
            parts += (["; "] if j else []) + [f"{k} ", _count(f"kind.{k}", c), f" {_plural(c, 'cell')} (",
                                              _count(f"kind_scenes.{k}", s), f" {_plural(s, 'scene')})"]
    unconf = {}
    for us in cases.get("unconfirmed", []):
        for u in us:
            unconf[u] = unconf.get(u, 0) + 1
    if unconf:
        parts.append("; over references that did not converge, unconfirmed: " + ", ".join(
            f"{k} {v}" for k, v in unconf.items()))
    zero = [k for k, c in counts.items() if not c[0] and k in ACCURACY_KINDS]
    if zero:
        parts.append("; none of " + ", ".join(zero))
    out.append(parts + [" (thresholds below)."])
    v = run.validation
    out.append(["Reference validation: " + ("validation.json missing." if v is None else
                f"{sum(1 for x in v if x.get('passed') is True)} of {len(v)} checks passed.")])
    return out


def flicker_glance(run: Run, fl: pd.DataFrame) -> list:
    """How steady: the animated sequences, and per method how many flicker and the worst."""
    frames = sorted({int(v) for v in fl["frames"].dropna()})
    fps = sorted({f"{float(v):.3g}" for v in fl.get("fps", pd.Series(dtype=float)).dropna()})
    flick = fl["flicker"].astype(str).str.lower().eq("true") if "flicker" in fl.columns else pd.Series(False,
                                                                                                        index=fl.index)
    parts = ["How steady (", _count("sequences", len(fl)), f" animated {_plural(len(fl), 'sequence')} of "
             f"{'/'.join(map(str, frames))} frames at {'/'.join(fps)} fps, against the noise-free reference's own "
             "motion): "]
    bits = []
    for m in method_order(fl["method"]):
        g = fl[fl["method"] == m]
        n = int(flick[g.index].sum())
        ratio = g["map_change_mean"].astype(float) / g["reference_change_mean"].astype(float)
        w = g.loc[ratio.fillna(-1).idxmax()]
        bits.append([f"{m} ", _count(f"flicker_sequences.{m}", n), f" of {len(g)} flicker (its map changes up to "
                     f"{float(ratio.max()):.3g}x as much as the reference"
                     + (f", {int(w['pop_pixels'])} pixels pop" if finite(w.get("pop_pixels")) and w["pop_pixels"] > 0
                        else "") + ")"])
    for k, b in enumerate(bits):
        parts += (["; "] if k else []) + b
    return parts + [f" (flicker: a pixel pops, the captured energy ranges by more than "
                    f"{THRESHOLDS.flicker_energy_swing:g}, or the map changes by more than "
                    f"{THRESHOLDS.flicker_change_ratio:g}x the reference)."]


def glance_text(item: list) -> str:
    return "".join(p.text if isinstance(p, Count) else str(p) for p in item)


def glance_html(item: list) -> str:
    return "".join(f'<span data-count="{esc(p.key)}" data-value="{float(p.value)!r}">{esc(p.text)}</span>'
                   if isinstance(p, Count) else esc(p) for p in item)


# --------------------------------------------------------------------------- pages
CSS = """
body{font-family:system-ui,-apple-system,'Segoe UI',sans-serif;margin:0 auto;max-width:1200px;padding:1em 2em;
color:#222;line-height:1.4}
h1{font-size:1.6em;margin-bottom:.2em} h2{border-bottom:1px solid #ccc;padding-bottom:.2em;margin-top:1.6em}
h3{margin-bottom:.3em} figure{margin:1em 0;padding:.5em;border:1px solid #e3e3e3;background:#fafafa}
figure img{max-width:100%;height:auto;display:block;margin:0 auto}
figcaption,.caption{font-size:.88em;color:#444;margin-top:.4em}
.skipped{color:#8a5a00;background:#fff6e0;padding:.5em;border-left:4px solid #e0a000}
.scroll{overflow-x:auto;max-width:100%} table{border-collapse:collapse;font-size:.8em;margin:.3em 0}
th,td{border:1px solid #ddd;padding:2px 6px;text-align:right;vertical-align:top}
th{background:#f0f0f0;position:sticky;top:0;text-align:left;white-space:normal}
td{white-space:nowrap} td:first-child,th:first-child{text-align:left}
td.bad{color:#b00000;font-weight:600;white-space:normal;text-align:left;max-width:18em}
td.wrap{white-space:normal;text-align:left;max-width:34em;overflow-wrap:anywhere}
td.txt{text-align:left;white-space:normal}
td.why{white-space:normal;text-align:left;min-width:26em;max-width:40em}
td.unconv{text-decoration:line-through;color:#8a5a00} td.noise{text-decoration:underline dotted;color:#555}
td.mark{color:#8a5a00;white-space:normal;text-align:left} td.unconv-count{color:#8a5a00;font-weight:600}
details summary{cursor:pointer;margin:.6em 0}
.glance{background:#eef5ff;border:1px solid #bcd4f5;padding:.6em 1.2em} .notes{color:#8a5a00}
.empty{font-style:italic;color:#555} code{overflow-wrap:anywhere}
"""


def figure_html(f: FigureOut) -> str:
    if f.skipped:
        return (f'<figure id="fig-{f.key}" class="skipped-figure"><h3>{esc(f.title)}</h3>'
                f'<p class="skipped">Not drawn for this run: {esc(f.skipped)}.</p></figure>')
    data = f' <a href="{esc(f.csv)}">plotted numbers (CSV)</a>' if f.csv else ""
    return (f'<figure id="fig-{f.key}"><h3>{esc(f.title)}</h3>'
            f'<img src="{esc(f.file)}" alt="{esc(f.title)}">'
            f'<figcaption>{esc(f.caption)}{data}</figcaption></figure>')


def figure_md(f: FigureOut) -> str:
    if f.skipped:
        return f"### {f.title}\n\nNot drawn for this run: {f.skipped}.\n"
    data = f" [Plotted numbers (CSV)]({f.csv})." if f.csv else ""
    return f"### {f.title}\n\n![{f.title}]({f.file})\n\n*{f.caption}*{data}\n"


ACCURACY_FIGURES = ("energy_vs_radius", "underestimation", "energy_collapse", "error_heatmap")
SPEED_FIGURES = ("speed_vs_accuracy", "frame_vs_radius", "frame_vs_resolution", "benchmarks", "roofline")
FLICKER_FIGURES = ("flicker_vs_radius", "flicker_vs_texels")


@dataclass
class Page:
    run: Run
    glance: list
    figures: dict[str, FigureOut]
    panels: list[FigureOut]
    stability: Table
    stability_figs: list[FigureOut]
    n_cases: int
    tables: dict = field(default_factory=dict)
    completeness: list[Table] = field(default_factory=list)
    gallery: list[FigureOut] = field(default_factory=list)
    flicker_media: list[FigureOut] = field(default_factory=list)   # the worst sequence: animation and strip

    def _flicker_figures(self) -> list[FigureOut]:
        """The flicker figures where the run has animated sequences with per-pixel measures."""
        figs = [self.figures[k] for k in FLICKER_FIGURES if k in self.figures]
        if all(f.skipped for f in figs) and not self.flicker_media:
            return []
        return figs + self.flicker_media

    def _stability_note(self) -> str:
        shown = len(self.stability_figs)
        if self.n_cases > shown:
            return (f"Images of {shown} of the {self.n_cases} failure cases (each kind under each method first); the "
                    "table lists all of them" + (" and the gallery below shows every case under every method."
                                                 if self.gallery else "."))
        return ""

    def _provenance(self) -> tuple[str, str]:
        r = self.run
        rends = sorted({str(x) for x in r.table.get("renderer", pd.Series(dtype=str)).dropna() if str(x)})
        variants = sorted({str(x) for x in r.table.get("reference_variant", pd.Series(dtype=str)).dropna() if str(x)})
        est = r.reference_spec.get("estimator", "?")
        text = (f"Sweep {r.sweep_name}; run folder {display_path(r.path)}; code revision {revision_text(r)}; "
                f"renderer {'; '.join(renderer_label(x) for x in rends) or 'none recorded'}; reference estimator "
                f"{est}" + (f", Mitsuba variant {'; '.join(variants)}" if variants else
                            " (no Mitsuba variant recorded)" if est != "stratified" else " (noise-free, no Mitsuba)")
                + ".")
        return text, esc(text)

    def html(self) -> str:
        r = self.run
        prov_text, prov_html = self._provenance()
        h = ["<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
             '<meta name="viewport" content="width=device-width, initial-scale=1">',
             '<link rel="icon" href="data:,">',
             f"<title>Caustics report: {esc(r.sweep_name)}</title><style>{CSS}</style></head><body>",
             f"<h1>Caustics report: {esc(r.sweep_name)}</h1>",
             f'<p class="caption" id="provenance">{prov_html} The two-pass gather (Yuksel &amp; Keyser 2009) and '
             'its peers against the reference: how fast, how wrong, and where it breaks.</p>',
             '<section id="glance" class="glance"><h2>At a glance</h2><ul>'
             + "".join(f"<li>{glance_html(x)}</li>" for x in self.glance) + "</ul></section>"]
        if r.notes:
            h.append('<ul class="notes">' + "".join(f"<li>{esc(n)}</li>" for n in r.notes) + "</ul>")
        h.append(self.tables["thresholds"].html())
        h.append('<section id="completeness"><h2>Completeness</h2>')
        h += [t.html() for t in self.completeness]
        h.append("</section>")
        h.append('<section id="accuracy"><h2>Accuracy</h2>')
        h += [figure_html(self.figures[k]) for k in ACCURACY_FIGURES]
        h.append(self.tables["radius"].html())
        h.append(self.tables["aggregate"].html())
        h.append('</section><section id="speed"><h2>Speed</h2>')
        h += [figure_html(self.figures[k]) for k in SPEED_FIGURES]
        h += [t.html() for t in self.tables["timings"]]
        h.append('</section><section id="panels"><h2>Images of chosen cells</h2>')
        if self.panels and all(f.skipped for f in self.panels):
            h.append('<p class="skipped">Not drawn for this run: the run folder holds neither the maps nor the '
                     'references of the chosen cells (' + esc(", ".join(f.cell_id or "?" for f in self.panels))
                     + "), e.g. a run whose maps stayed on the machine that made them.</p>")
        elif self.panels:
            h += [figure_html(f) for f in self.panels]
        else:
            h.append('<p class="skipped">Not drawn for this run: no finished cell to show.</p>')
        h += [figure_html(f) for f in self.gallery]
        h.append('</section><section id="stability"><h2>Where it breaks</h2>')
        h.append(self.stability.html())
        if self.tables.get("flicker") is not None:
            h.append(self.tables["flicker"].html())
        h += [figure_html(f) for f in self._flicker_figures()]
        if self._stability_note():
            h.append(f'<p class="caption">{esc(self._stability_note())}</p>')
        h += [figure_html(f) for f in self.stability_figs]
        h.append('</section><section id="reference-validation"><h2>Reference validation</h2>')
        h.append(self.tables["validation"].html())
        h.append(figure_html(self.figures["reference_convergence"]))
        h.append('</section><section id="tables"><h2>Every cell, and the environment</h2>')
        h.append(self.tables["results"].html())
        h.append(self.tables["environment"].html())
        h.append("</section></body></html>")
        return "\n".join(h) + "\n"

    def markdown(self) -> str:
        r = self.run
        prov_text, _ = self._provenance()
        out = [f"# Caustics report: {r.sweep_name}", "", prov_text + " The full report with every table: `index.html`.",
               "", "## At a glance", ""] + [f"- {glance_text(x)}" for x in self.glance] + [""]
        if r.notes:
            out += [f"- Note: {n}" for n in r.notes] + [""]
        out += [self.tables["thresholds"].markdown()]
        out += ["## Completeness", ""] + [t.markdown() for t in self.completeness]
        out += ["## Accuracy", ""] + [figure_md(self.figures[k]) for k in ACCURACY_FIGURES]
        out += [self.tables["radius"].markdown(), self.tables["aggregate"].markdown()]
        out += ["## Speed", ""] + [figure_md(self.figures[k]) for k in SPEED_FIGURES]
        out += [self.tables["timings"][0].markdown()]
        out += ["## Images of chosen cells", ""] + [figure_md(f) for f in self.panels + self.gallery]
        out += ["## Where it breaks", "", self.stability.markdown()]
        if self.tables.get("flicker") is not None:
            out.append(self.tables["flicker"].markdown())
        out += [figure_md(f) for f in self._flicker_figures()]
        if self._stability_note():
            out += [self._stability_note(), ""]
        out += [figure_md(f) for f in self.stability_figs]
        out += ["## Reference validation", "", self.tables["validation"].markdown(),
                figure_md(self.figures["reference_convergence"]),
                "## Environment", "", self.tables["environment"].markdown(),
                "The per-cell results and timing tables are in index.html and in the run's results.parquet.", ""]
        return "\n".join(out)
