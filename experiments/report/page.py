"""The report's tables and the two pages written from them: index.html and summary.md.

Tables are built once (:class:`Table`) and rendered both ways.  In the HTML every
number from the results table carries ``data-cell`` (its row's cell id),
``data-col`` (its column in results.parquet) and ``data-value`` (the full-precision
value) so a reader or a test can check the page against the table.
"""
from __future__ import annotations

import datetime
import html
import json
import math
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from .data import Run, finite
from .figures import FigureOut, fmt_value


# --------------------------------------------------------------------------- tables
@dataclass
class C:
    """One table cell: its text and, for numbers from the results table, where it came from."""
    text: str
    value: object = None
    col: str | None = None
    cell: str | None = None
    cls: str = ""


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


@dataclass
class Table:
    id: str
    title: str
    columns: list[str]
    rows: list[list]
    caption: str = ""
    empty: str = "(none)"

    def html(self) -> str:
        h = [f'<section class="table" id="{self.id}"><h3>{esc(self.title)}</h3>']
        if self.caption:
            h.append(f'<p class="caption">{esc(self.caption)}</p>')
        if not self.rows:
            h.append(f'<p class="empty">{esc(self.empty)}</p></section>')
            return "\n".join(h)
        h.append('<div class="scroll"><table><thead><tr>' + "".join(f"<th>{esc(c)}</th>" for c in self.columns)
                 + "</tr></thead><tbody>")
        for r in self.rows:
            tds = []
            for c in r:
                c = c if isinstance(c, C) else C(str(c))
                attrs = ""
                if c.col:
                    attrs += f' data-col="{esc(c.col)}"'
                if c.cell:
                    attrs += f' data-cell="{esc(c.cell)}"'
                if c.value is not None and isinstance(c.value, (int, float, np.number)):
                    attrs += f' data-value="{float(c.value)!r}"'
                numeric = c.value is not None and isinstance(c.value, (int, float, np.number))
                cls = c.cls or ("" if numeric else "txt")
                if cls:
                    attrs += f' class="{cls}"'
                tds.append(f"<td{attrs}>{esc(c.text)}</td>")
            h.append("<tr>" + "".join(tds) + "</tr>")
        h.append("</tbody></table></div></section>")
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
            out.append("| " + " | ".join(md(c.text if isinstance(c, C) else str(c)) for c in r) + " |")
        return "\n".join(out + [""])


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


def completeness_tables(run: Run) -> list[Table]:
    vals = run.cell_values if run.missing else {}
    missing_rows = [[C(cid, cell=cid), _axes_text(vals.get(cid, {})) or "(axis values unknown)"]
                    for cid in run.missing]
    failed_rows = []
    for _, r in run.failed.iterrows():
        failed_rows.append([C(r["cell_id"], cell=r["cell_id"]),
                            _row_axes(run, r),
                            C(r.get("error", "") or "(no error recorded)", col="error", cell=r["cell_id"])])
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
                  ("frame_ms", "frame (ms)"), ("largest_displacement", "D (px)"), ("facing_away", "facing away")]


def results_table(run: Run) -> Table:
    axes = _axis_cols(run)
    cols = [c for c, _ in RESULT_COLUMNS if c in run.table.columns and run.table[c].notna().any()]
    rows = []
    for _, r in run.table.iterrows():
        rows.append([C(r["cell_id"], cell=r["cell_id"]), C(r["status"], col="status", cell=r["cell_id"],
                                                           cls="bad" if r["status"] != "ok" else ""),
                     C(r.get("method", ""), col="method", cell=r["cell_id"])]
                    + [C(fmt_value(r.get(a), sig=6), col=a, cell=r["cell_id"]) for a in axes]
                    + [num(r, c) for c in cols])
    head = ["cell", "status", "method"] + [a[5:] for a in axes] + [dict(RESULT_COLUMNS)[c] for c in cols]
    return Table("table-results", f"All cells ({len(run.table)} rows)", head, rows,
                 f"The results table ({run.table_source}), one row per finished cell; the metrics are those of "
                 "'caustics compare' (captured energy = Σmap/Σreference; rel L1 = Σ|m−r|/Σr; D = largest "
                 "displacement in pixels).", empty="No cell has finished.")


