"""The ``caustics`` command: render | reference | compare | sweep | report.

Every subcommand lives in the module that owns its job and exposes
``add_arguments(parser)`` and ``run(args) -> int``.  Bad input raises
:class:`caustics.errors.InputError` (or one of its subclasses); here it becomes
one line on stderr and exit status 2, with nothing written at ``--out``.
"""
from __future__ import annotations

import argparse
import importlib
import sys

from .errors import InputError

# name -> (module, one-line help)
SUBCOMMANDS = {
    "render": ("caustics.render_cli", "render a scene with a real-time method (two-pass by default)"),
    "reference": ("reference.cli", "Mitsuba 3 particle-tracing ground truth of a scene"),
    "compare": ("caustics.compare_cli", "accuracy metrics of a map against a reference, as JSON"),
    "sweep": ("experiments.cli", "run an experiment sweep (a preset name or a sweep TOML)"),
    "report": ("experiments.report.cli", "write the HTML/Markdown report of a run folder"),
}


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # argparse's own errors are bad input too: one line, exit 2
        self.exit(2, f"caustics: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="caustics", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for name, (modname, help_) in SUBCOMMANDS.items():
        try:
            mod = importlib.import_module(modname)
        except ModuleNotFoundError as e:
            if e.name and modname.startswith(e.name):
                continue  # subcommand not built yet
            raise
        sp = sub.add_parser(name, help=help_, description=help_)
        mod.add_arguments(sp)
        sp.set_defaults(_run=mod.run)
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args._run(args) or 0)
    except InputError as e:
        msg = " ".join(str(e).split())
        print(f"caustics {args.command}: error: {msg}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"caustics {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
