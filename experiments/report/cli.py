"""``caustics report RUN_DIR [--out DIR]``: write a run folder's report and print the path of its index.html."""
from __future__ import annotations


def add_arguments(p):
    p.add_argument("run_dir", help="a run folder written by 'caustics sweep' (holds run.json)")
    p.add_argument("--out", help="report folder (default reports/<run folder name>); a previous report there "
                                 "is replaced")


def run(args) -> int:
    from pathlib import Path
    from caustics.outputs import check_output_dir
    from . import build_report
    check_output_dir(args.out if args.out is not None else Path("reports"), [("run folder", args.run_dir)],
                     replaced_whole=args.out is not None)
    index = build_report(args.run_dir, args.out)
    print(index)
    return 0
