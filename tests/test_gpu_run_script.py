"""scripts/gpu_run.sh's benchmark command lines, run here at a toy size: a flag typo, an option no method
has, or an option combination that leaves a value unused would otherwise be found only on the device,
whose time is scarce (a session may get one call).  Each line runs as written, with its sizes, radii and
frame counts overridden by later flags (argparse keeps the last), into a temporary folder."""
from __future__ import annotations

import re
import shlex
from pathlib import Path

import pandas as pd
import pytest

from experiments import benchmark

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "gpu_run.sh"
TOY = ["--resolutions", "32", "--radii", "1", "--min-frames", "2", "--max-frames", "2", "--budget-s", "0.5", "--no-bound"]


def benchmark_lines() -> list[list[str]]:
    """Each ``python3 -m experiments.benchmark`` call of the script, its shell defaults (``${X:-d}``) and
    function arguments resolved as the script's stages use them, as argument lists."""
    text = SCRIPT.read_text()
    # The methods stage's options as its default method list adds them (every opts+=(...) line applies to it).
    text = text.replace('"${opts[@]}"', " ".join(re.findall(r"opts\+=\(([^)]*)\)", text)))
    text = text.replace('"$methods"', '"${METHODS:-' + re.search(r'local methods="\$\{METHODS:-([^}]*)\}"', text)[1] + '}"')
    text = text.replace('"$1"', "5")                                   # forms_benchmark's budget argument
    text = re.sub(r"\$\{[A-Z_]+:-([^}]*)\}", r"\1", text)
    lines = [ln.split("python3 -m experiments.benchmark", 1)[1] for ln in text.splitlines()
             if "python3 -m experiments.benchmark" in ln and not ln.lstrip().startswith("#")]
    return [shlex.split(ln.replace("$OUT/", "OUT/")) for ln in lines]


def test_the_script_has_its_benchmark_stages():
    lines = benchmark_lines()
    outs = [a[a.index("--out") + 1] for a in lines]
    assert {"OUT/methods-gpu.csv", "OUT/fused-forms-gpu.csv", "OUT/mesh-warp-options-gpu.csv"} <= set(outs)
    methods = next(a for a in lines if "OUT/methods-gpu.csv" in a)
    from caustics.methods import REGISTRY
    assert set(methods[methods.index("--methods") + 1].split(",")) == set(REGISTRY)   # every method timed


def test_the_bench_stage_falls_through_fused_methods_meshwarp():
    """``bench`` runs fused, methods and meshwarp by falling through the case arms (``;&``): each arm of
    the chain must end in the fall-through and the next arm be the next stage, or a stage put between
    them (as ``ablate`` once was) silently drops the rest."""
    text = SCRIPT.read_text()
    arms = re.findall(r"^    ([a-z|]+)\)\n(.*?)^      (;;|;&)$", text, flags=re.M | re.S)
    order = [label for label, _, _ in arms]
    i = order.index("fused|bench")
    assert order[i:i + 3] == ["fused|bench", "methods", "meshwarp"], order
    assert [end for _, _, end in arms[i:i + 3]] == [";&", ";&", ";;"]


@pytest.mark.gl43
@pytest.mark.parametrize("args", benchmark_lines(), ids=lambda a: a[a.index("--out") + 1].removeprefix("OUT/"))
def test_each_benchmark_line_runs(gl, tmp_path, args):
    out = tmp_path / Path(args[args.index("--out") + 1]).name
    args = [str(out) if a.startswith("OUT/") else a for a in args]
    assert not benchmark.main(args + TOY)          # an input error exits 2 (SystemExit fails the test)
    rows = pd.read_csv(out)
    assert len(rows) and set(rows["method"]) == set(args[args.index("--methods") + 1].split(","))


def test_gpu_summary_reads_a_run_and_judges_the_goals(tmp_path, capsys):
    """scripts/gpu_summary.py on a packed run: the map check's verdict and worst error, the fastest variant per
    cell, the 0.04 ms goal and x_floor <= 2 judged from the numbers, and a one-line exit 2 on a bad input."""
    import json
    import runpy
    import tarfile
    summary = runpy.run_path(str(SCRIPT.with_name("gpu_summary.py")))["main"]
    run = tmp_path / "run"
    run.mkdir()
    (run / "maps-check-gpu.json").write_text(json.dumps({
        "renderer": {"renderer": "NVIDIA H100"}, "tolerance": 1e-5, "passed": False, "refused": 0,
        "cases": [{"method": "scatter-compute", "resolution": 256, "radius": 7, "max_err_over_max": 3e-5}]}))
    rows = [{"method": "two-pass-fused", "resolution": 1024, "radius": 7, "status": "ok", "frame_ms": ms,
             "x_roofline": 4.0 * ms / 0.035, "x_floor": xf, "method_config": f"tile {cfg}", "renderer": "NVIDIA H100"}
            for cfg, ms, xf in (("scatter 64x32", 0.035, 1.8), ("texel 32x8 global", 0.05, 2.6))]
    pd.DataFrame(rows).to_csv(run / "fused-forms-gpu.csv", index=False)
    # An ablation table (scripts/gpu_fused_ablation.py) is printed as shares, never judged as a benchmark:
    # its empty-dispatch row of 0.005 ms would otherwise "meet" the 0.04 ms goal.
    pd.DataFrame([{"method": "two-pass-fused", "resolution": 1024, "radius": 7, "config": "tile scatter 64x32",
                   "ablation": a, "frame_ms": ms, "vs_none": ms / 0.035, "renderer": "NVIDIA H100"}
                  for a, ms in (("none", 0.035), ("atomics", 0.0315), ("dispatch", 0.005))]).to_csv(
        run / "ablation-gpu.csv", index=False)
    # A shader-assembly table (scripts/gpu_shader_asm.py) has no frame_ms: printed by kind, not judged.
    pd.DataFrame([{"variant": "scatter fetch", "method": "two-pass-fused", "radius": 3, "shader": "fused_cs",
                   "binary_bytes": 9000, "assembly": True, "instructions": 321, "fp32": 123, "int": 77,
                   "renderer": "NVIDIA H100"}]).to_csv(run / "shader-asm-gpu.csv", index=False)
    with tarfile.open(tmp_path / "bench.tgz", "w:gz") as tar:
        tar.add(run, arcname=".")
    assert summary([str(tmp_path / "bench.tgz")]) == 0
    out = capsys.readouterr().out
    assert "maps-check-gpu.json: FAILED" in out and "scatter-compute" in out and "3.00e-05  OVER" in out
    assert "fastest two-pass-fused at 1024^2 R=7: two-pass-fused scatter (0.035 ms)" in out
    assert "R = 7: 0.035 ms (goal <= 0.04): met" in out and "1 of 1 cells" in out
    ablation = out[out.index("## ablation-gpu.csv"):].split("\n## ")[0]
    assert "0.9" in ablation and "0.035" in ablation and "goal" not in ablation
    asm = out[out.index("## shader-asm-gpu.csv"):].split("\n## ")[0]
    assert "scatter fetch" in asm and "321" in asm and "123" in asm and "goal" not in asm
    assert summary([str(tmp_path / "missing")]) == 2
    (tmp_path / "bad.tgz").write_text("not a tar")
    assert summary([str(tmp_path / "bad.tgz")]) == 2
    assert "is not a tar archive" in capsys.readouterr().err
