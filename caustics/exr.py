"""Caustic maps as OpenEXR files with provenance (CONTRACT.md).

In memory a map is an array ``[i, j]`` with ``i`` the y index (row 0 at y = 0);
on disk it is stored as seen from above: file row ``r`` holds ``i = n-1-r``.
Header attributes are strings (JSON for structured values) so any EXR reader
shows them.  Writes are atomic: a temporary file in the same folder, renamed.
"""
from __future__ import annotations

import contextlib
import json
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import OpenEXR

from .errors import InputError


class ExrError(InputError):
    """An unreadable or malformed EXR file (bad input: exit 2)."""


@dataclass
class CausticMap:
    channels: dict[str, np.ndarray]          # name -> float array [i, j], i = y index
    attributes: dict[str, str] = field(default_factory=dict)

    @property
    def Y(self) -> np.ndarray:
        return self.channels["Y"]


def write_exr(path: str | Path, channels: dict[str, np.ndarray], attributes: dict | None = None) -> None:
    path = Path(path)
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    for k, v in (attributes or {}).items():
        header[k] = v if isinstance(v, str) else json.dumps(v, sort_keys=True)
    data = {k: np.ascontiguousarray(np.asarray(v, dtype=np.float32)[::-1, :]) for k, v in channels.items()}
    from .outputs import atomic_path
    with atomic_path(path, suffix=".exr") as tmp, OpenEXR.File(header, data) as f:
        f.write(str(tmp))


_STD_KEYS = {"channels", "compression", "dataWindow", "displayWindow", "lineOrder",
             "pixelAspectRatio", "screenWindowCenter", "screenWindowWidth", "type"}


@contextlib.contextmanager
def _quiet_native_output():
    """Silence file descriptors 1 and 2 while OpenEXR reads: on a damaged file its C
    library prints several lines to stderr and the binding a warning to stdout, which
    would break the CLI's one-line error message (and ``compare``'s JSON on stdout)."""
    for s in (sys.stdout, sys.stderr):
        try:
            s.flush()
        except (AttributeError, ValueError, OSError):
            pass
    try:
        saved = [os.dup(1), os.dup(2)]
    except OSError:
        yield
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        os.dup2(devnull, 2)
        yield
    finally:
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in saved + [devnull]:
            os.close(fd)


def read_exr(path: str | Path) -> CausticMap:
    path = Path(path)
    if not path.is_file():
        from .outputs import file_kind
        kind = file_kind(path)
        raise ExrError(f"cannot read '{path}': " + (f"it is {kind}, not a file" if kind else "no such file"))
    try:
        with _quiet_native_output(), OpenEXR.File(str(path)) as f:
            header = dict(f.header())  # a copy: OpenEXR 3.5 empties the File's header dict on close
            chans = {name: np.array(c.pixels, dtype=np.float64)[::-1, :] for name, c in f.channels().items()}
    except Exception as e:
        raise ExrError(f"cannot read '{path}': not a valid OpenEXR file ({str(e).splitlines()[0] if str(e) else type(e).__name__})")
    if "Y" not in chans:
        raise ExrError(f"'{path}' has no channel 'Y' (has {sorted(chans)})")
    for name, a in chans.items():
        if a.ndim != 2:
            raise ExrError(f"'{path}': channel '{name}' is not a single-component image")
    attrs = {k: (v if isinstance(v, str) else str(v)) for k, v in header.items() if k not in _STD_KEYS}
    return CausticMap(chans, attrs)
