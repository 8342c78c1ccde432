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
    text = text.replace('"${refract[@]}"', "--refract prepass,tile")   # what the methods stage passes by default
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


@pytest.mark.gl43
@pytest.mark.parametrize("args", benchmark_lines(), ids=lambda a: a[a.index("--out") + 1].removeprefix("OUT/"))
def test_each_benchmark_line_runs(gl, tmp_path, args):
    out = tmp_path / Path(args[args.index("--out") + 1]).name
    args = [str(out) if a.startswith("OUT/") else a for a in args]
    assert not benchmark.main(args + TOY)          # an input error exits 2 (SystemExit fails the test)
    rows = pd.read_csv(out)
    assert len(rows) and set(rows["method"]) == set(args[args.index("--methods") + 1].split(","))
