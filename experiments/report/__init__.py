"""``caustics report RUN_DIR``: the HTML and Markdown report of a run folder.

    data.py     the run folder, read (run.json, results table, completeness, maps, pass timings), the
                columns the report derives (reference convergence, noise dominance, fireflies) and the
                failure cases by kind
    figures.py  matplotlib figures, each a PNG plus a CSV of the numbers it plots
    page.py     the tables and the two pages (index.html, summary.md) built from them
    cli.py      the command

Every threshold the report judges by is in :mod:`experiments.thresholds`, printed on the page.

The report folder (``reports/<run folder name>`` unless ``--out``) holds
``index.html`` (opens from disk: no server, no scripts, no network), ``summary.md``
and ``figures/*.png|csv`` beside them.  It is written into a temporary folder and
swapped in whole, so an interrupted report never leaves a half-written one.
"""
from __future__ import annotations

from pathlib import Path

from caustics.errors import InputError
from caustics.outputs import atomic_dir

MARKER = ".caustics-report"


def build_report(run_dir, out_dir=None) -> Path:
    """Write the report of ``run_dir``; returns the path of its index.html."""
    import matplotlib
    matplotlib.use("Agg", force=False)  # figures use the Agg canvas directly; this keeps pyplot off screens too
    from .data import display_path, load_run
    from .figures import all_figures, flicker_animation, image_panels, method_gallery, stability_panels
    from .page import (Page, aggregate_table, completeness_tables, environment_table, flicker_table, glance,
                       radius_needed_table, results_table, stability_table, thresholds_table, timings_tables,
                       validation_table)

    run = load_run(run_dir)
    out = Path(out_dir) if out_dir else Path("reports") / run.name
    if out.exists() and not out.is_dir():
        raise InputError(f"--out '{out}': exists and is not a directory")
    if out.is_dir() and any(out.iterdir()) and not (out / MARKER).exists():
        raise InputError(f"--out '{out}': a non-empty folder that is not a report; choose another")
    with atomic_dir(out) as tmp:
        figures = all_figures(run, tmp)
        panels = image_panels(run, tmp)
        gallery = method_gallery(run, tmp)
        cases, stab_figs = stability_panels(run, tmp)
        page = Page(run=run, glance=glance(run, cases), figures=figures, panels=panels,
                    stability=stability_table(run, cases), stability_figs=stab_figs, n_cases=len(cases),
                    tables={"timings": timings_tables(run), "validation": validation_table(run),
                            "results": results_table(run), "environment": environment_table(run),
                            "flicker": flicker_table(run), "thresholds": thresholds_table(),
                            "radius": radius_needed_table(run), "aggregate": aggregate_table(run)},
                    completeness=completeness_tables(run), gallery=gallery,
                    flicker_media=flicker_animation(run, tmp))
        (tmp / "index.html").write_text(page.html(), encoding="utf-8")
        (tmp / "summary.md").write_text(page.markdown(), encoding="utf-8")
        (tmp / MARKER).write_text(f"report of {display_path(run.path)}\n")
    return out / "index.html"
