"""A run folder under faults: one writer at a time, workers that die with their sweep, a resume
that re-verifies the references it reuses and never loses validation.json.

The process tests wait on states (a lock file naming its holder, worker processes, finished
rows) with generous deadlines, never on a fixed sleep, and freeze (SIGSTOP) the processes
whose state they count, so a busy two-core machine makes them slower, not flaky: the second
sweep is started only once the first holds the lock, and the first is frozen while the
second tries, so the collision is certain; the workers are frozen before their rows are
counted and the sweep is killed, so nothing can be written after the count but by a
worker that outlived it.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from caustics.exr import read_exr, write_exr
from conftest import wait_for
from experiments.run_folder import reference_path
from experiments.runner import run_sweep
from experiments.sweep import load_sweep

pytestmark = pytest.mark.slow

SWEEP = """
[sweep]
name = "faults"
repeats = 1

[scene]
surface = {{ size = 1.0, resolution = 16, depth = 0.4, ior = 1.333, waves = [ {{ amplitude = 0.003, cycles = [1, 0] }} ] }}

[reference]
estimator = "stratified"
supersample = 2

[axes]
frequency = {frequency}
radius = {radii}
"""


def sweep_file(tmp_path: Path, frequency="[1, 2]", radii="[0, 1, 2, 3, 4, 5, 6, 7, 8, 9]") -> Path:
    """A 16^2 sweep against the noise-free reference (20 cells by default)."""
    p = tmp_path / "faults.toml"
    p.write_text(SWEEP.format(frequency=frequency, radii=radii))
    return p


def children(pid: int) -> list[int]:
    """Pids whose parent is ``pid`` (from /proc)."""
    out = []
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                fields = Path(f"/proc/{d}/stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid:
                out.append(int(d))
    return out


def alive(pid: int) -> bool:
    """Running (a zombie waiting for a reaper has ended)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return ""


def rows(run: Path) -> int:
    return len(list((run / "cells").glob("*/row.json")))


def sweep_cmd(spec: Path, run: Path, *extra) -> list[str]:
    return [sys.executable, "-m", "caustics.cli", "sweep", str(spec), "--out", str(run), "--no-progress", *extra]


