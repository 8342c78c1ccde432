"""``caustics compare MAP.exr REFERENCE.exr [--mask-from FILE] [--diff DIFF]``: one JSON object, exit 2 on bad
input with nothing written, the numbers those of caustics.metrics on the maps as stored (float32)."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from caustics.cli import main
from caustics.exr import read_exr, write_exr
from caustics.metrics import compare_maps


def _maps(n=16, seed=3):
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:n, 0:n] / n
    ref = 0.9 + 0.3 * np.sin(2 * np.pi * x) * np.cos(2 * np.pi * 2 * y) + 0.01 * rng.random((n, n))
    return 0.97 * np.roll(ref, 1, axis=1), ref


def _compare(capsys, *argv):
    rc = main(["compare", *map(str, argv)])
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


@pytest.fixture
def files(tmp_path):
    m, r = _maps()
    pm, pr = tmp_path / "map.exr", tmp_path / "ref.exr"
    write_exr(pm, {"Y": m}, {"scene_id": "a" * 64, "method": "two-pass"})
    write_exr(pr, {"Y": r, "Y_stderr": np.full(r.shape, 0.004)}, {"scene_id": "a" * 64, "method": "reference"})
    return pm, pr


@pytest.mark.slow
def test_prints_the_metrics_of_the_stored_maps(files, capsys):
    pm, pr = files
    rc, out, _ = _compare(capsys, pm, pr)
    assert rc == 0
    got = json.loads(out)
    m, r = read_exr(pm), read_exr(pr)
    want = compare_maps(m.Y, r.Y, r_stderr=r.channels["Y_stderr"], mask_source="reference")
    for k in ("captured_energy", "captured_energy_bright", "captured_energy_dark", "rel_l1", "rel_rmse",
              "max_abs_error", "mean_signed_error", "psnr", "ssim", "delta_e_mean", "delta_e_p95",
              "noise_rel_rmse", "pixels_within_noise"):
        assert got[k] == pytest.approx(want[k], rel=1e-12), k
    assert got["parameters"]["bright_dark"]["mask_source"] == "reference"
    assert got["scene_id"] == "a" * 64
    assert out.count("\n") == 1  # one JSON object on one line


def test_mask_from_names_the_mask_and_uses_it(files, tmp_path, capsys):
    pm, pr = files
    mask = tmp_path / "mask.exr"
    write_exr(mask, {"Y": -read_exr(pr).Y})
    rc, out, _ = _compare(capsys, pm, pr, "--mask-from", mask)
    got = json.loads(out)
    plain = json.loads(_compare(capsys, pm, pr)[1])
    assert rc == 0 and got["parameters"]["bright_dark"]["mask_source"] == str(mask)
    assert got["captured_energy_bright"] == pytest.approx(plain["captured_energy_dark"], rel=1e-12)


def test_maps_without_our_header_compare_fine(tmp_path, capsys):
    m, r = _maps()
    write_exr(tmp_path / "m.exr", {"Y": m})
    write_exr(tmp_path / "r.exr", {"Y": r}, {"scene_id": "b" * 64})
    rc, out, _ = _compare(capsys, tmp_path / "m.exr", tmp_path / "r.exr")
    assert rc == 0 and json.loads(out)["noise_rel_rmse"] is None


def test_mismatched_sizes_name_both_files(tmp_path, capsys):
    m, r = _maps(16)
    write_exr(tmp_path / "small.exr", {"Y": m[:8, :8]})
    write_exr(tmp_path / "big.exr", {"Y": r})
    rc, out, err = _compare(capsys, tmp_path / "small.exr", tmp_path / "big.exr", "--diff", tmp_path / "d.exr")
    assert rc == 2 and out == ""
    assert "small.exr" in err and "big.exr" in err and "8x8" in err and "16x16" in err
    assert len(err.strip().splitlines()) == 1
    assert not (tmp_path / "d.exr").exists()


def test_different_scenes_are_refused(tmp_path, capsys):
    m, r = _maps()
    write_exr(tmp_path / "m.exr", {"Y": m}, {"scene_id": "a" * 64})
    write_exr(tmp_path / "r.exr", {"Y": r}, {"scene_id": "c" * 64})
    rc, _, err = _compare(capsys, tmp_path / "m.exr", tmp_path / "r.exr")
    assert rc == 2 and "different scenes" in err
    write_exr(tmp_path / "mask.exr", {"Y": r}, {"scene_id": "d" * 64})
    rc, _, err = _compare(capsys, tmp_path / "r.exr", tmp_path / "r.exr", "--mask-from", tmp_path / "mask.exr")
    assert rc == 2 and "mask.exr" in err


@pytest.mark.parametrize("content", [b"", b"not an exr at all" * 10, b"v/1\x01" + b"\x00" * 64])
def test_corrupt_or_missing_files_exit_2(files, tmp_path, capsys, content):
    pm, _ = files
    bad = tmp_path / "bad.exr"
    bad.write_bytes(content)
    rc, out, err = _compare(capsys, pm, bad, "--diff", tmp_path / "d.png")
    assert rc == 2 and out == "" and "bad.exr" in err
    assert not (tmp_path / "d.png").exists()
    rc, _, err = _compare(capsys, tmp_path / "missing.exr", pm)
    assert rc == 2 and "missing.exr" in err


@pytest.mark.slow
def test_truncated_exr_gives_one_line_on_stderr_and_nothing_on_stdout(tmp_path):
    """A real EXR cut short: OpenEXR's C library and binding print to fds 2 and 1 themselves; the CLI must
    still leave one line on stderr and nothing on stdout (checked at the file-descriptor level)."""
    pm, pr = tmp_path / "m64.exr", tmp_path / "r64.exr"
    rng = np.random.default_rng(0)
    write_exr(pm, {"Y": rng.random((64, 64))})   # several scanline chunks, so the cut lands past the first
    write_exr(pr, {"Y": rng.random((64, 64)), "Y_stderr": np.full((64, 64), 0.004)})
    data = pr.read_bytes()
    bad = tmp_path / "cut.exr"
    bad.write_bytes(data[: len(data) * 2 // 3])
    res = subprocess.run([sys.executable, "-m", "caustics.cli", "compare", str(pm), str(bad)],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 2
    assert res.stdout == ""
    assert len(res.stderr.strip().splitlines()) == 1 and "cut.exr" in res.stderr


def test_diff_exr_is_map_minus_reference_in_map_orientation(files, tmp_path, capsys):
    pm, pr = files
    d = tmp_path / "out" / "diff.exr"
    rc, _, _ = _compare(capsys, pm, pr, "--diff", d)
    assert rc == 0
    got = read_exr(d)
    want = read_exr(pm).Y - read_exr(pr).Y
    np.testing.assert_allclose(got.Y, want, rtol=0, atol=1e-7)   # stored as float32
    assert got.attributes["difference"] == "map - reference"


def test_diff_png_is_seen_from_above(tmp_path, capsys):
    """A map brighter only in its top row (i = n-1, y near size) is red (RdBu_r high) in PNG row 0."""
    import matplotlib.image
    r = np.ones((8, 8))
    m = r.copy()
    m[-1, :] += 1.0
    write_exr(tmp_path / "m.exr", {"Y": m})
    write_exr(tmp_path / "r.exr", {"Y": r})
    rc, _, _ = _compare(capsys, tmp_path / "m.exr", tmp_path / "r.exr", "--diff", tmp_path / "d.png")
    img = matplotlib.image.imread(tmp_path / "d.png")
    assert rc == 0 and img.shape[:2] == (8, 8)
    assert img[0, 0, 0] > img[0, 0, 2] + 0.2                  # red: positive difference, in the top row
    assert np.all(img[1:, :, :3] > 0.9)                       # zero difference elsewhere: RdBu_r's white middle


def test_bad_diff_suffix_exits_2_and_writes_nothing(files, tmp_path, capsys):
    pm, pr = files
    rc, out, err = _compare(capsys, pm, pr, "--diff", tmp_path / "d.txt")
    assert rc == 2 and out == "" and "--diff" in err
    assert not (tmp_path / "d.txt").exists()


@pytest.mark.slow
def test_the_installed_command_runs(files):
    pm, pr = files
    res = subprocess.run([sys.executable, "-m", "caustics.cli", "compare", str(pm), str(pr)],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert 0 < json.loads(res.stdout)["captured_energy"] < 1


def test_metrics_recomputed_from_the_files_by_their_written_definitions_agree(tmp_path, capsys):
    """An independent reading: OpenEXR directly (file orientation, float32 -> float64), every metric from its
    definition in caustics/metrics.py's docstring and the recorded parameters, no code of caustics.metrics."""
    import math

    import colour
    import OpenEXR
    from skimage.metrics import structural_similarity

    rng = np.random.default_rng(7)
    n = 24
    y, x = np.mgrid[0:n, 0:n] / n
    ref = 0.8 + 0.4 * np.sin(2 * np.pi * 2 * x + 0.3) * np.cos(2 * np.pi * y) ** 2 + 0.02 * rng.random((n, n))
    mp = 0.95 * np.roll(ref, (1, 2), axis=(0, 1)) + 0.01 * rng.standard_normal((n, n))
    se = 0.01 + 0.005 * rng.random((n, n))
    write_exr(tmp_path / "m.exr", {"Y": mp})
    write_exr(tmp_path / "r.exr", {"Y": ref, "Y_stderr": se})
    rc, out, _ = _compare(capsys, tmp_path / "m.exr", tmp_path / "r.exr")
    got = json.loads(out)
    P = got["parameters"]

    def load(path):
        with OpenEXR.File(str(path)) as f:
            return {k: np.array(c.pixels, dtype=np.float64) for k, c in f.channels().items()}
    m, rr = load(tmp_path / "m.exr")["Y"], load(tmp_path / "r.exr")
    r, s = rr["Y"], rr["Y_stderr"]
    d = m - r
    k = math.ceil(n * n / 20)
    order = np.argsort(r.ravel())
    want = {
        "captured_energy": m.sum() / r.sum(),
        "captured_energy_bright": m.ravel()[order[-k:]].sum() / r.ravel()[order[-k:]].sum(),
        "captured_energy_dark": m.ravel()[order[:k]].sum() / r.ravel()[order[:k]].sum(),
        "rel_l1": np.abs(d).sum() / np.abs(r).sum(),
        "rel_rmse": math.sqrt(np.mean(d * d)) / r.mean(),
        "max_abs_error": np.abs(d).max(),
        "mean_signed_error": d.mean() / r.mean(),
        "psnr": 10 * math.log10(r.max() ** 2 / np.mean(d * d)),
        "ssim": structural_similarity(r, m, data_range=r.max(), win_size=7, K1=0.01, K2=0.03),
        "noise_rel_rmse": math.sqrt(np.mean(s * s)) / r.mean(),
        "pixels_within_noise": np.mean(np.abs(d) <= 3 * s),
    }
    # The lit pool floor, built from the recorded description, in file orientation (row rr is i = n-1-rr).
    T = P["delta_e"]["floor_texture"]
    i = (n - 1 - np.arange(n))[:, None] + 0 * np.arange(n)[None, :]
    j = np.arange(n)[None, :] + 0 * i
    u, v = T["tiles_per_edge"] * (j + 0.5) / n, T["tiles_per_edge"] * (i + 0.5) / n
    albedo = np.asarray(T["tile_rgb"])[((np.floor(u) + np.floor(v)) % 2).astype(int)]
    grout = (u % 1 < T["grout_fraction"]) | (v % 1 < T["grout_fraction"])
    albedo[grout] = T["grout_rgb"]
    cs = colour.RGB_COLOURSPACES["sRGB"]

    def lab(E):
        rgb = P["delta_e"]["exposure"] * np.asarray(P["delta_e"]["sun_rgb"]) * albedo * E[..., None]
        return colour.XYZ_to_Lab(colour.RGB_to_XYZ(rgb, cs), P["delta_e"]["white_point_xy"])
    dE = colour.delta_E(lab(m), lab(r), method="CIE 2000")
    want["delta_e_mean"], want["delta_e_p95"] = dE.mean(), np.percentile(dE, 95)
    assert rc == 0 and P["delta_e"]["exposure"] == pytest.approx(0.5 / r.mean(), rel=1e-12)
    for key, value in want.items():
        assert got[key] == pytest.approx(value, rel=1e-9), key
