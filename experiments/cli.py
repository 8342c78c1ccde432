"""``caustics sweep SPEC --out RUN_DIR``: run (or resume) an experiment sweep."""
from __future__ import annotations

from pathlib import Path

from .runner import run_sweep
from .sweep import load_sweep, preset_names


def add_arguments(p):
    p.add_argument("spec", help=f"a preset name ({', '.join(preset_names())}) or a sweep TOML file")
    p.add_argument("--out", help="run folder (default runs/<sweep name>); re-running resumes it")
    p.add_argument("--workers", type=int, default=1, help="parallel worker processes (default 1)")
    p.add_argument("--backend", default="local", choices=("local", "dask"), help="local processes or Dask distributed")
    p.add_argument("--scheduler", help="with --backend dask: a running scheduler's address (default: start a local cluster)")
    p.add_argument("--retry-failed", action="store_true", help="redo cells recorded as failed")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")


def run(args) -> int:
    sweep = load_sweep(args.spec)
    out = Path(args.out or f"runs/{sweep.name}")
    df = run_sweep(sweep, out, workers=args.workers, backend=args.backend, scheduler=args.scheduler,
                   retry_failed=args.retry_failed, progress=not args.no_progress)
    failed = int((df["status"] == "failed").sum()) if len(df) else 0
    print(f"{len(df)} cells in {out / 'results.parquet'} ({failed} failed)")
    return 0
