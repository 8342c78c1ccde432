"""`caustics report`: every figure and table is there, its numbers are the results table's, the page
loads in a real headless Chromium from disk, and incomplete runs say what is missing.

The runs are built here with the real runner on 32^2 sweeps against the noise-free
(stratified) reference, so the report is checked against what the pipeline writes today.
"""
from __future__ import annotations

import html
import json
import math
import shutil
import subprocess
import sys
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from experiments.report import build_report
from experiments.report.figures import pareto_front
from experiments.runner import assemble_table, run_sweep
from experiments.sweep import load_sweep

SWEEP = """
[sweep]
name = "report-test"
repeats = 2
memory_budget = "{budget}"

[scene]
surface = {{ size = 1.0, resolution = 32, depth = 1.0, ior = 1.333, waves = [
  {{ amplitude = 0.004, cycles = [1, 0] }}, {{ amplitude = 0.002, cycles = [0, 1], phase = 0.5 }} ] }}
light = {{ zenith = 20.0, azimuth = 30.0 }}

[reference]
estimator = "stratified"
supersample = 4

[axes]
frequency = [1, 3]
amplitude = [0.004, 0.008]
radius = {radii}
{extra}
"""
# A grazing sun on steep waves: texels face away from the sun (a failure case).
GRAZING = """
[[cells]]
zenith = 75.0
frequency = 4
amplitude = 0.012
radius = 3
"""
VALIDATION = [
    {"check": "flat water, zenith 0: tile mean = cos*T", "value": 0.97963, "expected": 0.97963,
     "tolerance": 2e-4, "passed": True, "detail": "stratified, 32^2"},
    {"check": "energy conservation with waves", "value": 1.0004, "expected": 1.0, "tolerance": 1e-3,
     "passed": True, "detail": "tile sum / predicted"},
    {"check": "estimator agreement photon vs stratified", "value": 0.021, "expected": 0.0, "tolerance": 0.01,
     "passed": False, "detail": "rel_l1 between estimators"},
]
FIGURES = ["energy_vs_radius", "energy_collapse", "error_heatmap", "speed_vs_accuracy"]
TABLES = ["table-timings", "table-validation", "table-environment", "table-results", "table-stability",
          "table-missing", "table-failed"]


def _sweep(tmp: Path, name: str, radii='[0, 1, 3, "auto"]', budget="4GiB", extra=GRAZING):
    p = tmp / f"{name}.toml"
    p.write_text(SWEEP.format(radii=radii, budget=budget, extra=extra))
    return load_sweep(p)


class Page(HTMLParser):
    """What the tests read from index.html: ids, images, captions, numbers with their provenance."""

    def __init__(self, text: str):
        super().__init__()
        self.ids, self.imgs, self.numbers, self.text = [], [], [], []
        self._fig, self._cap, self.captions, self._td = None, False, {}, None
        self.feed(text)

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if "id" in a:
            self.ids.append(a["id"])
        if tag == "figure":
            self._fig = a.get("id")
        if tag == "img":
            self.imgs.append((self._fig, a.get("src")))
        if tag == "figcaption":
            self._cap = True
            self.captions[self._fig] = ""
        if tag == "td" and "data-value" in a:
            self._td = a

    def handle_endtag(self, tag):
        if tag == "figcaption":
            self._cap = False
        if tag == "figure":
            self._fig = None

    def handle_data(self, data):
        self.text.append(data)
        if self._cap and self._fig:
            self.captions[self._fig] += data
        if self._td is not None:
            self.numbers.append({**self._td, "text": data})
            self._td = None

    def section_text(self, html_text: str, sid: str) -> str:
        i = html_text.index(f'id="{sid}"')
        return html_text[i:html_text.index("</section>", i)]


@pytest.fixture(scope="module")
def full_run(tmp_path_factory, gl_ctx):
    tmp = tmp_path_factory.mktemp("report")
    run = tmp / "run"
    df = run_sweep(_sweep(tmp, "full"), run, progress=False)
    assert (df["status"] == "ok").all(), df[["cell_id", "error"]]
    assert (run / "validation.json").exists(), "the runner writes the reference's validation"
    index = build_report(run, tmp / "out" / "report")
    return run, index, df


def _table(run: Path) -> pd.DataFrame:
    return pd.read_parquet(run / "results.parquet").set_index("cell_id")


