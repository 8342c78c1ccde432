"""What a run folder is: its layout, and reading and writing the files in it.

Layout::

    RUN/.lock                          held (flock) by the one process writing the folder
    RUN/run.json                       resolved sweep, software versions, code revision, provenance columns
    RUN/references/KEY.exr             one reference per distinct scene (cells differing only in method share it)
    RUN/references/KEY.noisefree.exr   a Mitsuba reference's noise-free check (and the compare mask)
    RUN/references/KEY.json            the reference's first build time
    RUN/cells/CELL/map.exr             the method's caustic map
    RUN/cells/CELL/row.json            the cell's finished row (written last, atomically)
    RUN/validation.json                the checks of the run's references (:mod:`experiments.validation`)
    RUN/results.parquet, .csv          one row per cell, every axis and metric a column
    RUN/flicker.csv                    one row per animated sequence (:mod:`experiments.flicker`)

A cell is finished when its ``row.json`` exists; resuming skips finished cells and
redoes the rest, so an interrupted run loses nothing.  Every file is written through
:func:`caustics.outputs.atomic_path` (a temporary ``.tmp-*`` beside it, renamed), so a
killed writer leaves the old file or the new one, and its temporaries are removed by
the next writer (:func:`remove_stale_temporaries`).  References carry the SHA-256 of
their channels (:data:`RUN_DIGEST`) and are re-verified before reuse
(:func:`reference_intact`).
"""
from __future__ import annotations

import json
import platform
import socket
import warnings
from pathlib import Path

import numpy as np

from caustics.errors import InputError
from caustics.outputs import atomic_write_text

from .rows import PROVENANCE_COLUMNS, now
from .sweep import Cell, Sweep

RUN_DIGEST = "run_data_sha256"   # header attribute: SHA-256 of the channels as stored (float32)


# --------------------------------------------------------------------------- layout
def reference_path(run_dir: Path, key: str) -> Path:
    return Path(run_dir) / "references" / f"{key}.exr"


def mask_path(run_dir: Path, key: str) -> Path:
    return Path(run_dir) / "references" / f"{key}.noisefree.exr"


def reference_info_path(run_dir: Path, key: str) -> Path:
    return reference_path(run_dir, key).with_suffix(".json")


def cell_dir(run_dir: Path, cell_id: str) -> Path:
    return Path(run_dir) / "cells" / cell_id


def map_path(run_dir: Path, cell_id: str) -> Path:
    return cell_dir(run_dir, cell_id) / "map.exr"


def row_path(run_dir: Path, cell_id: str) -> Path:
    return cell_dir(run_dir, cell_id) / "row.json"


# --------------------------------------------------------------------------- references in the folder
def channels_digest(channels: dict) -> str:
    import hashlib
    h = hashlib.sha256()
    for name in sorted(channels):
        h.update(name.encode())
        h.update(np.ascontiguousarray(np.asarray(channels[name], dtype=np.float32)).tobytes())
    return h.hexdigest()


def reference_intact(path: Path) -> bool:
    """Whether a run folder's reference can be reused: readable, finite and matching its checksum.

    A damaged one is reported (a warning), removed and so rebuilt; files written before
    checksums were recorded are trusted when they read back.
    """
    if not path.exists():
        return False
    from caustics.exr import read_exr
    from caustics.outputs import file_kind
    problem = None
    if file_kind(path) is not None:
        problem = f"it is {file_kind(path)}"
    else:
        try:
            cm = read_exr(path)
            digest = cm.attributes.get(RUN_DIGEST)
            if not all(np.all(np.isfinite(a)) for a in cm.channels.values()):
                problem = "non-finite values"
            elif digest is not None and digest != channels_digest(cm.channels):
                problem = "its data does not match its checksum"
        except Exception as e:
            problem = " ".join(str(e).split()) or type(e).__name__
    if problem is None:
        return True
    warnings.warn(f"damaged run file {path} ({problem}) is rebuilt")
    if path.is_dir():
        raise InputError(f"run folder file '{path}' is a folder; remove it")
    path.unlink(missing_ok=True)
    return False


def remove_stale_temporaries(run_dir: Path) -> None:
    """Temporary files of writers that died (only the lock holder writes, so any left are theirs)."""
    for folder in [run_dir, run_dir / "references", *(run_dir / "cells").glob("*")]:
        if folder.is_dir():
            for p in folder.glob(".tmp-*"):
                if p.is_file():
                    p.unlink(missing_ok=True)


