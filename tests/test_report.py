"""`caustics report`: every figure and table is there, its numbers are the results table's, the page
loads in a real headless Chromium from disk, and incomplete runs say what is missing.

The runs are built here with the real runner on 32^2 sweeps against the noise-free
(stratified) reference, so the report is checked against what the pipeline writes today.
"""
from __future__ import annotations

import html
import json
import math
import re
import subprocess
import sys
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from conftest import sweep_text
from experiments.report import build_report
from experiments.report.figures import pareto_front
from experiments.runner import assemble_table, run_sweep
from experiments.sweep import load_sweep

SURFACE = ("{ size = 1.0, resolution = 32, depth = 1.0, ior = 1.333, waves = [ { amplitude = 0.004, cycles = [1, 0] }, "
           "{ amplitude = 0.002, cycles = [0, 1], phase = 0.5 } ] }")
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
FIGURES = ["energy_vs_radius", "underestimation", "energy_collapse", "error_heatmap", "speed_vs_accuracy",
           "frame_vs_radius", "benchmarks"]
TABLES = ["table-timings", "table-timings-cells", "table-validation", "table-environment", "table-results",
          "table-stability", "table-missing", "table-failed", "table-thresholds", "table-radius", "table-aggregate"]
# The method under test, a windowed peer and one that R does not affect.
METHODS = '["two-pass", "naive-gather", "mesh-warp"]'


def _sweep(tmp: Path, name: str, radii='[0, 1, 3, "auto"]', budget="4GiB", extra=GRAZING, methods=METHODS):
    p = tmp / f"{name}.toml"
    axes = f"frequency = [1, 3]\namplitude = [0.004, 0.008]\nradius = {radii}\nmethod = {methods}\n{extra}"
    p.write_text(sweep_text("report-test", SURFACE, axes, budget=budget))
    return load_sweep(p)


def plain(text: str) -> str:
    """The page's text without its tags (the headline's numbers sit in tagged spans)."""
    return html.unescape(re.sub(r"<[^>]+>", "", text))


class Page(HTMLParser):
    """What the tests read from index.html: ids, images, captions, numbers with their provenance."""

    def __init__(self, text: str):
        super().__init__()
        self.ids, self.imgs, self.numbers, self.text = [], [], [], []
        self.counts: dict[str, float] = {}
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
        if tag in ("td", "span") and "data-value" in a:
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
            if "data-count" in self._td:
                self.counts[self._td["data-count"]] = float(self._td["data-value"])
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
    # Noise-free references always agree with themselves, so the failed per-pixel agreement that a Monte
    # Carlo reference can have is added here: the report must mark that scene's cells everywhere.
    checks = json.loads((run / "validation.json").read_text())
    bad = df[(df["axis_frequency"] == 1) & (df["axis_amplitude"] == 0.008)]["reference_key"].iloc[0]
    checks.append({"check": "estimator agreement (Mitsuba vs noise-free, per pixel)", "scope": f"reference {bad} (x)",
                   "value": 0.81, "expected": 0.975, "tolerance": "stated pass rate", "passed": False,
                   "detail": "81.00% of 1024 pixels pass at p > 0.01 (need 97.5%) -> DISAGREE"})
    (run / "validation.json").write_text(json.dumps(checks))
    index = build_report(run, tmp / "out" / "report")
    return run, index, df


def _table(run: Path) -> pd.DataFrame:
    return pd.read_parquet(run / "results.parquet").set_index("cell_id")


@pytest.mark.slow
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
    assert "Not drawn for this run: needs timed cells at two or more resolutions" in text  # one resolution
    for t in TABLES:
        assert t in page.ids, t
    panels = [fig for fig, _ in page.imgs if fig.startswith("fig-panel_")]
    assert panels
    assert [fig for fig, _ in page.imgs if fig.startswith("fig-gallery_")], "several methods: the gallery"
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
    for title in ("Frame and pass times", "Validation results", "Environment", "Failure cases", "Thresholds",
                  "R needed per scene"):
        assert title in md
    # The per-cell tables fold away; the aggregates are open.
    for t in ("table-results", "table-timings-cells"):
        assert "<details>" in page.section_text(text, t)
    assert "<details>" not in page.section_text(text, "table-aggregate")


@pytest.mark.slow
def test_no_method_of_the_run_is_missing_from_any_figure(full_run):
    run, index, df = full_run
    methods = set(df["method"])
    assert methods == {"two-pass", "naive-gather", "mesh-warp"}
    fig = index.parent / "figures"
    for f in FIGURES:
        if f == "benchmarks":  # drawn from reports/benchmarks, not from the run
            continue
        got = set(pd.read_csv(fig / f"{f}.csv")["method"])
        assert got == methods, (f, got)
    gallery = pd.concat([pd.read_csv(p) for p in fig.glob("gallery_*.csv")])
    assert set(gallery["method"]) == methods
    text = index.read_text()
    page = Page(text)
    panel_caps = [c for k, c in page.captions.items() if k.startswith("fig-panel_")]
    for m in methods:
        assert any(c.startswith(f"{m}, cell") for c in panel_caps), m
    # The method under test comes first everywhere it is listed.
    assert panel_caps[0].startswith("two-pass, cell")
    hm = pd.read_csv(fig / "error_heatmap.csv")
    assert hm["method"].iloc[0] == "two-pass"
    # R is labelled only where it applies: mesh-warp's points on the chart carry no R.
    sp = pd.read_csv(fig / "speed_vs_accuracy.csv")
    assert sp.loc[sp["method"] == "mesh-warp", "radius"].isna().all()
    assert set(sp.loc[sp["method"] == "two-pass", "radius"]) == {"0", "1", "3", "auto"}
    bench = pd.read_csv(fig / "benchmarks.csv")
    committed = {p.name for p in (Path(__file__).parent.parent / "reports" / "benchmarks").glob("*.csv")}
    assert set(bench["source"]) == committed and bench["bound_ms"].notna().any()


