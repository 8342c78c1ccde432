"""The benchmark's roofline accounting: bytes and flops per method against hand counts, the roofline
formula, the calibration kernels' arithmetic, and every row of a tiny run carrying its roofline."""
from __future__ import annotations

import math

import numpy as np
import pytest

from caustics.methods import REGISTRY
from experiments import benchmark as bench


def test_bytes_min_is_heights_in_and_map_out():
    for n in (2, 32, 1000):
        assert bench.bytes_min(n) == 4 * n * n + 4 * n * n


def test_naive_gather_flops_against_a_hand_count():
    """naive.frag.glsl at R = 2 (N = 5) on 32^2: per window texel ax (add, 1 -, max), w (mul), ay (add, 1 -, max),
    the accumulate (fma): 8 slots, 25 texels; the row offset oy, one conversion per row: 5; the pre-pass 60."""
    per_pixel = 60 + 25 * 8 + 5
    assert bench.arithmetic_slots("naive-gather", 32, 2) == 32 * 32 * per_pixel
    # Two-pass at the same R: Pass 1 5 slots per texel, 4 per receiving row for the ~2 texels whose tent
    # reaches the pixel, Pass 2 one add per offset: 5*5 + 2*4*5 + 5 = 70.
    assert bench.arithmetic_slots("two-pass", 32, 2) == 32 * 32 * (60 + 70)
    # Separable methods grow linearly in N, the naive gather quadratically.
    grow = {m: bench.arithmetic_slots(m, 64, 31) / bench.arithmetic_slots(m, 64, 15) for m in ("naive-gather", "two-pass-fused")}
    assert grow["naive-gather"] > 3.5 and grow["two-pass-fused"] < 2.0


def test_every_registered_method_has_an_arithmetic_count():
    for name in REGISTRY:
        assert bench.arithmetic_slots(name, 16, 3) > 0


def test_roofline_is_the_larger_of_the_two_times():
    r = bench.roofline(frame_ms=0.5, nbytes=8e6, flops=1e9, bandwidth_gbs=1000.0, fma_gflops=1e4)
    assert r["roofline_bytes_ms"] == pytest.approx(0.008) and r["roofline_flops_ms"] == pytest.approx(0.1)
    assert r["roofline_ms"] == pytest.approx(0.1) and r["roofline_limit"] == "arithmetic"
    assert r["x_roofline"] == pytest.approx(5.0)
    r = bench.roofline(frame_ms=0.5, nbytes=8e9, flops=1e9, bandwidth_gbs=1000.0, fma_gflops=1e4)
    assert r["roofline_ms"] == pytest.approx(8.0) and r["roofline_limit"] == "bandwidth"


def test_dispatch_floor_is_the_larger_of_roofline_and_dispatches():
    r = bench.dispatch_floor(frame_ms=0.03, roofline_ms=0.001, passes=3, dispatch_ms=0.005)
    assert r["floor_ms"] == pytest.approx(0.015) and r["x_floor"] == pytest.approx(2.0) and r["passes"] == 3
    r = bench.dispatch_floor(frame_ms=0.5, roofline_ms=0.1, passes=1, dispatch_ms=0.005)
    assert r["floor_ms"] == pytest.approx(0.1) and r["x_floor"] == pytest.approx(5.0)


def test_median_interval_width():
    assert bench.median_ci([2.0] * 20) == 0.0
    a = np.array([1.0, 2.0, 3.0, 4.0, 5.0] * 4)     # IQR 2 around a median of 3 over 20 samples
    q1, q3 = np.percentile(a, [25, 75])
    assert bench.median_ci(a) == pytest.approx(1.58 * (q3 - q1) / math.sqrt(20) / 3.0)
    assert bench.median_ci([1.0]) == math.inf