def timings_table(run: Run) -> Table:
    ok = run.ok
    per_cell = {cid: run.pass_timings(cid) for cid in ok["cell_id"]}
    passes: list[str] = [p for p in ("prepass", "pass1", "pass2") if any(p in t for t in per_cell.values())]
    for t in per_cell.values():
        for p in t:
            if p not in passes:
                passes.append(p)
    if not passes:  # no EXR headers: the table's per-pass medians
        passes = [c[:-3] for c in ("prepass_ms", "pass1_ms", "pass2_ms") if c in ok.columns]
        passes += [c[:-3] for c in ok.columns if c.endswith("_ms") and c[:-3] not in passes
                   and c not in ("frame_ms",) and not c.startswith("frame")]
    rows = []
    for _, r in ok.iterrows():
        cid = r["cell_id"]
        t = per_cell.get(cid, {})
        reps = next((v.get("repeats") for v in t.values() if isinstance(v, dict) and "repeats" in v), None)
        row = [C(cid, cell=cid), r.get("method", ""), C(str(r["radius"]), col="radius", cell=cid),
               num(r, "resolution"), C(str(reps) if reps is not None else "?")]
        for p in passes:
            row.append(num(r, f"{p}_ms"))
            tp = t.get(p, {})
            if tp:
                row.append(C(f"{tp.get('min_ms', float('nan')):.4g}–{tp.get('max_ms', float('nan')):.4g} "
                             f"(IQR {tp.get('iqr_ms', float('nan')):.3g})"))
            else:
                row.append(C("n/a"))
        row.append(num(r, "frame_ms"))
        row.append(C(f"{fmt_value(r.get('frame_ms_min'))}–{fmt_value(r.get('frame_ms_max'))}"))
        row.append(C(r.get("clock", "")))
        rows.append(row)
    head = ["cell", "method", "R", "resolution", "frames"]
    for p in passes:
        head += [f"{p} median (ms)", f"{p} min–max (ms)"]
    head += ["frame median (ms)", "frame min–max (ms)", "clock"]
    renderers = sorted({x for x in ok.get("renderer", []) if x}) if len(ok) else []
    return Table("table-timings", "Per-pass GPU timings per cell", head, rows,
                 "Median and spread (min–max and interquartile range over the timed frames; the warm-up frame is "
                 "dropped) of each pass, from the map's EXR header; the frame is the sum of the pass medians "
                 "(its min–max: the sums of the pass minima and maxima). Renderer: "
                 + ("; ".join(renderers) or "unknown") + ". On llvmpipe the clock is the wall clock around "
                 "ctx.finish() (GL timer queries are not trustworthy there); on a GPU driver, GL timer queries.",
                 empty="No finished cell, so no timings.")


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
        rows.append([str(x.get("check", "?")), str(x.get("scope", "")), _vtext(x.get("value")),
                     _vtext(x.get("expected")), _vtext(x.get("tolerance")),
                     C("yes" if passed is True else "NO" if passed is False else str(passed),
                       cls="" if passed is True else "bad"), C(str(x.get("detail", "")), cls="wrap")])
    n_pass = sum(1 for x in v if x.get("passed") is True)
    return Table("table-validation", title, head, rows,
                 f"From the run's validation.json: {n_pass} of {len(v)} checks passed. Energy conservation: each "
                 "reference's tile mean against the closed-form surface sum; estimator agreement: a Monte Carlo "
                 "reference against the noise-free one, per pixel; flat water: against cos(zenith) T(zenith).")


def _vtext(v) -> C:
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        return C(fmt_value(v, sig=9), float(v))
    return C("" if v is None else (json.dumps(v) if isinstance(v, (list, dict)) else str(v)))


