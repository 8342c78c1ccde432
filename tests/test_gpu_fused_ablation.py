"""scripts/gpu_fused_ablation.py: each ablation compiles the shader it names with its defines and nothing else,
so the differences it times are the costs it says; the script writes its table and refuses bad input in one line."""
from __future__ import annotations

import runpy
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from caustics.methods import MethodParams, REGISTRY
from experiments.benchmark import bench_scene

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "gpu_fused_ablation.py"
ABLATION = runpy.run_path(str(SCRIPT))


def ablated_map(gl, method: str, ablation: str, n: int = 48, radius: int = 3) -> np.ndarray:
    options = REGISTRY[method].Options(**ABLATION["TARGETS"][method][1])
    m = ABLATION["ablated"](method, ABLATION["ABLATIONS"][ablation])(gl, n, MethodParams(radius=radius, options=options))
    scene = bench_scene(n)
    m.set_scene(scene)
    m.upload(scene.heights())
    m.frame()
    out = m.read_map().copy()
    m.release()
    return out


@pytest.mark.gl43
@pytest.mark.parametrize("method", ["two-pass-fused", "scatter-compute", "two-pass-footprint-fused"])
def test_no_ablation_is_the_method_and_atomics_ablation_changes_the_map(gl, method):
    options = REGISTRY[method].Options(**ABLATION["TARGETS"][method][1])
    m = REGISTRY[method](gl, 48, MethodParams(radius=3, options=options))
    scene = bench_scene(48)
    m.set_scene(scene)
    m.upload(scene.heights())
    m.frame()
    want = m.read_map().copy()
    m.release()
    # Float atomics add in whichever order the threads arrive (llvmpipe's too, with several cores), so the
    # same shader twice agrees to the rounding of a few dozen float32 adds, not bit for bit.
    np.testing.assert_allclose(ablated_map(gl, method, "none"), want, rtol=0, atol=1e-6 * want.max())
    if method != "two-pass-fused":          # stores instead of adds: a pixel keeps one product of several
        assert np.max(np.abs(ablated_map(gl, method, "atomics") - want)) > 1e-3 * want.max()


@pytest.mark.gl43
def test_scatter_form_ablations_take_out_what_they_say(gl):
    """Fixed-point adds are the sum to 2^-16 per product; no refraction is a different map altogether."""
    want = ablated_map(gl, "two-pass-fused", "none")
    fixed = ablated_map(gl, "two-pass-fused", "int-atomics")
    assert np.max(np.abs(fixed - want)) <= 16 * 2.0**-16 and not np.array_equal(fixed, want)
    assert np.max(np.abs(ablated_map(gl, "two-pass-fused", "optics") - want)) > 0.1 * want.max()
    assert np.max(np.abs(ablated_map(gl, "two-pass-fused", "fetches") - want)) > 0.01 * want.max()


@pytest.mark.gl43
def test_the_script_writes_one_row_per_method_cell_and_ablation(gl, tmp_path):
    out = tmp_path / "ablation.csv"
    assert ABLATION["main"]([str(out), "--resolutions", "32", "--radii", "1,2", "--min-frames", "2",
                             "--max-frames", "2", "--budget-s", "0.5"]) == 0
    rows = pd.read_csv(out)
    fused = rows[rows["method"] == "two-pass-fused"]
    assert len(fused) == 2 * (len(ABLATION["ABLATIONS"]) + 1)               # + the empty dispatch, at each R
    assert set(rows[rows["method"] == "scatter-compute"]["radius"]) == {1}  # R has no effect: timed once
    assert (rows.loc[rows["ablation"] == "none", "vs_none"] == 1.0).all() and (rows["frame_ms"] > 0).all()


def test_an_unknown_ablation_or_method_is_one_line(tmp_path, capsys):
    for flag in (["--ablations", "none,bogus"], ["--methods", "naive-gather"]):
        assert ABLATION["main"]([str(tmp_path / "x.csv"), *flag]) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith("error: unknown") and "\n" not in err
    assert not (tmp_path / "x.csv").exists()
