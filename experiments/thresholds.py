"""Where a cell counts as broken, and when a timing or an error is trustworthy: every threshold once.

The runner (the ``overestimate`` column) and the report (its failure cases, marks and
warnings, and the table of thresholds it prints) read these values from here only.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields


@dataclass(frozen=True)
class Thresholds:
    """The thresholds, each with the sentence the report prints for it (``describe``)."""

    # Underestimation: the gather can only lose light; losing more than 1% where the user is done
    # choosing R (the largest R swept, or the R that 'auto' chose) is the method failing the scene.
    capture_fraction: float = 0.99
    # Distribution error: the light is there but in the wrong place.  10% relative L1 is where a
    # caustic's lines visibly move or blur at the map's own resolution.
    distribution_rel_l1: float = 0.10
    # Overestimation: captured energy above 1 + max(tolerance, sigmas x its standard error).
    # float32 sums of the two maps differ by ~1e-5, so 0.1% is far above rounding.
    overestimate_tolerance: float = 1e-3
    overestimate_sigmas: float = 3.0
    # Fireflies: a pixel brighter than this multiple of the reference's brightest pixel.
    firefly_peak_ratio: float = 2.0
    # Flicker (animated sequences, experiments/flicker.py).  A map that changes between frames by more than
    # this multiple of the reference's own change shimmers: an error that travels with the waves changes the
    # map as much as the truth changes (ratio ~1), a frozen map not at all (0).  The methods that render
    # the continuous surface (mesh-warp, the footprint two-pass) stay within 1.03 on the flicker preset.
    flicker_change_ratio: float = 1.25
    # Light popping in and out: the captured energy's range over the frames (the tile's true light is the
    # same in every frame of a travelling pattern, so a steady method's is too).
    flicker_energy_swing: float = 0.01
    # Pops: a pixel's jump between two frames above pop_factor x the reference's largest jump at that
    # pixel (or a neighbour) over the whole sequence, plus pop_floor x the reference's tile mean.
    pop_factor: float = 2.0
    pop_floor: float = 0.05
    # Timing: fewer frames than this, or cells of one workload whose medians spread by more than
    # this fraction of their median, get a spread warning.
    min_timed_frames: int = 20
    timing_spread: float = 0.25
    # The real-time budget line: one frame at 60 Hz.
    frame_budget_ms: float = 1000.0 / 60.0

    def overestimate_limit(self, stderr=None) -> float:
        """The captured energy above which a cell overestimates (``1 + max(tol, sigmas * stderr)``)."""
        se = float(stderr) if stderr is not None and math.isfinite(float(stderr)) else 0.0
        return 1.0 + max(self.overestimate_tolerance, self.overestimate_sigmas * se)

    def overestimates(self, captured_energy, stderr=None) -> bool:
        try:
            ce = float(captured_energy)
        except (TypeError, ValueError):
            return False
        return math.isfinite(ce) and ce > self.overestimate_limit(stderr)

    def describe(self) -> list[tuple[str, object, str]]:
        """(name, value, what it decides) for every threshold, in declaration order."""
        text = {
            "capture_fraction": "underestimation: captured energy below this at the largest R swept for the scene "
                                "(or at the R that 'auto' chose); also the '99 % of the light' of R99",
            "distribution_rel_l1": "distribution error: relative L1 above this although the light is captured "
                                   "(captured energy >= capture_fraction), at the same R",
            "overestimate_tolerance": "overestimation: captured energy above 1 + max(this, "
                                      "overestimate_sigmas x its standard error), at any R",
            "overestimate_sigmas": "standard errors of the reference's tile sum in the overestimation limit",
            "firefly_peak_ratio": "fireflies: the map's brightest pixel above this multiple of the reference's "
                                  "brightest pixel",
            "flicker_change_ratio": "flicker: an animated sequence whose map changes between frames, "
                                    "mean ||M_t+1 - M_t||_1, by more than this multiple of the reference's own "
                                    "change, mean ||R_t+1 - R_t||_1",
            "flicker_energy_swing": "flicker: an animated sequence whose captured energy ranges (max - min over "
                                    "its frames) by more than this",
            "pop_factor": "flicker (pops): a pixel whose jump between two frames is above this multiple of the "
                          "reference's largest jump at that pixel or its neighbours over the sequence (+ pop_floor)",
            "pop_floor": "pops: the allowance's floor, as a fraction of the reference's tile mean",
            "min_timed_frames": "timing warning: fewer timed frames per cell than this",
            "timing_spread": "timing warning: cells of one workload (method, R, resolution, renderer) whose "
                             "frame-time medians spread (max - min) by more than this fraction of their median",
            "frame_budget_ms": "the 60 Hz frame budget drawn on the speed figures (ms)",
        }
        return [(f.name, getattr(self, f.name), text[f.name]) for f in fields(self)]


THRESHOLDS = Thresholds()
