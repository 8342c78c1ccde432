"""The ``caustics`` command: render | reference | compare | sweep | report.

Every subcommand lives in the module that owns its job and exposes
``add_arguments(parser)`` and ``run(args) -> int``.  Bad input raises
:class:`caustics.errors.InputError` (or one of its subclasses); :func:`main` is
the one place that turns it into one line on stderr and exit status 2 (each
subcommand checks its outputs with :mod:`caustics.outputs` before any work, so
nothing is written at ``--out``), and every other ending into its own status.
"""
from __future__ import annotations

import argparse
import importlib
import os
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


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def save_traceback(command: str) -> str:
    """Write the current exception's traceback to a file under $TMPDIR; returns its path (or why not)."""
    import tempfile
    import traceback
    try:
        fd, path = tempfile.mkstemp(prefix=f"caustics-{command}-", suffix=".traceback.txt")
        with os.fdopen(fd, "w") as f:
            f.write(f"caustics {' '.join(sys.argv[1:])}\n\n")
            f.write(traceback.format_exc())
        return path
    except OSError as e:
        return f"not saved: {e.strerror or e}"


def _quiet_stdout() -> None:
    """After a closed pipe (``| head``), point stdout at /dev/null so the interpreter's final flush is silent."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError, AttributeError):
        pass


def _one_line_warnings(command: str):
    """Warnings (a damaged cache entry is rebuilt, ...) as one line each, not Python's two."""
    def show(message, category, filename, lineno, file=None, line=None):
        kind = "warning" if issubclass(category, UserWarning) else category.__name__
        try:
            print(f"caustics {command}: {kind}: {_one_line(message)}", file=file or sys.stderr)
        except (OSError, ValueError):
            pass
    return show


def main(argv=None) -> int:
    """Run one subcommand; every way it can end becomes an exit status and at most one line on stderr.

    0 done; 2 bad input (InputError: the message names the problem, nothing is written
    at --out); 130 interrupted (Ctrl-C); 141 stdout closed early (``| head``: quiet);
    1 an internal error: one line with the exception and the path of the saved
    traceback (``CAUSTICS_DEBUG=1`` re-raises it instead).
    """
    import warnings
    command = "?"
    old_show = warnings.showwarning
    try:
        parser = build_parser()
        try:
            args, extra = parser.parse_known_args(argv)
            if extra and not getattr(args, "_takes_method_options", False):
                parser.error(f"unrecognized arguments: {' '.join(extra)}")
        except SystemExit as e:  # --help, or argparse's own one-line error (status 2)
            return e.code if isinstance(e.code, int) else (0 if e.code is None else 2)
        args._extra = extra   # flags of a method named by package.module:Class, parsed once it is imported
        command = args.command
        warnings.showwarning = _one_line_warnings(command)
        status = int(args._run(args) or 0)
        sys.stdout.flush()  # a closed pipe shows here, inside the handlers, not at the interpreter's exit
        return status
    except InputError as e:
        print(f"caustics {command}: error: {_one_line(e)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"caustics {command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        _quiet_stdout()
        return 141
    except Exception as e:
        if os.environ.get("CAUSTICS_DEBUG"):
            raise
        where = save_traceback(command)
        what = "out of memory" if isinstance(e, MemoryError) else f"{type(e).__name__}: {_one_line(e)}"
        print(f"caustics {command}: internal error: {what[:400]} (traceback: {where})", file=sys.stderr)
        return 1
    finally:
        warnings.showwarning = old_show


if __name__ == "__main__":
    sys.exit(main())
