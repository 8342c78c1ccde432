"""caustics.stats: the quantiles, the pass accumulator and the tests behave as their docstrings say."""
import math

import numpy as np
import pytest

from caustics import stats


def test_t_quantiles():
    assert stats.t_two_sided(0.01, 15) == pytest.approx(2.9467, abs=1e-4)  # tables: t_{0.995, 15}
    assert stats.t_two_sided(0.01, math.inf) == pytest.approx(2.5758, abs=1e-4)
    assert stats.t_quantile(0.975, 1e9) == pytest.approx(1.95996, abs=1e-4)
    assert stats.two_sided_p(2.9467, 15) == pytest.approx(0.01, rel=1e-3)


def test_welch_dof():
    assert stats.welch_dof(1.0, 15, 1.0, 15) == pytest.approx(30.0)
    assert stats.welch_dof(1.0, 15, 0.0, math.inf) == pytest.approx(15.0)  # exact reference adds nothing
    assert math.isinf(stats.welch_dof(1.0, math.inf, 2.0, math.inf))


def test_accumulator_equal_passes_is_numpy(rng):
    x = rng.normal(3.0, 0.5, size=(16, 8, 8))
    acc = stats.PassAccumulator()
    for p in x:
        acc.add(p, 4)
    np.testing.assert_allclose(acc.mean, x.mean(0), rtol=1e-12)
    np.testing.assert_allclose(acc.stderr, x.std(0, ddof=1) / 4.0, rtol=1e-10)
    assert acc.dof == 15 and acc.total_weight == 64


def test_accumulator_unequal_passes_give_honest_errors(rng):
    """Passes of 1..40 samples: the weighted mean's z-scores have the t_{K-1} spread."""
    sizes = rng.integers(1, 40, size=16)
    truth, sigma = 2.0, 1.0
    z = []
    for _ in range(2000):
        acc = stats.PassAccumulator()
        for n in sizes:
            acc.add(np.array(rng.normal(truth, sigma / math.sqrt(n))), float(n))
        z.append((float(acc.mean) - truth) / float(acc.stderr))
    assert np.var(z) == pytest.approx(15 / 13, rel=0.1)  # variance of t with 15 dof


def test_accumulator_keeps_tiny_variance_of_a_large_mean(rng):
    x = 1e8 + rng.normal(0, 1e-3, size=16)
    acc = stats.PassAccumulator()
    for v in x:
        acc.add(np.array(v))
    assert float(acc.stderr) == pytest.approx(np.std(x, ddof=1) / 4, rel=1e-3)


def test_accumulator_state_round_trip(rng):
    acc = stats.PassAccumulator()
    for k in range(5):
        acc.add(rng.normal(size=(3, 3)), k + 1)
    back = stats.PassAccumulator.from_state(acc.state())
    np.testing.assert_array_equal(back.mean, acc.mean)
    np.testing.assert_array_equal(back.stderr, acc.stderr)


def _null_map(rng, shape=(64, 64), K=16, bias=0.0):
    passes = rng.normal(1.0 + bias, 0.1, size=(K, *shape))
    return passes.mean(0), passes.std(0, ddof=1) / math.sqrt(K)


def test_pixel_test_accepts_the_null_at_its_stated_rate(rng):
    m, se = _null_map(rng)
    t = stats.PixelTest(m, se, 15, 1.0)
    assert t.run(), t.message
    assert t.pass_rate == pytest.approx(0.99, abs=0.006)  # 1 - significance level, binomial noise


def test_pixel_test_rejects_a_bias_of_three_standard_errors(rng):
    m, se = _null_map(rng, bias=3 * 0.1 / 4)
    t = stats.PixelTest(m, se, 15, 1.0)
    assert not t.run() and t.pass_rate < 0.975, t.message


def test_pixel_test_rejects_one_wild_pixel_by_sidak(rng):
    m, se = _null_map(rng)
    m[10, 20] += 20 * se[10, 20]
    t = stats.PixelTest(m, se, 15, 1.0)
    assert not t.run() and t.pass_rate > 0.975 and t.min_p < t.sidak, t.message
    assert stats.PixelTest(m, se, 15, 1.0, check_worst=False).run()


def test_pixel_test_two_noisy_maps(rng):
    a, sa = _null_map(rng)
    b, sb = _null_map(rng)
    assert stats.PixelTest(a, sa, 15, b, sb, 15).run()
    assert not stats.PixelTest(a, sa, 15, b * 1.05, sb, 15).run()