@pytest.mark.timeout(400)
def test_workers_exit_when_the_sweep_is_killed(tmp_path):
    """SIGKILL the main process of a ``--workers 2`` sweep: both workers end, and write nothing more.

    60 cells (only those before the kill are computed): the workers are frozen once they have
    finished two, so the count is taken mid-run and cannot change until the sweep is killed.
    """
    run = tmp_path / "run"
    total = 60
    main = subprocess.Popen(sweep_cmd(sweep_file(tmp_path, radii=str(list(range(total // 2)))), run, "--workers", "2"),
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    workers = []
    try:
        workers = wait_for(lambda: (lambda w: w if len(w) >= 2 and rows(run) >= 2 else None)(
            [p for p in children(main.pid) if "spawn_main" in cmdline(p)]), 240, "two workers and two finished cells")
        for p in workers:
            os.kill(p, signal.SIGSTOP)
        n = rows(run)
        assert 2 <= n < total, f"the workers were frozen at {n} of {total} cells"
        main.send_signal(signal.SIGKILL)
        main.wait(timeout=60)
        for p in workers:  # the kernel's SIGKILL (PR_SET_PDEATHSIG) ends them even frozen; the watcher needs them running
            os.kill(p, signal.SIGCONT)
        wait_for(lambda: not any(alive(p) for p in workers), 60, f"workers {workers} to exit")
        assert rows(run) == n, "a worker wrote a row after the sweep was killed"
    finally:
        try:
            os.killpg(main.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
        for p in workers:  # only a worker of this sweep still running (never a pid reused since)
            if alive(p) and "spawn_main" in cmdline(p):
                os.kill(p, signal.SIGKILL)
        main.wait(timeout=60)


@pytest.mark.timeout(400)
def test_a_second_sweep_on_the_same_folder_is_refused_and_the_first_finishes(tmp_path):
    spec = sweep_file(tmp_path)
    run = tmp_path / "run"
    first = subprocess.Popen(sweep_cmd(spec, run), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                             start_new_session=True)
    try:
        lock = run / ".lock"
        wait_for(lambda: lock.is_file() and lock.read_text().strip() == str(first.pid), 240, "the first sweep's lock",
                 poll_s=0.005)
        first.send_signal(signal.SIGSTOP)  # frozen while holding the lock: the collision is certain
        try:
            assert lock.read_text().strip() == str(first.pid), "the first sweep had already finished"
            before = {p: p.read_bytes() for p in run.rglob("*") if p.is_file()}
            second = subprocess.run(sweep_cmd(spec, run), capture_output=True, text=True, timeout=240)
            after = {p: p.read_bytes() for p in run.rglob("*") if p.is_file()}
        finally:
            first.send_signal(signal.SIGCONT)
        lines = second.stderr.strip().splitlines()
        assert second.returncode == 2 and len(lines) == 1, second.stderr
        assert "being written by another process" in lines[0] and str(first.pid) in lines[0], lines[0]
        assert after == before, "the refused sweep wrote into the folder"
        _, err = first.communicate(timeout=300)
        assert first.returncode == 0, err
    finally:
        if first.poll() is None:
            os.killpg(first.pid, signal.SIGKILL)
            first.wait(timeout=60)
    import pandas as pd
    df = pd.read_parquet(run / "results.parquet")
    assert len(df) == 20 and (df["status"] == "ok").all()
    assert not list(run.rglob(".tmp-*"))


def test_resume_rebuilds_damaged_references_and_keeps_validation(tmp_path, gl, monkeypatch):
    spec = load_sweep(sweep_file(tmp_path, frequency="[1]", radii="[1, 2]"))
    run = tmp_path / "run"
    run_sweep(spec, run, progress=False)
    key = spec.expand()[0].reference_key(spec.reference)
    ref = reference_path(run, key)
    original = read_exr(ref)
    validation = json.loads((run / "validation.json").read_text())
    assert validation and all(e["passed"] for e in validation)

    # Readable but wrong data (its checksum no longer matches): rebuilt with a warning.
    write_exr(ref, {"Y": original.Y * 1.5}, original.attributes)
    with pytest.warns(UserWarning, match="damaged run file .*checksum"):
        run_sweep(spec, run, progress=False)
    np.testing.assert_array_equal(read_exr(ref).Y, original.Y)
    assert json.loads((run / "validation.json").read_text()) == validation

    # Cut short (unreadable): rebuilt too.
    ref.write_bytes(ref.read_bytes()[:200])
    with pytest.warns(UserWarning, match="damaged run file"):
        run_sweep(spec, run, progress=False)
    np.testing.assert_array_equal(read_exr(ref).Y, original.Y)

    # The checks themselves crash: the earlier entries stay, the failure is added.
    import experiments.validation

    def crash(*a, **k):
        raise RuntimeError("checks crashed")
    monkeypatch.setattr(experiments.validation, "validate_run", crash)
    with pytest.warns(UserWarning, match="keeps the"):
        run_sweep(spec, run, progress=False)
    kept = json.loads((run / "validation.json").read_text())
    assert kept[:-1] == validation
    assert kept[-1]["check"] == "validation" and not kept[-1]["passed"] and "checks crashed" in kept[-1]["detail"]


def test_unreachable_scheduler_and_bad_options_leave_no_folder(tmp_path):
    from caustics.errors import InputError
    spec = load_sweep(sweep_file(tmp_path, frequency="[1]", radii="[1]"))
    for kwargs, needle in (({"workers": 0}, "--workers"),
                           ({"scheduler": "tcp://127.0.0.1:1"}, "--backend dask"),
                           ({"backend": "dask", "scheduler": "tcp://127.0.0.1:1", "scheduler_timeout": 1.0},
                            "cannot connect")):
        with pytest.raises(InputError, match=needle):
            run_sweep(spec, tmp_path / "new" / "run", progress=False, **kwargs)
        assert not (tmp_path / "new").exists()