def _final_cells(ok: pd.DataFrame) -> pd.DataFrame:
    """Per (scene, method, weight): the largest fixed R, and the 'auto' cells (recomputed here, not imported)."""
    fixed = ok[ok["radius"] != "auto"]
    idx = fixed.groupby(["reference_key", "method", "weight"])["radius_used"].idxmax()
    return pd.concat([ok.loc[idx.to_numpy()], ok[ok["radius"] == "auto"]])


@pytest.mark.slow
def test_headline_counts_and_thresholds_are_the_results_table(full_run):
    from caustics.exr import read_exr
    from experiments.thresholds import THRESHOLDS
    run, index, _ = full_run
    tab = pd.read_parquet(run / "results.parquet")
    ok = tab[tab["status"] == "ok"]
    checks = json.loads((run / "validation.json").read_text())
    bad_refs = {k for k in tab["reference_key"] for c in checks if not c["passed"] and k in c.get("scope", "")}
    conv = ~ok["reference_key"].isin(bad_refs)
    text = index.read_text()
    page = Page(text)
    c = page.counts
    info = json.loads((run / "run.json").read_text())
    assert c["cells"] == len(info["cells"]) and c["finished"] == len(ok) and c["failed"] == 0 and c["missing"] == 0
    assert c["scenes"] == ok["reference_key"].nunique() == 5 and c["methods"] == 3
    # Thresholds: printed once, the values the code uses.
    thr = {n["text"]: None for n in page.numbers}
    tsec = page.section_text(text, "table-thresholds")
    for name, value, _ in THRESHOLDS.describe():
        assert f">{name}<" in tsec and f'data-value="{float(value)!r}"' in tsec, name
    assert thr is not None
    # Kinds, recomputed from the table.
    se = ok["captured_energy_stderr"] if "captured_energy_stderr" in ok.columns else pd.Series(0.0, index=ok.index)
    limit = 1 + np.maximum(THRESHOLDS.overestimate_tolerance, THRESHOLDS.overestimate_sigmas * se.fillna(0.0))
    over = ok["captured_energy"] > limit
    np.testing.assert_array_equal(ok["overestimate"].to_numpy(bool), over.to_numpy(bool))  # the runner's column
    fin = _final_cells(ok)
    fin_conv = ~fin["reference_key"].isin(bad_refs)
    under = fin[(fin["captured_energy"] < THRESHOLDS.capture_fraction) & fin_conv]
    dist = fin[(fin["captured_energy"] >= THRESHOLDS.capture_fraction) & (fin["rel_l1"] > THRESHOLDS.distribution_rel_l1)
               & fin_conv]
    peaks = {}
    for _, r in ok.iterrows():
        m = read_exr(run / "cells" / r["cell_id"] / "map.exr").Y
        ref = read_exr(run / "references" / f"{r['reference_key']}.exr").Y
        peaks[r["cell_id"]] = m.max() / ref.max()
    fire = ok[ok["cell_id"].map(peaks) > THRESHOLDS.firefly_peak_ratio]
    outside = ok[(ok["facing_away"] > 0) | (ok["model_valid"].astype(str).str.lower() == "false")]
    unconverged = ok[~conv]
    expect = {"underestimation": under, "distribution error": dist, "overestimation": ok[over & conv],
              "fireflies": fire[~fire["reference_key"].isin(bad_refs)], "outside the model": outside,
              "reference not converged": unconverged}
    # The injected scene at 4 radii under 3 methods.  (The grazing sun's noise-free reference, refined until
    # converged, now meets the closed-form tile mean too: facing-away texels are clamped in both.)
    assert len(unconverged) == 12 and unconverged["reference_key"].nunique() == 1
    for kind, rows in expect.items():
        assert c.get(f"kind.{kind}", 0) == len(rows), (kind, c.get(f"kind.{kind}"), len(rows))
        assert c.get(f"kind_scenes.{kind}", 0) == rows["reference_key"].nunique(), kind
    assert len(outside) == 1 and len(dist) > 0, "the test sweep has failures of more than one kind to count"
    every = set().union(*(set(r["cell_id"]) for r in expect.values()))
    assert c["failure_cells"] == len(every)
    assert c["failure_scenes"] == ok[ok["cell_id"].isin(every)]["reference_key"].nunique()
    assert c["reference_not_converged_cells"] == len(unconverged) and c["reference_not_converged_scenes"] == 1
    # R for 99 %: the number of scenes per windowed method, scenes counted once.
    fixed = ok[ok["radius"] != "auto"]
    for m in ("two-pass", "naive-gather"):
        g = fixed[fixed["method"] == m]
        reached = g[g["captured_energy"] >= THRESHOLDS.capture_fraction]["reference_key"].nunique()
        assert c[f"r99_scenes.{m}"] == reached, m
    assert "r99_scenes.mesh-warp" not in c and "R does not apply to mesh-warp" in text
    # The failure table lists every counted cell.
    stab = page.section_text(text, "table-stability")
    assert all(f'data-cell="{cid}"' in stab for cid in every)
    # Cells whose reference did not converge are marked in the tables, the heat map and the chart.
    agg = page.section_text(text, "table-results")
    for cid in unconverged["cell_id"]:
        row = agg[agg.index(f'data-cell="{cid}"'):]
        row = row[:row.index("</tr>")]
        assert 'class="unconv"' in row and "reference not converged" in row
    hm = pd.read_csv(index.parent / "figures" / "error_heatmap.csv")
    bad_hm = hm[(hm["axis_frequency"] == 1) & (hm["axis_amplitude"] == 0.008)]
    assert len(bad_hm) and not bad_hm["reference_converged"].any()
    assert hm["reference_converged"].sum() == len(hm) - len(bad_hm)
    sp = pd.read_csv(index.parent / "figures" / "speed_vs_accuracy.csv")
    assert (sp["scenes_excluded_unconverged"] == 1).all() and (sp["scenes"] == 3).all()


