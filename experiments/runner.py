"""Run a sweep into a run folder, resumably, locally or on Dask: the order of the work.

:func:`run_sweep` refuses everything that can be refused before it writes anything
(the engine's options, the environment, the folder: another sweep's, or held by
another writer; the engine's start), then, holding the folder's lock:

1. removes the temporaries of writers that died and writes ``run.json``;
2. builds the references that cells still to run need, one per distinct scene, so
   cells that share one never race to build it (and rebuilds any damaged one);
3. runs the cells not finished yet (a failed cell is recorded and the sweep goes
   on; ``retry_failed`` redoes them);
4. validates the references (``validation.json``) and writes the tables
   (``results.parquet`` / ``.csv``, ``flicker.csv``) and the devices used.

What a row holds is :mod:`experiments.rows`; the folder's layout
:mod:`experiments.run_folder`; a cell's work :mod:`experiments.cell`; the engines
that run it :mod:`experiments.engines`.
"""
from __future__ import annotations

import json
import warnings
from pathlib import Path

import pandas as pd
from tqdm import tqdm

from caustics.outputs import atomic_path, atomic_write_text

from .cell import build_reference_job, run_cell_job
from .engines import check_run_options, make_engine
from .flicker import flicker_table
from .rows import uniform_object_columns
from .run_folder import (add_to_run_json, finished_rows, mask_path, previous_run, reference_intact, reference_path,
                         remove_stale_temporaries, rows_of, write_run_json)
from .sweep import Cell, Sweep
from .validation import reference_status, write_validation


def check_environment(sweep: Sweep) -> None:
    """Environment overrides the cells would hand to EGL and Dr.Jit, checked once before any cell."""
    from caustics.gl import egl_device_from_env
    egl_device_from_env()
    if sweep.reference.estimator != "stratified":
        from reference.cache import check_cache_dir
        from reference.variants import check_libllvm_env
        check_libllvm_env()
        with warnings.catch_warnings():  # a read-only cache is the reference's own warning
            warnings.simplefilter("ignore")
            check_cache_dir()


def references_to_build(run_dir: Path, sweep: Sweep, cells: list[Cell], todo: list[Cell]) -> list[Cell]:
    """One cell per distinct reference that a cell still to run needs, or that a finished cell's
    reference needs rebuilt (missing or damaged: a resumed run re-verifies what it reuses)."""
    todo_ids = {c.cell_id for c in todo}
    jobs, seen = [], set()
    for c in cells:
        k = c.reference_key(sweep.reference)
        if k in seen:
            continue
        needed = c.cell_id in todo_ids
        if not needed:
            files = [reference_path(run_dir, k)]
            if sweep.reference.estimator != "stratified":
                files.append(mask_path(run_dir, k))
            needed = not all(reference_intact(f) for f in files)
        if needed:
            seen.add(k)
            jobs.append(c)
    # Keep the references of cells still to run first, in cell order.
    return sorted(jobs, key=lambda c: c.cell_id not in todo_ids)


def run_sweep(sweep: Sweep, run_dir: str | Path, workers: int = 1, backend: str = "local",
              scheduler: str | None = None, retry_failed: bool = False, progress: bool = True,
              validate: bool = True, scheduler_timeout: float = 60.0) -> pd.DataFrame:
    """Run (or resume) ``sweep`` into ``run_dir``, holding the folder's lock throughout.

    Everything that can be refused is refused before anything is written: the engine
    options, the environment, the folder itself (another sweep's, or held by another
    writer) and the engine's start (an unreachable scheduler).  A folder this call
    created is removed again when that happens.
    """
    from caustics.outputs import RunLock, check_output_dir
    check_run_options(workers, backend, scheduler)
    run_dir = Path(run_dir)
    check_output_dir(run_dir, [("sweep file", sweep.source or None)])
    cells = sweep.expand()
    check_environment(sweep)
    created = not run_dir.exists()
    new_dirs = []  # folders this call creates, deepest first (removed again if it is refused)
    p = run_dir.absolute()
    while not p.exists():
        new_dirs.append(p)
        p = p.parent
    if not created:
        previous_run(run_dir, sweep)  # refused before even the lock file is made
    lock = RunLock(run_dir)
    had_lock_file = lock.path.exists()
    run_dir.mkdir(parents=True, exist_ok=True)
    engine = None
    try:
        lock.acquire()
        previous_run(run_dir, sweep)  # again, now that no one else can change it
        engine = make_engine(backend, workers, scheduler, scheduler_timeout)
    except BaseException:
        if engine is not None:
            engine.close()
        held = lock.fd is not None
        lock.release()
        if held and not had_lock_file:  # nothing of this run may stay behind: only the lock file was made
            lock.path.unlink(missing_ok=True)
        for d in new_dirs:
            try:
                d.rmdir()
            except OSError:
                break
        raise
    try:
        remove_stale_temporaries(run_dir)
        write_run_json(run_dir, sweep, cells, backend, workers)
        done = finished_rows(run_dir, cells, retry_failed)
        todo = [c for c in cells if c.cell_id not in done]
        sweep_dict = sweep.to_dict()
        # References first, one per distinct scene, so cells that share one never race to build it.
        ref_jobs = references_to_build(run_dir, sweep, cells, todo)
        try:
            with tqdm(total=len(ref_jobs), desc=f"{sweep.name}: references", unit="ref", disable=not progress,
                      dynamic_ncols=True) as bar:
                for _ in engine.map(build_reference_job, [(sweep_dict, c.values, str(run_dir)) for c in ref_jobs]):
                    bar.update(1)
            with tqdm(total=len(cells), initial=len(done), desc=f"{sweep.name}: cells", unit="cell",
                      disable=not progress, dynamic_ncols=True) as bar:
                for row in engine.map(run_cell_job, [(sweep_dict, c.values, str(run_dir)) for c in todo]):
                    bar.update(1)
                    if row.get("status") == "failed":
                        bar.write(f"cell {row['cell_id']} failed: {row.get('error')}")
        finally:
            engine.close()
        if validate:
            run_validation(run_dir, sweep, cells)
        df = assemble_table(run_dir, cells)
        record_devices(run_dir, df)
        return df
    finally:
        lock.release()