@pytest.mark.gl43
def test_roofline_kernels_copy_and_count(gl):
    from caustics.methods.roofline import Roofline
    r = Roofline(gl, copy_bytes=1 << 20, fma_invocations=512, fma_iterations=8)
    try:
        r.dst.write(np.zeros(r.copy_bytes // 4, dtype=np.float32).tobytes())
        r.frame()
        r.frame()
        src = np.frombuffer(r.src.read(), dtype=np.float32)
        assert np.array_equal(np.frombuffer(r.dst.read(), dtype=np.float32), src)   # every byte copied
        # Invocation 1, component 0: chain c starts at 1e-7 + c and runs x <- a x + b 8 times; out = sum over c.
        a, b = 0.999999, 1e-6
        want = 0.0
        for c in range(8):
            x = 1e-7 + c
            for _ in range(8):
                x = a * x + b
            want += x
        got = np.frombuffer(r.out.read(32), dtype=np.float32).reshape(2, 4)[1, 0]
        assert got == pytest.approx(want, rel=1e-5)
        assert r.bytes_moved == 2 * r.copy_bytes and r.fma_flops == 2 * 32 * 8 * 512
        rates = r.rates(drop_first=False)
        assert rates["bandwidth_gbs"] > 0 and rates["fma_gflops"] > 0
        # The empty dispatch (one group, no work) is timed beside them (its size is not asserted: timings vary).
        assert rates["dispatch_ms"] > 0 and len(r.timer.samples["dispatch"]) == 2
    finally:
        r.release()


@pytest.mark.slow
@pytest.mark.gl43
def test_benchmark_rows_carry_their_roofline(gl, tmp_path):
    import pandas as pd
    out = tmp_path / "b.csv"
    bench.main(["--methods", "two-pass,two-pass-compute,two-pass-fused,scatter", "--resolutions", "32", "--radii", "1,2",
                "--min-frames", "2", "--max-frames", "3", "--no-bound", "--out", str(out)])
    df = pd.read_csv(out)
    assert len(df) == 8 and (df["status"] == "ok").all()
    for col in ("x_roofline", "roofline_ms", "bytes_min", "flops", "bandwidth_gbs", "fma_gflops", "renderer",
                "roofline_dispatch_ms"):
        assert df[col].notna().all(), col
    assert (df["roofline_dispatch_ms"] > 0).all() and df["roofline_dispatch_ms"].nunique() == 1   # one set of rounds
    t_bytes = df["bytes_min"] / (df["bandwidth_gbs"] * 1e9) * 1e3
    t_flops = df["flops"] / (df["fma_gflops"] * 1e9) * 1e3
    # roofline_ms is stored to 5 decimals: a 32^2 roofline (~0.004 ms) rounds by up to 0.5e-5 ms, 1.3e-3 of it.
    np.testing.assert_allclose(df["roofline_ms"], np.maximum(t_bytes, t_flops), rtol=1e-3, atol=0.5e-5)
    # The CSV holds frame_ms to 4 decimals and roofline_ms and x_roofline to 5 (a 32^2 roofline is ~0.005 ms:
    # 3 digits), so the ratio of the stored values may differ from the stored ratio by their rounding, no more.
    ratio = df["frame_ms"] / df["roofline_ms"]
    rounding = ratio * (0.5e-4 / df["frame_ms"] + 0.5e-5 / df["roofline_ms"]) + 0.5e-5
    assert (np.abs(df["x_roofline"] - ratio) <= 1.001 * rounding).all(), (df["x_roofline"] - ratio, rounding)
    assert (df["bytes_min"] == 8 * 32 * 32).all()
    # The dispatch floor: one timed dispatch per pass (two-pass: pre-pass, Pass 1, Pass 2; fused: one).
    passes = df["method"].map({"two-pass": 3, "two-pass-compute": 3, "two-pass-fused": 1, "scatter": 3})
    assert (df["passes"] == passes).all(), df[["method", "passes"]]
    np.testing.assert_allclose(df["floor_ms"], np.maximum(df["roofline_ms"], df["passes"] * df["roofline_dispatch_ms"]),
                               rtol=1e-3, atol=1e-5)
    assert (df["x_floor"] <= df["x_roofline"] * 1.001).all()
    # One set of rounds for the resolution: 3 methods x 2 radii, scatter once, and the roofline kernels.
    assert df["repeats"].between(2, 3).all() and (df["interleaved_with"] == 7).all()
    assert (df.loc[df["method"] == "two-pass-compute", "vs_two_pass_compute"] == 1.0).all()
    assert df["vs_two_pass_compute"].gt(0).all()
    assert df.loc[df["method"] == "two-pass", "reference_implementation"].all()
    assert not df.loc[df["method"] != "two-pass", "reference_implementation"].any()
    sc = df[df["method"] == "scatter"]     # R has no effect: timed once, listed under both radii
    assert sorted(sc["radius"]) == [1, 2] and sc["frame_ms"].nunique() == 1
    assert df.loc[df["method"] == "two-pass-fused", "method_config"].str.startswith("tile ").all()
    assert {"load_avg_1m_start", "load_avg_1m_end", "clock"} <= set(df.columns)
    from caustics.provenance import code_revision
    assert (df["code_revision"] == code_revision()).all()     # which code the timings are of


@pytest.mark.gl43
def test_a_methods_options_are_timed_side_by_side(gl, tmp_path, capsys):
    """two-pass-fused's forms as option lists: every valid combination one row of the same rounds (scatter
    with an accumulator is the texel form's option: left out with a note), its options in columns, and its
    tile naming the form it ran; a flag no method has, or a value its field refuses, is an error."""
    import pandas as pd
    out = tmp_path / "b.csv"
    bench.main(["--methods", "two-pass-compute,two-pass-fused", "--resolutions", "32", "--radii", "2",
                "--form", "scatter,texel", "--accumulator", "auto,shared", "--repeats", "2", "--no-bound",
                "--no-roofline", "--out", str(out)])
    assert "two-pass-fused {'form': 'scatter', 'accumulator': 'shared'}: left out" in capsys.readouterr().err
    df = pd.read_csv(out, keep_default_na=False)
    fused = df[df["method"] == "two-pass-fused"]
    assert sorted(zip(fused["form"], fused["accumulator"])) == [("scatter", "auto"), ("texel", "auto"), ("texel", "shared")]
    assert (df["interleaved_with"] == 3).all() and (df["status"] == "ok").all()
    config = dict(zip(zip(fused["form"], fused["accumulator"]), fused["method_config"]))
    assert config[("scatter", "auto")].startswith("tile scatter") and config[("texel", "shared")].endswith("shared")
    assert (df.loc[df["method"] == "two-pass-compute", "form"] == "").all()   # not its option
    for argv, match in [(["--methods", "two-pass", "--form", "texel"], "--form: not an option of two-pass"),
                        (["--methods", "two-pass-fused", "--form", "tiled"], "--form: expected auto"),
                        (["--methods", "two-pass-fused", "--form", "scatter", "--fetch", "staged"], "no valid combination"),
                        (["--methods", "two-pass-fused", "--tile", "64x8,64y8"], "--tile 64y8: in no valid combination")]:
        with pytest.raises(SystemExit):
            bench.main(argv + ["--resolutions", "16", "--out", str(tmp_path / "x.csv")])
        assert match in capsys.readouterr().err


@pytest.mark.gl43
def test_recounting_a_benchmark_file_reproduces_what_the_benchmark_wrote(gl, tmp_path, capsys):
    """experiments.recount_roofline reads each row's form from its method_config, as the benchmark reads it from
    the allocated method's tile: a fresh file needs no recount (every form, scatter-compute, mesh-warp's grid); a
    row whose flops an older count wrote gets back the benchmark's own columns; a bad file is exit 2, untouched."""
    import pandas as pd
    from experiments import recount_roofline as rr
    out = tmp_path / "b.csv"
    bench.main(["--methods", "two-pass-fused,scatter-compute,mesh-warp", "--resolutions", "32", "--radii", "2",
                "--form", "scatter,texel,rows", "--mesh-grid", "2", "--min-frames", "2", "--max-frames", "2",
                "--no-bound", "--out", str(out)])
    fresh = out.read_bytes()
    assert b"\r\n" in fresh                                          # the benchmark's csv writer's line ending
    assert rr.main([str(out), "--check"]) == 0 and out.read_bytes() == fresh
    df = pd.read_csv(out, keep_default_na=False)
    assert sorted(df["form"]) == ["", "", "rows", "scatter", "texel"]
    scatter = df["form"] == "scatter"
    assert df.loc[scatter, "flops"].iloc[0] == 2 * 32 * 32 * (60 + bench.FUSED_PRODUCT_SLOTS)
    # The scatter row as the count before session 13 wrote it, the file otherwise byte for byte the benchmark's.
    import csv
    import io
    reader = csv.DictReader(io.StringIO(fresh.decode(), newline=""))
    rows = list(reader)
    i = next(k for k, r in enumerate(rows) if r["form"] == "scatter")
    rows[i].update({"flops": str(2.0 * 32 * 32 * (60 + 46)), "roofline_ms": "-1.0", "x_roofline": "-1.0",
                    "floor_ms": "-1.0", "x_floor": "-1.0"})
    text = io.StringIO(newline="")
    writer = csv.DictWriter(text, fieldnames=reader.fieldnames)   # \r\n, as the benchmark writes
    writer.writeheader()
    writer.writerows(rows)
    out.write_bytes(text.getvalue().encode())
    stale_lines = out.read_bytes().split(b"\r\n")
    assert rr.main([str(out), "--check"]) == 1                      # it would change
    assert rr.main([str(out)]) == 0
    back_lines = out.read_bytes().split(b"\r\n")
    assert len(back_lines) == len(stale_lines)
    assert [j for j, (a, b) in enumerate(zip(stale_lines, back_lines)) if a != b] == [i + 1]   # that row alone
    back = pd.read_csv(out, keep_default_na=False)
    for col in ("flops", "roofline_ms", "x_roofline", "roofline_flops_ms", "floor_ms", "x_floor"):
        # floor_ms from the stored (5-decimal) dispatch time: within that rounding of the benchmark's.
        np.testing.assert_allclose(back[col].astype(float), df[col].astype(float), rtol=2e-3, err_msg=col)
    assert (back["roofline_limit"] == df["roofline_limit"]).all()
    assert (back.drop(columns=["flops", "roofline_ms", "x_roofline", "roofline_flops_ms", "roofline_bytes_ms",
                                "roofline_limit", "floor_ms", "x_floor"]).astype(str)
            == df.drop(columns=["flops", "roofline_ms", "x_roofline", "roofline_flops_ms", "roofline_bytes_ms",
                                "roofline_limit", "floor_ms", "x_floor"]).astype(str)).all().all()
    # Bad rows the recount needs: a frame time that is not a number, more fields than the header, a mesh grid
    # that is not a number: one line, exit 2, the file as it was.
    mesh = next(k for k, r in enumerate(rows) if r["method"] == "mesh-warp")
    for case, message in (("frame", "not a number"), ("fields", "more fields"), ("grid", "mesh_grid")):
        bad = [dict(r) for r in rows]
        if case == "frame":
            bad[i]["frame_ms"] = "fast"
        if case == "grid":
            bad[mesh].update({"mesh_grid": "four", "flops": "1.0"})       # a row the recount must read
        text = io.StringIO(newline="")
        writer = csv.DictWriter(text, fieldnames=reader.fieldnames)
        writer.writeheader()
        writer.writerows(bad)
        lines = text.getvalue().split("\r\n")
        if case == "fields":
            lines[i + 1] += ",extra"
        out.write_bytes("\r\n".join(lines).encode())
        before = out.read_bytes()
        capsys.readouterr()
        assert rr.main([str(out)]) == 2, case
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and message in err, err
        assert out.read_bytes() == before


def test_each_timed_frame_follows_its_own_lead_frames(gl):
    """interleave runs every entry's lead (its own untimed frames, finished) right before each of its timed frames,
    so no timed frame starts from the state another entry left; with no lead the frames alternate plainly."""
    calls = []

    def entry(name, lead_count):
        def frame(timer):
            calls.append(name)
            timer.measure("pass", lambda: None)
        return bench.Timed(name, frame, gl, bench.lead_frames(lambda: calls.append(name + " lead"), lead_count))

    bench.interleave([entry("a", 2), entry("b", 1), entry("c", 0)], min_frames=3, max_frames=3, target=1.0,
                     budget_s=0)
    assert calls == ["a lead", "a lead", "a", "b lead", "b", "c"] * 3
    assert bench.lead_frames(lambda: None, 0) is None


def test_lead_frames_run_in_the_benchmark_and_are_not_timed(gl, tmp_path, monkeypatch):
    """--lead-frames K: each method's frame runs K + 1 times a round (its timed frame and K untimed ones) and only
    the timed ones are counted; a negative count is a usage error."""
    from caustics.methods import base
    counts = {"frames": 0}
    real = base.GLMethod.frame

    def counted(self, timer=None):
        counts["frames"] += 1
        return real(self, timer)
    monkeypatch.setattr(base.GLMethod, "frame", counted)
    out = tmp_path / "lead.csv"
    bench.main(["--methods", "two-pass-compute", "--resolutions", "16", "--radii", "1", "--repeats", "3",
                "--lead-frames", "2", "--no-bound", "--no-roofline", "--out", str(out)])
    import pandas as pd
    df = pd.read_csv(out)
    assert df["repeats"].tolist() == [3] and df["lead_frames"].tolist() == [2]      # the file says how it was timed
    assert counts["frames"] == 1 + 3 * (2 + 1)        # the warm-up, then 3 rounds of two leads and one timed frame
    with pytest.raises(SystemExit) as e:
        bench.main(["--lead-frames", "-1", "--out", str(out)])
    assert e.value.code == 2