def test_pixel_test_zero_error_pixels():
    z = np.zeros((4, 4))
    assert stats.PixelTest(np.ones((4, 4)), z, 15, 1.0).run()  # equal and exact: pass
    assert not stats.PixelTest(np.ones((4, 4)) * (1 + 1e-7), z, 15, 1.0).run()
    assert stats.PixelTest(np.ones((4, 4)) * (1 + 1e-7), z, 15, 1.0, stderr_floor=1e-6).run()


def test_mean_test():
    assert stats.MeanTest(1.001, 0.001, 15, 1.0).run()
    assert not stats.MeanTest(1.01, 0.001, 15, 1.0).run()
    assert not stats.MeanTest(1.01, 0.01, 15, 1.0, rel_tolerance=0.003).run()  # agrees, but too loosely
    t = stats.MeanTest(1.0, 0.0, 15, 1.0)
    assert t.run() and "agree" in t.message


# ------------------------------------------------------------------ what a failure leaves behind
def test_a_failing_pixel_test_leaves_its_maps_z_image_and_numbers(rng, tmp_path):
    """A map biased by 3 standard errors fails; its folder holds the maps, the t image and the verdict's numbers."""
    import json
    from caustics.exr import read_exr
    ref = np.full((24, 16), 2.0)
    se = np.full(ref.shape, 0.1)
    biased = ref + 3 * se + rng.normal(0, 0.1, ref.shape)
    pt = stats.PixelTest(biased, se, 15, ref, name="biased map", failure_dir=tmp_path / "failures")
    assert not pt.run()
    folder = pt.artifacts
    assert folder is not None and folder.parent == tmp_path / "failures" and folder.name.startswith("biased-map-")
    assert pt.message.endswith(str(folder)), pt.message
    assert sorted(p.name for p in folder.iterdir()) == ["map.exr", "numbers.json", "reference.exr", "z.exr", "z.png"]
    numbers = json.loads((folder / "numbers.json").read_text())
    assert numbers["pass_rate"] == pt.pass_rate and numbers["min_p"] == pt.min_p and not numbers["passed"]
    assert numbers["worst_pixel"] == list(np.unravel_index(int(np.argmin(pt.p_values)), ref.shape))
    m, r, z = read_exr(folder / "map.exr"), read_exr(folder / "reference.exr"), read_exr(folder / "z.exr")
    np.testing.assert_array_equal(m.Y, biased.astype(np.float32))
    np.testing.assert_array_equal(m.channels["Y_stderr"], se.astype(np.float32))
    np.testing.assert_array_equal(r.Y, ref.astype(np.float32))
    np.testing.assert_array_equal(z.Y, pt.t.astype(np.float32))
    np.testing.assert_array_equal(z.channels["p"], pt.p_values.astype(np.float32))
    assert z.channels["passed"].sum() == round(pt.pass_rate * ref.size)


def test_failure_folder_comes_from_the_environment_and_names_the_test(rng, tmp_path, monkeypatch):
    monkeypatch.setenv(stats.FAILURE_DIR_ENV, str(tmp_path))
    t = stats.MeanTest(1.05, 0.01, 15, 1.0)
    assert not t.run()
    assert t.artifacts.parent == tmp_path and "test_failure_folder_comes_from_the_environment" in t.artifacts.name
    import json
    numbers = json.loads((t.artifacts / "numbers.json").read_text())
    assert numbers["t"] == pytest.approx(5.0) and numbers["p_value"] == t.p_value and str(t.artifacts) in t.message


def test_a_passing_test_or_no_folder_leaves_nothing(rng, tmp_path, monkeypatch):
    ref = np.full((16, 16), 2.0)
    se = np.full(ref.shape, 0.1)
    monkeypatch.setenv(stats.FAILURE_DIR_ENV, str(tmp_path / "kept"))
    ok = stats.PixelTest(ref + rng.normal(0, 0.1, ref.shape), se, 15, ref)
    assert ok.run() and ok.artifacts is None and not (tmp_path / "kept").exists()
    monkeypatch.delenv(stats.FAILURE_DIR_ENV)
    bad = stats.PixelTest(ref + 1.0, se, 15, ref)
    assert not bad.run() and bad.artifacts is None and not (tmp_path / "kept").exists()
