"""Flicker measured against the reference's own motion: synthetic sequences, then real methods on travelling waves."""
from __future__ import annotations

import math

import numpy as np
import pytest

from experiments.flicker import flicker_measures, flickers, high_pass
from experiments.thresholds import THRESHOLDS


def travelling_pattern(T=32, n=16, period=16, cycles=2):
    """A smooth positive pattern translating by a sub-pixel step per frame (band-limited, so exact at any
    shift): frame t is the pattern moved by t / period of its wavelength along x."""
    x = (np.arange(n) + 0.5) / n
    X, Y = np.meshgrid(x, x)
    out = []
    for t in range(T):
        ph = 2 * math.pi * t / period
        out.append(1.0 + 0.5 * np.sin(2 * math.pi * cycles * X - ph) + 0.2 * np.cos(2 * math.pi * Y))
    return np.stack(out)


def test_an_error_that_stays_put_invents_no_change():
    R = travelling_pattern()
    E = np.random.default_rng(3).normal(0, 0.05, R.shape[1:])   # a static distribution error
    m = flicker_measures(R + E, R, dt=1 / 30, wave_hz=30 / 16, periodic=True)
    assert m["invented_change_mean"] < 1e-12 and m["invented_change_max"] < 1e-12
    assert m["reference_change_mean"] > 0.01           # the reference really moves
    assert m["pop_pixels"] == 0 and m["error_hf_rms"] < 1e-12
    assert m["captured_energy_max"] - m["captured_energy_min"] < 1e-12
    assert flickers(m) == []


def test_a_method_equal_to_the_moving_reference_is_steady():
    R = travelling_pattern()
    m = flicker_measures(R.copy(), R, dt=1 / 30, wave_hz=30 / 16, periodic=True)
    assert m["invented_change_mean"] == 0 and m["pop_pixels"] == 0 and flickers(m) == []
    assert m["map_change_mean"] == m["reference_change_mean"]


def test_a_frozen_map_invents_all_the_change_but_does_not_flicker():
    R = travelling_pattern()
    M = np.broadcast_to(R.mean(axis=0), R.shape)      # a map that never moves (the wave is flat to the method)
    m = flicker_measures(M, R, dt=1 / 30, wave_hz=30 / 16, periodic=True)
    assert m["invented_change_mean"] == pytest.approx(m["reference_change_mean"], rel=1e-12)
    assert m["map_change_mean"] == 0 and m["pop_pixels"] == 0 and flickers(m) == []


def test_a_one_frame_spike_at_one_pixel_pops_there_and_only_there():
    R = travelling_pattern()
    M = R.copy()
    spike = 3.0 * float(R.mean())                 # well beyond what the smooth motion does in a frame
    M[11, 5, 7] += spike
    m = flicker_measures(M, R, dt=1 / 30, wave_hz=30 / 16, periodic=True)
    assert m["pop_pixels"] == 1 and m["pop_events"] == 2      # up at step 10, down at step 11
    assert m["pop_map"][5, 7] == 2
    assert m["worst_step"] in (10, 11)
    # The spike's light, in and out, over the tile's light: exactly the invented change of those steps.
    light = float(np.mean(R.sum(axis=(1, 2))))
    assert m["invented_change_max"] == pytest.approx(spike / light, rel=1e-12)
    # A one-frame event has power at every frequency: most of it above the waves' own.
    assert m["error_hf_fraction"] > 0.8
    assert any("pop" in r for r in flickers(m))


def test_a_spike_the_reference_also_makes_is_no_pop():
    R = travelling_pattern()
    R[11, 5, 7] += 3.0 * float(R.mean())
    m = flicker_measures(R.copy(), R, dt=1 / 30, wave_hz=30 / 16, periodic=True)
    assert m["pop_pixels"] == 0 and m["invented_change_max"] == 0


def test_high_pass_keeps_only_what_is_above_the_waves_frequency():
    T, dt, f_wave = 64, 1 / 30, 30 / 16     # 4 whole periods: every component on a bin
    t = np.arange(T) * dt
    slow = np.sin(2 * math.pi * f_wave * t)
    fast = 0.3 * np.sin(2 * math.pi * 3 * f_wave * t + 0.2)
    hp = high_pass((slow + fast)[:, None], dt, f_wave, periodic=True)[:, 0]
    np.testing.assert_allclose(hp, fast, atol=1e-12)
    # Without a whole number of periods a Hann window and a guard keep the slow wave's leakage out.
    t2 = np.arange(57) * dt
    hp2 = high_pass(np.sin(2 * math.pi * f_wave * t2)[:, None], dt, f_wave, periodic=False)
    assert np.sqrt(np.mean(hp2 ** 2)) < 0.05


