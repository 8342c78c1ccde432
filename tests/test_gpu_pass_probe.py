"""scripts/gpu_pass_probe.py at a toy size on llvmpipe: every version of both passes' variants.toml still applies
to its base and compiles (but the NVIDIA-only clustered join), and the comparison with the tree's output tells the
versions that keep the work (the same bounds byte for byte) from the ablations that take some out: a probe whose
replacements had gone stale, or whose check compared nothing, would be found here and not on the device."""
from __future__ import annotations

import importlib.util
from pathlib import Path

import pandas as pd
import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "gpu_pass_probe.py"
spec = importlib.util.spec_from_file_location("gpu_pass_probe", SCRIPT)
probe = importlib.util.module_from_spec(spec)
spec.loader.exec_module(probe)

# Versions that do the tree's work another way: the tree's bounds, whatever the bounds kind.
EXACT_BOUNDS = {"tree", "base-281fa32", "fetch5", "hoist", "unroll", "slide", "slideunroll", "staged-281fa32",
                "stagednear", "texel"}
# Versions that leave work out (by intervals the raw box is not the ranges; refracting, slideraw stores ranges).
ABLATED_BOUNDS = {"empty", "noread", "onegather", "emptyraw"}


def test_every_version_applies_to_its_base():
    for which in probe.PASSES:
        sources = probe.version_sources(which)
        assert len(sources) >= 7 and all("void main()" in s for s in sources.values()), which


@pytest.mark.gl43
def test_the_bounds_probe_tells_the_exact_versions_from_the_ablations(gl, tmp_path):
    out = tmp_path / "bounds.csv"
    assert probe.main([str(out), "--pass", "bounds", "--resolutions", "64", "--rounds", "1"]) == 0
    rows = pd.read_csv(out)
    got = {(r.bounds, r.variant): bool(r.same_output) for r in rows.itertuples()}
    assert {v for _, v in got} == EXACT_BOUNDS | ABLATED_BOUNDS | {"slideraw"}   # slidesub: not on llvmpipe
    for bounds in ("refract", "interval"):
        assert all(got[bounds, v] for v in EXACT_BOUNDS), bounds
        assert not any(got[bounds, v] for v in ABLATED_BOUNDS), bounds
    assert got["refract", "slideraw"] and not got["interval", "slideraw"]


@pytest.mark.gl43
def test_every_scatter_ablation_changes_the_map(gl, tmp_path):
    out = tmp_path / "scatter.csv"
    assert probe.main([str(out), "--pass", "scatter", "--resolutions", "64", "--radii", "3", "--rounds", "1"]) == 0
    rows = pd.read_csv(out).set_index("variant")
    assert rows.loc["tree", "same_output"] and rows.loc["tree", "config"].endswith("culled interval")
    # Without the clear the accumulator holds what shared memory held: on llvmpipe that can be the tree's own
    # sums of the dispatch before (storeonly then stores the right map), so those two are not judged.
    # clearfirst is the dispatch before empty tiles left early, noflags the tree with every tile listed: the same map.
    assert rows.loc["clearfirst", "same_output"] and rows.loc["noflags", "same_output"]
    ablations = set(rows.index) - {"tree", "noclear", "storeonly", "clearfirst", "noflags"}
    assert len(ablations) == 5 and not rows.loc[sorted(ablations), "same_output"].any()
