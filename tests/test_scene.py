"""The scene model: sampling at texel centres, orientation of height maps, animation,
the random spectrum's expansion to waves, and the height map's interpolant."""
import math

import numpy as np
import pytest

from caustics.exr import write_exr
from caustics.scene import SceneError, load_scene, scene_from_dict, surface_grid
from conftest import make_scene


def test_waves_sampled_at_texel_centres_with_x_along_columns():
    sc = make_scene(8, size=2.0, waves=[(0.01, (1, 0), 0.3), (0.005, (0, 2), 0.0)])
    h = sc.heights()
    i, j = 3, 5
    x, y = (j + 0.5) * 2.0 / 8, (i + 0.5) * 2.0 / 8
    want = 0.01 * math.sin(2 * math.pi * x / 2.0 + 0.3) + 0.005 * math.sin(2 * math.pi * 2 * y / 2.0)
    assert h[i, j] == pytest.approx(want, abs=1e-15)


def test_time_uses_finite_depth_dispersion():
    sc = make_scene(16, depth=0.3, waves=[(0.01, (3, 4), 0.0)], time=0.7)
    k = 2 * math.pi * 5 / 1.0
    omega = math.sqrt(9.81 * k * math.tanh(k * 0.3))
    x = y = 0.5 / 16
    assert sc.heights()[0, 0] == pytest.approx(0.01 * math.sin(k * (3 * x + 4 * y) / 5 - omega * 0.7), abs=1e-14)


@pytest.mark.parametrize("suffix", [".npy", ".exr"])
def test_heightmap_file_row_zero_is_the_top_edge(tmp_path, suffix):
    n = 8
    arr = np.zeros((n, n))  # "as seen from above": file row 0 = y = size
    arr[0, 2] = 0.01
    if suffix == ".npy":
        np.save(tmp_path / "h.npy", arr)
    else:
        # write_exr takes [i, j] (i = y) and stores it flipped, so give it the in-memory orientation.
        write_exr(tmp_path / "h.exr", {"Y": arr[::-1]})
    (tmp_path / "s.toml").write_text(f'[surface]\nsize = 1.0\nresolution = {n}\ndepth = 0.2\nior = 1.33\nheightmap = "h{suffix}"\n')
    h = load_scene(tmp_path / "s.toml").heights()
    assert h[n - 1, 2] == pytest.approx(0.01, rel=1e-6) and np.count_nonzero(h) == 1


def test_heightmap_interpolant_passes_through_samples_and_is_exact_for_band_limited_waves():
    waves = make_scene(16, waves=[(0.01, (2, 1), 0.4), (0.004, (-3, 5), 1.0)])
    samples = waves.heights()
    hm = scene_from_dict({"surface": {"size": 1.0, "resolution": 16, "depth": 0.25, "ior": 1.333}})
    hm = hm.with_(heightmap="mem", heightmap_data=samples)
    h, hx, hy = surface_grid(hm, 16)
    np.testing.assert_allclose(h, samples, atol=1e-15)
    fine = surface_grid(hm, 64, 0.25)
    exact = surface_grid(waves, 64, 0.25)
    for a, b in zip(fine, exact):
        np.testing.assert_allclose(a, b, atol=1e-12)


def test_spectrum_expands_to_integer_cycle_waves_deterministically():
    d = {"surface": {"size": 1.0, "resolution": 32, "depth": 0.5, "ior": 1.333,
                     "spectrum": {"seed": 7, "rms_height": 0.002, "max_cycles": 5, "count": 10}}}
    a, b = scene_from_dict(d), scene_from_dict(d)
    assert a.waves == b.waves and len(a.waves) == 10
    assert all(isinstance(c, int) for w in a.waves for c in w.cycles)
    rms = math.sqrt(sum(w.amplitude ** 2 for w in a.waves) / 2)
    assert rms == pytest.approx(0.002, rel=1e-12)
    d["surface"]["spectrum"]["seed"] = 8
    assert scene_from_dict(d).waves != a.waves
    # The canonical scene writes the expansion out as waves: every tool sees waves.
    assert "waves" in a.to_dict()["surface"]


def test_identity_changes_with_heightmap_data():
    base = scene_from_dict({"surface": {"size": 1.0, "resolution": 4, "depth": 0.25, "ior": 1.333}})
    a = base.with_(heightmap="h.npy", heightmap_data=np.zeros((4, 4)))
    b = base.with_(heightmap="h.npy", heightmap_data=np.full((4, 4), 1e-3))
    assert a.canonical_toml() == b.canonical_toml() and a.identity() != b.identity()


def test_flat_default_light_overhead():
    sc = scene_from_dict({"surface": {"size": 1.0, "resolution": 4, "depth": 0.25, "ior": 1.333}})
    assert sc.light.zenith == 0 and sc.light.azimuth == 0 and not sc.waves
    np.testing.assert_allclose(sc.light.direction, [0, 0, -1])
    with pytest.raises(SceneError, match="reaches the ground"):
        make_scene(8, depth=0.01, waves=[(0.02, (1, 0), 0.0)])