@pytest.mark.slow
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
                "largest_displacement", "facing_away", "gather_ms", "mesh_ms"):
        assert col in checked, col
    # Every finished cell is in the results table on the page.
    res = Page(index.read_text()).section_text(index.read_text(), "table-results")
    assert all(f'data-cell="{cid}"' in res for cid in tab.index)


@pytest.mark.slow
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
    un = pd.read_csv(fig / "underestimation.csv").set_index("cell_id")
    np.testing.assert_allclose(un["lost"], 1 - tab.loc[un.index, "captured_energy"], rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(un["under_fraction"], tab.loc[un.index, "under_fraction"], rtol=1e-12)
    hm = pd.read_csv(fig / "error_heatmap.csv")
    fixed = tab[(tab["radius"] != "auto") & (tab["zenith"] == 20.0)]
    for _, r in hm.iterrows():
        g = fixed[(fixed["axis_frequency"] == r["axis_frequency"]) & (fixed["radius_used"] == r["radius_used"])
                  & (fixed["axis_amplitude"] == r["axis_amplitude"]) & (fixed["method"] == r["method"])]
        assert len(g) == r["cells"] == 1 and r["rel_l1"] == pytest.approx(g["rel_l1"].iloc[0], rel=1e-12)
    assert len(hm) == len(fixed)
    # Speed: one point per method (and R where R applies), over the scenes every point has; the front is a front.
    sp = pd.read_csv(fig / "speed_vs_accuracy.csv")
    t, e, front = sp["frame_ms"].to_numpy(), sp["rel_l1_mean"].to_numpy(), sp["pareto"].to_numpy(bool)
    for i in range(len(t)):  # a front point is beaten by none; every other point is beaten by one
        beaten = ((t <= t[i]) & (e < e[i])) | ((t < t[i]) & (e <= e[i]))
        assert beaten.any() != front[i], (sp.iloc[i], t[i], e[i])
    assert front.sum() >= 1 and pareto_front(np.array([1.0, 2.0, 3.0]), np.array([3.0, 1.0, 2.0])).tolist() == \
        [True, True, False]
    ok = tab[(tab["status"] == "ok") & (tab["zenith"] == 20.0)]
    good = ok[~((ok["axis_frequency"] == 1) & (ok["axis_amplitude"] == 0.008))]
    for _, p in sp.iterrows():
        g = good[good["method"] == p["method"]]
        if p["method"] != "mesh-warp":
            g = g[g["radius"] == p["radius"]]
        assert p["rel_l1_mean"] == pytest.approx(g["rel_l1"].mean(), rel=1e-12)
        assert p["frame_ms_lo"] == pytest.approx(g["frame_ms"].min())
        assert p["frame_ms_hi"] == pytest.approx(g["frame_ms"].max())
    fr = pd.read_csv(fig / "frame_vs_radius.csv")
    for _, p in fr.iterrows():
        g = tab[(tab["status"] == "ok") & (tab["radius"] != "auto") & (tab["method"] == p["method"])
                & (tab["radius_used"] == p["radius_used"])]
        assert p["frame_ms"] == pytest.approx(g["frame_ms"].median(), rel=1e-12) and p["cells"] == len(g)


@pytest.mark.slow
def test_timing_validation_environment_and_stability_tables(full_run):
    run, index, df = full_run
    text = index.read_text()
    page = Page(text)
    tim = page.section_text(text, "table-timings-cells")
    for cid in df["cell_id"]:
        assert f'data-cell="{cid}"' in tim
    # Spread from the map's EXR header: min <= median <= max for every pass.
    import OpenEXR
    cid = df["cell_id"].iloc[0]
    with OpenEXR.File(str(run / "cells" / cid / "map.exr"), header_only=True) as f:
        t = json.loads(f.header()["timings_ms"])
    for p, v in t.items():
        assert f"({v['min_ms']:.4g}–{v['max_ms']:.4g})" in tim
        assert v["min_ms"] <= v["median_ms"] <= v["max_ms"]
    # Two timed frames per cell: every workload carries the spread warning.
    agg = page.section_text(text, "table-timings")
    assert agg.count("2 timed frames per cell (&lt; 20)") == df.groupby(["method", "radius_used"]).ngroups - \
        (df[df["method"] == "mesh-warp"]["radius_used"].nunique() - 1)
    assert "a CPU rasteriser" in text and "GPU timings" not in text and "renderer (GPU)" not in text
    val = page.section_text(text, "table-validation")
    checks = json.loads((run / "validation.json").read_text())
    assert checks and all(html.escape(v["check"]) in val and html.escape(v.get("scope", "")) in val for v in checks)
    assert f"{sum(v['passed'] for v in checks)} of {len(checks)} checks passed" in val
    env = page.section_text(text, "table-environment")
    info = json.loads((run / "run.json").read_text())
    for needle in (info["code_revision"], df["renderer"].iloc[0], df["gl_version"].iloc[0], info["software"]["mitsuba"],
                   info["started"], "report generated"):
        assert needle in env, needle
    assert info["code_revision"] != "unknown"
    # Provenance under the title: the sweep's name is the title; revision and renderer are there.
    assert "<h1>Caustics report: report-test</h1>" in text
    prov = text[text.index('id="provenance"'):text.index("</p>", text.index('id="provenance"'))]
    assert info["code_revision"] in prov and "llvmpipe" in prov and "CPU rasteriser" in prov
    stab = page.section_text(text, "table-stability")
    grazing = df[df["zenith"] == 75.0]
    assert len(grazing) == 1 and grazing["facing_away"].iloc[0] > 0
    assert f'data-cell="{grazing["cell_id"].iloc[0]}"' in stab and "face away" in stab
    assert f"{len(df)} cells in the sweep: {len(df)} finished, 0 failed, 0 missing" in plain(text)


@pytest.mark.slow
def test_committed_gpu_run_reports_its_scenes_and_unconverged_references(tmp_path):
    """reports/gpu/run (no maps: they stayed on the device): scenes are counted once, cells over failed
    references are marked (none since the 4-vertices-per-texel reference mesh), noise-dominated errors
    dotted, and the headline is the table's."""
    src = Path(__file__).parent.parent / "reports" / "gpu" / "run"
    if not (src / "results.parquet").exists():
        pytest.skip("no committed GPU run data")
    index = build_report(src, tmp_path / "gpu")
    text = index.read_text()
    c = Page(text).counts
    tab = pd.read_parquet(src / "results.parquet")
    checks = json.loads((src / "validation.json").read_text())
    bad = {k for k in tab["reference_key"] for v in checks if not v["passed"] and k in v["scope"]}
    unconverged = int(tab["reference_key"].isin(bad).sum())
    assert c["scenes"] == tab["reference_key"].nunique() == 6
    # (a count of zero is not printed)
    assert c.get("reference_not_converged_cells", 0) == unconverged
    assert c.get("reference_not_converged_scenes", 0) == len(bad)
    assert "gpu" in text[text.index("<h1>"):text.index("</h1>")]
    assert "reports/gpu/run" in text and tab["renderer"].iloc[0] in text and "(GPU)" in text
    assert "STALE" not in text and "unknown" not in json.loads((src / "run.json").read_text())["code_revision"]
    workers = json.loads((src / "run.json").read_text())["workers"]
    assert workers > 1 and f"timed by {workers} worker processes at once" in plain(text)
    hm = pd.read_csv(tmp_path / "gpu" / "figures" / "error_heatmap.csv")
    nd = tab[tab["noise_dominated"].astype(str).str.contains("rel_l1")]
    assert hm["noise_dominated"].sum() == len(nd) and (~hm["reference_converged"]).sum() == unconverged
    for m in set(tab["method"]):
        assert m in set(hm["method"])
    missing = int(tab["firefly_peak_ratio"].isna().sum()) if "firefly_peak_ratio" in tab else len(tab)
    if missing:
        assert f"fireflies not assessed for {missing} cell(s)" in text
    else:
        assert "fireflies not assessed" not in text


@pytest.mark.mitsuba
@pytest.mark.slow
def test_monte_carlo_reference_noise_is_marked_not_counted_as_method_error(tmp_path, gl):
    """A photon reference (16^2, 64 photons per pixel) is noisy: rel L1s its noise dominates are dotted on the
    page and in the heat map and never make a distribution error; overestimation allows 3 standard errors."""
    from experiments.thresholds import THRESHOLDS
    p = tmp_path / "photon.toml"
    p.write_text(sweep_text("photon-noise", "{ size = 1.0, resolution = 16, depth = 0.5, ior = 1.333, waves = "
                            "[ { amplitude = 0.002, cycles = [1, 0] } ] }", "frequency = [1, 2]\nradius = [0, 3]",
                            light=None, reference='estimator = "photon"\nspp = 64\nseed = 3\nsupersample = 4'))
    run = tmp_path / "run"
    df = run_sweep(load_sweep(p), run, progress=False)
    assert (df["status"] == "ok").all() and df["captured_energy_stderr"].gt(0).all()
    limit = 1 + np.maximum(THRESHOLDS.overestimate_tolerance, THRESHOLDS.overestimate_sigmas * df["captured_energy_stderr"])
    np.testing.assert_array_equal(df["overestimate"].to_numpy(bool), (df["captured_energy"] > limit).to_numpy(bool))
    index = build_report(run, tmp_path / "report")
    text = index.read_text()
    nd = df[df["noise_dominated"].str.contains('"rel_l1"')]
    assert len(nd), "64 photons per pixel: the noise dominates the error of the cells that capture the light"
    assert Page(text).counts["noise_dominated"] == len(nd)
    res = Page(text).section_text(text, "table-results")
    for cid in df["cell_id"]:
        td = re.search(f'<td data-col="rel_l1" data-cell="{cid}"[^>]*>', res).group(0)
        assert ('class="noise"' in td) == (cid in set(nd["cell_id"])), (cid, td)
    hm = pd.read_csv(index.parent / "figures" / "error_heatmap.csv")
    assert hm["noise_dominated"].sum() == len(nd) and "Dotted: the reference's noise dominates" in plain(text)
    ev = pd.read_csv(index.parent / "figures" / "energy_vs_radius.csv")
    assert ev["captured_energy_stderr"].gt(0).all() and "Error bars: ±1 standard error" in plain(text)
    assert "llvm_ad_mono" in text[text.index('id="provenance"'):][:2000]


@pytest.mark.slow
def test_resolutions_get_their_own_panels_and_fronts(tmp_path, gl):
    """Two resolutions: frame time against resolution is drawn, and speed-against-accuracy fronts never mix them."""
    p = tmp_path / "res.toml"
    p.write_text(sweep_text("resolutions", "{ size = 1.0, resolution = 16, depth = 0.5, ior = 1.333, waves = "
                            "[ { amplitude = 0.004, cycles = [2, 0] } ] }",
                            'resolution = [16, 32]\nradius = [1, 2]\nmethod = ["two-pass", "scatter"]',
                            light=None, reference='estimator = "stratified"\nsupersample = 2'))
    run = tmp_path / "run"
    df = run_sweep(load_sweep(p), run, progress=False, validate=False)
    index = build_report(run, tmp_path / "report")
    fig = index.parent / "figures"
    fr = pd.read_csv(fig / "frame_vs_resolution.csv")
    assert set(fr["method"]) == {"two-pass", "scatter"} and set(fr["resolution"]) == {16, 32}
    for _, r in fr.iterrows():
        g = df[(df["method"] == r["method"]) & (df["resolution"] == r["resolution"])]
        if r["method"] == "two-pass":  # the swept R closest to 7
            assert r["R"] == 2
            g = g[g["radius_used"] == 2]
        assert r["frame_ms"] == pytest.approx(g["frame_ms"].median(), rel=1e-12)
    sp = pd.read_csv(fig / "speed_vs_accuracy.csv")
    assert set(sp["resolution"]) == {16, 32}
    for _, g in sp.groupby("resolution"):
        np.testing.assert_array_equal(g["pareto"].to_numpy(bool),
                                      pareto_front(g["frame_ms"].to_numpy(float), g["rel_l1_mean"].to_numpy(float)))
    assert "Not drawn for this run: needs timed cells at two or more resolutions" not in index.read_text()


def test_code_revision_without_git_reads_the_recorded_file(tmp_path, monkeypatch):
    import subprocess as sp

    from caustics import provenance
    monkeypatch.setattr(provenance, "REVISION_FILE", tmp_path / "_revision.txt")
    rev = provenance.code_revision()      # from git: no file yet
    assert rev != "unknown"
    assert provenance.write_revision_file() == rev
    assert (tmp_path / "_revision.txt").read_text().split() == [rev, provenance.code_hash()]

    def no_git(*a, **k):
        raise OSError("no git here")
    monkeypatch.setattr(sp, "run", no_git)
    assert provenance.code_revision() == rev       # the same code: the file is believed without git
    # A file written for other code (a stale copy) says so instead of vouching for this code.
    recorded = (tmp_path / "_revision.txt").read_text().split()
    (tmp_path / "_revision.txt").write_text(f"{recorded[0]}\n{'0' * 64}\n")
    assert "STALE" in provenance.code_revision() and provenance.code_revision().startswith(rev)
    monkeypatch.setattr(provenance, "code_hash", lambda: "0" * 64)
    assert "STALE" not in provenance.code_revision()
    (tmp_path / "_revision.txt").unlink()
    assert provenance.code_revision() == "unknown"
    # With a .git of another state (a device's copy: git says "-dirty"), the matching file wins;
    # a clean git answer wins over a leftover file (it may name an older state of committed code).
    monkeypatch.undo()
    monkeypatch.setattr(provenance, "REVISION_FILE", tmp_path / "_revision.txt")
    (tmp_path / "_revision.txt").write_text(f"abc123\n{provenance.code_hash()}\n")
    monkeypatch.setattr(provenance, "git_revision", lambda: "0123456789ab-dirty+deadbeef")
    assert provenance.code_revision() == "abc123"
    monkeypatch.setattr(provenance, "git_revision", lambda: "0123456789ab")
    assert provenance.code_revision() == "0123456789ab"
    # Without git, writing the file leaves a carried one as it is.
    monkeypatch.setattr(provenance, "git_revision", lambda: None)
    assert provenance.write_revision_file() == "abc123" and "abc123" in (tmp_path / "_revision.txt").read_text()


@pytest.mark.slow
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
        # Tables read on a laptop screen: no open table scrolls sideways at 1280 px.
        wide = driver.execute_script(
            "return Array.from(document.querySelectorAll('.scroll')).filter(d => !d.closest('details') && "
            "d.scrollWidth > d.clientWidth + 2).map(d => d.closest('section').id);")
        assert not wide, f"tables wider than the page: {wide}"
        assert driver.execute_script("return document.documentElement.scrollWidth <= window.innerWidth;")
        # The per-cell tables open with a click and then hold every cell.
        driver.execute_script("document.querySelectorAll('details').forEach(d => d.open = true);")
        rows = driver.execute_script("return document.querySelectorAll('#table-results tbody tr').length;")
        assert rows == len(pd.read_parquet(full_run[0] / "results.parquet"))
        severe = [e for e in driver.get_log("browser") if e.get("level") == "SEVERE"]
        assert not severe, severe
        shot = tmp_path / "report.png"
        assert driver.save_screenshot(str(shot))
        assert shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and shot.stat().st_size > 10_000
    finally:
        driver.quit()


@pytest.mark.slow
def test_run_with_missing_and_failed_cells_still_reports_what_is_missing(tmp_path, gl):
    """R = 3 does not fit a 48 KiB budget (those cells fail); one finished cell's row is then lost."""
    run = tmp_path / "run"
    df = run_sweep(_sweep(tmp_path, "broken", radii="[0, 3]", budget="48KiB", extra="",
                           methods='["two-pass"]'), run, progress=False,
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
    assert "8 cells in the sweep: 3 finished, 4 failed, 1 missing" in plain(text)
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


@pytest.mark.slow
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
    df = run_sweep(load_sweep(p), tmp_path / "run", progress=False, validate=False)
    (tmp_path / "run" / "validation.json").write_text(json.dumps(VALIDATION))  # the {check, value, ...} format
    # The runner's own verdict on a reference, where it records one, is what the report shows.
    df["reference_converged"] = [False, True]
    df["reference_note"] = ["noise-free agreement failed: 81% of pixels within 2 s.e.", ""]
    df.to_parquet(tmp_path / "run" / "results.parquet", index=False)
    index = build_report(tmp_path / "run", tmp_path / "report")
    text = index.read_text()
    stab = Page(text).section_text(text, "table-stability")
    assert f'data-cell="{df["cell_id"].iloc[0]}"' in stab and "81% of pixels within 2 s.e." in stab
    assert f'data-cell="{df["cell_id"].iloc[1]}"' not in stab
    assert Page(text).counts["kind.reference not converged"] == 1
    val = Page(text).section_text(text, "table-validation")
    assert all(v["check"] in val for v in VALIDATION) and "2 of 3 checks passed" in val and "NO" in val
    assert "0.97963" in val and 'data-value="1.0004"' in val
    assert 'id="fig-energy_vs_radius"><h3>' in text and "figures/energy_vs_radius.png" in text
    assert "Not drawn for this run: the run has no wave frequency" in text
    assert "Not drawn for this run: needs two or more finished cells with a non-zero largest displacement" in text


@pytest.mark.slow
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


@pytest.mark.slow
def test_run_with_no_finished_cell_lists_every_cell_as_missing(tmp_path):
    """A sweep that was started but finished nothing (only run.json): every figure says why it is absent."""
    from experiments.run_folder import write_run_json
    sweep = _sweep(tmp_path, "started")
    cells = sweep.expand()
    run = tmp_path / "run"
    run.mkdir()
    write_run_json(run, sweep, cells, "local", 1)
    text = build_report(run, tmp_path / "report").read_text()
    assert f"{len(cells)} cells in the sweep: 0 finished, 0 failed, {len(cells)} missing" in plain(text)
    miss = Page(text).section_text(text, "table-missing")
    assert all(f'data-cell="{c.cell_id}"' in miss for c in cells)
    # Only the committed figures (benchmarks, the reference's convergence), not the run's, are drawn.
    assert text.count("Not drawn for this run") >= 5 and sorted(s for _, s in Page(text).imgs) == [
        "figures/benchmarks.png", "figures/reference_convergence.png", "figures/roofline.png"]


ANIMATED = """
[sweep]
name = "animated-test"
repeats = 2
cross_cells = true
one_radius_unwindowed = true

[axes]
method = ["two-pass", "mesh-warp"]

[scene]
surface = { size = 1.0, resolution = 32, depth = 1.5, ior = 1.333, waves = [
  { amplitude = 0.045, cycles = [1, 0] }, { amplitude = 0.027, cycles = [0, 1], phase = 0.4 } ] }
light = { zenith = 10.0 }

[reference]
estimator = "stratified"
supersample = 8

[[cells]]   # the window holds half the displacement: light pops in and out
frames = 17
period_frames = 17
radius = 2
[[cells]]   # gentle waves, R well beyond D: steady
frames = 17
period_frames = 17
amplitude = 0.003
radius = 4
"""


@pytest.mark.slow
def test_animated_run_reports_flicker_figures_animation_and_kind(tmp_path, gl):
    spec = tmp_path / "animated.toml"
    spec.write_text(ANIMATED)
    run = tmp_path / "run"
    df = run_sweep(load_sweep(spec), run, progress=False)
    assert (df["status"] == "ok").all() and len(df) == 17 * 4
    fl = pd.read_csv(run / "flicker.csv")
    assert len(fl) == 4
    index = build_report(run, tmp_path / "report")
    text = index.read_text()
    page = Page(text)
    out = index.parent
    for f in ("flicker_vs_radius", "flicker_animation", "flicker_strip"):
        assert f"fig-{f}" in page.ids, f
        assert len(page.captions[f"fig-{f}"].strip()) > 80
    # Every case has 32 texels per wave: that figure says why it is not drawn.
    assert "fig-flicker_vs_texels" in page.ids and "needs sequences at two or more values of texels" in text
    gif = [s for fig, s in page.imgs if fig == "fig-flicker_animation"]
    assert gif == ["figures/flicker_worst.gif"] and (out / gif[0]).read_bytes()[:6] in (b"GIF89a", b"GIF87a")
    from PIL import Image
    with Image.open(out / gif[0]) as im:
        assert im.n_frames == 17                   # one period, every frame
    got = pd.read_csv(out / "figures/flicker_vs_radius.csv")
    assert set(got["method"]) == {"two-pass", "mesh-warp"} and len(got) == 4
    strip = pd.read_csv(out / "figures/flicker_strip.csv")
    assert len(strip) == 17 and strip["captured_energy"].notna().all()
    # The headline's flicker count is the sequences flicker.csv judges flickering; the window case is one.
    n = int(fl["flicker"].astype(str).str.lower().eq("true").sum())
    window = fl[(fl["method"] == "two-pass") & (fl["radius_used"] == 2)].iloc[0]
    assert str(window["flicker"]).lower() == "true"
    steady = fl[(fl["method"] == "two-pass") & (fl["radius_used"] == 4)].iloc[0]
    assert str(steady["flicker"]).lower() == "false"
    assert page.counts["kind.flicker"] == n
    assert page.counts["sequences"] == 4
    # The stills see a sequence once, by its first frame: 2 scenes; every frame counts as finished.
    assert page.counts["scenes"] == 2 and page.counts["finished"] == len(df)
    assert "flicker" in text and "Thresholds" in text and "flicker_change_ratio" in text


def test_roofline_figure_plots_every_committed_file_that_measured_it(tmp_path):
    """The speed section's x_roofline figure: every committed benchmark CSV with x_roofline is a panel, and each
    plotted x_roofline is that row's frame time over its roofline (recomputed here from the CSV's own columns)."""
    from experiments.report.figures import roofline_figure
    folder = Path(__file__).parent.parent / "reports" / "benchmarks"
    want = set()
    for f in folder.glob("*.csv"):
        t = pd.read_csv(f)
        if "x_roofline" in t.columns and t["x_roofline"].notna().any():
            want.add(f.name)
    if not want:
        pytest.skip("no committed benchmark with x_roofline")
    fo = roofline_figure(tmp_path, folder)
    plotted = pd.read_csv(tmp_path / fo.csv)
    assert set(plotted["source"]) == want
    # roofline_ms is stored to 5 decimals and frame_ms to 4 (0.00097 ms at 512^2 on the H200: 0.5% of rounding).
    bound = 0.5e-5 / plotted["roofline_ms"] + 0.5e-4 / plotted["frame_ms"] + 1e-4
    assert (np.abs(plotted["x_roofline"] / (plotted["frame_ms"] / plotted["roofline_ms"]) - 1) <= 1.05 * bound).all()


def test_benchmark_curves_are_one_per_form_and_repeats_their_median(tmp_path):
    """A file with two-pass-fused in three forms, each run beside its own two-pass-compute: one curve per form
    (named from method_config), and two-pass-compute's three runs drawn at their median, not as a zigzag."""
    from experiments.report.figures import benchmark_figure, benchmark_variant
    assert benchmark_variant("two-pass-fused", None, "tile scatter 64x8") == "two-pass-fused scatter"
    assert benchmark_variant("two-pass-fused", None, "tile scatter 64x8 gathered") == "two-pass-fused scatter gathered"
    assert benchmark_variant("two-pass-fused", None, "tile scatter 32x16 staged") == "two-pass-fused scatter staged"
    assert benchmark_variant("two-pass-fused", None, "tile scatter 64x32 gathered culled") == (
        "two-pass-fused scatter gathered culled")
    assert benchmark_variant("two-pass-fused", None, "tile texel 32x8 global") == "two-pass-fused texel global"
    assert benchmark_variant("two-pass-fused", None, "tile 32x64x4 direct") == "two-pass-fused rows"
    assert benchmark_variant("mesh-warp", 4.0, None) == "mesh-warp K=4" and benchmark_variant("naive-gather") == "naive-gather"
    rows = []
    for run, (form, fused_ms) in enumerate([("scatter 64x8", 6.0), ("texel 32x8 shared", 8.0), ("texel 32x8 global", 9.0)]):
        for r in (3, 7):
            rows.append({"method": "two-pass-compute", "resolution": 512, "radius": r, "frame_ms": 20.0 + run + r,
                         "status": "ok", "renderer": "llvmpipe (LLVM 15.0.6, 256 bits)"})
            rows.append({"method": "two-pass-fused", "resolution": 512, "radius": r, "frame_ms": fused_ms + r,
                         "status": "ok", "renderer": "llvmpipe (LLVM 15.0.6, 256 bits)", "method_config": f"tile {form}"})
    folder = tmp_path / "bench"
    folder.mkdir()
    pd.DataFrame(rows).to_csv(folder / "forms-llvmpipe.csv", index=False)
    fo = benchmark_figure(tmp_path / "out", folder)
    got = pd.read_csv(tmp_path / "out" / fo.csv)
    assert sorted(got["variant"].unique()) == ["two-pass-compute", "two-pass-fused scatter",
                                               "two-pass-fused texel global", "two-pass-fused texel shared"]
    tpc = got[got["variant"] == "two-pass-compute"].set_index("radius")["frame_ms"]
    assert len(tpc) == 2 and tpc[3] == 24.0 and tpc[7] == 28.0           # the median of 23, 24, 25 and 27, 28, 29
    texel = got[got["variant"] == "two-pass-fused texel global"].set_index("radius")["frame_ms"]
    assert list(texel.sort_index()) == [12.0, 16.0]


def test_benchmark_curves_split_where_one_file_timed_several_tiles_of_a_form(tmp_path):
    """A tile sweep (two scatter tiles in the same cells) and a mesh-warp option sweep: a curve per tile and per
    coverage, labelled by what differs; the form with one tile per cell keeps its short label."""
    from experiments.report.figures import benchmark_figure
    rend = "NVIDIA H100 80GB HBM3/PCIe/SSE2"
    rows = [{"method": "two-pass-fused", "resolution": 1024, "radius": r, "frame_ms": ms + r, "status": "ok",
             "renderer": rend, "method_config": f"tile {cfg}"}
            for r in (3, 7) for cfg, ms in (("scatter 32x16", 1.0), ("scatter 64x32", 2.0), ("texel 32x8 global", 3.0))]
    # A default that picks another tile at another R is still one curve (its cells do not clash).
    rows += [{"method": "two-pass-fused", "resolution": 1024, "radius": r, "frame_ms": 7.0 + r, "status": "ok",
              "renderer": rend, "method_config": f"tile texel {t} shared"} for r, t in ((3, "32x8"), (7, "16x8"))]
    rows += [{"method": "two-pass-footprint-fused", "resolution": 1024, "radius": 7, "frame_ms": ms, "status": "ok",
              "renderer": rend, "refract": rf, "method_config": f"refract {rf}"} for rf, ms in (("prepass", 0.2), ("tile", 0.1))]
    rows += [{"method": "mesh-warp", "resolution": 1024, "radius": 7, "frame_ms": ms, "status": "ok", "renderer": rend,
              "mesh_grid": 4, "coverage": cov} for cov, ms in (("exact", 1.5), ("pixel-centre", 134.0))]
    rows += [{"method": "mesh-warp", "resolution": 1024, "radius": 7, "frame_ms": ms, "status": "ok", "renderer": rend,
              "mesh_grid": 2, "coverage": "exact", "max_gain": gain} for gain, ms in ((None, 0.5), (10.0, 0.6))]
    folder = tmp_path / "bench"
    folder.mkdir()
    pd.DataFrame(rows).to_csv(folder / "tiles-gpu.csv", index=False)
    got = pd.read_csv(tmp_path / "out" / benchmark_figure(tmp_path / "out", folder).csv)
    curves = got.groupby("variant")["frame_ms"].apply(lambda c: sorted(round(v, 6) for v in c)).to_dict()
    assert curves == {"two-pass-fused scatter (scatter 32x16)": [4.0, 8.0], "two-pass-fused scatter (scatter 64x32)": [5.0, 9.0],
                      "two-pass-fused texel global": [6.0, 10.0], "two-pass-fused texel shared": [10.0, 14.0],
                      "two-pass-footprint-fused (refract prepass)": [0.2], "two-pass-footprint-fused (refract tile)": [0.1],
                      "mesh-warp K=4 (exact)": [1.5], "mesh-warp K=4 (pixel-centre)": [134.0],
                      "mesh-warp K=2 (defaults)": [0.5], "mesh-warp K=2 (max gain 10)": [0.6]}


def test_method_order_puts_the_method_under_test_first_and_each_form_beside_its_method():
    from caustics.methods import REGISTRY
    from experiments.report.data import method_order
    order = method_order(list(REGISTRY)[::-1] + ["my-plugin"])
    assert order[0] == "two-pass" and order[-1] == "my-plugin" and set(order) == set(REGISTRY) | {"my-plugin"}
    for base in ("naive-gather", "scatter", "two-pass-footprint"):
        forms = [i for i, m in enumerate(order) if m.startswith(base)]
        assert forms == list(range(forms[0], forms[0] + len(forms))), (base, order)
