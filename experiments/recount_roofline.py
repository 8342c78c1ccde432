"""Recompute the arithmetic roofline of committed benchmark files after a change to the slot counts.

``python -m experiments.recount_roofline FILE.csv ...`` rewrites, in each file and only in the rows whose
``flops`` the benchmark's table (:func:`experiments.benchmark.arithmetic_slots`) now counts differently, the
columns that follow from it: ``flops``, ``roofline_ms``, ``x_roofline``, ``roofline_bytes_ms``,
``roofline_flops_ms``, ``roofline_limit``, ``floor_ms`` and ``x_floor``, with the same functions the benchmark
writes them with, from what the row measured (``frame_ms``, ``bytes_min``, ``bandwidth_gbs``, ``fma_gflops``,
``passes``, ``roofline_dispatch_ms``).  Every other column and row is left byte for byte as it was.  A
roofline is the method's need, not one revision's code, so a cheaper count applies to every file alike:
an older shader measured against it is further from its roofline than its file said.

Files without these columns are left alone (named); an unreadable file or a row that lacks what its
recount needs is a one-line error and exit status 2, with no file rewritten.
"""
from __future__ import annotations

import argparse
import csv
import io
import math
import os
import sys
from pathlib import Path

from caustics.errors import InputError
from experiments import benchmark as bench

NEEDS = ("method", "resolution", "radius", "frame_ms", "bytes_min", "flops", "bandwidth_gbs", "fma_gflops")
FLOOR_NEEDS = ("passes", "roofline_dispatch_ms")     # the dispatch floor's inputs, where the file has floor_ms


def number(row: dict, key: str, where: str) -> float:
    try:
        v = float(row[key])
    except (KeyError, TypeError, ValueError):
        raise InputError(f"{where}: column {key} is '{row.get(key)}', not a number") from None
    if not math.isfinite(v):
        raise InputError(f"{where}: column {key} is {row[key]}")
    return v


def recounted_flops(row: dict, where: str) -> float:
    form, slabs = bench.config_form(row.get("method_config", ""))
    grid = int(number(row, "mesh_grid", where)) if row.get("mesh_grid") else 4
    try:
        return 2.0 * bench.arithmetic_slots(row["method"], int(number(row, "resolution", where)),
                                            int(number(row, "radius", where)), mesh_grid=grid, slabs=slabs, form=form)
    except (KeyError, ValueError) as e:
        raise InputError(f"{where}: {e.args[0]}") from None


def recount_rows(fields: list[str], rows: list[dict], name: str) -> int:
    """Recount ``rows`` in place; returns how many changed."""
    changed = 0
    floor = "floor_ms" in fields
    if floor and not set(FLOOR_NEEDS) <= set(fields):
        raise InputError(f"{name}: has floor_ms but not {' and '.join(c for c in FLOOR_NEEDS if c not in fields)}")
    for i, row in enumerate(rows):
        where = f"{name} row {i + 1}"
        if None in row:
            raise InputError(f"{where}: more fields than the header's {len(fields)}")
        if row.get("status", "ok") != "ok" or not row.get("fma_gflops"):
            continue                       # a refused row, or one timed without the roofline kernels
        flops = recounted_flops(row, where)
        if math.isclose(flops, number(row, "flops", where), rel_tol=1e-9):
            continue
        cols = {"flops": flops}
        frame = number(row, "frame_ms", where)
        rl = bench.roofline_columns(frame, number(row, "bytes_min", where), flops, number(row, "bandwidth_gbs", where),
                                    number(row, "fma_gflops", where),
                                    int(number(row, "passes", where)) if floor else 1,
                                    number(row, "roofline_dispatch_ms", where) if floor else 0.0)
        cols.update({k: v for k, v in rl.items() if k in fields})
        for k, v in cols.items():
            if k in fields:
                row[k] = repr(v) if isinstance(v, float) else str(v)
        changed += 1
    return changed


def recount_file(path: Path) -> tuple[str, int] | None:
    """The file's new text and rows changed, or None where it has no roofline columns.  The text keeps the file's
    line ending (the benchmark's csv writer ends lines with \\r\\n; pandas with \\n)."""
    try:
        with open(path, newline="", encoding="utf-8") as f:
            text = f.read()
        reader = csv.DictReader(io.StringIO(text, newline=""))
        fields = list(reader.fieldnames or [])
        rows = list(reader)
    except (OSError, UnicodeDecodeError, csv.Error) as e:
        raise InputError(f"{path}: cannot read it as CSV ({e})") from None
    if not set(NEEDS) <= set(fields):
        return None
    changed = recount_rows(fields, rows, str(path))
    out = io.StringIO(newline="")
    writer = csv.DictWriter(out, fieldnames=fields, lineterminator="\r\n" if "\r\n" in text else "\n")
    writer.writeheader()
    writer.writerows(rows)
    return out.getvalue(), changed


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.recount_roofline", description=__doc__.split("\n\n")[0])
    ap.add_argument("files", nargs="+", type=Path)
    ap.add_argument("--check", action="store_true", help="change nothing; exit 1 where a file would change")
    args = ap.parse_args(argv)
    try:
        results = [(p, recount_file(p)) for p in args.files]     # every file read before any is written
    except InputError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    stale = 0
    for path, result in results:
        if result is None:
            print(f"{path}: no roofline columns, left alone")
            continue
        text, changed = result
        print(f"{path}: {changed} row(s) {'to recount' if args.check else 'recounted'}")
        if not changed:
            continue
        stale += 1
        if not args.check:
            tmp = path.with_name(path.name + ".recount.tmp")
            try:
                with open(tmp, "w", newline="", encoding="utf-8") as f:
                    f.write(text)
                os.replace(tmp, path)                             # whole or not at all
            except OSError as e:
                tmp.unlink(missing_ok=True)
                print(f"error: {path}: cannot write it ({e})", file=sys.stderr)
                return 2
    return 1 if args.check and stale else 0


if __name__ == "__main__":
    sys.exit(main())