# --------------------------------------------------------------------------- run.json
def software_versions() -> dict:
    import importlib.metadata as md
    out = {"python": platform.python_version()}
    for pkg in ("caustics-harness", "mitsuba", "drjit", "moderngl", "numpy", "scikit-image", "colour-science",
                "OpenEXR", "dask", "distributed"):
        try:
            out[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            pass
    return out


def previous_run(run_dir: Path, sweep: Sweep) -> dict:
    """The run folder's run.json ({} for a new folder); a folder of another sweep is InputError."""
    path = run_dir / "run.json"
    prev = {}
    if not path.exists():
        from caustics.outputs import RunLock
        other = sorted(p.name for p in run_dir.iterdir() if p.name != RunLock.NAME)
        if other:
            raise InputError(f"--out '{run_dir}': a non-empty folder that is not a run folder (holds "
                             f"'{other[0]}'{' and more' if len(other) > 1 else ''}); choose another")
    else:
        try:
            prev = json.loads(path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError, OSError):
            prev = {}
    if not isinstance(prev, dict):
        prev = {}
    if prev and prev.get("sweep") != json.loads(json.dumps(sweep.to_dict(), default=str)):
        raise InputError(f"run folder '{run_dir}' holds a different sweep; choose another --out")
    return prev


def write_run_json(run_dir: Path, sweep: Sweep, cells: list[Cell], backend: str, workers: int) -> None:
    from caustics.provenance import code_revision
    path = run_dir / "run.json"
    prev = previous_run(run_dir, sweep)
    # A resumed run keeps the revisions it ran under, each from when it took over (cells carry their
    # start times), so cells finished before a resume are not credited to the code that resumed them.
    history = prev.get("code_revisions") or ([{"revision": prev["code_revision"], "from": prev.get("started")}]
                                              if prev.get("code_revision") else [])
    rev, started = code_revision(), prev.get("started", now())
    if not history or history[-1]["revision"] != rev:
        history = history + [{"revision": rev, "from": now() if history else started}]
    info = {"sweep": sweep.to_dict(), "source": sweep.source, "cells": [c.cell_id for c in cells],
            "axes_order": list(sweep.axes), "software": software_versions(),
            "code_revision": " -> ".join(h["revision"] for h in history), "code_revisions": history,
            "host": socket.gethostname(), "platform": platform.platform(), "backend": backend, "workers": workers,
            "provenance_columns": PROVENANCE_COLUMNS,
            "started": started, "resumed": prev.get("resumed", []) + ([now()] if prev else [])}
    atomic_write_text(path, json.dumps(info, indent=2, sort_keys=True, default=str))


def add_to_run_json(run_dir: Path, entries: dict) -> None:
    """Merge ``entries`` into run.json (e.g. the devices the cells ran on)."""
    path = run_dir / "run.json"
    info = json.loads(path.read_text())
    info.update(entries)
    atomic_write_text(path, json.dumps(info, indent=2, sort_keys=True, default=str))


# --------------------------------------------------------------------------- rows
def read_row(run_dir: Path, cell_id: str) -> dict | None:
    """A cell's finished row; None where there is none, ``ValueError`` where it cannot be read."""
    p = row_path(run_dir, cell_id)
    if not p.exists():
        return None
    try:
        return json.loads(p.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise ValueError(f"damaged row {p}") from e


def finished_rows(run_dir: Path, cells: list[Cell], retry_failed: bool) -> dict:
    """Rows of cells already done (unreadable rows count as not done and are redone)."""
    done = {}
    for c in cells:
        try:
            row = read_row(run_dir, c.cell_id)
        except ValueError as e:
            warnings.warn(f"{e} is redone")
            continue
        if row is None or (row.get("status") == "failed" and retry_failed):
            continue
        done[c.cell_id] = row
    return done


def rows_of(run_dir: Path, cells: list[Cell]) -> list[dict]:
    """The readable rows of ``cells``, in cell order."""
    rows = []
    for c in cells:
        try:
            row = read_row(run_dir, c.cell_id)
        except ValueError:
            continue
        if row is not None:
            rows.append(row)
    return rows
