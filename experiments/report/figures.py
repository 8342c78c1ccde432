"""The report's figures: matplotlib (Agg, no pyplot state), one PNG and one CSV of the plotted numbers each.

Every function takes the :class:`~experiments.report.data.Run` and the folder to
write into and returns a :class:`FigureOut`; a figure that does not apply to the
run (no frequency axis, a single radius, no timings...) comes back with
``skipped`` set to the reason instead of a file, so the page can say why.

Every figure about the run has a panel (or a colour) for every method of the run, the
method under test (two-pass) first; every CSV has a ``method`` column.  Cells whose
reference did not converge are drawn hollow (curves, charts) or hatched (heat maps), and
errors the reference's noise dominates are dotted: never silently as method error.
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
from matplotlib.patches import Patch, Rectangle
from matplotlib.ticker import FuncFormatter

from caustics.beams import radius_over_displacement

from ..thresholds import THRESHOLDS
from .data import (Run, display_path, failure_cases, final_cells, finite, method_order, renderer_kind, repo_root,
                   scene_column, uses_radius)

DPI = 110
LINESTYLES = ["-", "--", ":", "-."]
MARKERS = ["o", "s", "^", "D", "v", "P", "X", "<", ">"]
MAX_STABILITY_PANELS = 12      # each (kind, method) first; the gallery shows every case
MAX_GALLERY_ROWS = 24
GALLERY_ROWS_PER_FIGURE = 8
UNDER_FLOOR = 1e-6      # 1 - captured energy below this is drawn at it (log axis)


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
    about_run: bool = True         # False: drawn from committed files, not from this run


# --------------------------------------------------------------------------- helpers
def _figure(w: float, h: float, layout: str | None = "constrained") -> Figure:
    """A figure on the Agg canvas; image grids pass ``layout=None`` and place their axes (constrained
    layout costs a second per image panel)."""
    fig = Figure(figsize=(w, h), dpi=DPI, layout=layout)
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
    if isinstance(v, (bool, np.bool_)):
        return "yes" if v else "no"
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


def _given(v) -> bool:
    return v is not None and not (isinstance(v, float) and math.isnan(v)) and str(v) not in ("nan", "None", "")


def _others(run: Run) -> list[str]:
    """Varying axes besides frequency, amplitude, radius and method (markers, facets)."""
    return run.other_axes(exclude=("axis_method",))


def _group_cols(run: Run) -> list[str]:
    return [c for c in (run.frequency_column, run.amplitude_column) if c] + _others(run)


def _methods(run: Run, df: pd.DataFrame | None = None) -> list[str]:
    return method_order((run.ok if df is None else df)["method"])


def method_title(m: str) -> str:
    return m + ("" if uses_radius(m) else " (R has no effect)")


def _method_styles(methods: list[str]) -> dict:
    """Colour and marker per method, both unique (markers never repeat across methods)."""
    return {m: (f"C{i % 10}", MARKERS[i % len(MARKERS)]) for i, m in enumerate(methods)}


def _converged(df: pd.DataFrame) -> np.ndarray:
    return np.array([v is not False for v in df.get("reference_converged", pd.Series([True] * len(df)))], bool)


def _styles(run: Run, df: pd.DataFrame):
    """Colour by frequency, line style by amplitude, marker by the other varying axes."""
    import matplotlib
    cmap = matplotlib.colormaps["tab10"]
    fc, ac, others = run.frequency_column, run.amplitude_column, _others(run)
    freqs = sorted(df[fc].dropna().unique()) if fc else []
    amps = sorted(df[ac].dropna().unique()) if ac else []
    other_keys = sorted({tuple(str(r[c]) for c in others) for _, r in df.iterrows()}) if others else [()]

    def style(row):
        color = cmap(freqs.index(row[fc]) % 10) if fc and row[fc] in freqs else "C0"
        ls = LINESTYLES[amps.index(row[ac]) % len(LINESTYLES)] if ac and row[ac] in amps else "-"
        key = tuple(str(row[c]) for c in others) if others else ()
        marker = MARKERS[other_keys.index(key) % len(MARKERS)] if key in other_keys else "o"
        return color, ls, marker

    def legend_proxies():
        """A factored legend: one entry per colour, line style and marker."""
        out = [(Line2D([], [], color=cmap(i % 10), lw=2), freq_label(run, f)) for i, f in enumerate(freqs)]
        out += [(Line2D([], [], color="black", ls=LINESTYLES[i % len(LINESTYLES)]), amp_label(a))
                for i, a in enumerate(amps)]
        if others and len(other_keys) > 1:
            out += [(Line2D([], [], color="black", ls="", marker=MARKERS[i % len(MARKERS)]),
                     ", ".join(f"{_axis_name(c)} = {v}" for c, v in zip(others, k) if v not in ("nan", "None")) or
                     "base scene")
                    for i, k in enumerate(other_keys)]
        return out

    return style, legend_proxies


def _curves(run: Run, df: pd.DataFrame):
    """(representative row, group frame) per curve: every varying axis but the radius and the method."""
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


def _unconverged_note(df: pd.DataFrame, how: str = "hollow markers") -> str:
    n = int((~_converged(df)).sum())
    return (f"{how.capitalize()}: {n} cell(s) whose reference did not converge (validation failed), so their "
            "errors are the reference's as much as the method's. ") if n else ""


def _bottom_legend(fig: Figure, handles: list, ncol: int = 4):
    if handles:
        fig.legend([h for h, _ in handles], [lab for _, lab in handles], loc="outside lower center",
                   ncol=min(ncol, len(handles)), fontsize=7.5, frameon=False)


def _panel_grid(fig: Figure, n: int, max_cols: int = 3, sharey=True):
    ncols = min(n, max_cols)
    nrows = math.ceil(n / ncols)
    axs = fig.subplots(nrows, ncols, squeeze=False, sharey=sharey)
    flat = [axs[k // ncols][k % ncols] for k in range(nrows * ncols)]
    for ax in flat[n:]:
        ax.set_visible(False)
    return flat[:n], nrows, ncols


def _plot_curve(ax, g: pd.DataFrame, x: str, y: str, color, ls, marker, yerr=None):
    """One curve; points whose reference did not converge are hollow."""
    g = g.sort_values(x)
    ax.errorbar(g[x], g[y], yerr=yerr, color=color, ls=ls, lw=1.2, marker="none", capsize=2)
    conv = _converged(g)
    ax.scatter(g[x][conv], g[y][conv], color=color, marker=marker, s=18, zorder=3)
    if (~conv).any():
        ax.scatter(g[x][~conv], g[y][~conv], facecolor="white", edgecolor=color, marker=marker, s=26, zorder=3,
                   linewidth=1.1)


# --------------------------------------------------------------------------- captured energy vs R
def _energy_panels(run: Run, out: Path, key: str, title: str, df: pd.DataFrame, x: str, xlabel: str, cap: str,
                   symlog: bool = False) -> FigureOut:
    has_err, err_note = _errbar_note(run, df)
    style, proxies = _styles(run, df)
    methods = _methods(run, df)
    fig = _figure(max(8.6, min(3.9 * min(len(methods), 3), 12.5) + 0.6), 3.3 * math.ceil(len(methods) / 3) + 1.2)
    axs, _, _ = _panel_grid(fig, len(methods))
    single_total = 0
    for ax, m in zip(axs, methods):
        g_m = df[df["method"] == m]
        num = g_m[~run.is_auto(g_m)]
        for row, g in (_curves(run, num) if len(num) else []):
            color, ls, marker = style(row)
            yerr = g.sort_values(x)["captured_energy_stderr"].to_numpy(float) if has_err else None
            if len(g) < 2:
                single_total += len(g)
                ls = ""
            _plot_curve(ax, g, x, "captured_energy", color, ls, marker, yerr)
        for _, r in g_m[run.is_auto(g_m)].iterrows():
            color, _, _ = style(r)
            ax.scatter([r[x]], [r["captured_energy"]], marker="*", s=140, color=color, edgecolor="black",
                       linewidth=0.8, zorder=5)
        ax.axhline(1.0, color="0.5", lw=0.8, ls="--")
        ax.axhline(THRESHOLDS.capture_fraction, color="0.6", lw=0.7, ls=":")
        if symlog:
            ax.set_xscale("symlog", linthresh=1.0, linscale=1.0)
            ticks = [0, 0.25, 0.5, 0.75, 1] + [t for t in (2, 5, 10, 20, 50) if df[x].max() >= t]
            ax.set_xticks(ticks)
            ax.set_xticklabels([fmt_value(t) for t in ax.get_xticks()], fontsize=7)
            ax.axvline(1.0, color="0.4", lw=0.8, ls=":")
        ax.set_title(method_title(m), fontsize=9)
        ax.set_xlabel(xlabel, fontsize=8)
        ax.grid(alpha=0.3, which="both")
    axs[0].set_ylabel("captured energy Σmap / Σreference")
    handles = proxies()
    if run.is_auto(df).any():
        handles.append((Line2D([], [], marker="*", ls="", ms=10, color="white", markeredgecolor="black"),
                        "radius 'auto' (at the R it chose)"))
    if (~_converged(df)).any():
        handles.append((Line2D([], [], marker="o", ls="", color="white", markeredgecolor="black"),
                        "reference not converged"))
    handles.append((Line2D([], [], color="0.6", ls=":"), f"{THRESHOLDS.capture_fraction:g} of the light"))
    _bottom_legend(fig, handles)
    fig.suptitle(f"{run.sweep_name}: {title[0].lower() + title[1:]}", fontsize=10)
    cols = ["cell_id", "method", "radius", "radius_used", "largest_displacement", x] + _group_cols(run) + \
        ["captured_energy", "captured_energy_stderr", "reference_converged"]
    data = df[[c for c in dict.fromkeys(cols) if c in df.columns]].copy()
    data["auto"] = run.is_auto(df).to_numpy()
    png, csv = _save(fig, out, key, data)
    cap += (" " + err_note + " " + _unconverged_note(df)
            + (f"{single_total} cell(s) whose setting is run at one R only are drawn as unconnected points. "
               if single_total else "") + _not_drawn_note(run, len(df)))
    return FigureOut(key, title, cap, png, csv, data=data)


def energy_vs_radius(run: Run, out: Path) -> FigureOut:
    key, title = "energy_vs_radius", "Captured energy against the search radius R"
    df = _usable(run, "captured_energy", "radius_used")
    num = df[~run.is_auto(df)]
    if num["radius_used"].nunique() < 2:
        return FigureOut(key, title, skipped=f"needs finished cells at two or more fixed radii "
                                             f"(this run has {num['radius_used'].nunique()})")
    cap = ("Captured energy (the method's map summed over the reference's; 1 means no light lost) against the search "
           "radius R, one panel per method (the method under test first), one curve per wave frequency (colour) "
           "and amplitude (line style)" + (" and " + ", ".join(_axis_name(c) for c in _others(run)) + " (marker)"
                                           if _others(run) else "")
           + ". The gather only loses light, so a windowed method's curve rises towards 1 as the window grows past "
             "the beams' displacement; for scatter and mesh-warp R has no effect and their points sit at the R "
             "the cell was run with. Dotted: the capture fraction of the failure thresholds.")
    return _energy_panels(run, out, key, title, df, "radius_used", "search radius R (pixels; N = 2R+1)", cap)


def energy_vs_radius_over_displacement(run: Run, out: Path) -> FigureOut:
    key, title = "energy_collapse", "Captured energy against R / largest displacement (the collapse)"
    df = _usable(run, "captured_energy", "radius_used", "largest_displacement")
    if not len(df):
        return FigureOut(key, title, skipped="no finished cell records its largest displacement")
    df = df.copy()
    df["r_over_d"] = radius_over_displacement(df["radius_used"].astype(float), df["largest_displacement"].astype(float))
    flat = df[~np.isfinite(df["r_over_d"])]
    df = df[np.isfinite(df["r_over_d"])]
    if len(df) < 2:
        return FigureOut(key, title, skipped="needs two or more finished cells with a non-zero largest "
                                             f"displacement ({len(flat)} cell(s) have none: flat water)")
    cap = ("The same captured energies against R / D, D = the largest displacement (pixels, per axis) of a beam's "
           "ground hit from where flat water puts it; linear axis up to 1 (ticks 0–1), logarithmic beyond. If the "
           "loss depends only on how far light moves relative to the window, the curves of all frequencies and "
           "amplitudes fall onto one; where they fan out, aliasing or focusing also matters. "
           + (f"{len(flat)} cell(s) with D = 0 (flat water) have no finite R / D and are not drawn. " if len(flat)
              else ""))
    return _energy_panels(run, out, key, title, df, "r_over_d", "R / D (window radius / largest displacement)",
                          cap, symlog=True)


# --------------------------------------------------------------------------- underestimation per frequency
def underestimation(run: Run, out: Path) -> FigureOut:
    key, title = "underestimation", "Underestimation per frequency: light lost and mis-exposed pixels against R"
    df = _usable(run, "captured_energy", "radius_used")
    df = df[~run.is_auto(df)].copy()
    if df["radius_used"].nunique() < 2:
        return FigureOut(key, title, skipped="needs finished cells at two or more fixed radii")
    df["lost"] = 1.0 - df["captured_energy"].astype(float)
    df["lost_drawn"] = df["lost"].clip(lower=UNDER_FLOOR)
    has_px = "under_fraction" in df.columns and df["under_fraction"].notna().any()
    style, proxies = _styles(run, df)
    methods = _methods(run, df)
    nrows = 2 if has_px else 1
    fig = _figure(max(8.6, min(3.3 * len(methods), 16.5) + 0.5), 2.9 * nrows + 1.3)
    axs = fig.subplots(nrows, len(methods), squeeze=False, sharex=False, sharey="row")
    for j, m in enumerate(methods):
        g_m = df[df["method"] == m]
        ax = axs[0][j]
        for row, g in _curves(run, g_m):
            color, ls, marker = style(row)
            _plot_curve(ax, g, "radius_used", "lost_drawn", color, ls if len(g) > 1 else "", marker)
            low = g[g["lost"] < UNDER_FLOOR]
            ax.scatter(low["radius_used"], low["lost_drawn"], marker=7, color=color, s=30, zorder=4)
        ax.set_yscale("log")
        ax.axhline(1 - THRESHOLDS.capture_fraction, color="0.6", lw=0.7, ls=":")
        ax.set_title(method_title(m), fontsize=9)
        ax.grid(alpha=0.3, which="both")
        if has_px:
            ax2 = axs[1][j]
            for row, g in _curves(run, g_m):
                color, ls, _ = style(row)
                g = g.sort_values("radius_used")
                ls = ls if len(g) > 1 else ""
                ax2.plot(g["radius_used"], g["under_fraction"], color=color, ls=ls, marker="v", ms=4, lw=1.1)
                ax2.plot(g["radius_used"], g["over_fraction"], color=color, ls=ls, marker="^", ms=4, lw=0.8,
                         alpha=0.75)
            ax2.set_xlabel("search radius R (pixels)", fontsize=8)
            ax2.grid(alpha=0.3)
        else:
            ax.set_xlabel("search radius R (pixels)", fontsize=8)
    axs[0][0].set_ylabel("1 − captured energy (log)")
    if has_px:
        axs[1][0].set_ylabel("fraction of pixels")
    handles = proxies() + [(Line2D([], [], marker=7, ls="", color="black"), f"lost < {UNDER_FLOOR:g} (drawn at it)"),
                           (Line2D([], [], color="0.6", ls=":"), f"{1 - THRESHOLDS.capture_fraction:.2g} lost")]
    if has_px:
        handles += [(Line2D([], [], color="black", ls="", marker="v"), "under-exposed pixels (lower panels)"),
                    (Line2D([], [], color="black", ls="", marker="^"), "over-exposed pixels (lower panels)")]
    if (~_converged(df)).any():
        handles.append((Line2D([], [], marker="o", ls="", color="white", markeredgecolor="black"),
                        "reference not converged"))
    _bottom_legend(fig, handles)
    fig.suptitle(f"{run.sweep_name}: light lost and mis-exposed pixels against R", fontsize=10)
    cols = ["cell_id", "method", "radius_used"] + _group_cols(run) + ["captured_energy", "lost", "under_fraction",
                                                                       "over_fraction", "reference_converged"]
    data = df[[c for c in dict.fromkeys(cols) if c in df.columns]].copy()
    png, csv = _save(fig, out, key, data)
    cap = ("Top: the light the method loses, 1 − captured energy, on a logarithmic axis against R, one curve per "
           f"frequency (colour) and amplitude (line style), one panel per method; losses below {UNDER_FLOOR:g} (or "
           "gains) are drawn at that floor as a caret (▼). A linear axis hides everything below 1%: here the loss "
           "is seen "
           "falling by decades as the window passes the displacement, and where it stops falling. "
           + ("Bottom: the fraction of pixels darker (▼) or brighter (▲) than the reference by more than "
              "5% of the tile mean plus 3 standard errors: a method can hold all the light and still put it in the "
              "wrong pixels. " if has_px else "The run records no under-/over-exposed pixel fractions. ")
           + _unconverged_note(df) + _not_drawn_note(run, len(df)))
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
    facet_cols = ["method"] + [c for c in (run.amplitude_column,) if c and df[c].nunique() > 1] + _others(run)
    order = {m: i for i, m in enumerate(_methods(run, df))}
    facets = sorted(df.groupby(facet_cols, dropna=False, sort=True), key=lambda kv: order.get(
        (kv[0] if isinstance(kv[0], tuple) else (kv[0],))[0], 99))
    lone = sum(len(g) for _, g in facets if len(g) < 2)
    if any(len(g) >= 2 for _, g in facets):
        facets = [(k, g) for k, g in facets if len(g) >= 2]
        df = pd.concat([g for _, g in facets])
    else:
        lone = 0
    radii = sorted(df["radius_used"].unique())
    freqs = sorted(df[fc].unique())
    if len(radii) < 2 and len(freqs) < 2:
        return FigureOut(key, title, skipped="needs two or more radii or frequencies (each cell is its own scene, "
                                             "so there is no map: the failure-case table lists every cell)")
    vals = df[metric].astype(float)
    lo, hi = float(vals[vals > 0].min()) if (vals > 0).any() else 0.0, float(vals.max())
    log = lo > 0 and hi / lo > 10
    norm = LogNorm(lo, hi) if log else Normalize(0.0, hi if hi > 0 else 1.0)
    n = len(facets)
    ncols = min(n, 3)
    nrows = math.ceil(n / ncols)
    fig = _figure(min(4.3 * ncols, 13) + 1.2, (0.42 * len(freqs) + 1.5) * nrows + 1.0)
    axs = fig.subplots(nrows, ncols, squeeze=False)
    rows, averaged = [], False
    im = None
    for k, (fkey, g) in enumerate(facets):
        ax = axs[k // ncols][k % ncols]
        fkey = fkey if isinstance(fkey, tuple) else (fkey,)
        grid = np.full((len(freqs), len(radii)), np.nan)
        g = g.assign(_conv=_converged(g), _nd=g.get("rel_l1_noise_dominated", False))
        agg = g.groupby([fc, "radius_used"]).agg(mean=(metric, "mean"), count=(metric, "count"),
                                                 conv=("_conv", "all"), nd=("_nd", "any")).reset_index()
        averaged |= bool((agg["count"] > 1).any())
        for _, a in agg.iterrows():
            i, j = freqs.index(a[fc]), radii.index(a["radius_used"])
            grid[i, j] = a["mean"]
            rows.append({**dict(zip(facet_cols, fkey)), fc: a[fc], "radius_used": a["radius_used"],
                         metric: a["mean"], "cells": int(a["count"]), "reference_converged": bool(a["conv"]),
                         "noise_dominated": bool(a["nd"])})
        im = ax.imshow(grid, origin="lower", aspect="auto", cmap="viridis", norm=norm)
        for _, a in agg.iterrows():
            i, j = freqs.index(a[fc]), radii.index(a["radius_used"])
            v = a["mean"]
            if not a["conv"]:
                ax.add_patch(Rectangle((j - 0.5, i - 0.5), 1, 1, fill=False, hatch="////", edgecolor="white",
                                       lw=0))
            if a["nd"]:
                ax.add_patch(Rectangle((j - 0.5, i - 0.5), 1, 1, fill=False, hatch="..", edgecolor="0.85", lw=0))
            shade = norm(v) if v > 0 or not log else 0
            ax.text(j, i, f"{v:.3g}", ha="center", va="center", fontsize=7,
                    color="black" if shade > 0.55 else "white",
                    bbox=dict(boxstyle="round,pad=0.1", fc="black" if shade <= 0.55 else "white", alpha=0.35,
                              lw=0) if not a["conv"] else None)
        ax.set_xticks(range(len(radii)), [str(int(r)) for r in radii])
        ax.set_yticks(range(len(freqs)), [fmt_value(f) for f in freqs])
        ax.set_xlabel("search radius R (pixels)", fontsize=8)
        ax.set_ylabel("frequency " + ("f" if fc == "axis_frequency" else "(cycles/tile)"), fontsize=8)
        parts = [method_title(str(fkey[0]))]
        for c, v in zip(facet_cols[1:], fkey[1:]):
            if _given(v):
                parts.append(amp_label(v) if c == run.amplitude_column else f"{_axis_name(c)} = {v}")
        ax.set_title(", ".join(parts), fontsize=8.5)
    for k in range(n, nrows * ncols):
        axs[k // ncols][k % ncols].set_visible(False)
    ticks = np.geomspace(lo, hi, 6) if log else np.linspace(0.0, hi if hi > 0 else 1.0, 6)
    cb = fig.colorbar(im, ax=axs, label="relative L1 error Σ|m−r| / Σr", shrink=0.9, ticks=ticks)
    cb.ax.set_yticklabels([f"{t:.3g}" for t in ticks])
    cb.ax.minorticks_off()
    data = pd.DataFrame(rows)
    handles = []
    if (~data["reference_converged"]).any():
        handles.append((Patch(facecolor="0.4", hatch="////", edgecolor="white"), "reference not converged"))
    if data["noise_dominated"].any():
        handles.append((Patch(facecolor="0.4", hatch="..", edgecolor="0.85"), "rel L1 dominated by reference noise"))
    _bottom_legend(fig, handles)
    fig.suptitle(f"{run.sweep_name}: {metric} over (R, frequency)", fontsize=10)
    png, csv = _save(fig, out, key, data)
    cap = (f"Relative L1 error (sum of |method − reference| over the sum of the reference; 0 is perfect) for each "
           f"search radius R (columns) and {freq_axis_label(run)} (rows), numbers printed in the squares, one panel "
           "per method (the method under test first)" + ("".join(
               ", " + ("amplitude" if c == run.amplitude_column else _axis_name(c)) for c in facet_cols[1:]))
           + f"; colour scale {'logarithmic' if log else 'linear'}. "
           + (f"Hatched: {int((~data['reference_converged']).sum())} square(s) whose reference did not converge "
              "(its validation failed): their error is not the method's alone. " if (~data["reference_converged"]).any()
              else "Every square's reference passed its validation. ")
           + ("Dotted: the reference's noise dominates the error (at most twice its noise floor), so the number is "
              "not evidence of method error. " if data["noise_dominated"].any() else "")
           + ("Where several cells share a square, the mean is drawn. " if averaged else "")
           + "Empty squares: no finished cell. Radius 'auto' cells are not in this map. "
           + (f"{lone} cell(s) off the grid (explicit cells) are left out. " if lone else "")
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


def speed_points(run: Run) -> pd.DataFrame:
    """One point per (renderer, resolution, method, R where R applies) over one scene set shared by all points.

    The scene set of a panel (renderer x resolution) is the scenes every point of the panel ran, with
    converged references where there are any; the error of a point is its mean rel L1 over that set,
    its time the median over the set's cells, its spread the range of those cells' frame times.  Where
    no scene is common to every (method, R) (each scene run at its own R), a point is a method over the
    (scene, R) pairs every method ran."""
    df = _usable(run, "frame_ms", "rel_l1")
    df = df[df["frame_ms"] > 0].copy()
    if not len(df):
        return pd.DataFrame()
    sc = scene_column(df)
    # 'auto' cells choose their R per scene: they are a point of their own, not part of a fixed R's.
    df["R"] = [str(rad) if uses_radius(m) else "" for m, rad in zip(df["method"], df["radius"])]
    df["renderer"] = df.get("renderer", pd.Series([""] * len(df), index=df.index)).replace("", "unknown renderer")
    df["_conv"] = _converged(df)
    out = []
    for (rend, res), p in df.groupby(["renderer", "resolution"], dropna=False, sort=True):
        for by_radius in (True, False):
            keys = ["method", "R"] if by_radius else ["method"]
            item = [sc] if by_radius else [sc, "radius_used"]
            pts = list(p.groupby(keys, dropna=False, sort=False))
            sets = [set(map(tuple, g[item].astype(str).to_numpy())) for _, g in pts]
            common = set.intersection(*sets) if sets else set()
            if common:
                break
        if not common:
            continue
        conv_items = {tuple(map(str, k)) for k, g in p.groupby(item) if g["_conv"].all()} & common
        use, hollow = (conv_items, False) if conv_items else (common, True)
        for k, g in pts:
            k = k if isinstance(k, tuple) else (k,)
            g = g[[tuple(x) in use for x in g[item].astype(str).to_numpy()]]
            f = g["frame_ms"].astype(float)
            rk = k[1] if by_radius else ""
            out.append({"renderer": rend, "resolution": res, "method": k[0], "radius": rk,
                        "R": float(rk) if rk not in ("", "auto") else np.nan, "cells": len(g), "scenes": len(use),
                        "scenes_excluded_unconverged": len(common) - len(use) if not hollow else 0,
                        "frame_ms": float(f.median()), "frame_ms_lo": float(f.min()), "frame_ms_hi": float(f.max()),
                        "rel_l1_mean": float(g["rel_l1"].mean()), "reference_converged": not hollow,
                        "aggregated_by": "method, R" if by_radius else "method over (scene, R) pairs",
                        "renderer_kind": renderer_kind(rend)})
    pts = pd.DataFrame(out)
    if len(pts):
        pts["pareto"] = False
        for _, g in pts.groupby(["renderer", "resolution"]):
            pts.loc[g.index, "pareto"] = pareto_front(g["frame_ms"].to_numpy(float), g["rel_l1_mean"].to_numpy(float))
    return pts


def speed_vs_accuracy(run: Run, out: Path) -> FigureOut:
    key, title = "speed_vs_accuracy", "Speed against accuracy, per renderer and resolution"
    pts = speed_points(run)
    if not len(pts):
        return FigureOut(key, title, skipped="no finished cell has both a frame time and a rel_l1 (or no scene is "
                                             "run by every method)")
    methods = method_order(pts["method"])
    ms = _method_styles(methods)
    panels = list(pts.groupby(["renderer", "resolution"], sort=True))
    fig = _figure(max(8.6, min(5.2 * min(len(panels), 3), 15.5)), 4.3 * math.ceil(len(panels) / 3) + 1.2)
    axs, _, _ = _panel_grid(fig, len(panels), sharey=False)
    budget = THRESHOLDS.frame_budget_ms
    for ax, ((rend, res), g) in zip(axs, panels):
        for m in methods:
            gm = g[g["method"] == m].sort_values("R", na_position="last")
            if not len(gm):
                continue
            color, marker = ms[m]
            x, y = gm["frame_ms"].to_numpy(float), gm["rel_l1_mean"].to_numpy(float)
            xerr = np.vstack([x - gm["frame_ms_lo"].to_numpy(float), gm["frame_ms_hi"].to_numpy(float) - x])
            ax.errorbar(x, y, xerr=xerr, color=color, ls="-" if len(gm) > 1 else "", lw=0.8, marker="none",
                        capsize=2, alpha=0.8)
            filled = gm["reference_converged"].to_numpy(bool)
            ax.scatter(x[filled], y[filled], color=color, marker=marker, s=34, zorder=3)
            ax.scatter(x[~filled], y[~filled], facecolor="white", edgecolor=color, marker=marker, s=34, zorder=3)
            if uses_radius(m):
                for xi, yi, R in zip(x, y, gm["radius"]):
                    if str(R) not in ("", "nan"):  # a point over cases of different R carries no R
                        ax.annotate(f"R={R}", (xi, yi), textcoords="offset points", xytext=(3, 3), fontsize=6,
                                    color=color)
        f = g[g["pareto"]].sort_values("frame_ms")
        ax.step(f["frame_ms"], f["rel_l1_mean"], where="post", color="black", lw=1.0, zorder=2)
        ax.scatter(f["frame_ms"], f["rel_l1_mean"], facecolor="none", edgecolor="black", s=90, lw=0.9, zorder=2)
        ax.axvline(budget, color="crimson", lw=1.0, ls="--")
        ax.text(budget, 0.98, " 60 Hz", color="crimson", fontsize=7, va="top", transform=ax.get_xaxis_transform())
        ax.set_xscale("log")
        if (g["rel_l1_mean"] > 0).all():
            ax.set_yscale("log")
            ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:.3g}"))
            lo_e, hi_e = g["rel_l1_mean"].min() / 1.6, g["rel_l1_mean"].max() * 1.6
            narrow = hi_e / lo_e < 30  # within about a decade: label the minor ticks too
            ax.yaxis.set_minor_formatter(FuncFormatter(lambda v, _: f"{v:.2g}" if narrow else ""))
            ax.set_ylim(lo_e, hi_e)
        lo, hi = g["frame_ms_lo"].min(), g["frame_ms_hi"].max()
        ax.set_xlim(min(lo, budget) / 1.6, max(hi, budget) * 1.6)
        rk = renderer_kind(rend)
        unit = "scene(s)" if g["aggregated_by"].iloc[0] == "method, R" else "case(s) (scene and R)"
        ax.set_title(f"{rend} ({rk}), {int(res)}²\nmean over {int(g['scenes'].iloc[0])} {unit}"
                     + (" — references not converged" if not g["reference_converged"].all() else ""), fontsize=8)
        ax.set_xlabel("frame time (ms, median; bars: range over cells)", fontsize=8)
        ax.set_ylabel("mean relative L1 error", fontsize=8)
        ax.grid(alpha=0.3, which="both")
    handles = [(Line2D([], [], color=ms[m][0], marker=ms[m][1], ls=""), method_title(m)) for m in methods]
    handles += [(Line2D([], [], color="black", lw=1.0, marker="o", mfc="none", ms=8), "Pareto front"),
                (Line2D([], [], color="crimson", ls="--"), f"{budget:.1f} ms budget (60 Hz)")]
    if (~pts["reference_converged"]).any():
        handles.append((Line2D([], [], marker="o", ls="", color="white", markeredgecolor="black"),
                        "references not converged"))
    _bottom_legend(fig, handles, ncol=4)
    fig.suptitle(f"{run.sweep_name}: speed against accuracy", fontsize=10)
    png, csv = _save(fig, out, key, pts)
    excl = int(pts.drop_duplicates(["renderer", "resolution"])["scenes_excluded_unconverged"].sum())
    agg = pts["aggregated_by"].iloc[0]
    cap = ("Frame time against relative L1 error, one panel per renderer and resolution (errors from different "
           "resolutions are each against that resolution's reference and never share a front). Each point is "
           + ("a method at one R" if agg == "method, R" else "a method over every (scene, R) pair all methods ran")
           + ", its error the mean over the same scene set for every method, its time the median over those cells "
           + ("with the range over them as the error bar (the same workload timed in different cells: timing "
              "noise). Labels give R for the windowed methods only." if agg == "method, R" else
              "with the range over them as the error bar (cases of different R and scene: not timing noise alone).")
           + " The black line is the Pareto front of the points "
             f"of its panel ({int(pts['pareto'].sum())} of {len(pts)}). The dashed red line is the 60 Hz budget. "
           + (f"{excl} scene(s) whose reference did not converge are left out of the means. " if excl else "")
           + ("Hollow: no scene of the panel has a converged reference, so the means are over unconverged ones. "
              if (~pts["reference_converged"]).any() else "")
           + "Renderers: " + "; ".join(f"{r} ({renderer_kind(r)})" for r in sorted(pts["renderer"].unique())) + ".")
    return FigureOut(key, title, cap, png, csv, data=pts)


# --------------------------------------------------------------------------- frame time vs R and resolution
def _timing_frame(run: Run) -> pd.DataFrame:
    df = _usable(run, "frame_ms", "radius_used")
    df = df[df["frame_ms"] > 0].copy()
    if len(df):
        df["renderer"] = df.get("renderer", pd.Series([""] * len(df), index=df.index)).replace("", "unknown renderer")
    return df


def _timing_agg(df: pd.DataFrame, keys: list[str]) -> pd.DataFrame:
    return (df.groupby(keys, dropna=False).agg(frame_ms=("frame_ms", "median"), frame_ms_lo=("frame_ms", "min"),
                                                frame_ms_hi=("frame_ms", "max"), cells=("frame_ms", "size"))
            .reset_index())


def _renderer_panels(agg: pd.DataFrame):
    """The methods of ``agg`` in report order with their styles, and one panel per renderer."""
    methods = method_order(agg["method"])
    rends = sorted(agg["renderer"].unique())
    fig = _figure(max(8.6, min(6.2 * len(rends), 15)), 4.8)
    return methods, _method_styles(methods), rends, fig, fig.subplots(1, len(rends), squeeze=False)[0]


def frame_vs_radius(run: Run, out: Path) -> FigureOut:
    key, title = "frame_vs_radius", "Frame time against R, per method and renderer"
    df = _timing_frame(run)
    df = df[~run.is_auto(df)] if len(df) else df
    if not len(df) or df["radius_used"].nunique() < 2:
        return FigureOut(key, title, skipped="needs timed cells at two or more fixed radii")
    agg = _timing_agg(df, ["renderer", "method", "resolution", "radius_used"])
    methods, ms, rends, fig, axs = _renderer_panels(agg)
    res_all = sorted(agg["resolution"].unique())
    for ax, rend in zip(axs, rends):
        g = agg[agg["renderer"] == rend]
        for m in methods:
            for k, res in enumerate(res_all):
                c = g[(g["method"] == m) & (g["resolution"] == res)].sort_values("radius_used")
                if not len(c):
                    continue
                color, marker = ms[m]
                x, y = c["radius_used"].to_numpy(float), c["frame_ms"].to_numpy(float)
                ax.errorbar(x, y, yerr=np.vstack([y - c["frame_ms_lo"], c["frame_ms_hi"] - y]), color=color,
                            marker=marker, ms=4, lw=1.2, capsize=2, ls=LINESTYLES[k % len(LINESTYLES)]
                            if uses_radius(m) else ":")
        # Cost guides through the two-pass and naive-gather curves at their smallest R: N and N^2 reads per pixel.
        for m, power, lab in (("two-pass", 1, "∝ N = 2R+1"), ("naive-gather", 2, "∝ N²")):
            c = g[(g["method"] == m) & (g["resolution"] == res_all[-1])].sort_values("radius_used")
            if len(c) >= 2:
                R = np.linspace(c["radius_used"].min(), c["radius_used"].max(), 50)
                N1, t1 = 2 * c["radius_used"].iloc[-1] + 1, c["frame_ms"].iloc[-1]
                ax.plot(R, t1 * ((2 * R + 1) / N1) ** power, color="0.55", lw=0.8, ls=(0, (1, 2)))
                ax.text(R[0], t1 * ((2 * R[0] + 1) / N1) ** power, lab + " ", fontsize=7, color="0.4", va="center",
                        ha="right")
        ax.axhline(THRESHOLDS.frame_budget_ms, color="crimson", lw=1.0, ls="--")
        ax.set_yscale("log")
        ax.set_xlabel("search radius R (pixels)")
        ax.set_ylabel("frame time (ms; median over cells, bars: range)")
        ax.set_title(f"{rend} ({renderer_kind(rend)})", fontsize=8.5)
        ax.grid(alpha=0.3, which="both")
    handles = [(Line2D([], [], color=ms[m][0], marker=ms[m][1]), method_title(m)) for m in methods]
    if len(res_all) > 1:
        handles += [(Line2D([], [], color="black", ls=LINESTYLES[k % len(LINESTYLES)]), f"{int(r)}²")
                    for k, r in enumerate(res_all)]
    handles.append((Line2D([], [], color="crimson", ls="--"), "60 Hz budget"))
    _bottom_legend(fig, handles, ncol=5)
    fig.suptitle(f"{run.sweep_name}: frame time against R", fontsize=10)
    png, csv = _save(fig, out, key, agg)
    cap = ("Frame time (median over the run's cells of one method, R and resolution; bars: the range over those "
           "cells) against R, one panel per renderer, log scale. The separable two-pass reads N = 2R+1 texels per "
           "pixel per pass, the naive gather N²: the grey dotted guides grow as N and N² through each curve's "
           "largest R at the largest resolution (fixed per-frame costs flatten the curves at small R). Methods "
           "that R does not affect are dotted. Dashed red: the "
           f"{THRESHOLDS.frame_budget_ms:.1f} ms budget of 60 Hz.")
    return FigureOut(key, title, cap, png, csv, data=agg)


def frame_vs_resolution(run: Run, out: Path) -> FigureOut:
    key, title = "frame_vs_resolution", "Frame time against resolution, per method and renderer"
    df = _timing_frame(run)
    if not len(df) or df["resolution"].nunique() < 2:
        return FigureOut(key, title, skipped="needs timed cells at two or more resolutions")
    # One R per windowed method: the swept R closest to 7 that every resolution has.
    rows = []
    for (rend, m), g in df.groupby(["renderer", "method"]):
        if uses_radius(m):
            by_res = [set(x["radius_used"]) for _, x in g.groupby("resolution")]
            common = sorted(set.intersection(*by_res))
            if not common:
                continue
            R = min(common, key=lambda r: (abs(r - 7), r))
            g = g[g["radius_used"] == R]
        a = _timing_agg(g, ["renderer", "method", "resolution"])
        a["R"] = R if uses_radius(m) else np.nan
        rows.append(a)
    if not rows:
        return FigureOut(key, title, skipped="no method is timed at one R over two or more resolutions")
    agg = pd.concat(rows, ignore_index=True)
    methods, ms, rends, fig, axs = _renderer_panels(agg)
    for ax, rend in zip(axs, rends):
        g = agg[agg["renderer"] == rend]
        for m in methods:
            c = g[g["method"] == m].sort_values("resolution")
            if not len(c):
                continue
            x, y = c["resolution"].to_numpy(float), c["frame_ms"].to_numpy(float)
            ax.errorbar(x, y, yerr=np.vstack([y - c["frame_ms_lo"], c["frame_ms_hi"] - y]), color=ms[m][0],
                        marker=ms[m][1], ms=4, lw=1.2, capsize=2,
                        label=m + (f" (R = {int(c['R'].iloc[0])})" if finite(c["R"].iloc[0]) else ""))
        tp = g[g["method"] == g["method"].iloc[0]].sort_values("resolution")
        x = tp["resolution"].to_numpy(float)
        ax.plot(x, tp["frame_ms"].iloc[0] * (x / x[0]) ** 2, color="0.55", lw=0.8, ls=(0, (1, 2)),
                label="∝ pixels (n²)")
        ax.axhline(THRESHOLDS.frame_budget_ms, color="crimson", lw=1.0, ls="--", label="60 Hz budget")
        ax.set_xscale("log", base=2)
        ax.set_yscale("log")
        ax.set_xticks(sorted(agg["resolution"].unique()), [f"{int(r)}²" for r in sorted(agg["resolution"].unique())])
        ax.set_xlabel("resolution (caustic-map pixels)")
        ax.set_ylabel("frame time (ms; median over cells, bars: range)")
        ax.set_title(f"{rend} ({renderer_kind(rend)})", fontsize=8.5)
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7, frameon=False)
    fig.suptitle(f"{run.sweep_name}: frame time against resolution", fontsize=10)
    png, csv = _save(fig, out, key, agg)
    cap = ("Frame time against the map's resolution (log-log), each windowed method at the swept R closest to 7 "
           "that every resolution has (given in the legend), one panel per renderer; bars: the range over the "
           "cells. The dotted guide grows with the pixel count from the first method's smallest resolution.")
    return FigureOut(key, title, cap, png, csv, data=agg)


# --------------------------------------------------------------------------- committed benchmarks
# The benchmark figure depends on the committed CSVs only: drawn once per process and set of files.
_BENCHMARK_CACHE: dict = {}


def benchmark_figure(out: Path, folder: Path | None = None) -> FigureOut:
    folder = folder or (repo_root() / "reports" / "benchmarks")
    files = sorted(folder.glob("*.csv")) if folder.is_dir() else []
    stamp = tuple((f.name, f.stat().st_size, f.stat().st_mtime_ns) for f in files)
    hit = _BENCHMARK_CACHE.get((str(folder), stamp))
    if hit is None:
        fo = _benchmark_figure(out, folder, files)
        blobs = {p: (out / p).read_bytes() for p in (fo.file, fo.csv) if p}
        _BENCHMARK_CACHE[(str(folder), stamp)] = hit = (fo, blobs)
        return fo
    fo, blobs = hit
    (out / "figures").mkdir(parents=True, exist_ok=True)
    for p, b in blobs.items():
        (out / p).write_bytes(b)
    return fo


def benchmark_variant(method: str, mesh_grid=None, config=None) -> str:
    """What a benchmark row's curve is: the method, mesh-warp with its grid, two-pass-fused with its form
    (read from ``method_config``, "tile scatter 64x8 [staged|gathered] [culled [interval]]", "tile texel 32x8 global", "tile 32x64x4"
    for rows),
    another method with what it chose ("two-pass-footprint-fused (refract tile)")."""
    if method == "mesh-warp" and mesh_grid is not None and finite(mesh_grid):
        return f"mesh-warp K={int(mesh_grid)}"
    if method == "two-pass-fused" and isinstance(config, str) and config.startswith("tile "):
        words = config.split()[1:]
        if words and words[0] == "texel":
            return " ".join(["two-pass-fused texel"] + words[2:3])
        if words and words[0] == "scatter":
            return "two-pass-fused scatter" + "".join(f" {w}" for w in ("staged", "gathered", "culled", "interval") if w in words)
        return "two-pass-fused rows"
    if isinstance(config, str) and config:
        return f"{method} ({config})"    # two-pass-footprint-fused's refraction
    return method


def _config_columns() -> tuple[str, ...]:
    """What sets one benchmark row of a method apart: what it chose (``method_config``) and every option of
    every registered method (the benchmark writes each as a column by its name)."""
    from caustics.methods import REGISTRY
    from caustics.methods.options import option_fields
    names = dict.fromkeys(f.name for cls in REGISTRY.values() for f in option_fields(cls.Options))
    return ("method_config", *names)


CONFIG_COLUMNS = _config_columns()


def _split_variants(data: pd.DataFrame) -> pd.DataFrame:
    """Give each configuration a curve of its own where one file timed several of one variant in the same cell
    (two-pass-fused's tiles or fetches, mesh-warp's coverage or surface): the label gains the settings that
    differ within that variant, so no curve joins two configurations.  Run after the repeats are merged."""
    cols = [c for c in CONFIG_COLUMNS if c in data.columns]
    clash = data.duplicated(["source", "variant", "resolution", "radius"], keep=False)
    if not cols or not clash.any():
        return data
    data = data.copy()
    for (src, v), g in data[clash].groupby(["source", "variant"], sort=False):
        rows = data.index[(data["source"] == src) & (data["variant"] == v)]
        # What differs between the rows that share a cell (not what a default picks per R, such as a tile);
        # what the method chose (method_config) says it all where it differs.
        cells = [cell for _, cell in g.groupby(["resolution", "radius"])]
        differ = [c for c in cols if any(cell[c].astype(str).nunique() > 1 for cell in cells)]
        if "method_config" in differ:
            differ = ["method_config"]

        data.loc[rows, "variant"] = [f"{v} ({', '.join(w for w in (_setting(c, r[c]) for c in differ) if w) or 'defaults'})"
                                     for _, r in data.loc[rows].iterrows()]
    return data


def _setting(column: str, value) -> str | None:
    """A row's setting in a curve's label: "scatter 32x16", "pixel-centre", "max gain 10"; unset: None."""
    if pd.isna(value):
        return None
    if column == "method_config":
        return str(value).removeprefix("tile ")
    name = column.replace("_", " ")
    if isinstance(value, (bool, np.bool_)):
        return f"{name} {value}"
    if isinstance(value, (int, float, np.number)):
        return f"{name} {float(value):g}"
    return str(value)                  # a word names itself: "pixel-centre", "tile"


def _median_of_repeats(data: pd.DataFrame, keys: list[str]) -> pd.DataFrame:
    """One row per ``keys`` (and per configuration: ``method_config`` and mesh-warp's options, where present):
    a file that timed the same configuration in several runs (each form of two-pass-fused beside its own
    two-pass-compute) is drawn at the median of its runs, numbers by median, the rest from the first."""
    keys = keys + [c for c in CONFIG_COLUMNS if c in data.columns]
    if not data.duplicated(keys).any():
        return data
    num = [c for c in data.columns if c not in keys and pd.api.types.is_numeric_dtype(data[c])
           and not pd.api.types.is_bool_dtype(data[c])]
    agg = {c: ("median" if c in num else "first") for c in data.columns if c not in keys}
    data = data.groupby(keys, as_index=False, sort=False, dropna=False).agg(agg)
    # Ratios of medians, so that a drawn x_roofline stays its row's frame time over its roofline.
    for ratio, over in (("x_roofline", "roofline_ms"), ("x_floor", "floor_ms"), ("x_bound", "bound_ms")):
        if ratio in data.columns and over in data.columns:
            data[ratio] = data["frame_ms"] / data[over]
    return data


def _benchmark_figure(out: Path, folder: Path, files: list[Path]) -> FigureOut:
    key, title = "benchmarks", "Committed benchmarks: every method on the GPU and the CPU rasteriser, with bounds"
    tabs = []
    for f in files:
        try:
            t = pd.read_csv(f)
        except Exception:
            continue
        if {"method", "resolution", "radius", "frame_ms"} <= set(t.columns):
            t = (t[t["status"] == "ok"] if "status" in t.columns else t).copy()
            t["source"] = f.name
            tabs.append(t)
    if not tabs:
        return FigureOut(key, title, skipped=f"no benchmark CSV in {folder}", about_run=False)
    # GPU files first, then the CPU rasteriser's.
    tabs = [t for t in tabs if len(t)]
    if not tabs:
        return FigureOut(key, title, skipped=f"no finished benchmark row in {folder}", about_run=False)
    for t in tabs:
        if "renderer" not in t.columns:
            t["renderer"] = "unknown renderer"
    tabs.sort(key=lambda t: (renderer_kind(str(t["renderer"].iloc[0])) != "GPU", t["source"].iloc[0]))
    data = pd.concat(tabs, ignore_index=True)
    none = pd.Series([None] * len(data))
    data["variant"] = [benchmark_variant(m, k, c) for m, k, c in
                       zip(data["method"], data.get("mesh_grid", none), data.get("method_config", none))]
    data = _split_variants(_median_of_repeats(data, ["source", "variant", "resolution", "radius"]))
    variants = method_order(data["method"])
    variants = [v for m in variants for v in sorted(data.loc[data["method"] == m, "variant"].unique())]
    vs = _method_styles(variants)
    res_all = sorted(data["resolution"].unique())
    fig = _figure(4.6 * len(tabs) + 0.5, 3.0 * len(res_all) + 1.2)
    axs = fig.subplots(len(res_all), len(tabs), squeeze=False, sharey="col")
    for j, t in enumerate(tabs):
        rend = str(t["renderer"].iloc[0])
        for i, res in enumerate(res_all):
            ax = axs[i][j]
            g = data[(data["source"] == t["source"].iloc[0]) & (data["resolution"] == res)]
            if not len(g):
                ax.set_visible(False)
                continue
            for v in variants:
                c = g[g["variant"] == v].sort_values("radius")
                if not len(c):
                    continue
                ax.plot(c["radius"], c["frame_ms"], color=vs[v][0], marker=vs[v][1], ms=4, lw=1.2)
                if "bound_ms" in c.columns and c["bound_ms"].notna().any():
                    ax.plot(c["radius"], c["bound_ms"], color=vs[v][0], lw=0.8, ls="--")
                if "roofline_ms" in c.columns and c["roofline_ms"].notna().any():
                    ax.plot(c["radius"], c["roofline_ms"], color=vs[v][0], lw=0.8, ls=":")
            ax.axhline(THRESHOLDS.frame_budget_ms, color="crimson", lw=0.9, ls=":")
            ax.set_yscale("log")
            ax.grid(alpha=0.3, which="both")
            ax.set_title(f"{t['source'].iloc[0]}: {int(res)}²\n{rend[:48]} ({renderer_kind(rend)})", fontsize=7.5)
            if i == len(res_all) - 1:
                ax.set_xlabel("R (pixels)")
            if j == 0:
                ax.set_ylabel("ms per frame")
    handles = [(Line2D([], [], color=vs[v][0], marker=vs[v][1]), v + ("" if uses_radius(v.split(" ")[0])
                                                                      else " (R has no effect)")) for v in variants]
    handles += [(Line2D([], [], color="black", ls="--"), "bytes-moving bound (same colour)"),
                (Line2D([], [], color="black", ls=":"), "roofline (same colour)"),
                (Line2D([], [], color="crimson", ls=":", lw=0.9), "60 Hz budget")]
    _bottom_legend(fig, handles, ncol=4)
    fig.suptitle("reports/benchmarks: frame time, its bytes-moving bound and its roofline", fontsize=10)
    png, csv = _save(fig, out, key, data[[c for c in BENCHMARK_COLUMNS if c in data.columns]])
    cap = ("The committed per-method benchmarks (python -m experiments.benchmark; not part of this run), side by side: "
           "one column per file (" + ", ".join(t["source"].iloc[0] for t in tabs) + "), one row per resolution. "
           "Solid: the median frame time; dashed, same colour: the time of compute passes that only read and write "
           "each pass's bytes (the bytes-moving bound, same clock); dotted, same colour: the roofline, the larger of "
           "the heights in and the map out over the measured copy bandwidth and the method's arithmetic over the "
           "measured FMA rate (same rounds). The gap between solid and dotted is what the implementation leaves on "
           "the table; on the CPU rasteriser all three are CPU time. Where a file timed one configuration in several "
           "runs (two-pass-compute beside each form of two-pass-fused), the curve is their median; two-pass-fused's "
           "curves are per form (scatter, texel with its accumulator, rows), and where a file timed several tiles, "
           "fetches or mesh-warp options of one of them in the same cell, each has its own curve, labelled by what "
           "differs.")
    return FigureOut(key, title, cap, png, csv, data=data, about_run=False)


BENCHMARK_COLUMNS = ("source", "method", "variant", "resolution", "radius", "frame_ms", "bound_ms", "x_bound",
                     "roofline_ms", "x_roofline", "roofline_limit", "floor_ms", "x_floor", "repeats", "clock", "renderer",
                     "method_config")


def roofline_figure(out: Path, folder: Path | None = None, bench: FigureOut | None = None) -> FigureOut:
    """``x_roofline`` (frame time over the roofline) of every method in every committed benchmark file that has it
    (from ``bench``, the benchmark figure's rows, when it is already drawn)."""
    key, title = "roofline", "How far each method runs from its roofline (committed benchmarks)"
    bench = bench or benchmark_figure(out, folder)
    data = bench.data if bench.data is not None else pd.DataFrame()
    if not len(data) or "x_roofline" not in data.columns or not data["x_roofline"].notna().any():
        return FigureOut(key, title, skipped="no committed benchmark file with x_roofline", about_run=False)
    data = data[data["x_roofline"].notna()].copy()
    sources = list(dict.fromkeys(data["source"]))
    variants = [v for m in method_order(data["method"])
                for v in sorted(data.loc[data["method"] == m, "variant"].unique())]
    vs = _method_styles(variants)
    styles = ["-", "--", ":", "-."]
    fig = _figure(4.6 * len(sources) + 0.5, 4.2)
    axs = fig.subplots(1, len(sources), squeeze=False)[0]
    res_all = sorted(data["resolution"].unique())
    for ax, src in zip(axs, sources):
        g = data[data["source"] == src]
        for v in variants:
            for k, res in enumerate(res_all):
                c = g[(g["variant"] == v) & (g["resolution"] == res)].sort_values("radius")
                if len(c):
                    ax.plot(c["radius"], c["x_roofline"], color=vs[v][0], marker=vs[v][1], ms=3.5, lw=1.0,
                            ls=styles[k % len(styles)])
                    # Where the frame's dispatches outweigh its bytes and flops, x_floor (open marks) is lower.
                    f = c[c["x_floor"].notna() & (c["x_floor"] < 0.99 * c["x_roofline"])] if "x_floor" in c else c[:0]
                    if len(f):
                        ax.plot(f["radius"], f["x_floor"], color=vs[v][0], marker=vs[v][1], ms=4, mfc="none", lw=0.6,
                                ls=styles[k % len(styles)], alpha=0.8)
        for y, lab in ((2.0, "2x"), (3.0, "3x")):
            ax.axhline(y, color="grey", lw=0.8, ls=":")
            ax.annotate(lab, (1.0, y), xycoords=("axes fraction", "data"), fontsize=7, ha="right", va="bottom")
        ax.set_yscale("log")
        ax.grid(alpha=0.3, which="both")
        rend = str(g["renderer"].iloc[0])
        ax.set_title(f"{src}\n{rend[:48]} ({renderer_kind(rend)})", fontsize=7.5)
        ax.set_xlabel("R (pixels)")
    axs[0].set_ylabel("frame time / roofline (x_roofline)")
    handles = [(Line2D([], [], color=vs[v][0], marker=vs[v][1]), v) for v in variants]
    handles += [(Line2D([], [], color="black", ls=styles[k % len(styles)]), f"{int(r)}²") for k, r in enumerate(res_all)]
    if "x_floor" in data and (data["x_floor"] < 0.99 * data["x_roofline"]).any():
        handles.append((Line2D([], [], color="black", marker="o", mfc="none", lw=0.6),
                        "x_floor: over max(roofline, passes x empty dispatch)"))
    _bottom_legend(fig, handles, ncol=5)
    fig.suptitle("x_roofline per method, R and resolution", fontsize=10)
    png, csv = _save(fig, out, key, data[[c for c in BENCHMARK_COLUMNS if c in data.columns]])
    cap = ("Each committed benchmark file that measured the roofline (" + ", ".join(sources) + "): the method's "
           "median frame time over its roofline (1 = as fast as the device's measured copy bandwidth or FMA rate "
           "allows for the heights in, the map out and the method's own arithmetic), one curve per method and "
           "resolution (line style). Open marks, where a file has them and they differ: x_floor, the frame time over "
           "the larger of the roofline and the frame's timed dispatches times an empty dispatch's time (what any "
           "frame of that many dispatches can reach there). Dotted: 2x and 3x. A method far above its line is "
           "limited by something the "
           "roofline does not count (texel fetches, atomics, rasterisation, latency); reports/benchmarks/NOTES.md "
           "says which, per method.")
    return FigureOut(key, title, cap, png, csv, data=data, about_run=False)


def reference_convergence_figure(out: Path, folder: Path | None = None) -> FigureOut:
    """The committed reference-error-against-spp figure (``python -m experiments.reference_convergence``)."""
    import shutil
    key, title = "reference_convergence", "How far the reference can be trusted: its error against samples per pixel"
    folder = folder or (repo_root() / "reports" / "reference")
    png, csv = folder / "convergence.png", folder / "convergence.csv"
    if not (png.is_file() and csv.is_file()):
        return FigureOut(key, title, skipped=f"{display_path(folder)} has no convergence.png / convergence.csv "
                                              "(python -m experiments.reference_convergence makes them)",
                         about_run=False)
    (out / "figures").mkdir(parents=True, exist_ok=True)
    shutil.copyfile(png, out / "figures" / f"{key}.png")
    shutil.copyfile(csv, out / "figures" / f"{key}.csv")
    data = pd.read_csv(csv)
    cap = ("Not part of this run: the committed measurement on one focusing scene (three crossing waves, oblique sun, "
           "64^2, peaks 10x the tile mean) against its noise-free map converged far below the noise. Left: the "
           "stated standard error (noise) and the RMS error it does not explain (bias), relative to the tile mean; "
           "right: the pixels within 2 and 3 standard errors against the t-law's 93.6% and 99.1%. The raw mesh at "
           "the old density carries a bias that stops falling with the samples; the shipped photon loop shows none up to "
           "16384 spp and 7e-5 of the tile mean at 65536 spp (a quarter of its noise there: the mesh lattice's "
           "aliasing, reference/README.md).")
    return FigureOut(key, title, cap, f"figures/{key}.png", f"figures/{key}.csv", data=data, about_run=False)


# --------------------------------------------------------------------------- image panels
def exposure(ref: np.ndarray | None, m: np.ndarray | None) -> float:
    """White point shared by both maps: the 99.5th percentile of the reference (else the map)."""
    for a in (ref, m):
        if a is not None and np.isfinite(a).any():
            v = float(np.nanpercentile(a[np.isfinite(a)], 99.5))
            if v > 0:
                return v
    return 1.0


def _crop_box(shape, i: int, j: int) -> tuple[int, int, int]:
    """(i0, j0, size) of a square crop around pixel (i, j): an eighth of the map, at least 9 pixels, in bounds."""
    n = min(shape)
    size = min(n, max(9, n // 8))
    i0 = int(min(max(i - size // 2, 0), shape[0] - size))
    j0 = int(min(max(j - size // 2, 0), shape[1] - size))
    return i0, j0, size


def cell_panel(run: Run, row, out: Path, key: str, why: str = "") -> FigureOut:
    """reference | method | signed difference for one cell, and the same zoomed around the worst pixel."""
    cid = str(row["cell_id"])
    title = f"Cell {cid} ({row.get('method', '')})"
    m = run.read_map(cid)
    ref, _ = run.read_reference(row.get("reference_key"))
    if m is None and ref is None:
        return FigureOut(key, title, skipped=f"cell {cid} ({row.get('method', '')}): neither its map nor its reference "
                                             "is in the run folder", cell_id=cid, extra={"method": row.get("method")})
    white = exposure(ref, m)
    both = m is not None and ref is not None and m.shape == ref.shape
    fig = _figure(11.5, 7.4 if both else 3.9, layout=None)
    axs = fig.subplots(2 if both else 1, 3, squeeze=False)
    fig.subplots_adjust(left=0.05, right=0.97, top=0.88 if both else 0.8, bottom=0.07 if both else 0.13,
                        wspace=0.42, hspace=0.32)
    est = row.get("reference_estimator", run.reference_spec.get("estimator", "?"))
    R = row.get("radius_used")
    rtxt = ("R has no effect" if not uses_radius(str(row.get("method", ""))) else
            f"R={row['radius']}" if row["radius"] != "auto" else f"R=auto→{fmt_value(R)}")
    conv = row.get("reference_converged") is not False
    d = m - ref if both else None
    lim = 1e-6
    if d is not None:
        fin = np.abs(d[np.isfinite(d)])
        lim = float(np.percentile(fin, 99.5)) if fin.size else 0.0
        if lim <= 0:
            lim = float(fin.max()) if fin.size and fin.max() > 0 else 1e-6
        wi, wj = np.unravel_index(int(np.nanargmax(np.abs(np.where(np.isfinite(d), d, 0)))), d.shape)
        box = _crop_box(d.shape, int(wi), int(wj))
    images = [(ref, f"reference ({est})" + ("" if conv else " — NOT CONVERGED"), "inferno", 0, white),
              (m, f"method ({row.get('method', '')}, {rtxt})", "inferno", 0, white),
              (d, "signed difference (method − reference)", "RdBu_r", -lim, lim)]
    for k, (a, name, cmap, vmin, vmax) in enumerate(images):
        ax = axs[0][k]
        if a is None:
            ax.text(0.5, 0.5, "not available\n(" + (str(row.get("error", ""))[:60] or "no file") + ")",
                    ha="center", va="center", transform=ax.transAxes, fontsize=8, wrap=True)
            ax.set_title(name, fontsize=9)
            ax.set_xticks([]), ax.set_yticks([])
            continue
        im = ax.imshow(np.where(np.isfinite(a), a, np.nan), origin="lower", cmap=cmap, vmin=vmin, vmax=vmax,
                       interpolation="nearest")
        fig.colorbar(im, ax=ax, shrink=0.85, label="irradiance (E / E⊥)" if k < 2 else "method − reference",
                     extend="max" if k < 2 else "both")
        ax.set_title(name, fontsize=9, color="black" if conv or k else "crimson")
        ax.set_xlabel("x (pixels)", fontsize=8)
        ax.set_ylabel("y (pixels)", fontsize=8)
        if both:
            i0, j0, s = box
            ax.add_patch(Rectangle((j0 - 0.5, i0 - 0.5), s, s, fill=False, edgecolor="cyan", lw=1.0))
            zx = axs[1][k]
            crop = a[i0:i0 + s, j0:j0 + s]
            zx.imshow(np.where(np.isfinite(crop), crop, np.nan), origin="lower", cmap=cmap, vmin=vmin, vmax=vmax,
                      interpolation="nearest", extent=(j0 - 0.5, j0 + s - 0.5, i0 - 0.5, i0 + s - 0.5))
            zx.plot([wj], [wi], marker="+", color="cyan", ms=10, mew=1.2)
            zx.set_title(f"zoom: {s}×{s} pixels around the worst pixel ({wj}, {wi})", fontsize=8)
            zx.set_xlabel("x (pixels)", fontsize=8)
    axes_txt = ", ".join(f"{_axis_name(c)}={fmt_value(row[c], sig=6)}" for c in run.table.columns
                         if c.startswith("axis_") and pd.notna(row.get(c)))
    nums = (f"captured energy {fmt_value(row.get('captured_energy'), sig=6)}, rel_l1 {fmt_value(row.get('rel_l1'))}"
            if row.get("status") == "ok" else f"FAILED: {str(row.get('error', ''))[:80]}")
    fig.suptitle(f"{row.get('method', '')}: cell {cid} ({axes_txt}) — {nums}", fontsize=9)
    png, _ = _save(fig, out, key, None)
    cap = (f"{row.get('method', '')}, cell {cid} ({axes_txt}){': ' + why if why else ''}. Left: the reference; "
           f"middle: the method's map; both on one linear scale from 0 to {white:.3g} E⊥ (the reference's 99.5th "
           f"percentile, brighter pixels clip). Right: method minus reference on a diverging symmetric scale ±{lim:.3g} "
           "(99.5th percentile of |difference|); red = the method is too bright, blue = too dark. "
           + ("Bottom row: the same three, zoomed on the cyan square around the pixel with the largest |difference| "
              "(cyan cross). " if both else "")
           + ("" if conv else "The reference of this cell did not converge (" + str(row.get("reference_note", ""))
              + "): the difference is not the method's alone. ")
           + "Pixel (0, 0) is the tile's corner at x = y = 0, +y up.")
    return FigureOut(key, title, cap, png, None, cell_id=cid, extra={"white": white, "method": row.get("method")})


def choose_panel_cells(run: Run) -> list[tuple[str, str]]:
    """(cell id, why) for the image panels, every method of the run, the method under test first.

    The first windowed method: the hardest scene (largest displacement) at its smallest, 'auto' and largest
    R. Every method: its worst cell by rel L1 among cells with a converged reference (else among all)."""
    df = _usable(run, "captured_energy")
    if not len(df):
        return []
    out: list[tuple[str, str]] = []
    methods = _methods(run, df)
    windowed = [m for m in methods if uses_radius(m)]
    if windowed and df["largest_displacement"].notna().any():
        w = df[df["method"] == windowed[0]]
        if w["largest_displacement"].notna().any():
            hard_key = w.loc[w["largest_displacement"].idxmax(), "reference_key"]
            g = w[w["reference_key"] == hard_key]
            num = g[~run.is_auto(g)].sort_values("radius_used")
            if len(num):
                out.append((num.iloc[0]["cell_id"], f"{windowed[0]} on the scene with the largest displacement, at "
                                                    "its smallest R"))
            a = g[run.is_auto(g)]
            if len(a):
                out.append((a.iloc[0]["cell_id"], "the same scene with radius 'auto'"))
            if len(num) > 1:
                out.append((num.iloc[-1]["cell_id"], "the same scene at its largest R"))
    for m in methods:
        g = df[(df["method"] == m) & df["rel_l1"].notna()]
        if not len(g):
            continue
        conv = g[_converged(g)]
        pick = conv if len(conv) else g
        worst = pick.loc[pick["rel_l1"].idxmax(), "cell_id"]
        out.append((worst, f"the cell where {m} has its largest rel L1" +
                    (" among cells with a converged reference" if len(conv) and len(conv) < len(g) else "")))
    seen, uniq = set(), []
    for cid, why in out:
        if cid not in seen:
            seen.add(cid)
            uniq.append((cid, why))
    return uniq


def image_panels(run: Run, out: Path) -> list[FigureOut]:
    outs = []
    for k, (cid, why) in enumerate(choose_panel_cells(run)):
        row = run.table[run.table["cell_id"] == cid].iloc[0]
        outs.append(cell_panel(run, row, out, f"panel_{k}_{cid}", why))
    return outs


# --------------------------------------------------------------------------- gallery: every case x every method
def method_gallery(run: Run, out: Path) -> list[FigureOut]:
    """Rows = cases (a scene at one R), columns = the reference and every method's map, for runs of several methods."""
    df = run.ok
    methods = _methods(run, df)
    if len(methods) < 2:
        return []
    sc = scene_column(df)
    df = df.assign(_R=[r if uses_radius(m) else -1 for m, r in zip(df["method"], df["radius_used"])])
    windowed_r = df[df["_R"] >= 0]
    cases = list(windowed_r.groupby([sc, "radius"], sort=False)) if len(windowed_r) else []
    note = ""
    if len(cases) > MAX_GALLERY_ROWS:
        fin = set(final_cells(run)["cell_id"])
        cases = [(k, g) for k, g in cases if g["cell_id"].isin(fin).any()]
        note = "only each scene's largest R is shown; "
    if len(cases) > MAX_GALLERY_ROWS:
        note += f"the first {MAX_GALLERY_ROWS} of {len(cases)} cases; "
        cases = cases[:MAX_GALLERY_ROWS]
    if not cases or run.read_map(str(cases[0][1]["cell_id"].iloc[0])) is None:
        return []
    figs = []
    for start in range(0, len(cases), GALLERY_ROWS_PER_FIGURE):
        chunk = cases[start:start + GALLERY_ROWS_PER_FIGURE]
        fig = _figure(1.75 * (len(methods) + 1) + 0.6, 1.85 * len(chunk) + 0.9, layout=None)
        axs = fig.subplots(len(chunk), len(methods) + 1, squeeze=False)
        fig.subplots_adjust(left=0.1, right=0.98, top=1 - 0.8 / fig.get_figheight(), bottom=0.02, wspace=0.08,
                            hspace=0.38)
        rows = []
        for i, ((skey, radius), g) in enumerate(chunk):
            ref, _ = run.read_reference(skey)
            # Methods R does not affect: their cell of the same scene at this R, else any of theirs.
            same = df[df[sc] == skey]
            white = exposure(ref, None)
            conv = g["reference_converged"].iloc[0] is not False
            ax = axs[i][0]
            if ref is not None:
                ax.imshow(ref, origin="lower", cmap="inferno", vmin=0, vmax=white, interpolation="nearest")
            r0 = g.iloc[0]
            label = ", ".join(f"{_axis_name(c)}={fmt_value(r0[c], sig=4)}" for c in run.table.columns
                              if c.startswith("axis_") and c not in ("axis_method",) and pd.notna(r0.get(c)))
            import textwrap
            ax.set_title("reference" if conv else "reference\nNOT CONVERGED", fontsize=6,
                         color="black" if conv else "crimson")
            ax.set_ylabel(textwrap.fill(label, 26), fontsize=5.5)
            for j, m in enumerate(methods):
                ax = axs[i][j + 1]
                c = g[g["method"] == m]
                if not len(c) and not uses_radius(m):
                    c = same[(same["method"] == m) & (same["radius"] == radius)]
                    c = c if len(c) else same[same["method"] == m]
                a = run.read_map(str(c["cell_id"].iloc[0])) if len(c) else None
                if a is None:
                    ax.text(0.5, 0.5, "no cell", ha="center", va="center", transform=ax.transAxes, fontsize=7)
                else:
                    ax.imshow(a, origin="lower", cmap="inferno", vmin=0, vmax=white, interpolation="nearest")
                    cr = c.iloc[0]
                    ax.set_title(f"{m}\nE {cr['captured_energy']:.3f}, L1 {cr['rel_l1']:.3g}", fontsize=6)
                    rows.append({"case": f"{skey}@R={radius}", "method": m, "cell_id": cr["cell_id"],
                                 "captured_energy": cr["captured_energy"], "rel_l1": cr["rel_l1"],
                                 "reference_converged": conv})
            for ax in axs[i]:
                ax.set_xticks([]), ax.set_yticks([])
        fig.suptitle(f"{run.sweep_name}: every case under every method (cases {start + 1}–{start + len(chunk)} "
                     f"of {len(cases)})", fontsize=9, y=1 - 0.15 / fig.get_figheight())
        key = f"gallery_{start // GALLERY_ROWS_PER_FIGURE}"
        data = pd.DataFrame(rows)
        png, csv = _save(fig, out, key, data)
        cap = ("One row per case (a scene at one R), the reference first and then every method's map on the "
               "reference's exposure (0 to its 99.5th percentile); titles give the captured energy E and rel L1. "
               "Methods that R does not affect show their cell of the same scene. " + note.capitalize())
        figs.append(FigureOut(key, f"Every case under every method ({start + 1}–{start + len(chunk)})", cap, png, csv,
                              data=data))
    return figs


# --------------------------------------------------------------------------- flicker (animated sequences)
FLICKER_CASE_EXCLUDED = ("axis_method", "axis_radius", "axis_frame", "axis_frames", "axis_time", "axis_fps",
                         "axis_period_frames")


def _flicker_rows(run: Run) -> pd.DataFrame:
    """flicker.csv's sequences with the per-pixel measures, a case label each (the axes but method and R)."""
    fl = run.flicker
    if fl is None or not len(fl) or "invented_change_mean" not in fl.columns:
        return pd.DataFrame()
    fl = fl[np.isfinite(pd.to_numeric(fl["invented_change_mean"], errors="coerce"))].copy()
    cols = [c for c in fl.columns if c.startswith("axis_") and c not in FLICKER_CASE_EXCLUDED]
    fl["case"] = [", ".join(f"{_axis_name(c).replace('surface.', '')}={fmt_value(r[c], sig=4)}" for c in cols
                            if _given(r[c])) or "base scene" for _, r in fl.iterrows()]
    conv = {cid: not any(v is False for v in g["reference_converged"]) for cid, g in run.sequences.items()}
    fl["reference_converged"] = [conv.get(str(c), True) for c in fl["cell_id_first"]]
    fl["pops"] = pd.to_numeric(fl.get("pop_pixels"), errors="coerce").fillna(0) > 0
    return fl


X_CLIP = 20.0    # R / D drawn at most here
FLICKER_MEASURES = (("change_ratio", "map's change / the\nreference's change", "flicker_change_ratio"),
                    ("invented_ratio", "invented change / the\nreference's change", None),
                    ("energy_swing", "captured energy range\n(max − min over frames)", "flicker_energy_swing"))


def _flicker_panels(run: Run, out: Path, key: str, title: str, x: str, xlabel: str, cap: str, connect: bool,
                    xscale: str) -> FigureOut:
    fl = _flicker_rows(run)
    if not len(fl):
        return FigureOut(key, title, skipped="no animated sequence with per-pixel flicker measures in flicker.csv "
                                             "(cells differing only in time, >= 3 frames, maps in the run folder)")
    fl = fl[np.isfinite(pd.to_numeric(fl[x], errors="coerce"))].copy()
    if fl[x].nunique() < 2:
        return FigureOut(key, title, skipped=f"needs sequences at two or more values of {xlabel}")
    clipped = 0
    if xscale == "symlog":  # R / D of nearly flat water runs to thousands: drawn at X_CLIP
        clipped = int((fl[x].astype(float) > X_CLIP).sum())
        fl[x] = np.minimum(fl[x].astype(float), X_CLIP)
    ref = fl["reference_change_mean"].astype(float)
    fl["invented_ratio"] = fl["invented_change_mean"].astype(float) / ref.where(ref > 0, np.nan)
    fl["change_ratio"] = fl["map_change_mean"].astype(float) / ref.where(ref > 0, np.nan)
    fl["energy_swing"] = fl["captured_energy_max"].astype(float) - fl["captured_energy_min"].astype(float)
    methods = _methods(run, fl)
    cases = list(dict.fromkeys(fl["case"]))
    import matplotlib
    cmap = matplotlib.colormaps["tab20" if len(cases) > 10 else "tab10"]
    colour = {c: cmap(i % cmap.N) for i, c in enumerate(cases)}
    floors = {"change_ratio": 1e-3, "invented_ratio": 1e-3, "energy_swing": 1e-7}
    fig = _figure(max(8.6, 2.25 * len(methods) + 1.2), 8.6)
    axs = fig.subplots(len(FLICKER_MEASURES), len(methods), squeeze=False, sharey="row")
    for j, m in enumerate(methods):
        g_m = fl[fl["method"] == m]
        for i, (col, ylabel, thr) in enumerate(FLICKER_MEASURES):
            ax = axs[i][j]
            for case, g in g_m.groupby("case", sort=False):
                g = g.sort_values(x)
                y = np.maximum(g[col].astype(float).fillna(floors[col]), floors[col])
                if connect and len(g) > 1:
                    ax.plot(g[x], y, color=colour[case], lw=1.1)
                conv = g["reference_converged"].to_numpy(bool)
                ax.scatter(g[x][conv], y[conv], color=colour[case], s=18, zorder=3)
                ax.scatter(g[x][~conv], y[~conv], facecolor="white", edgecolor=colour[case], s=22, zorder=3)
                pop = g["pops"].to_numpy(bool)
                ax.scatter(g[x][pop], y[pop], facecolor="none", edgecolor="crimson", s=70, lw=1.2, zorder=4)
            if thr:
                ax.axhline(getattr(THRESHOLDS, thr), color="crimson", lw=0.8, ls=":")
            else:
                ax.axhline(1.0, color="0.5", lw=0.8, ls="--")
            ax.set_yscale("log")
            if xscale == "symlog":
                ax.set_xscale("symlog", linthresh=1.0, linscale=1.0)
                ax.set_xlim(-0.05, X_CLIP * 1.3)
                ax.set_xticks([0, 0.5, 1, 2, 5, 10, X_CLIP], ["0", "0.5", "1", "2", "5", "10", f"≥{X_CLIP:g}"])
                ax.axvline(1.0, color="0.4", lw=0.8, ls=":")
            elif xscale == "log2":
                ax.set_xscale("log", base=2)
                ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _: fmt_value(v)))
            ax.tick_params(labelsize=7)
            ax.grid(alpha=0.3, which="both")
            if j == 0:
                ax.set_ylabel(ylabel, fontsize=8)
            if i == 0:
                ax.set_title(method_title(m), fontsize=8)
            if i == len(FLICKER_MEASURES) - 1:
                ax.set_xlabel(xlabel, fontsize=7.5)
    handles = [(Line2D([], [], color=colour[c], marker="o", lw=1.1 if connect else 0), c) for c in cases]
    handles += [(Line2D([], [], ls="", marker="o", ms=9, markerfacecolor="none", markeredgecolor="crimson"),
                 "pixels pop"), (Line2D([], [], color="crimson", ls=":"), "flicker thresholds")]
    if not fl["reference_converged"].all():
        handles.append((Line2D([], [], marker="o", ls="", color="white", markeredgecolor="black"),
                        "a reference of the sequence did not converge"))
    _bottom_legend(fig, handles, ncol=3)
    fig.suptitle(f"{run.sweep_name}: {title[0].lower() + title[1:]}", fontsize=10)
    cols = ["cell_id_first", "method", "case", "radius_used", "largest_displacement_max", "radius_over_displacement",
            "wavelength_texels", "zenith", "frames", "fps", "map_change_mean", "invented_change_mean",
            "reference_change_mean", "change_ratio", "invented_ratio", "invented_change_max", "error_hf_rms", "error_hf_fraction", "captured_energy_min",
            "captured_energy_max", "energy_swing", "pop_pixels", "pop_ratio_max", "flicker", "reference_converged"]
    data = fl[[c for c in cols if c in fl.columns]]
    png, csv = _save(fig, out, key, data)
    fps = sorted({round(float(v), 3) for v in fl.get("fps", pd.Series(dtype=float)).dropna()})
    frames = sorted({int(v) for v in fl["frames"].dropna()})
    cap += (f" Every sequence: {'/'.join(str(f) for f in frames)} frames at {'/'.join(fmt_value(f) for f in fps)} "
            "fps. Top: how much the map changes between frames, ||M_t+1 − M_t||₁, over how much the reference "
            "changes, ||R_t+1 − R_t||₁ (means over the frame steps): about 1 for an error that travels with the "
            "waves, above it for a map that shimmers, near 0 for a map that does not move. Middle: the change the "
            "reference does not make, ||(M_t+1 − M_t) − (R_t+1 − R_t)||₁, over the reference's change (a static "
            "error invents none; a frozen map invents all of it, 1). Bottom: the range of the captured energy over "
            f"the frames (light popping in and out of the window; 0, drawn at {floors['energy_swing']:g}, for a "
            "steady method). All logarithmic; dotted: the flicker thresholds "
            f"({THRESHOLDS.flicker_change_ratio:g} and {THRESHOLDS.flicker_energy_swing:g}). Red rings: "
            f"sequences in which some pixel pops (a jump above {THRESHOLDS.pop_factor:g}× the reference's largest "
            f"at that pixel or a neighbour, plus {THRESHOLDS.pop_floor:g} of the tile mean). "
            + (f"{int((~fl['reference_converged']).sum())} sequence(s) with a reference that did not converge are "
               "hollow. " if not fl["reference_converged"].all() else "")
            + (f"{clipped} sequence(s) with R / D above {X_CLIP:g} are drawn at {X_CLIP:g}. " if clipped else ""))
    return FigureOut(key, title, cap, png, csv, data=data)


def flicker_vs_radius(run: Run, out: Path) -> FigureOut:
    return _flicker_panels(
        run, out, "flicker_vs_radius", "Flicker against R / largest displacement",
        "radius_over_displacement", "R / D",
        "Flicker of each animated sequence against the search radius R over D, the largest beam displacement "
        "(pixels) over its frames, one column per method, one colour per case (a case's sequences at several R are joined). Below "
        "R / D = 1 light moves out of the window and back as crests pass. Methods that R does not affect sit at "
        "the R their cells were run with.", connect=True, xscale="symlog")


def flicker_vs_texels(run: Run, out: Path) -> FigureOut:
    return _flicker_panels(
        run, out, "flicker_vs_texels", "Flicker against texels per wave",
        "wavelength_texels", "texels per wave",
        "Flicker of each animated sequence against the shortest wavelength of its waves in texels (log), one "
        "column per method, one colour per case (the same as in the figure above). Near 2-4 texels per wave the height field "
        "samples the wave at phases that change from frame to frame.", connect=False, xscale="log2")


def _worst_sequence(run: Run):
    """The flickering sequence (else any) whose map changes most against the reference's own change."""
    fl = _flicker_rows(run)
    if not len(fl):
        return None, None
    ref = fl["reference_change_mean"].astype(float)
    fl = fl.assign(_ratio=fl["map_change_mean"].astype(float) / ref.where(ref > 0, np.nan))
    pick = fl[fl["reference_converged"]] if fl["reference_converged"].any() else fl
    if "flicker" in pick.columns and pick["flicker"].astype(str).str.lower().eq("true").any():
        pick = pick[pick["flicker"].astype(str).str.lower().eq("true")]
    r = pick.loc[pick["_ratio"].fillna(-1).idxmax()]
    return r, run.sequences.get(str(r["cell_id_first"]))


def _sequence_frames(run: Run, g: pd.DataFrame):
    M, R = [], []
    for _, c in g.iterrows():
        m = run.read_map(str(c["cell_id"]))
        ref, _ = run.read_reference(c["reference_key"])
        if m is None or ref is None or m.shape != ref.shape:
            return None, None
        M.append(m.astype(np.float64))
        R.append(ref.astype(np.float64))
    return np.stack(M), np.stack(R)


def flicker_animation(run: Run, out: Path) -> list[FigureOut]:
    """The worst sequence (largest invented change) beside its reference: an animated GIF of every frame and
    a frame strip around its worst step, with the per-frame numbers as CSV."""
    key, title = "flicker_worst", "The worst flicker, animated: reference | method | invented change"
    r, g = _worst_sequence(run)
    if r is None or g is None:
        return []
    M, R = _sequence_frames(run, g)
    if M is None:
        return [FigureOut(key, title, skipped=f"the maps or references of sequence {r['cell_id_first']} are not in "
                                              "the run folder")]
    from matplotlib.animation import FuncAnimation, PillowWriter
    T = len(M)
    white = exposure(R.ravel(), None)
    inv = np.zeros_like(M)
    inv[1:] = np.abs(np.diff(M, axis=0) - np.diff(R, axis=0))
    ilim = float(np.percentile(inv[1:], 99.9)) or 1e-6
    times = g["time"].to_numpy(float)
    fps = float(r.get("fps", 30.0)) if finite(r.get("fps")) else 30.0
    m = str(r["method"])
    label = f"{m}, {r['case']}, " + (f"R={fmt_value(r.get('radius_used'))}" if uses_radius(m) else "R has no effect")
    (out / "figures").mkdir(parents=True, exist_ok=True)

    fig = _figure(7.6, 2.9, layout=None)
    axs = fig.subplots(1, 3)
    fig.subplots_adjust(left=0.02, right=0.98, top=0.8, bottom=0.03, wspace=0.08)
    ims = [axs[0].imshow(R[0], origin="lower", cmap="inferno", vmin=0, vmax=white, interpolation="nearest"),
           axs[1].imshow(M[0], origin="lower", cmap="inferno", vmin=0, vmax=white, interpolation="nearest"),
           axs[2].imshow(inv[0], origin="lower", cmap="magma", vmin=0, vmax=ilim, interpolation="nearest")]
    for ax, name in zip(axs, ("reference (noise-free)", f"method ({m})", "|ΔM − ΔR| (invented change)")):
        ax.set_title(name, fontsize=8)
        ax.set_xticks([]), ax.set_yticks([])
    head = fig.suptitle("", fontsize=8)

    def draw(t):
        for im, a in zip(ims, (R, M, inv)):
            im.set_data(a[t])
        head.set_text(f"{label}\nframe {t} of {T}, t = {times[t]:.3f} s ({fps:.3g} fps)")
        return ims

    gif = f"figures/{key}.gif"
    # A periodic sequence repeats after one period: looping that period shows all of it.
    period = int(float(r["axis_period_frames"])) if finite(r.get("axis_period_frames")) and \
        str(r.get("periodic", "")).lower() == "true" else T
    shown = min(T, max(period, 2))
    FuncAnimation(fig, draw, frames=shown, blit=False).save(out / gif, writer=PillowWriter(fps=fps), dpi=60)

    # The strip: 8 frames around the worst step, reference / method / invented change.
    w = int(r.get("worst_step", 0)) + 1 if finite(r.get("worst_step")) else 1
    steps = [t for t in range(max(0, min(w - 4, T - 8)), max(0, min(w - 4, T - 8)) + 8) if t < T]
    sfig = _figure(1.25 * len(steps) + 0.8, 4.3, layout=None)
    saxs = sfig.subplots(3, len(steps), squeeze=False)
    sfig.subplots_adjust(left=0.07, right=0.99, top=0.86, bottom=0.02, wspace=0.05, hspace=0.12)
    for j, t in enumerate(steps):
        for i, (a, cm, hi) in enumerate(((R, "inferno", white), (M, "inferno", white), (inv, "magma", ilim))):
            ax = saxs[i][j]
            ax.imshow(a[t], origin="lower", cmap=cm, vmin=0, vmax=hi, interpolation="nearest")
            ax.set_xticks([]), ax.set_yticks([])
            if i == 0:
                ax.set_title(f"frame {t}" + (" (worst)" if t == w else ""), fontsize=7,
                             color="crimson" if t == w else "black")
        saxs[0][0].set_ylabel("reference", fontsize=7)
        saxs[1][0].set_ylabel(m, fontsize=7)
        saxs[2][0].set_ylabel("|ΔM − ΔR|", fontsize=7)
    sfig.suptitle(f"{run.sweep_name}: worst flicker, {label}", fontsize=8.5)
    sm, sr = M.sum(axis=(1, 2)), R.sum(axis=(1, 2))
    light = float(np.mean(np.abs(R).sum(axis=(1, 2))))
    data = pd.DataFrame({"frame": np.arange(T), "cell_id": g["cell_id"].to_numpy(), "time": times,
                         "captured_energy": sm / np.where(sr > 0, sr, 1.0),
                         "invented_change_from_previous": np.r_[np.nan, inv[1:].sum(axis=(1, 2)) / light],
                         "reference_change_from_previous": np.r_[np.nan, np.abs(np.diff(R, axis=0)).sum(axis=(1, 2))
                                                                 / light],
                         "rel_l1": np.abs(M - R).sum(axis=(1, 2)) / np.abs(R).sum(axis=(1, 2))})
    png, csv = _save(sfig, out, "flicker_strip", data)
    reasons = str(r.get("flicker_reasons", "") or "") or "below every flicker threshold"
    common = (f"The flickering sequence whose map changes most against its reference: {label}, {T} frames at "
              f"{fps:.3g} fps (the map changes {float(r['map_change_mean']):.3g} of the light per frame, the "
              f"reference {float(r.get('reference_change_mean', float('nan'))):.3g}; the change the reference does "
              f"not make {float(r['invented_change_mean']):.3g}; {reasons}). Left: the "
              f"noise-free reference; middle: the method; both on one scale from 0 to {white:.3g} E⊥ (the "
              "reference's 99.5th percentile over all frames). Right: |(M_t − M_t−1) − (R_t − R_t−1)|, the change "
              f"since the previous frame that the reference does not make, 0 to {ilim:.3g} E⊥.")
    anim = FigureOut("flicker_animation", title, common + " The animation plays at the sequence's frame rate and loops"
                     + (f" over one period ({shown} frames; the motion repeats)." if shown < T else "."),
                     gif, csv, data=data, cell_id=str(r["cell_id_first"]))
    strip = FigureOut("flicker_strip", "The worst flicker, frame by frame",
                      common + " Eight consecutive frames around its worst step (marked).", png, csv, data=data,
                      cell_id=str(r["cell_id_first"]))
    return [anim, strip]


# --------------------------------------------------------------------------- failure cases
def stability_panels(run: Run, out: Path) -> tuple[pd.DataFrame, list[FigureOut]]:
    """The failure cases and images of up to MAX_STABILITY_PANELS of them: each (kind, method) first, then the rest."""
    cases = failure_cases(run)
    chosen, seen = [], set()
    for _, row in cases.iterrows():
        k = (row["kinds"][0], row.get("method"))
        if k not in seen:
            seen.add(k)
            chosen.append(row)
    rest = [row for _, row in cases.iterrows() if row["cell_id"] not in {r["cell_id"] for r in chosen}]
    figs = []
    for k, row in enumerate((chosen + rest)[:MAX_STABILITY_PANELS]):
        f = cell_panel(run, row, out, f"stability_{k}_{row['cell_id']}", "; ".join(row["reasons"]))
        if not f.skipped:
            figs.append(f)
    return cases, figs


def all_figures(run: Run, out: Path) -> dict:
    bench = benchmark_figure(out)
    return {
        "energy_vs_radius": energy_vs_radius(run, out),
        "underestimation": underestimation(run, out),
        "energy_collapse": energy_vs_radius_over_displacement(run, out),
        "error_heatmap": error_heatmap(run, out),
        "speed_vs_accuracy": speed_vs_accuracy(run, out),
        "frame_vs_radius": frame_vs_radius(run, out),
        "frame_vs_resolution": frame_vs_resolution(run, out),
        "benchmarks": bench,
        "roofline": roofline_figure(out, bench=bench),
        "reference_convergence": reference_convergence_figure(out),
        "flicker_vs_radius": flicker_vs_radius(run, out),
        "flicker_vs_texels": flicker_vs_texels(run, out),
    }
