"""The report's figures: matplotlib (Agg, no pyplot state), one PNG and one CSV of the plotted numbers each.

Every function takes the :class:`~experiments.report.data.Run` and the folder to
write into and returns a :class:`FigureOut`; a figure that does not apply to the
run (no frequency axis, a single radius, no timings...) comes back with
``skipped`` set to the reason instead of a file, so the page can say why.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import LogNorm, Normalize
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from .data import Run, failure_cases, finite

DPI = 110
LINESTYLES = ["-", "--", ":", "-."]
MARKERS = ["o", "s", "^", "D", "v", "P", "X", "<", ">"]
MAX_PANEL_CELLS = 4
MAX_STABILITY_PANELS = 24
MAX_HEATMAP_PANELS = 9


@dataclass
class FigureOut:
    key: str                       # file stem and HTML id (fig-<key>)
    title: str
    caption: str = ""
    file: str | None = None        # PNG, relative to the report folder
    csv: str | None = None         # the plotted numbers, relative to the report folder
    skipped: str | None = None     # why the figure does not apply to this run
    data: pd.DataFrame | None = None
    cell_id: str | None = None     # image panels: the cell shown
    extra: dict = field(default_factory=dict)


# --------------------------------------------------------------------------- helpers
def _figure(w: float, h: float) -> Figure:
    fig = Figure(figsize=(w, h), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _save(fig: Figure, out: Path, key: str, data: pd.DataFrame | None) -> tuple[str, str | None]:
    (out / "figures").mkdir(parents=True, exist_ok=True)
    png = f"figures/{key}.png"
    fig.savefig(out / png, dpi=DPI)
    csv = None
    if data is not None:
        csv = f"figures/{key}.csv"
        data.to_csv(out / csv, index=False, float_format="%.17g")
    return png, csv


def fmt_value(v, unit: str = "", sig: int = 4) -> str:
    if isinstance(v, str):
        return v
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "n/a"
    if isinstance(v, (int, np.integer)) or (float(v).is_integer() and abs(v) < 1e6):
        return f"{int(v)}{unit}"
    return f"{float(v):.{sig}g}{unit}"


def freq_label(run: Run, v) -> str:
    if run.frequency_column == "axis_frequency":
        return f"f = {fmt_value(v)}"
    return f"k = {fmt_value(v)} cycles/tile"


def freq_axis_label(run: Run) -> str:
    if run.frequency_column == "axis_frequency":
        return "wave frequency f (sweep axis: multiplies each base wave's cycles per tile)"
    return "wave frequency (largest cycles per tile)"


def amp_label(v) -> str:
    return f"A = {fmt_value(float(v) * 1000)} mm" if finite(v) else "A = n/a"


def _axis_name(col: str) -> str:
    return col[5:] if col.startswith("axis_") else col


def _group_cols(run: Run) -> list[str]:
    cols = [c for c in (run.frequency_column, run.amplitude_column) if c]
    return cols + run.other_axes()


def _styles(run: Run, df: pd.DataFrame):
    """Colour by frequency, line style by amplitude, marker by the other varying axes."""
    import matplotlib
    cmap = matplotlib.colormaps["tab10"]
    fc, ac, others = run.frequency_column, run.amplitude_column, run.other_axes()
    freqs = sorted(df[fc].dropna().unique()) if fc else []
    amps = sorted(df[ac].dropna().unique()) if ac else []
    other_keys = sorted({tuple(str(r[c]) for c in others) for _, r in df.iterrows()}) if others else [()]

    def style(row):
        color = cmap(freqs.index(row[fc]) % 10) if fc and row[fc] in freqs else "C0"
        ls = LINESTYLES[amps.index(row[ac]) % len(LINESTYLES)] if ac and row[ac] in amps else "-"
        key = tuple(str(row[c]) for c in others) if others else ()
        marker = MARKERS[other_keys.index(key) % len(MARKERS)] if key in other_keys else "o"
        return color, ls, marker

    def label(row):
        parts = []
        if fc:
            parts.append(freq_label(run, row[fc]))
        if ac:
            parts.append(amp_label(row[ac]))
        parts += [f"{_axis_name(c)} = {row[c]}" for c in others if _given(row[c])]
        return ", ".join(parts) or "all cells"

    def legend_proxies():
        """A factored legend (one entry per colour, line style and marker) for runs with many curves."""
        out = [(Line2D([], [], color=cmap(i % 10), lw=2), freq_label(run, f)) for i, f in enumerate(freqs)]
        out += [(Line2D([], [], color="black", ls=LINESTYLES[i % len(LINESTYLES)]), amp_label(a))
                for i, a in enumerate(amps)]
        if others:
            out += [(Line2D([], [], color="black", ls="", marker=MARKERS[i % len(MARKERS)]),
                     ", ".join(f"{_axis_name(c)} = {v}" for c, v in zip(others, k) if v not in ("nan", "None")) or
                     "base scene")
                    for i, k in enumerate(other_keys)]
        return out

    return style, label, legend_proxies


def _given(v) -> bool:
    return v is not None and not (isinstance(v, float) and math.isnan(v)) and str(v) not in ("nan", "None", "")


def _draw_curves(ax, run: Run, df: pd.DataFrame, x: str, has_err: bool, styles):
    """Curves of captured energy against ``x``; groups of a single cell are drawn as grey points.

    Returns (curves drawn, single cells drawn, extra legend handles)."""
    style, label, proxies = styles
    groups = list(_curves(run, df)) if len(df) else []
    multi = [(r, g) for r, g in groups if len(g) >= 2]
    single = [g for _, g in groups if len(g) < 2]
    factored = len(multi) > 10
    for row, g in multi:
        g = g.sort_values(x)
        color, ls, marker = style(row)
        yerr = g["captured_energy_stderr"].to_numpy(float) if has_err else None
        ax.errorbar(g[x], g["captured_energy"], yerr=yerr, color=color, ls=ls, marker=marker, ms=4, lw=1.3,
                    capsize=2.5, label=None if factored else label(row))
    if single:
        s = pd.concat(single)
        yerr = s["captured_energy_stderr"].to_numpy(float) if has_err else None
        ax.errorbar(s[x], s["captured_energy"], yerr=yerr, ls="", marker="o", ms=4, color="0.55", capsize=2.5,
                    label=f"single cells, not part of a curve ({len(s)})")
    return len(multi), sum(len(g) for g in single), (proxies() if factored else [])


def _curves(run: Run, df: pd.DataFrame):
    """(representative row, group frame) per curve: every varying axis but the radius."""
    cols = _group_cols(run)
    if not cols:
        yield df.iloc[0], df
        return
    for _, g in df.groupby(cols, dropna=False, sort=True):
        yield g.iloc[0], g


def _usable(run: Run, *cols) -> pd.DataFrame:
    df = run.ok
    for c in cols:
        if c not in df.columns:
            return df.iloc[0:0]
        df = df[np.isfinite(pd.to_numeric(df[c], errors="coerce").astype(float))]
    return df


def _not_drawn_note(run: Run, drawn: int) -> str:
    n_failed, n_missing = len(run.failed), len(run.missing)
    bits = [f"{drawn} cell(s) drawn"]
    if n_failed:
        bits.append(f"{n_failed} failed cell(s) not drawn")
    if n_missing:
        bits.append(f"{n_missing} missing cell(s) not drawn")
    return "; ".join(bits) + "."


def _errbar_note(run: Run, df: pd.DataFrame) -> tuple[bool, str]:
    has = "captured_energy_stderr" in df.columns and df["captured_energy_stderr"].notna().any()
    est = run.reference_spec.get("estimator", "?")
    if has:
        return True, ("Error bars: ±1 standard error of the reference's Monte Carlo estimate of the tile's "
                      f"energy (captured_energy_stderr; reference estimator '{est}').")
    return False, (f"No error bars: the reference (estimator '{est}') has no Monte Carlo error "
                   "(noise-free), so captured_energy_stderr is absent.")


def _legend(ax, extra_handles=()):
    h, l = ax.get_legend_handles_labels()
    h, l = list(h) + [e[0] for e in extra_handles], list(l) + [e[1] for e in extra_handles]
    if h:
        ax.legend(h, l, fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0,
                  frameon=False)


# --------------------------------------------------------------------------- captured energy vs R
def energy_vs_radius(run: Run, out: Path) -> FigureOut:
    key, title = "energy_vs_radius", "Captured energy against the search radius R"
    df = _usable(run, "captured_energy", "radius_used")
    num = df[~run.is_auto(df)]
    if num["radius_used"].nunique() < 2:
        return FigureOut(key, title, skipped=f"needs finished cells at two or more fixed radii "
                                             f"(this run has {num['radius_used'].nunique()})")
    if not any(len(g) >= 2 for _, g in _curves(run, num)):
        return FigureOut(key, title, skipped="no scene of this run is run at two or more fixed radii (each "
                                             "cell is its own scene), so there is no curve against R")
    has_err, err_note = _errbar_note(run, df)
    styles = _styles(run, df)
    style = styles[0]
    fig = _figure(8.6, 4.6)
    ax = fig.add_subplot()
    n_curves, n_single, extra = _draw_curves(ax, run, num, "radius_used", has_err, styles)
    auto = df[run.is_auto(df)]
    if len(auto):
        for _, r in auto.iterrows():
            color, _, _ = style(r)
            ax.scatter([r["radius_used"]], [r["captured_energy"]], marker="*", s=150, color=color,
                       edgecolor="black", linewidth=0.8, zorder=5)
        extra.append((Line2D([], [], marker="*", ls="", ms=11, color="white", markeredgecolor="black"),
                      "radius 'auto' (at the R it chose)"))
    ax.axhline(1.0, color="0.5", lw=0.8, ls="--")
    ax.set_xlabel("search radius R (pixels; window N = 2R+1)")
    ax.set_ylabel("captured energy Σmap / Σreference (1 = all light)")
    ax.set_title(f"{run.sweep_name}: captured energy vs R")
    ax.grid(alpha=0.3)
    _legend(ax, extra)
    cols = ["cell_id", "radius", "radius_used"] + _group_cols(run) + ["captured_energy"]
    if has_err:
        cols.append("captured_energy_stderr")
    data = df[[c for c in cols if c in df.columns]].copy()
    data["auto"] = run.is_auto(df).to_numpy()
    png, csv = _save(fig, out, key, data)
    curves = "one curve per wave frequency (colour)"
    if run.amplitude_column:
        curves += " and amplitude (line style)"
    if run.other_axes():
        curves += " and " + ", ".join(_axis_name(c) for c in run.other_axes()) + " (marker)"
    cap = (f"Captured energy (the method's map summed over the reference's; 1 means no light lost) against the "
           f"search radius R, {curves}. The gather only loses light, so a curve rises towards 1 as the window "
           f"grows past the beams' displacement. {err_note} "
           + ("Stars: cells run with radius 'auto', placed at the R the rule chose. " if len(auto) else "")
           + (f"Grey points: {n_single} cell(s) whose scene is run at one R only. " if n_single else "")
           + _not_drawn_note(run, len(df)))
    return FigureOut(key, title, cap, png, csv, data=data)


# --------------------------------------------------------------------------- collapse: vs R / D
def energy_vs_radius_over_displacement(run: Run, out: Path) -> FigureOut:
    key, title = "energy_collapse", "Captured energy against R / largest displacement (the collapse)"
    df = _usable(run, "captured_energy", "radius_used", "largest_displacement")
    if not len(df):
        return FigureOut(key, title, skipped="no finished cell records its largest displacement")
    df = df.copy()
    D = df["largest_displacement"].astype(float)
    df["r_over_d"] = np.where(D > 0, df["radius_used"].astype(float) / D.where(D > 0, 1.0), np.inf)
    flat = df[~np.isfinite(df["r_over_d"])]
    df = df[np.isfinite(df["r_over_d"])]
    if len(df) < 2:
        return FigureOut(key, title, skipped="needs two or more finished cells with a non-zero largest "
                                             f"displacement ({len(flat)} cell(s) have none: flat water)")
    has_err, err_note = _errbar_note(run, df)
    styles = _styles(run, df)
    style = styles[0]
    fig = _figure(8.6, 4.6)
    ax = fig.add_subplot()
    num = df[~run.is_auto(df)]
    n_curves, n_single, extra = _draw_curves(ax, run, num, "r_over_d", has_err, styles)
    auto = df[run.is_auto(df)]
    for _, r in auto.iterrows():
        color, _, _ = style(r)
        ax.scatter([r["r_over_d"]], [r["captured_energy"]], marker="*", s=170, color=color,
                   edgecolor="black", linewidth=0.8, zorder=5)
        if len(auto) <= 4:
            ax.annotate(f"auto R={int(r['radius_used'])}", (r["r_over_d"], r["captured_energy"]),
                        textcoords="offset points", xytext=(4, -11), fontsize=6.5)
    if len(auto):
        extra.append((Line2D([], [], marker="*", ls="", ms=11, color="white", markeredgecolor="black"),
                      "radius 'auto'"))
    ax.set_xscale("symlog", linthresh=1.0, linscale=1.0)
    ax.axvline(1.0, color="0.4", lw=0.8, ls=":")
    ax.text(1.02, 0.02, "R = D", transform=ax.get_xaxis_transform(), fontsize=7, color="0.3")
    ax.axhline(1.0, color="0.5", lw=0.8, ls="--")
    ax.set_xlabel("R / D  (search radius / largest beam displacement, both in pixels; log above 1)")
    ax.set_ylabel("captured energy Σmap / Σreference")
    ax.set_title(f"{run.sweep_name}: captured energy vs R / D")
    ax.grid(alpha=0.3, which="both")
    _legend(ax, extra)
    cols = ["cell_id", "radius", "radius_used", "largest_displacement", "r_over_d"] + _group_cols(run) + \
        ["captured_energy"]
    data = df[[c for c in cols if c in df.columns]].copy()
    data["auto"] = run.is_auto(df).to_numpy()
    png, csv = _save(fig, out, key, data)
    cap = ("The same captured energies against R / D, D = the largest displacement (pixels, per axis) of a "
           "beam's ground hit from where flat water puts it. If the loss depends only on how far light moves "
           "relative to the window, the curves of all frequencies and amplitudes fall onto one (collapse); "
           "where they fan out, aliasing or focusing also matters. "
           + ("Stars: radius 'auto' (the R it chose is in the CSV). " if len(auto) else
              "No cell in this run used radius 'auto'. ")
           + (f"{len(flat)} cell(s) with D = 0 (flat water) have no finite R / D and are not drawn. " if len(flat)
              else "") + (f"Grey points: {n_single} cell(s) whose scene is run at one R only. " if n_single else "")
           + err_note + " " + _not_drawn_note(run, len(df)))
    return FigureOut(key, title, cap, png, csv, data=data)


# --------------------------------------------------------------------------- heat map over (R, frequency)
def error_heatmap(run: Run, out: Path, metric: str = "rel_l1") -> FigureOut:
    key, title = "error_heatmap", "Relative L1 error over (R, wave frequency)"
    fc = run.frequency_column
    if not fc:
        return FigureOut(key, title, skipped="the run has no wave frequency (no waves, no frequency axis)")
    df = _usable(run, metric, "radius_used", fc)
    df = df[~run.is_auto(df)]
    if not len(df):
        return FigureOut(key, title, skipped=f"no finished fixed-radius cell has a finite {metric}")
    facet_cols = [c for c in (run.amplitude_column,) if c and df[c].nunique() > 1] + run.other_axes()
    facets = list(df.groupby(facet_cols, dropna=False, sort=True)) if facet_cols else [((), df)]
    # A lone cell (an explicit [[cells]] entry off the grid) is no map: left out, and said so.
    lone = sum(len(g) for _, g in facets if len(g) < 2)
    if any(len(g) >= 2 for _, g in facets):
        facets = [(k, g) for k, g in facets if len(g) >= 2]
        df = pd.concat([g for _, g in facets])
    else:
        lone = 0
    if len(facets) > MAX_HEATMAP_PANELS:
        lone += sum(len(g) for _, g in facets[MAX_HEATMAP_PANELS:])
        facets = facets[:MAX_HEATMAP_PANELS]
        df = pd.concat([g for _, g in facets])
    radii = sorted(df["radius_used"].unique())
    freqs = sorted(df[fc].unique())
    if len(radii) < 2 and len(freqs) < 2:
        return FigureOut(key, title, skipped="needs two or more radii or frequencies (one cell is no map)")
    vals = df[metric].astype(float)
    lo, hi = float(vals.min()), float(vals.max())
    norm = LogNorm(lo, hi) if lo > 0 and hi / lo > 10 else Normalize(min(lo, 0.0), hi if hi > 0 else 1.0)
    n = len(facets)
    ncols = min(n, 3)
    nrows = math.ceil(n / ncols)
    fig = _figure(min(4.2 * ncols, 13) + 1.0, 0.45 * len(freqs) * nrows + 1.6 * nrows + 0.4)
    axs = fig.subplots(nrows, ncols, squeeze=False)
    rows, averaged = [], False
    im = None
    for k, (fkey, g) in enumerate(facets):
        ax = axs[k // ncols][k % ncols]
        grid = np.full((len(freqs), len(radii)), np.nan)
        agg = g.groupby([fc, "radius_used"])[metric].agg(["mean", "count"]).reset_index()
        averaged |= bool((agg["count"] > 1).any())
        for _, a in agg.iterrows():
            i, j = freqs.index(a[fc]), radii.index(a["radius_used"])
            grid[i, j] = a["mean"]
            rows.append({**({c: v for c, v in zip(facet_cols, fkey if isinstance(fkey, tuple) else (fkey,))}),
                         fc: a[fc], "radius_used": a["radius_used"], metric: a["mean"], "cells": int(a["count"])})
        im = ax.imshow(grid, origin="lower", aspect="auto", cmap="viridis", norm=norm)
        for i in range(len(freqs)):
            for j in range(len(radii)):
                if np.isfinite(grid[i, j]):
                    v = grid[i, j]
                    shade = norm(v)
                    ax.text(j, i, f"{v:.3g}", ha="center", va="center", fontsize=7,
                            color="black" if shade > 0.55 else "white")
        ax.set_xticks(range(len(radii)), [str(int(r)) for r in radii])
        ax.set_yticks(range(len(freqs)), [fmt_value(f) for f in freqs])
        ax.set_xlabel("search radius R (pixels)")
        ax.set_ylabel("wave frequency " + ("f" if fc == "axis_frequency" else "(cycles/tile)"))
        if facet_cols:
            parts = []
            for c, v in zip(facet_cols, fkey if isinstance(fkey, tuple) else (fkey,)):
                if _given(v):
                    parts.append(amp_label(v) if c == run.amplitude_column else f"{_axis_name(c)} = {v}")
            ax.set_title(", ".join(parts), fontsize=9)
    for k in range(n, nrows * ncols):
        axs[k // ncols][k % ncols].set_visible(False)
    fig.colorbar(im, ax=axs, label="relative L1 error Σ|m−r| / Σr", shrink=0.9)
    fig.suptitle(f"{run.sweep_name}: {metric} over (R, frequency)", fontsize=10)
    data = pd.DataFrame(rows)
    png, csv = _save(fig, out, key, data)
    cap = (f"Relative L1 error (sum of |method − reference| over the sum of the reference; 0 is perfect) for "
           f"each search radius R (columns) and {freq_axis_label(run)} (rows), numbers printed in the cells"
           + (", one panel per " + ", ".join("amplitude" if c == run.amplitude_column else _axis_name(c)
                                           for c in facet_cols) if facet_cols else "")
           + (f"; colour scale {'logarithmic' if isinstance(norm, LogNorm) else 'linear'}. ")
           + ("Where several cells share a square (axes not shown here), the mean is drawn. " if averaged else "")
           + "Empty squares: no finished cell. Radius 'auto' cells are not in this map. "
           + (f"{lone} cell(s) off the grid (explicit cells, or panels beyond {MAX_HEATMAP_PANELS}) are left out. "
              if lone else "")
           + _not_drawn_note(run, len(df)))
    return FigureOut(key, title, cap, png, csv, data=data)


# --------------------------------------------------------------------------- speed vs accuracy
def pareto_front(t: np.ndarray, e: np.ndarray) -> np.ndarray:
    """Mask of points no other point beats on both time and error (ties in time: the lower error)."""
    order = np.lexsort((e, t))
    mask = np.zeros(len(t), bool)
    best = np.inf
    for i in order:
        if e[i] < best:
            mask[i] = True
            best = e[i]
    return mask


def speed_vs_accuracy(run: Run, out: Path) -> FigureOut:
    key, title = "speed_vs_accuracy", "Speed against accuracy"
    df = _usable(run, "frame_ms", "rel_l1")
    df = df[df["frame_ms"] > 0]
    if not len(df):
        return FigureOut(key, title, skipped="no finished cell has both a frame time and a rel_l1")
    t, e = df["frame_ms"].to_numpy(float), df["rel_l1"].to_numpy(float)
    front = pareto_front(t, e)
    renderers = sorted({r for r in df.get("renderer", pd.Series(dtype=str)) if r}) or ["unknown renderer"]
    clocks = sorted({c for c in df.get("clock", pd.Series(dtype=str)) if c}) or ["unknown clock"]
    methods = sorted(df["method"].unique())
    res = sorted(df["resolution"].dropna().unique()) if "resolution" in df.columns else []
    fig = _figure(8.6, 5.0)
    ax = fig.add_subplot()
    for mi, m in enumerate(methods):
        for ri, rs in enumerate(res or [None]):
            g = df[(df["method"] == m) & ((df["resolution"] == rs) if rs is not None else True)]
            if not len(g):
                continue
            ax.scatter(g["frame_ms"], g["rel_l1"], color=f"C{mi % 10}", marker=MARKERS[ri % len(MARKERS)], s=30,
                       label=f"{m}" + (f", {int(rs)}²" if rs is not None else ""), alpha=0.85,
                       edgecolor="none")
    for k, (_, r) in enumerate(df.iterrows()):
        if len(df) <= 20 or front[k]:
            ax.annotate(f"R={r['radius']}" if r["radius"] != "auto" else f"auto({int(r['radius_used'])})",
                        (r["frame_ms"], r["rel_l1"]), textcoords="offset points", xytext=(3, 3), fontsize=6,
                        color="0.35")
    ft, fe = t[front], e[front]
    o = np.argsort(ft)
    ax.step(ft[o], fe[o], where="post", color="black", lw=1.2, label="Pareto front")
    ax.scatter(ft, fe, facecolor="none", edgecolor="black", s=70, lw=1.0)
    pos = (e > 0).all()
    ax.set_xscale("log")
    if pos:
        ax.set_yscale("log")
    ax.set_xlabel("frame time (ms; median over timed frames, all passes)")
    ax.set_ylabel("relative L1 error Σ|m−r| / Σr")
    ax.set_title(f"renderer: {'; '.join(renderers)}", fontsize=9)
    ax.text(0.01, 0.01, f"clock: {'; '.join(clocks)}", transform=ax.transAxes, fontsize=7, color="0.3")
    ax.grid(alpha=0.3, which="both")
    _legend(ax)
    data = df[[c for c in ("cell_id", "method", "radius", "radius_used", "resolution", "frame_ms", "rel_l1",
                           "renderer", "clock") if c in df.columns]].copy()
    data["pareto"] = front
    png, csv = _save(fig, out, key, data)
    cap = (f"Frame time against relative L1 error for every finished cell (every method, R and resolution in the "
           f"run: colour = method, marker = resolution; labels give R, on the front at least). The black line is the Pareto front: the cells "
           f"that no other cell beats on both speed and accuracy ({int(front.sum())} of {len(df)}). Renderer: "
           f"{'; '.join(renderers)}; timed by {'; '.join(clocks)}. Errors from different resolutions are "
           f"each against that resolution's reference. " + _not_drawn_note(run, len(df)))
    return FigureOut(key, title, cap, png, csv, data=data)


# --------------------------------------------------------------------------- image panels
def exposure(ref: np.ndarray | None, m: np.ndarray | None) -> float:
    """White point shared by both maps: the 99.5th percentile of the reference (else the map)."""
    for a in (ref, m):
        if a is not None and np.isfinite(a).any():
            v = float(np.nanpercentile(a[np.isfinite(a)], 99.5))
            if v > 0:
                return v
    return 1.0


def cell_panel(run: Run, row, out: Path, key: str, why: str = "") -> FigureOut:
    """reference | method | signed difference for one cell."""
    cid = str(row["cell_id"])
    title = f"Cell {cid}"
    m = run.read_map(cid)
    ref, _ = run.read_reference(row.get("reference_key"))
    if m is None and ref is None:
        return FigureOut(key, title, skipped=f"cell {cid}: neither its map nor its reference is in the run folder",
                         cell_id=cid)
    white = exposure(ref, m)
    fig = _figure(11.5, 3.9)
    axs = fig.subplots(1, 3)
    est = row.get("reference_estimator", run.reference_spec.get("estimator", "?"))
    R = row.get("radius_used")
    rtxt = f"R={row['radius']}" if row["radius"] != "auto" else f"R=auto→{fmt_value(R)}"
    panels = [(ref, f"reference ({est})"), (m, f"method ({row.get('method', '')}, {rtxt})")]
    for ax, (a, name) in zip(axs[:2], panels):
        if a is None:
            ax.text(0.5, 0.5, "not available\n(" + (str(row.get("error", ""))[:60] or "no file") + ")",
                    ha="center", va="center", transform=ax.transAxes, fontsize=8, wrap=True)
            ax.set_title(name, fontsize=9)
            ax.set_xticks([]), ax.set_yticks([])
            continue
        im = ax.imshow(np.where(np.isfinite(a), a, np.nan), origin="lower", cmap="inferno", vmin=0, vmax=white,
                       interpolation="nearest")
        fig.colorbar(im, ax=ax, shrink=0.85, label="irradiance (E / E⊥)", extend="max")
        ax.set_title(name, fontsize=9)
        ax.set_xlabel("x (pixels)")
        ax.set_ylabel("y (pixels)")
    ax = axs[2]
    if m is not None and ref is not None and m.shape == ref.shape:
        d = m - ref
        fin = d[np.isfinite(d)]
        lim = float(np.percentile(np.abs(fin), 99.5)) if fin.size else 0.0
        if lim <= 0:
            lim = float(np.max(np.abs(fin))) if fin.size and np.max(np.abs(fin)) > 0 else 1e-6
        im = ax.imshow(d, origin="lower", cmap="RdBu_r", vmin=-lim, vmax=lim, interpolation="nearest")
        fig.colorbar(im, ax=ax, shrink=0.85, label="method − reference (E / E⊥)", extend="both")
        ax.set_xlabel("x (pixels)")
        ax.set_ylabel("y (pixels)")
        diff_note = f"symmetric scale ±{lim:.3g} (99.5th percentile of |difference|)"
    else:
        ax.text(0.5, 0.5, "no difference\n(a map is missing or the sizes differ)", ha="center", va="center",
                transform=ax.transAxes, fontsize=8)
        ax.set_xticks([]), ax.set_yticks([])
        diff_note = "not drawn"
        d = None
    ax.set_title("signed difference (method − reference)", fontsize=9)
    axes_txt = ", ".join(f"{_axis_name(c)}={fmt_value(row[c], sig=6)}" for c in run.table.columns
                         if c.startswith("axis_") and pd.notna(row.get(c)))
    nums = (f"captured energy {fmt_value(row.get('captured_energy'), sig=6)}, rel_l1 {fmt_value(row.get('rel_l1'))}"
            if row.get("status") == "ok" else f"FAILED: {str(row.get('error', ''))[:80]}")
    fig.suptitle(f"cell {cid} ({axes_txt}) — {nums}", fontsize=9)
    png, _ = _save(fig, out, key, None)
    cap = (f"Cell {cid} ({axes_txt}){': ' + why if why else ''}. Left: the reference; middle: the method's map; both "
           f"on one linear scale from 0 to {white:.3g} E⊥ (the reference's 99.5th percentile, brighter pixels "
           f"clip). Right: method minus reference on a diverging {diff_note}; red = the method is too bright, "
           f"blue = too dark. Pixel (0, 0) is the tile's corner at x = y = 0, +y up.")
    return FigureOut(key, title, cap, png, None, cell_id=cid, extra={"white": white})


def choose_panel_cells(run: Run) -> list[tuple[str, str]]:
    """(cell id, why) for the image panels: the hardest scene at its smallest, auto and largest R, and the worst cell."""
    df = _usable(run, "captured_energy")
    if not len(df):
        return []
    out: list[tuple[str, str]] = []
    hard_key = None
    if "largest_displacement" in df.columns and df["largest_displacement"].notna().any():
        hard_key = df.loc[df["largest_displacement"].idxmax(), "reference_key"]
    if hard_key is not None and "reference_key" in df.columns:
        g = df[df["reference_key"] == hard_key]
        num = g[~run.is_auto(g)].sort_values("radius_used")
        if len(num):
            out.append((num.iloc[0]["cell_id"], "the scene with the largest displacement, at its smallest R"))
        a = g[run.is_auto(g)]
        if len(a):
            out.append((a.iloc[0]["cell_id"], "the same scene with radius 'auto'"))
        if len(num) > 1:
            out.append((num.iloc[-1]["cell_id"], "the same scene at its largest R"))
    if "rel_l1" in df.columns and df["rel_l1"].notna().any():
        worst = df.loc[df["rel_l1"].idxmax(), "cell_id"]
        out.append((worst, "the cell with the largest rel_l1 of the run"))
    seen, uniq = set(), []
    for cid, why in out:
        if cid not in seen:
            seen.add(cid)
            uniq.append((cid, why))
    return uniq[:MAX_PANEL_CELLS]


def image_panels(run: Run, out: Path) -> list[FigureOut]:
    outs = []
    for k, (cid, why) in enumerate(choose_panel_cells(run)):
        row = run.table[run.table["cell_id"] == cid].iloc[0]
        outs.append(cell_panel(run, row, out, f"panel_{k}_{cid}", why))
    return outs


# --------------------------------------------------------------------------- stability
def stability_panels(run: Run, out: Path) -> tuple[pd.DataFrame, list[FigureOut]]:
    cases = failure_cases(run)
    figs = []
    for k, (_, row) in enumerate(cases.iterrows()):
        if k >= MAX_STABILITY_PANELS:
            break
        figs.append(cell_panel(run, row, out, f"stability_{k}_{row['cell_id']}", "; ".join(row["reasons"])))
    return cases, figs


def all_figures(run: Run, out: Path) -> dict:
    return {
        "energy_vs_radius": energy_vs_radius(run, out),
        "energy_collapse": energy_vs_radius_over_displacement(run, out),
        "error_heatmap": error_heatmap(run, out),
        "speed_vs_accuracy": speed_vs_accuracy(run, out),
    }
