"""The sweep spec, the runner's table, resume after an interruption, failures, parallel engines."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from caustics.errors import InputError
from conftest import sweep_text, wait_for
from experiments.rows import PROVENANCE_COLUMNS
from experiments.runner import run_sweep
from experiments.sweep import load_sweep, sweep_from_dict

TINY_SURFACE = ("{ size = 1.0, resolution = 32, depth = 0.4, ior = 1.333, waves = [ { amplitude = 0.003, cycles = [1, 0] }, "
                "{ amplitude = 0.0015, cycles = [0, 1], phase = 0.5 } ] }")


def tiny(tmp_path, radii="[0, 1, 3]", budget="4GiB") -> Path:
    p = tmp_path / "tiny.toml"
    p.write_text(sweep_text("tiny", TINY_SURFACE, f"frequency = [1, 3]\nradius = {radii}", repeats=1, budget=budget))
    return p


def comparable(df: pd.DataFrame) -> pd.DataFrame:
    keep = [c for c in df.columns if c not in PROVENANCE_COLUMNS]
    return df[keep].sort_values("cell_id").reset_index(drop=True)


def test_sweep_is_full_factorial_and_axes_reach_the_scene(tmp_path):
    sw = load_sweep(tiny(tmp_path))
    cells = sw.expand()
    assert len(cells) == 6 and len({c.cell_id for c in cells}) == 6
    f3 = [c for c in cells if c.values["frequency"] == 3][0]
    assert [w.cycles for w in f3.scene.waves] == [(3, 0), (0, 3)]
    assert {c.radius for c in cells} == {0, 1, 3}


def test_explicit_cells_and_unknown_axis(tmp_path):
    d = {"scene": {"surface": {"size": 1.0, "resolution": 16, "depth": 0.3, "ior": 1.333,
                               "waves": [{"amplitude": 0.002, "cycles": [1, 0]}]}},
         "cells": [{"zenith": 60.0, "radius": 4}, {"amplitude": 0.004, "radius": 2}]}
    cells = sweep_from_dict(d).expand()
    assert cells[0].scene.light.zenith == 60.0 and cells[0].radius == 4
    assert cells[1].scene.waves[0].amplitude == 0.004
    with pytest.raises(InputError, match="unknown axis 'wobble'"):
        sweep_from_dict({**d, "axes": {"wobble": [1]}})
    with pytest.raises(InputError, match="ior"):
        sweep_from_dict({**d, "axes": {"ior": [0.9]}})


@pytest.mark.slow
def test_run_writes_table_maps_and_provenance(tmp_path, gl):
    run = tmp_path / "run"
    df = run_sweep(load_sweep(tiny(tmp_path)), run, progress=False)
    assert len(df) == 6 and (df["status"] == "ok").all()
    for col in ("captured_energy", "rel_l1", "frame_ms", "radius", "axis_frequency", "largest_displacement"):
        assert col in df.columns
    info = json.loads((run / "run.json").read_text())
    assert info["provenance_columns"] == PROVENANCE_COLUMNS and info["code_revision"] and info["software"]["mitsuba"]
    assert pd.read_csv(run / "results.csv").shape[0] == 6
    for cid in df["cell_id"]:
        assert (run / "cells" / cid / "map.exr").exists()
    # Cells that differ only in R share one reference per frequency.
    assert df.groupby("axis_frequency")["reference_key"].nunique().eq(1).all()
    assert len(list((run / "references").glob("*.exr"))) == 2
    # Captured energy never decreases as R grows.
    for _, g in df.groupby("axis_frequency"):
        e = g.sort_values("radius_used")["captured_energy"].to_numpy()
        assert np.all(np.diff(e) >= -1e-6), e


@pytest.mark.slow
def test_resume_redoes_only_missing_cells_and_matches(tmp_path, gl):
    spec = load_sweep(tiny(tmp_path))
    run = tmp_path / "run"
    full = run_sweep(spec, run, progress=False)
    rows = sorted((run / "cells").glob("*/row.json"))
    kept = {p: p.stat().st_mtime_ns for p in rows[::2]}
    for p in rows[1::2]:
        p.unlink()
    again = run_sweep(spec, run, progress=False)
    assert all(p.stat().st_mtime_ns == t for p, t in kept.items()), "finished cells must not be redone"
    pd.testing.assert_frame_equal(comparable(full), comparable(again))


@pytest.mark.slow
def test_killed_run_resumes_to_the_uninterrupted_table(tmp_path, gl):
    """SIGKILL mid-sweep (no clean-up at all), then resume: same table as a clean run."""
    spec_file = tiny(tmp_path, radii="[0, 1, 2, 3, 4, 5]")
    clean = run_sweep(load_sweep(spec_file), tmp_path / "clean", progress=False)
    run = tmp_path / "killed"
    proc = subprocess.Popen([sys.executable, "-m", "caustics.cli", "sweep", str(spec_file), "--out", str(run),
                             "--no-progress"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        wait_for(lambda: len(list((run / "cells").glob("*/row.json"))) >= 2, 240, "two finished cells")
        proc.send_signal(signal.SIGSTOP)  # frozen: the count below is where the kill comes
        n_done = len(list((run / "cells").glob("*/row.json")))
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.kill()
        proc.wait(timeout=60)
    assert 2 <= n_done < 12, f"kill came at {n_done} finished cells"
    resumed = run_sweep(load_sweep(spec_file), run, progress=False)
    pd.testing.assert_frame_equal(comparable(clean), comparable(resumed))


@pytest.mark.slow
def test_failed_cell_is_recorded_and_sweep_goes_on(tmp_path, gl):
    """A budget that fits R = 0 but not R = 3: those cells fail with the reason, the rest finish."""
    df = run_sweep(load_sweep(tiny(tmp_path, radii="[0, 3]", budget="48KiB")), tmp_path / "run", progress=False)
    ok, failed = df[df.status == "ok"], df[df.status == "failed"]
    assert set(ok["radius"]) == {"0"} and set(failed["radius"]) == {"3"}
    assert failed["error"].str.contains("budget").all()


@pytest.mark.slow
def test_two_local_spawn_workers_match_one(tmp_path, gl):
    spec = load_sweep(tiny(tmp_path, radii="[0, 2]"))
    one = run_sweep(spec, tmp_path / "one", progress=False)
    two = run_sweep(spec, tmp_path / "two", workers=2, progress=False)
    assert two["pid"].nunique() == 2 or len(two) < 2
    pd.testing.assert_frame_equal(comparable(one), comparable(two))


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_dask_local_cluster_two_cells(tmp_path, gl):
    """Dask on 127.0.0.1: a two-cell sweep on the noise-free reference, then explicit shutdown."""
    spec = load_sweep(tiny(tmp_path, radii="[2]"))
    df = run_sweep(spec, tmp_path / "dask", workers=2, backend="dask", progress=False)
    assert len(df) == 2 and (df["status"] == "ok").all()
    local = run_sweep(spec, tmp_path / "local", progress=False)
    pd.testing.assert_frame_equal(comparable(local), comparable(df))


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_dask_worker_killed_mid_sweep_finishes_on_the_others(tmp_path, gl):
    """SIGKILL one of two Dask workers mid-sweep: the sweep completes and no finished cell is lost."""
    import threading
    from dask.distributed import Client, LocalCluster
    spec = load_sweep(tiny(tmp_path, radii="[0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11]"))
    run = tmp_path / "dask-fault"
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None, resources={"GPU": 1}) as cluster:
        # One client per process at a time: the sweep's engine opens its own, so ask the pids first.
        with Client(cluster) as client:
            pids = list(client.run(os.getpid).values())
        killed = {}

        def kill_one_after_first_rows():
            try:
                wait_for(lambda: len(list((run / "cells").glob("*/row.json"))) >= 2, 240, "two finished cells")
                os.kill(pids[0], signal.SIGSTOP)  # frozen at the count, then killed
                killed["at"] = len(list((run / "cells").glob("*/row.json")))
                os.kill(pids[0], signal.SIGKILL)
            except BaseException as e:  # reported by the test's own thread below
                killed["error"] = e

        t = threading.Thread(target=kill_one_after_first_rows)
        t.start()
        df = run_sweep(spec, run, backend="dask", scheduler=cluster.scheduler_address, progress=False)
        t.join()
    assert "error" not in killed, killed
    assert 2 <= killed["at"] < 24, killed
    assert len(df) == 24 and (df["status"] == "ok").all()
    clean = run_sweep(spec, tmp_path / "clean", progress=False)
    pd.testing.assert_frame_equal(comparable(clean), comparable(df))


def test_cross_cells_puts_every_explicit_cell_under_every_axis_combination():
    d = {"sweep": {"cross_cells": True},
         "scene": {"surface": {"size": 1.0, "resolution": 16, "depth": 0.3, "ior": 1.333,
                               "waves": [{"amplitude": 0.002, "cycles": [1, 0]}]}},
         "axes": {"method": ["two-pass", "scatter"], "weight": ["physical", "unit"]},
         "cells": [{"zenith": 60.0, "radius": 4}, {"depth": 0.5, "radius": 2}]}
    cells = sweep_from_dict(d).expand()
    assert len(cells) == 8
    assert {(c.method, c.weight, c.scene.light.zenith, c.scene.depth) for c in cells} == {
        (m, w, z, dp) for m in ("two-pass", "scatter") for w in ("physical", "unit")
        for z, dp in ((60.0, 0.3), (0.0, 0.5))}


# --------------------------------------------------------------------------- animated sweeps
def _animated(tmp_path=None, **cell):
    return {"sweep": {"name": "anim", "repeats": 1, "cross_cells": True},
            "scene": {"surface": {"size": 1.0, "resolution": 16, "depth": 0.5, "ior": 1.333,
                                  "waves": [{"amplitude": 0.004, "cycles": [1, 0]},
                                            {"amplitude": 0.002, "cycles": [0, 1], "phase": 0.3}]}},
            "reference": {"estimator": "stratified", "supersample": 4},
            "axes": {"method": ["two-pass"], "radius": [3]}, "cells": [{"frames": 10, "period_frames": 5, **cell}]}


def test_frames_expand_in_time_and_periodic_frames_share_references():
    sw = sweep_from_dict(_animated())
    cells = sw.expand()
    assert [c.values["frame"] for c in cells] == list(range(10))
    assert [c.scene.time for c in cells] == pytest.approx([k / 30 for k in range(10)])
    sc = cells[0].scene
    assert 2 * np.pi / sc.wave_omega(sc.waves[0]) == pytest.approx(5 / 30, rel=1e-12)   # 5 frames at 30 fps
    # The tile is scaled, the caustic in pixels is not: depth and amplitudes by the same factor as the size.
    assert sc.depth / sc.size == pytest.approx(0.5) and sc.waves[0].amplitude / sc.size == pytest.approx(0.004)
    keys = [c.reference_key(sw.reference) for c in cells]
    assert len(set(keys)) == 5 and keys[:5] == keys[5:]


def test_animation_input_is_checked():
    with pytest.raises(InputError, match="one \\|cycles\\|"):
        sweep_from_dict({**_animated(), "cells": [{"frames": 4, "period_frames": 5,
                                                   "surface.waves.1.cycles": [0, 2]}]})
    for bad, msg in (({"frames": 0}, "frames"), ({"frames": 4, "fps": 0}, "frame rate"),
                     ({"frames": 4, "period_frames": 1}, "period_frames")):
        with pytest.raises(InputError, match=msg):
            sweep_from_dict({**_animated(), "cells": [bad]})


@pytest.mark.slow
def test_animated_run_writes_flicker_measures(tmp_path, gl):
    df = run_sweep(sweep_from_dict(_animated()), tmp_path / "run", progress=False)
    assert len(df) == 10 and (df["status"] == "ok").all()
    assert len(list((tmp_path / "run" / "references").glob("*.exr"))) == 5
    # Frame 0 is timed with the sweep's repeats, later frames once.
    assert df.loc[df["axis_frame"] > 0, "timed_frames"].eq(1).all()
    fl = pd.read_csv(tmp_path / "run" / "flicker.csv")
    assert len(fl) == 1
    r = fl.iloc[0]
    assert r["frames"] == 10 and r["fps"] == pytest.approx(30) and bool(r["periodic"])
    for col in ("invented_change_mean", "reference_change_mean", "error_hf_rms", "captured_energy_min",
                "pop_pixels", "flicker", "captured_energy_spread", "rel_l1_spread"):
        assert col in fl.columns and pd.notna(r[col]), col
    assert r["reference_change_mean"] > 0 and r["cell_id_first"] == df.sort_values("time")["cell_id"].iloc[0]


def test_a_resumed_run_keeps_the_revisions_it_ran_under(tmp_path, monkeypatch):
    """run.json credits cells finished before a resume to the code that ran them: the revision history
    grows only when the code changed, and code_revision names every revision in order."""
    from caustics import provenance
    from experiments.run_folder import write_run_json
    sweep = load_sweep(tiny(tmp_path))
    cells = sweep.expand()
    run = tmp_path / "run"
    run.mkdir()
    monkeypatch.setattr(provenance, "code_revision", lambda: "aaaa")
    write_run_json(run, sweep, cells, "local", 1)
    write_run_json(run, sweep, cells, "local", 1)          # resumed by the same code
    info = json.loads((run / "run.json").read_text())
    assert info["code_revision"] == "aaaa" and [h["revision"] for h in info["code_revisions"]] == ["aaaa"]
    monkeypatch.setattr(provenance, "code_revision", lambda: "bbbb")
    write_run_json(run, sweep, cells, "local", 1)          # resumed by other code
    info = json.loads((run / "run.json").read_text())
    assert info["code_revision"] == "aaaa -> bbbb" and len(info["resumed"]) == 2
    assert [h["revision"] for h in info["code_revisions"]] == ["aaaa", "bbbb"]
    assert info["code_revisions"][0]["from"] == info["started"] <= info["code_revisions"][1]["from"]
