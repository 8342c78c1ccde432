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
    p.add_argument("--scheduler-timeout", type=float, default=60.0, metavar="S",
                   help="with --scheduler: seconds to wait for it to answer (default 60)")
    p.add_argument("--retry-failed", action="store_true", help="redo cells recorded as failed")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")


def run(args) -> int:
    from caustics.errors import InputError
    from caustics.outputs import check_output_dir
    from .engines import check_run_options

    check_run_options(args.workers, args.backend, args.scheduler)
    if not (args.scheduler_timeout > 0 and args.scheduler_timeout < 1e6):
        raise InputError(f"--scheduler-timeout: must be a positive number of seconds, got {args.scheduler_timeout}")
    if args.out is not None:
        check_output_dir(args.out, [("sweep file", args.spec)])
    sweep = load_sweep(args.spec)
    out = Path(args.out or Path("runs") / sweep.name)
    df = run_sweep(sweep, out, workers=args.workers, backend=args.backend, scheduler=args.scheduler,
                   retry_failed=args.retry_failed, progress=not args.no_progress,
                   scheduler_timeout=args.scheduler_timeout)
    failed = int((df["status"] == "failed").sum()) if len(df) else 0
    print(f"{len(df)} cells in {out / 'results.parquet'} ({failed} failed)")
    return 0