def environment_table(run: Run) -> Table:
    info, df = run.info, run.table

    def uniq(col):
        if col not in df.columns:
            return "n/a"
        vals = sorted({str(x) for x in df[col].dropna() if str(x)})
        return "; ".join(vals) if vals else "none recorded"

    from caustics.provenance import code_revision
    ref = run.reference_spec
    rows = [
        ["run folder", str(run.path)],
        ["sweep", f"{run.sweep_name} ({info.get('source', '') or 'no source file'})"],
        ["code revision (run)", str(info.get("code_revision", "unknown"))],
        ["code revision (report)", code_revision()],
        ["run started", str(info.get("started", "unknown"))],
        ["run resumed", "; ".join(info.get("resumed", [])) or "never"],
        ["report generated", datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")],
        ["host", str(info.get("host", "unknown"))],
        ["platform", str(info.get("platform", "unknown"))],
        ["backend, workers", f"{info.get('backend', '?')}, {info.get('workers', '?')}"],
        ["renderer (GPU)", uniq("renderer")],
        ["GL version", uniq("gl_version")],
        ["timing clock", uniq("clock")],
        ["CPU", uniq("cpu")],
        ["LP_NUM_THREADS (llvmpipe)", uniq("lp_num_threads")],
        ["GPU ids (CAUSTICS_GPU)", uniq("gpu") if uniq("gpu") not in ("none recorded", "n/a") else
         "none (single device or CPU rasterizer)"],
        ["reference", ", ".join(f"{k}={v}" for k, v in sorted(ref.items())) or "unknown"],
        ["reference variant (Mitsuba)", uniq("reference_variant")],
    ]
    for k, v in sorted((info.get("software") or {}).items()):
        rows.append([f"version: {k}", str(v)])
    return Table("table-environment", "Environment", ["", "value"], rows,
                 "Where and with what the run was made (run.json and the results table), and when this report was "
                 "written.")


def stability_table(run: Run, cases: pd.DataFrame) -> Table:
    rows = []
    for _, r in cases.iterrows():
        cid = r["cell_id"]
        z = r.get("zenith")
        cot = 1 / math.tan(math.radians(float(z))) if finite(z) and float(z) > 0 else float("inf")
        rows.append([C(cid, cell=cid), _row_axes(run, r),
                     C("; ".join(r["reasons"]), cls="bad"), num(r, "radius_used"), num(r, "captured_energy"),
                     num(r, "rel_l1"), num(r, "facing_away"), num(r, "largest_displacement"), num(r, "max_slope"),
                     C(fmt_value(cot) if math.isfinite(cot) else "∞", cot if math.isfinite(cot) else None),
                     num(r, "zenith"), num(r, "affected_energy_fraction")])
    return Table("table-stability", f"Failure cases ({len(rows)})",
                 ["cell", "axis values", "why", "R used", "captured energy", "rel L1", "facing away (texels)",
                  "D (px)", "max slope", "cot(zenith)", "zenith (°)", "light affected (model)"], rows,
                 "Cells where the method breaks or leaves its model: failed; captured energy above 1 (by more than "
                 "0.1 % or 3 standard errors: the gather can only lose light, so more means it counted light the "
                 "physics blocks); texels facing away from the sun (weight clamped to 0: the model holds while the "
                 "slope along the sun's azimuth stays below cot(zenith)); outside the model by the noise-free "
                 "reference's validity checks (crest shadowing, rays that meet the surface again; 'light affected' "
                 "is the fraction of the light concerned); non-finite maps or metrics; or every cell of a stability "
                 "sweep.", empty="None: no cell failed, overestimated, had texels facing away or "
                                                "non-finite values.")


def flicker_table(run: Run) -> Table | None:
    fl = run.flicker
    if fl is None or not len(fl):
        return None
    keys = [c for c in fl.columns if c not in FLICKER_VALUES and fl[c].astype(str).nunique() > 1]
    cols = keys + [c for c in FLICKER_VALUES if c in fl.columns]
    rows = []
    for _, r in fl.iterrows():
        rows.append([C(fmt_value(r[c]), float(r[c]) if isinstance(r[c], (int, float, np.number)) else None)
                     if not isinstance(r[c], str) else C(r[c]) for c in cols])
    return Table("table-flicker", f"Flicker over animated sequences ({len(fl)})", cols, rows,
                 "From the run's flicker.csv: for cells that differ only in time (>= 3 frames), the spread "
                 "(standard deviation over frames) of captured energy and rel L1, the mean frame-to-frame jump of "
                 "captured energy, and the relative spread of the reference's own tile mean for scale.")


FLICKER_VALUES = ["frames", "time_first", "time_last", "captured_energy_mean", "captured_energy_spread",
                  "captured_energy_mean_jump", "rel_l1_mean", "rel_l1_spread", "reference_mean_rel_spread"]


# --------------------------------------------------------------------------- at a glance
def glance(run: Run, cases: pd.DataFrame) -> list[str]:
    ok, out = run.ok, []
    out.append(f"{len(run.expected)} cells in the sweep: {len(ok)} finished, {len(run.failed)} failed, "
               f"{len(run.missing)} missing.")
    if len(ok) and "frame_ms" in ok.columns and ok["frame_ms"].notna().any():
        f = ok["frame_ms"].dropna()
        rend = "; ".join(sorted({x for x in ok.get("renderer", []) if x})) or "unknown renderer"
        out.append(f"How fast: {f.min():.3g}–{f.max():.3g} ms per frame (median {f.median():.3g} ms) on {rend}.")
    if len(ok) and "captured_energy" in ok.columns and ok["captured_energy"].notna().any():
        ce, l1 = ok["captured_energy"].dropna(), ok["rel_l1"].dropna() if "rel_l1" in ok.columns else pd.Series()
        s = f"How wrong: captured energy {ce.min():.6g}–{ce.max():.6g}"
        if len(l1):
            s += f", relative L1 error {l1.min():.3g}–{l1.max():.3g}"
        out.append(s + ".")
        need = []
        if "reference_key" in ok.columns:
            windowed = ok[ok["radius"] != "auto"]
            if "method" in windowed.columns:  # R means nothing to scatter and mesh-warp
                from caustics.methods import REGISTRY
                windowed = windowed[[getattr(REGISTRY.get(m), "uses_radius", True) for m in windowed["method"]]]
            for _, g in windowed.groupby(["reference_key", "method"] if "method" in windowed.columns
                                         else "reference_key"):
                hit = g[g["captured_energy"] >= 0.99]
                need.append(int(hit["radius_used"].min()) if len(hit) else None)
        if need:
            got = [n for n in need if n is not None]
            span = (f"{min(got)}–{max(got)} pixels" if got and min(got) != max(got) else
                    f"{got[0]} pixel{'s' if got and got[0] != 1 else ''}" if got else "")
            s = f"R needed to capture 99 % of the light: {span} over {len(got)} scene(s)" \
                if got else "No scene reaches 99 % of the light within the radii swept"
            if got and len(got) < len(need):
                s += f"; {len(need) - len(got)} scene(s) never reach it within the radii swept"
            out.append(s + ".")
    out.append(f"Where it breaks: {len(cases)} failure case(s)" +
               (" (" + "; ".join(f"{n} {k}" for k, n in _reason_counts(cases).items()) + ")" if len(cases) else "")
               + ".")
    v = run.validation
    out.append("Reference validation: " + ("validation.json missing." if v is None else
                                          f"{sum(1 for x in v if x.get('passed') is True)} of {len(v)} checks passed."))
    return out


def _reason_counts(cases: pd.DataFrame) -> dict:
    counts: dict = {}
    for rs in cases["reasons"]:
        for r in rs:
            k = r.split(":")[0] if ":" in r else ("facing away" if "face away" in r else r)
            counts[k] = counts.get(k, 0) + 1
    return counts


# --------------------------------------------------------------------------- pages
CSS = """
body{font-family:system-ui,-apple-system,'Segoe UI',sans-serif;margin:0 auto;max-width:1200px;padding:1em 2em;
color:#222;line-height:1.4}
h1{font-size:1.6em;margin-bottom:.2em} h2{border-bottom:1px solid #ccc;padding-bottom:.2em;margin-top:1.6em}
h3{margin-bottom:.3em} figure{margin:1em 0;padding:.5em;border:1px solid #e3e3e3;background:#fafafa}
figure img{max-width:100%;height:auto;display:block;margin:0 auto}
figcaption,.caption{font-size:.88em;color:#444;margin-top:.4em}
.skipped{color:#8a5a00;background:#fff6e0;padding:.5em;border-left:4px solid #e0a000}
.scroll{overflow-x:auto} table{border-collapse:collapse;font-size:.8em;margin:.3em 0}
th,td{border:1px solid #ddd;padding:2px 6px;text-align:right;white-space:nowrap}
th{background:#f0f0f0;position:sticky;top:0;text-align:left} td:first-child,th:first-child{text-align:left}
td.bad{color:#b00000;font-weight:600;white-space:normal;text-align:left;min-width:24em}
td.wrap{white-space:normal;text-align:left;min-width:20em} td.txt{text-align:left}
.glance{background:#eef5ff;border:1px solid #bcd4f5;padding:.6em 1.2em} .notes{color:#8a5a00}
.empty{font-style:italic;color:#555}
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


@dataclass
class Page:
    run: Run
    glance: list[str]
    figures: dict[str, FigureOut]
    panels: list[FigureOut]
    stability: Table
    stability_figs: list[FigureOut]
    n_cases: int
    tables: dict[str, Table] = field(default_factory=dict)
    completeness: list[Table] = field(default_factory=list)

    def _stability_note(self) -> str:
        shown = len(self.stability_figs)
        if self.n_cases > shown:
            return f"Images of the first {shown} of {self.n_cases} failure cases; the table lists all of them."
        return ""

    def html(self) -> str:
        r = self.run
        h = ["<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
             '<meta name="viewport" content="width=device-width, initial-scale=1">',
             '<link rel="icon" href="data:,">',
             f"<title>Caustics report: {esc(r.name)}</title><style>{CSS}</style></head><body>",
             f"<h1>Caustics report: {esc(r.name)}</h1>",
             f'<p class="caption">Sweep <b>{esc(r.sweep_name)}</b>, run folder <code>{esc(r.path)}</code>, '
             f'code revision {esc(r.info.get("code_revision", "unknown"))}. The two-pass gather (Yuksel &amp; '
             f'Keyser 2009) against the reference; how fast, how wrong, and where it breaks.</p>',
             '<section id="glance" class="glance"><h2>At a glance</h2><ul>'
             + "".join(f"<li>{esc(x)}</li>" for x in self.glance) + "</ul></section>"]
        if r.notes:
            h.append('<ul class="notes">' + "".join(f"<li>{esc(n)}</li>" for n in r.notes) + "</ul>")
        h.append('<section id="completeness"><h2>Completeness</h2>')
        h += [t.html() for t in self.completeness]
        h.append("</section>")
        h.append('<section id="accuracy"><h2>Accuracy</h2>')
        h += [figure_html(self.figures[k]) for k in ("energy_vs_radius", "energy_collapse", "error_heatmap")]
        h.append('</section><section id="speed"><h2>Speed</h2>')
        h.append(figure_html(self.figures["speed_vs_accuracy"]))
        h.append(self.tables["timings"].html())
        h.append('</section><section id="panels"><h2>Images of chosen cells</h2>')
        if self.panels:
            h += [figure_html(f) for f in self.panels]
        else:
            h.append('<p class="skipped">Not drawn for this run: no finished cell to show.</p>')
        h.append('</section><section id="stability"><h2>Stability: where it breaks</h2>')
        h.append(self.stability.html())
        if self.tables.get("flicker") is not None:
            h.append(self.tables["flicker"].html())
        if self._stability_note():
            h.append(f'<p class="caption">{esc(self._stability_note())}</p>')
        h += [figure_html(f) for f in self.stability_figs]
        h.append('</section><section id="reference-validation"><h2>Reference validation</h2>')
        h.append(self.tables["validation"].html())
        h.append('</section><section id="tables"><h2>Results and environment</h2>')
        h.append(self.tables["results"].html())
        h.append(self.tables["environment"].html())
        h.append("</section></body></html>")
        return "\n".join(h) + "\n"

    def markdown(self) -> str:
        r = self.run
        out = [f"# Caustics report: {r.name}", "",
               f"Sweep **{r.sweep_name}**, run folder `{r.path}`, code revision "
               f"{r.info.get('code_revision', 'unknown')}. The full report with every table: `index.html`.", "",
               "## At a glance", ""] + [f"- {x}" for x in self.glance] + [""]
        if r.notes:
            out += [f"- Note: {n}" for n in r.notes] + [""]
        out += ["## Completeness", ""] + [t.markdown() for t in self.completeness]
        out += ["## Accuracy", ""] + [figure_md(self.figures[k]) for k in
                                      ("energy_vs_radius", "energy_collapse", "error_heatmap")]
        out += ["## Speed", "", figure_md(self.figures["speed_vs_accuracy"]), self.tables["timings"].markdown()]
        out += ["## Images of chosen cells", ""] + [figure_md(f) for f in self.panels]
        out += ["## Stability: where it breaks", "", self.stability.markdown()]
        if self.tables.get("flicker") is not None:
            out.append(self.tables["flicker"].markdown())
        if self._stability_note():
            out += [self._stability_note(), ""]
        out += [figure_md(f) for f in self.stability_figs]
        out += ["## Reference validation", "", self.tables["validation"].markdown(),
                "## Results and environment", "", self.tables["results"].markdown(),
                self.tables["environment"].markdown()]
        return "\n".join(out)
