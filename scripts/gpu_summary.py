"""What a GPU run (scripts/gpu_run.sh) says, in the terms #17 decides by, printed as tables.

Reads the files one run brought back (a folder, or the ``bench.tgz`` the recipe packs them into):
``maps-check-gpu.json`` (every compute method's map against what it must equal), ``fused-forms-gpu.csv``
(each fused form beside two-pass-compute), ``methods-gpu.csv`` (every method beside its roofline and
dispatch floor), any other benchmark CSV, and ``ablation-gpu.csv`` (scripts/gpu_fused_ablation.py: each
method's frame with one cost taken out at a time, as a share of the whole), and ``shader-asm-gpu.csv``
(scripts/gpu_shader_asm.py: each compute shader's compiled instructions by kind).  For each it prints

* the map check: passed or not, the worst error per method;
* the clocks: the lowest SM clock at the start and end of any cell (a cell at idle clocks has
  milliseconds that do not stand; its paired ratios do);
* frame ms, ``x_roofline`` and ``x_floor`` per variant (method and what it chose) at every size and R,
  and per cell the fastest variant of each method (what its default should be);
* the goals: two-pass-fused at 1024^2, R = 7 against 0.04 ms, and its ``x_floor`` against 2 over
  512^2-4096^2, R = 3-31; which methods are within 3x of their roofline or floor.

Usage: python scripts/gpu_summary.py RUN_FOLDER_OR_TGZ
"""
from __future__ import annotations

import json
import sys
import tarfile
import tempfile
from pathlib import Path

import pandas as pd

from experiments.report.figures import benchmark_variant

FUSED_GOAL_MS = 0.04          # #17: two-pass-fused at 1024^2, R = 7 on an H100
FLOOR_GOAL = 2.0              # #17: within 2x of its roofline (read as x_floor where dispatches bound it)
PEER_GOAL = 3.0               # #17: the other methods within 3x where possible


# The options a row or a map-check case names beyond its method (each a benchmark column by its name).
OPTION_COLUMNS = ("form", "accumulator", "refract", "stage_heights", "height_reads", "region")


def variant_of(row) -> str:
    v = benchmark_variant(row["method"], row.get("mesh_grid"), row.get("method_config"))
    opts = [f"{c}={row[c]}" for c in (*OPTION_COLUMNS, "tile")
            if c in row and pd.notna(row[c]) and row[c] not in ("auto",)]
    return v if not opts or v != row["method"] else f"{v} [{' '.join(opts)}]"


def load(folder: Path) -> tuple[dict, dict[str, pd.DataFrame]]:
    checks, tables = {}, {}
    for f in sorted(folder.rglob("*")):
        if f.suffix == ".json" and "check" in f.name:
            checks[f.name] = json.loads(f.read_text())
        elif f.suffix == ".csv":
            t = pd.read_csv(f)
            if {"method", "resolution", "radius", "frame_ms"} <= set(t.columns) or {"variant", "instructions"} <= set(t.columns):
                tables[f.name] = t         # a benchmark, ablation or shader-assembly table
        elif f.name.endswith(".tgz"):
            inner = Path(tempfile.mkdtemp()) / f.stem
            with tarfile.open(f) as tar:
                tar.extractall(inner, filter="data")
            c, t = load(inner)
            checks.update(c)
            tables.update({f"{f.stem}/{k}": v for k, v in t.items()})
    return checks, tables


def print_check(name: str, doc: dict) -> None:
    cases = doc.get("cases", [])
    print(f"## {name}: {'passed' if doc.get('passed') else 'FAILED'} (tolerance {doc.get('tolerance')}, "
          f"{doc.get('refused', 0)} refused) on {doc.get('renderer', {}).get('renderer', '?')}")
    worst: dict[str, float] = {}
    for c in cases:
        if "max_err_over_max" in c:
            key = " ".join(str(c[k]) for k in ("method", *OPTION_COLUMNS) if k in c)
            worst[key] = max(worst.get(key, 0.0), c["max_err_over_max"])
    for k, v in worst.items():
        print(f"  {k:55s} worst {v:.2e}{'  OVER' if v > doc.get('tolerance', 1e-5) else ''}")
    for c in cases:
        if "refused" in c:
            print(f"  refused: {c.get('method', '')} {c.get('resolution')}^2 R={c.get('radius')}: {c['refused'][:100]}")