def test_report_has_every_figure_and_table(full_run):
    run, index, _ = full_run
    out = index.parent
    text = index.read_text()
    page = Page(text)
    for f in FIGURES:
        assert f"fig-{f}" in page.ids, f
        srcs = [s for fig, s in page.imgs if fig == f"fig-{f}"]
        assert srcs == [f"figures/{f}.png"], (f, srcs)
        assert len(page.captions[f"fig-{f}"].strip()) > 80, f"figure {f} needs a caption"
        assert (out / f"figures/{f}.csv").exists()
    for t in TABLES:
        assert t in page.ids, t
    panels = [fig for fig, _ in page.imgs if fig.startswith("fig-panel_")]
    assert 1 <= len(panels) <= 4
    stability = [fig for fig, _ in page.imgs if fig.startswith("fig-stability_")]
    assert stability, "the grazing-sun cell must appear as a failure case with images"
    for fig, src in page.imgs:
        png = (out / src).read_bytes()
        assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 5000, src
        assert page.captions.get(fig, "").strip(), f"{fig} has no caption"
    # Every image the page references is beside it (self-contained, relative paths only).
    assert all(not s.startswith(("http:", "https:", "/")) for _, s in page.imgs)
    assert "<script" not in text and "http://" not in text and "https://" not in text
    md = (out / "summary.md").read_text()
    for f in FIGURES:
        assert f"](figures/{f}.png)" in md
    for title in ("Per-pass GPU timings per cell", "Validation results", "Environment", "Failure cases"):
        assert title in md


def test_numbers_on_the_page_are_the_results_table(full_run):
    run, index, _ = full_run
    tab = _table(run)
    page = Page(index.read_text())
    checked = set()
    for n in page.numbers:
        if "data-cell" not in n or "data-col" not in n:
            continue
        want = float(pd.to_numeric(tab.loc[n["data-cell"], n["data-col"]], errors="coerce"))
        got = float(n["data-value"])
        assert (math.isnan(want) and math.isnan(got)) or got == pytest.approx(want, rel=1e-12, abs=1e-15), n
        checked.add(n["data-col"])
    for col in ("captured_energy", "rel_l1", "frame_ms", "pass1_ms", "pass2_ms", "prepass_ms", "radius_used",
                "largest_displacement", "facing_away"):
        assert col in checked, col
    # Every finished cell is in the results table on the page.
    res = Page(index.read_text()).section_text(index.read_text(), "table-results")
    assert all(f'data-cell="{cid}"' in res for cid in tab.index)


def test_figure_data_match_the_results_table(full_run):
    run, index, _ = full_run
    tab = _table(run)
    fig = index.parent / "figures"
    ev = pd.read_csv(fig / "energy_vs_radius.csv").set_index("cell_id")
    assert set(ev.index) == set(tab.index[tab["status"] == "ok"])
    np.testing.assert_allclose(ev["captured_energy"], tab.loc[ev.index, "captured_energy"], rtol=1e-12)
    np.testing.assert_array_equal(ev["auto"], tab.loc[ev.index, "radius"] == "auto")
    co = pd.read_csv(fig / "energy_collapse.csv").set_index("cell_id")
    np.testing.assert_allclose(co["r_over_d"], tab.loc[co.index, "radius_used"] / tab.loc[co.index, "largest_displacement"],
                               rtol=1e-12)
    hm = pd.read_csv(fig / "error_heatmap.csv")
    fixed = tab[(tab["radius"] != "auto") & (tab["zenith"] == 20.0)]
    for _, r in hm.iterrows():
        g = fixed[(fixed["axis_frequency"] == r["axis_frequency"]) & (fixed["radius_used"] == r["radius_used"])
                  & (fixed["axis_amplitude"] == r["axis_amplitude"])]
        assert len(g) == r["cells"] == 1 and r["rel_l1"] == pytest.approx(g["rel_l1"].iloc[0], rel=1e-12)
    assert len(hm) == len(fixed)
    sp = pd.read_csv(fig / "speed_vs_accuracy.csv").set_index("cell_id")
    np.testing.assert_allclose(sp["frame_ms"], tab.loc[sp.index, "frame_ms"], rtol=1e-12)
    t, e, front = sp["frame_ms"].to_numpy(), sp["rel_l1"].to_numpy(), sp["pareto"].to_numpy(bool)
    for i in range(len(t)):  # a front point is beaten by none; every other point is beaten by one
        beaten = ((t <= t[i]) & (e < e[i])) | ((t < t[i]) & (e <= e[i]))
        assert beaten.any() != front[i], (sp.index[i], t[i], e[i])
    assert front.sum() >= 1 and pareto_front(np.array([1.0, 2.0, 3.0]), np.array([3.0, 1.0, 2.0])).tolist() == \
        [True, True, False]