def run_validation(run_dir: Path, sweep: Sweep, cells: list[Cell]) -> None:
    """Write validation.json; if the checks themselves crash, keep the previous entries and add the failure."""
    try:
        write_validation(run_dir, sweep, cells)
    except Exception as e:  # a failed check is data; a crash here must not lose the table
        path = run_dir / "validation.json"
        previous = []
        try:
            previous = json.loads(path.read_text()) if path.exists() else []
        except (OSError, ValueError):
            previous = []
        if not isinstance(previous, list):
            previous = []
        previous = [p for p in previous if not (isinstance(p, dict) and p.get("check") == "validation")]
        detail = " ".join(f"{type(e).__name__}: {e}".split())[:500]
        warnings.warn(f"validating the run's references failed ({detail}); validation.json keeps the "
                      f"{len(previous)} earlier entries")
        atomic_write_text(path, json.dumps(previous + [
            {"check": "validation", "scope": "this run", "passed": False,
             "detail": detail + (" (entries above are from an earlier pass over the same references)"
                                 if previous else "")}], indent=2, default=float))


def assemble_table(run_dir: Path, cells: list[Cell]) -> pd.DataFrame:
    """``results.parquet`` and ``results.csv`` from the cells' rows (and ``flicker.csv`` from animated ones)."""
    df = pd.DataFrame(rows_of(run_dir, cells))
    if len(df):
        df = df.drop(columns=[c for c in ("traceback",) if c in df.columns])
        order = {c.cell_id: i for i, c in enumerate(cells)}
        df = df.sort_values("cell_id", key=lambda s: s.map(order)).reset_index(drop=True)
        df = uniform_object_columns(df)
        df = with_reference_status(run_dir, df)
    write_flicker(run_dir, df)
    with atomic_path(run_dir / "results.parquet") as tmp:
        df.to_parquet(tmp, index=False)
    with atomic_path(run_dir / "results.csv") as tmp:
        df.to_csv(tmp, index=False)
    return df


def with_reference_status(run_dir: Path, df: pd.DataFrame) -> pd.DataFrame:
    """Columns ``reference_converged`` and ``reference_note`` from ``validation.json``: a
    cell whose reference failed a check is marked, so its error is not read as the method's."""
    path = run_dir / "validation.json"
    if "reference_key" not in df.columns or not path.exists():
        return df
    try:
        failed = reference_status(json.loads(path.read_text()))
    except (json.JSONDecodeError, TypeError, KeyError):
        return df
    df = df.copy()
    df["reference_converged"] = [k not in failed for k in df["reference_key"]]
    df["reference_note"] = [failed.get(k, "") for k in df["reference_key"]]
    return df


def write_flicker(run_dir: Path, df: pd.DataFrame) -> None:
    fl = flicker_table(df, run_dir) if len(df) else pd.DataFrame()
    if len(fl):
        with atomic_path(run_dir / "flicker.csv") as tmp:
            fl.to_csv(tmp, index=False)


def record_devices(run_dir: Path, df: pd.DataFrame) -> None:
    """Add the renderers (GL_RENDERER, version, clock), GPUs and Mitsuba variants the cells ran on to run.json."""
    found = {}
    for col, key in (("renderer", "renderers"), ("gl_version", "gl_versions"), ("clock", "clocks"),
                     ("gpu", "gpus"), ("cpu", "cpus"), ("reference_variant", "reference_variants")):
        if col in df.columns:
            found[key] = sorted({str(v) for v in df[col].dropna() if str(v)})
    add_to_run_json(run_dir, found)
