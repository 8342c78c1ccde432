"""``--radius auto``: the smallest R whose window captures a requested fraction of the light.

The gather loses exactly the part of each beam's tent that falls on pixels
outside its window.  For a beam landing ``d`` pixels (per axis) from its texel,
the window of radius R around the search centre ``c`` keeps the tent mass
``sum_{k=c-R}^{c+R} max(0, 1 - |d - k|)`` per axis; the captured fraction of the
map is the weight-averaged product of the two.  This is evaluated from the
height field alone (the float64 mirror of the pre-pass, no rendering), for all R
at once, so the rule is exact for the method's own beams; the experiments
(``experiments/presets/predictive.toml``) check it against the references on
scenes it was never tuned on, and chart captured energy against R / D (D = the
largest displacement) to show how the curves collapse.
"""
from __future__ import annotations

import math

import numpy as np

from .beams import Beams, beams_from_heights, largest_displacement, radius_over_displacement, window_capture
from .errors import InputError
from .scene import Scene


def _window_mass(d: np.ndarray, c: int, radii: np.ndarray) -> np.ndarray:
    """Tent mass of beams at offsets ``d`` inside ``[c-R, c+R]``, for each R: shape (len(radii), d.size)."""
    # The tent max(0, 1-|d-k|) is nonzero for k = floor(d) and floor(d)+1 only.
    k0 = np.floor(d)
    w0 = 1.0 - (d - k0)        # mass on pixel offset k0
    w1 = d - k0                # mass on pixel offset k0 + 1
    lo = c - radii[:, None]
    hi = c + radii[:, None]
    in0 = (k0[None, :] >= lo) & (k0[None, :] <= hi)
    in1 = (k0[None, :] + 1 >= lo) & (k0[None, :] + 1 <= hi)
    return in0 * w0[None, :] + in1 * w1[None, :]


def captured_fraction(scene: Scene, beams: Beams, radii) -> np.ndarray:
    """Fraction of the beams' light the gather keeps at each radius in ``radii``."""
    d = (beams.dx, beams.dy)
    return window_capture(scene, beams, radii, lambda axis, lit, c, r: _window_mass(d[axis].ravel()[lit], c, r))


# float64 arrays of n^2 the beams and one radius's window masses hold at once (heights, slopes,
# refraction, offsets, weights and their temporaries), counted generously.
ARRAYS_PER_TEXEL = 32


def memory_needed(resolution: int) -> int:
    """Host bytes :func:`auto_radius` allocates at this resolution."""
    return ARRAYS_PER_TEXEL * 8 * resolution * resolution


def auto_radius(scene: Scene, fraction: float | None = None, weight: str = "physical", heights=None,
                memory_budget: int | None = None, method: str | None = None) -> dict:
    """The smallest R capturing at least ``fraction`` of the light, with the numbers behind it.

    A method whose beams are not one-texel tents names, as ``window_model``, a module
    with its own ``beams_from_heights``, ``captured_fraction`` and ``reach`` (the
    smallest R keeping all its light): ``two-pass-footprint``'s boxes
    (:mod:`caustics.footprint`) need the window to hold the box, not just its centre.

    The captured fraction never decreases with R (every beam's window mass grows with
    the window, and floating-point addition is monotone), so the smallest R is found
    by bisection over ``[0, ceil(D) + 2]``, one radius at a time: memory stays
    ``O(n^2)`` however far the beams land, and is checked against ``memory_budget``
    (default: the methods' budget) before anything is allocated.  ``fraction``,
    ``memory_budget`` and ``method`` default to :data:`caustics.methods.DEFAULTS`.
    """
    from .methods import DEFAULTS, resolve_method
    from .methods.base import _size
    fraction = DEFAULTS.energy_fraction if fraction is None else fraction
    if isinstance(fraction, bool) or not isinstance(fraction, (int, float)) or not 0 < fraction <= 1:
        raise InputError(f"energy fraction: must be a number in (0, 1], got {fraction!r}")
    budget = DEFAULTS.memory_budget if memory_budget is None else memory_budget
    need = memory_needed(scene.resolution)
    if need > budget:
        raise InputError(f"--radius auto at {scene.resolution}^2 needs {_size(need)} of memory, over the budget "
                         f"of {_size(budget)} (--memory-budget raises it)")
    h = np.asarray(scene.heights() if heights is None else heights, dtype=np.float32)
    model = getattr(resolve_method(DEFAULTS.method if method is None else method), "window_model", None)
    if model is None:
        beams = beams_from_heights(scene, h, weight)
        D = largest_displacement(scene, beams)
        r_max = int(math.ceil(D)) + 2  # R >= D + 1 captures everything (see the energy test)
        fraction_at = captured_fraction
    else:
        beams = model.beams_from_heights(scene, h, weight)
        D = largest_displacement(scene, beams)
        r_max = model.reach(scene, beams)
        fraction_at = model.captured_fraction
    known: dict[int, float] = {}

    def frac(r: int) -> float:
        if r not in known:
            known[r] = float(fraction_at(scene, beams, [r])[0])
        return known[r]

    lo, hi = 0, r_max
    if frac(hi) < fraction - 1e-12:
        r = r_max
    else:
        while lo < hi:  # invariant: frac(hi) reaches the fraction
            mid = (lo + hi) // 2
            if frac(mid) >= fraction - 1e-12:
                hi = mid
            else:
                lo = mid + 1
        r = hi
    rod = radius_over_displacement(r, D)
    return {"radius": r, "fraction_requested": fraction, "fraction_predicted": frac(r),
            "largest_displacement_px": D, "radius_over_displacement": rod if math.isfinite(rod) else None}