def print_table(name: str, t: pd.DataFrame) -> None:
    t = t[t["status"] == "ok"].copy() if "status" in t.columns else t.copy()
    if not len(t):
        print(f"## {name}: no finished rows")
        return
    t["variant"] = [variant_of(r) for _, r in t.iterrows()]
    rend = t["renderer"].iloc[0] if "renderer" in t.columns else "?"
    print(f"## {name} ({rend}, {len(t)} rows)")
    clocks = [c for c in ("gpu_sm_mhz_start", "gpu_sm_mhz_end") if c in t.columns]
    if clocks:
        low = t[clocks].min()
        print("  lowest SM clock: " + ", ".join(f"{c} {v:.0f} MHz" for c, v in low.items())
              + (f" (boost {t['gpu_max_sm_mhz_start'].max():.0f})" if "gpu_max_sm_mhz_start" in t.columns else ""))
    for col in ("frame_ms", "x_roofline", "x_floor", "vs_two_pass_compute"):
        if col in t.columns and t[col].notna().any():
            p = t.pivot_table(index="variant", columns=["resolution", "radius"], values=col, aggfunc="median")
            print(f"  {col}:")
            print("    " + p.to_string(float_format=lambda v: f"{v:.4g}").replace("\n", "\n    "))
    fastest = t.loc[t.groupby(["method", "resolution", "radius"])["frame_ms"].idxmin()]
    several = t.groupby(["method", "resolution", "radius"])["variant"].nunique()
    for (m, res, r), k in several.items():
        if k > 1:
            best = fastest[(fastest["method"] == m) & (fastest["resolution"] == res) & (fastest["radius"] == r)]
            print(f"  fastest {m} at {res}^2 R={r}: {best['variant'].iloc[0]} ({best['frame_ms'].iloc[0]:.4g} ms)")
    fused = t[(t["method"] == "two-pass-fused") & (t["resolution"] == 1024) & (t["radius"] == 7)]
    if len(fused):
        best = fused["frame_ms"].min()
        print(f"  goal: two-pass-fused at 1024^2, R = 7: {best:.4g} ms (goal <= {FUSED_GOAL_MS}): "
              f"{'met' if best <= FUSED_GOAL_MS else 'NOT met'}")
    if "x_floor" in t.columns:
        f = t[(t["method"] == "two-pass-fused") & t["resolution"].between(512, 4096) & t["radius"].between(3, 31)]
        if len(f):
            per_cell = f.groupby(["resolution", "radius"])["x_floor"].min()
            over = per_cell[per_cell > FLOOR_GOAL]
            print(f"  goal: two-pass-fused x_floor <= {FLOOR_GOAL} (its best variant per cell): "
                  f"{len(per_cell) - len(over)} of {len(per_cell)} cells"
                  + ("" if not len(over) else "; over in " + ", ".join(f"{a}^2 R={b} ({v:.2f})" for (a, b), v in over.items())))
        near = t.groupby("variant")[["x_roofline", "x_floor"]].min()
        print(f"  within {PEER_GOAL}x somewhere (min x_roofline / x_floor over cells):")
        for v, r in near.iterrows():
            mark = "yes" if min(r["x_roofline"], r["x_floor"]) <= PEER_GOAL else "no"
            print(f"    {v:55s} {r['x_roofline']:8.3g} {r['x_floor']:8.3g}  {mark}")


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 1:
        print(__doc__.strip().splitlines()[-1], file=sys.stderr)
        return 2
    src = Path(argv[0])
    if not src.exists():
        print(f"gpu_summary: {src} does not exist", file=sys.stderr)
        return 2
    if src.is_file():
        folder = Path(tempfile.mkdtemp())
        try:
            with tarfile.open(src) as tar:
                tar.extractall(folder, filter="data")
        except tarfile.TarError as e:
            print(f"gpu_summary: {src} is not a tar archive ({e})", file=sys.stderr)
            return 2
    else:
        folder = src
    checks, tables = load(folder)
    if not checks and not tables:
        print(f"gpu_summary: no map check or benchmark CSV under {src}", file=sys.stderr)
        return 2
    for name, doc in checks.items():
        print_check(name, doc)
    for name, t in tables.items():
        if "instructions" in t.columns:
            print_assembly(name, t)
        else:
            (print_ablation if "ablation" in t.columns else print_table)(name, t)
    return 0


def print_assembly(name: str, t: pd.DataFrame) -> None:
    """Each variant's compute shaders: instructions by kind where the binary carried assembly text."""
    renderer = t["renderer"].iloc[0] if "renderer" in t.columns else "?"
    print(f"## {name} ({renderer}): static instructions by kind (scripts/gpu_shader_asm.py)")
    if not t["assembly"].any():
        print("  no assembly text in this driver's binaries (sizes only)")
    cols = ["variant", "radius", "shader", "binary_bytes", "instructions", "fp32", "int", "convert", "texture",
            "atomic", "memory", "control", "other"]
    with pd.option_context("display.width", 200, "display.max_columns", 20):
        print("  " + t[[c for c in cols if c in t.columns]].to_string(index=False).replace("\n", "\n  "))


def print_ablation(name: str, t: pd.DataFrame) -> None:
    """Each method's frame ms with nothing taken out, and each ablation's time as a share of it."""
    renderer = t["renderer"].iloc[0] if "renderer" in t.columns else "?"
    print(f"## {name} ({renderer}, {len(t)} rows): frame ms with nothing taken out ('none'), each ablation "
          "as a share of it")
    t = t.assign(config=t["config"].fillna("") if "config" in t.columns else "")
    for method, g in t.groupby("method", sort=False):
        shares = g.pivot_table(index=["resolution", "radius", "config"], columns="ablation", values="vs_none")
        shares["none ms"] = g[g["ablation"] == "none"].set_index(["resolution", "radius", "config"])["frame_ms"]
        with pd.option_context("display.width", 200, "display.max_columns", 20):
            print(f"  {method}:")
            print("    " + shares.round(4).to_string().replace("\n", "\n    "))


if __name__ == "__main__":
    sys.exit(main())