def test_timing_validation_environment_and_stability_tables(full_run):
    run, index, df = full_run
    text = index.read_text()
    page = Page(text)
    tim = page.section_text(text, "table-timings")
    for cid in df["cell_id"]:
        assert f'data-cell="{cid}"' in tim
    # Spread from the map's EXR header: min <= median <= max for every pass.
    import OpenEXR
    cid = df["cell_id"].iloc[0]
    with OpenEXR.File(str(run / "cells" / cid / "map.exr"), header_only=True) as f:
        t = json.loads(f.header()["timings_ms"])
    for p, v in t.items():
        assert f"{v['min_ms']:.4g}–{v['max_ms']:.4g}" in tim
        assert v["min_ms"] <= v["median_ms"] <= v["max_ms"]
    val = page.section_text(text, "table-validation")
    checks = json.loads((run / "validation.json").read_text())
    assert checks and all(html.escape(v["check"]) in val and html.escape(v.get("scope", "")) in val for v in checks)
    assert f"{sum(v['passed'] for v in checks)} of {len(checks)} checks passed" in val
    env = page.section_text(text, "table-environment")
    info = json.loads((run / "run.json").read_text())
    for needle in (info["code_revision"], df["renderer"].iloc[0], df["gl_version"].iloc[0], info["software"]["mitsuba"],
                   info["started"], "report generated"):
        assert needle in env, needle
    stab = page.section_text(text, "table-stability")
    grazing = df[df["zenith"] == 75.0]
    assert len(grazing) == 1 and grazing["facing_away"].iloc[0] > 0
    assert f'data-cell="{grazing["cell_id"].iloc[0]}"' in stab and "face away" in stab
    assert f"{len(df)} cells in the sweep: {len(df)} finished, 0 failed, 0 missing" in text


def test_page_loads_in_headless_chromium(full_run, tmp_path):
    chromium, driver_bin = Path("/usr/bin/chromium"), Path("/usr/bin/chromedriver")
    if not (chromium.exists() and driver_bin.exists()):
        pytest.skip("Debian chromium / chromium-driver are not installed (scripts/test.sh installs them "
                    "through EXTRA_DEBIAN_PACKAGES; apt-get install -y chromium chromium-driver)")
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    _, index, _ = full_run
    opts = webdriver.ChromeOptions()
    opts.binary_location = str(chromium)
    for flag in ("--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run", "--window-size=1280,1600",
                 f"--user-data-dir={tmp_path / 'chromium-profile'}"):
        opts.add_argument(flag)
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    driver = webdriver.Chrome(service=Service(executable_path=str(driver_bin)), options=opts)
    try:
        driver.set_page_load_timeout(60)
        driver.get(index.resolve().as_uri())
        assert driver.execute_script("return document.readyState") == "complete"
        assert driver.title.startswith("Caustics report")
        imgs = driver.execute_script(
            "return Array.from(document.images).map(i => [i.getAttribute('src'), i.complete, i.naturalWidth]);")
        n_png = len(Page(index.read_text()).imgs)
        assert len(imgs) == n_png >= 6
        bad = [i for i in imgs if not (i[1] and i[2] > 0)]
        assert not bad, f"images that did not load: {bad}"
        severe = [e for e in driver.get_log("browser") if e.get("level") == "SEVERE"]
        assert not severe, severe
        shot = tmp_path / "report.png"
        assert driver.save_screenshot(str(shot))
        assert shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and shot.stat().st_size > 10_000
    finally:
        driver.quit()


