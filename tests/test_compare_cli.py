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


def test_the_installed_command_runs(files):
    pm, pr = files
    res = subprocess.run([sys.executable, "-m", "caustics.cli", "compare", str(pm), str(pr)],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert 0 < json.loads(res.stdout)["captured_energy"] < 1