def test_captured_energy_series_and_its_high_frequency_part():
    R = travelling_pattern()
    gain = 1 - 0.1 * (np.arange(R.shape[0]) % 2)       # light lost every other frame: a 15 Hz flicker
    m = flicker_measures(R * gain[:, None, None], R, dt=1 / 30, wave_hz=30 / 16, periodic=True)
    assert m["captured_energy_min"] == pytest.approx(0.9) and m["captured_energy_max"] == pytest.approx(1.0)
    assert m["captured_energy_hf"] == pytest.approx(0.05, rel=1e-9)   # +-0.05 about the mean, all above f_wave
    assert any("captured energy swings" in r for r in flickers(m))
    assert m["captured_energy_max"] - m["captured_energy_min"] > THRESHOLDS.flicker_energy_swing


def test_bad_shapes_are_refused():
    with pytest.raises(ValueError, match="shape"):
        flicker_measures(np.zeros((4, 8, 8)), np.zeros((4, 8, 9)), dt=0.1)
    with pytest.raises(ValueError, match="T >= 2"):
        flicker_measures(np.zeros((1, 8, 8)), np.zeros((1, 8, 8)), dt=0.1)


# --------------------------------------------------------------------------- real methods on travelling waves
def travelling_sequence(amplitude, radius, frames=17, method="two-pass"):
    """The flicker preset's window case at 32^2: waves (1, 0) and (0, 1) of one frequency, one period of 17
    frames at 30 fps (the tile scaled for that period), the method's maps and noise-free references."""
    from caustics.render import render
    from experiments.sweep import sweep_from_dict
    from reference.stratified import stratified_reference
    d = {"scene": {"surface": {"size": 1.0, "resolution": 32, "depth": 1.5, "ior": 1.333,
                               "waves": [{"amplitude": amplitude, "cycles": [1, 0]},
                                         {"amplitude": 0.6 * amplitude, "cycles": [0, 1], "phase": 0.4}]},
                   "light": {"zenith": 10.0}},
         "axes": {"method": [method], "radius": [radius]}, "cells": [{"frames": frames, "period_frames": 17}],
         "sweep": {"cross_cells": True}}
    cells = sweep_from_dict(d).expand()
    maps, refs, D = [], [], []
    for c in cells:
        res = render(c.scene, method=method, radius=radius, repeats=1)
        maps.append(res.map)
        D.append(res.largest_displacement)
        refs.append(stratified_reference(c.scene, 8, check=False).mean)
    hz = cells[0].scene.wave_omega(cells[0].scene.waves[0]) / (2 * math.pi)
    assert hz == pytest.approx(30 / 17, rel=1e-12)          # the period is exactly 17 frames
    return flicker_measures(np.stack(maps), np.stack(refs), 1 / 30, hz, periodic=True), max(D)


@pytest.mark.slow
def test_a_window_too_small_for_the_travelling_crests_pops(gl):
    m, D = travelling_sequence(0.045, radius=2)
    assert 3.0 < D < 4.0                                  # R = 2 holds about half the displacement
    assert m["captured_energy_max"] < 0.6                 # the light beyond the window is lost ...
    assert m["pop_pixels"] > 0                            # ... and pops in and out where crests pass
    assert m["map_change_mean"] > THRESHOLDS.flicker_change_ratio * m["reference_change_mean"]
    assert flickers(m)


@pytest.mark.slow
def test_a_window_well_beyond_gentle_waves_is_steady(gl):
    m, D = travelling_sequence(0.003, radius=4)
    assert D < 0.5
    assert m["captured_energy_min"] > 1 - 1e-5 and m["captured_energy_max"] < 1 + 1e-5
    assert m["pop_pixels"] == 0 and m["pop_ratio_max"] < 0.75
    assert m["invented_change_mean"] < 0.5 * m["reference_change_mean"]
    assert m["map_change_mean"] < THRESHOLDS.flicker_change_ratio * m["reference_change_mean"]
    assert flickers(m) == []