def test_run_with_missing_and_failed_cells_still_reports_what_is_missing(tmp_path, gl):
    """R = 3 does not fit a 48 KiB budget (those cells fail); one finished cell's row is then lost."""
    run = tmp_path / "run"
    df = run_sweep(_sweep(tmp_path, "broken", radii="[0, 3]", budget="48KiB", extra=""), run, progress=False,
                   validate=False)
    failed = df[df["status"] == "failed"]
    assert len(failed) == 4
    lost = df[df["status"] == "ok"]["cell_id"].iloc[0]
    (run / "cells" / lost / "row.json").unlink()
    assemble_table(run, load_sweep(tmp_path / "broken.toml").expand())
    out = tmp_path / "report"
    proc = subprocess.run([sys.executable, "-m", "caustics.cli", "report", str(run), "--out", str(out)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == str(out / "index.html")
    text = (out / "index.html").read_text()
    page = Page(text)
    assert "8 cells in the sweep: 3 finished, 4 failed, 1 missing" in text
    miss = page.section_text(text, "table-missing")
    assert f'data-cell="{lost}"' in miss and "Missing cells (1 of 8)" in miss and "radius=0" in miss
    fail = page.section_text(text, "table-failed")
    for cid in failed["cell_id"]:
        assert f'data-cell="{cid}"' in fail
    assert fail.count("budget") >= 4
    # Failed cells are failure cases; figures that need two radii say why they are not drawn.
    stab = page.section_text(text, "table-stability")
    assert all(f'data-cell="{cid}"' in stab for cid in failed["cell_id"])
    assert "fig-energy_vs_radius" in page.ids and "Not drawn for this run: needs finished cells at two" in text
    assert "validation.json is missing" in text
    md = (out / "summary.md").read_text()
    assert "3 finished, 4 failed, 1 missing" in md and lost in md
    # Regenerating replaces the previous report.
    assert subprocess.run([sys.executable, "-m", "caustics.cli", "report", str(run), "--out", str(out)],
                          capture_output=True, timeout=300).returncode == 0


def test_flat_water_without_frequency_axis_degrades_with_notes(tmp_path, gl):
    p = tmp_path / "flat.toml"
    p.write_text("""
[sweep]
name = "flat"
repeats = 1
[scene]
surface = { size = 1.0, resolution = 16, depth = 0.3, ior = 1.333 }
[reference]
estimator = "stratified"
supersample = 2
[axes]
radius = [0, 2]
""")
    run_sweep(load_sweep(p), tmp_path / "run", progress=False, validate=False)
    (tmp_path / "run" / "validation.json").write_text(json.dumps(VALIDATION))  # the {check, value, ...} format
    index = build_report(tmp_path / "run", tmp_path / "report")
    text = index.read_text()
    val = Page(text).section_text(text, "table-validation")
    assert all(v["check"] in val for v in VALIDATION) and "2 of 3 checks passed" in val and "NO" in val
    assert "0.97963" in val and 'data-value="1.0004"' in val
    assert 'id="fig-energy_vs_radius"><h3>' in text and "figures/energy_vs_radius.png" in text
    assert "Not drawn for this run: the run has no wave frequency" in text
    assert "Not drawn for this run: needs two or more finished cells with a non-zero largest displacement" in text


def test_bad_input_is_one_line_and_exit_2(tmp_path):
    def report(*args):
        return subprocess.run([sys.executable, "-m", "caustics.cli", "report", *map(str, args)],
                              capture_output=True, text=True, timeout=120)
    r = report(tmp_path / "nowhere")
    assert r.returncode == 2 and "no such directory" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    (tmp_path / "empty").mkdir()
    r = report(tmp_path / "empty")
    assert r.returncode == 2 and "no run.json" in r.stderr
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "run.json").write_text("{not json")
    r = report(tmp_path / "bad")
    assert r.returncode == 2 and "run.json" in r.stderr
    # --out on a folder that is not a report is refused, and left alone.
    (tmp_path / "ok").mkdir()
    (tmp_path / "ok" / "run.json").write_text(json.dumps({"cells": [], "sweep": {}}))
    keep = tmp_path / "mine"
    keep.mkdir()
    (keep / "notes.txt").write_text("precious")
    r = report(tmp_path / "ok", "--out", keep)
    assert r.returncode == 2 and "not a report" in r.stderr and (keep / "notes.txt").read_text() == "precious"


def test_run_with_no_finished_cell_lists_every_cell_as_missing(tmp_path):
    """A sweep that was started but finished nothing (only run.json): every figure says why it is absent."""
    from experiments.runner import write_run_json
    sweep = _sweep(tmp_path, "started")
    cells = sweep.expand()
    run = tmp_path / "run"
    run.mkdir()
    write_run_json(run, sweep, cells, "local", 1)
    text = build_report(run, tmp_path / "report").read_text()
    assert f"{len(cells)} cells in the sweep: 0 finished, 0 failed, {len(cells)} missing" in text
    miss = Page(text).section_text(text, "table-missing")
    assert all(f'data-cell="{c.cell_id}"' in miss for c in cells)
    assert text.count("Not drawn for this run") >= 5 and "<img" not in text
