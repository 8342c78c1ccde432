"""scripts/culled_visits.py: one row per cell with the region's texels a pixel (the halo) and the culled
form's (counted from that frame's bounds), and bad input refused in one line with nothing written."""
from __future__ import annotations

import runpy
from pathlib import Path

import pandas as pd
import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "culled_visits.py"
VISITS = runpy.run_path(str(SCRIPT))


@pytest.mark.gl43
def test_each_cell_counts_both_regions(gl, tmp_path):
    out = tmp_path / "visits.csv"
    assert VISITS["main"]([str(out), "--resolutions", "32,40", "--radii", "0,9", "--tiles", "16x8"]) == 0
    rows = pd.read_csv(out).set_index(["resolution", "radius"])
    assert len(rows) == 4 and set(rows["tile"]) == {16} and rows["code_revision"].notna().all()
    # The region: W^2 texels a tile, 2 tiles an edge at 32^2, 3 (one overhanging) at 40^2.
    for (n, r), want in {(32, 0): 1.0, (32, 9): (34 / 16) ** 2, (40, 0): (48 / 40) ** 2, (40, 9): (102 / 40) ** 2}.items():
        assert rows.loc[(n, r), "region_texels_per_pixel"] == pytest.approx(want, abs=1e-4)
    # R = 0: the 8-texel blocks straddle each 16-texel region (3 an edge), so culling visits more; at R = 9 the
    # benchmark scene's beams move a few pixels, far less than R, and culling visits fewer.
    assert rows.loc[(32, 0), "culled_texels_per_pixel"] == pytest.approx(2.25, abs=1e-4)
    for n in (32, 40):
        assert rows.loc[(n, 9), "culled_texels_per_pixel"] < rows.loc[(n, 9), "region_texels_per_pixel"] / 1.5


def test_bad_input_is_one_line(tmp_path, capsys):
    for args in (["--radii", "3,x"], ["--resolutions", "0"], ["--radii", "-2"], ["--tiles", "0x8"]):
        assert VISITS["main"]([str(tmp_path / "x.csv"), *args]) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith("error: ") and "\n" not in err, err
    assert not (tmp_path / "x.csv").exists()
