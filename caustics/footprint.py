"""Footprint beams in float64: the mirror of ``two-pass-footprint``'s pre-pass and its ``N x N`` gather.

``two-pass-footprint`` (derivation: :mod:`caustics.methods.two_pass_footprint`)
lands every texel's beam as an axis-aligned box of widths ``(wx, wy)`` pixels,
centred at its hit, instead of the one-texel square.  This module states its
arithmetic plainly, for the tests to prove the GLSL against and for
``--radius auto`` to count what the window keeps:

* :func:`fourth_order_slopes`: ``dh/dx, dh/dy`` by the five-point central
  difference (periodic wrap);
* :func:`beams_from_heights`: the pre-pass: hits and weights from those slopes
  (:mod:`caustics.optics`), and the widths from the neighbours' hits
  (:func:`footprint_widths`);
* :func:`box_fraction`: the part of a box in a pixel, the factor that replaces the tent;
* :func:`gather_oracle`: the ``N x N`` gather with those factors;
* :func:`captured_fraction` and :func:`reach`: the light a window of radius R keeps,
  and the smallest R that keeps every box whole.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import optics
from .beams import Beams, search_centre, window_capture
from .scene import Scene

#: Narrowest box, pixels.  A focal line has width 0; a box this narrow deposits it in the
#: pixel its centre lands in exactly as a narrower one would unless it straddles a pixel
#: edge, and it bounds the float32 rounding of the fraction (~ ulp(distance) / width).
MIN_WIDTH = 1.0 / 16.0


@dataclass
class FootprintBeams(Beams):
    wx: np.ndarray = None   # box width along x, pixels  [i, j]
    wy: np.ndarray = None   # ... along y


def _five_point(a: np.ndarray, axis: int) -> np.ndarray:
    """d a / d index by ``(8 (a[+1] - a[-1]) - (a[+2] - a[-2])) / 12``, periodic (error O(h^4))."""
    r = lambda k: np.roll(a, -k, axis=axis)  # noqa: E731  r(k)[j] = a[j + k]
    return (8.0 * (r(1) - r(-1)) - (r(2) - r(-2))) / 12.0


def fourth_order_slopes(h: np.ndarray, texel: float):
    """dh/dx, dh/dy (array [i, j], i = y) by the five-point central difference, periodic."""
    return _five_point(h, 1) / texel, _five_point(h, 0) / texel


def footprint_widths(dx: np.ndarray, dy: np.ndarray):
    """Box widths ``(wx, wy)`` of the beams whose hits are texel centre + ``(dx, dy)`` (pixels).

    The hit of texel ``(i, j)`` is ``X = j + 0.5 + dx``, ``Y = i + 0.5 + dy``; its steps
    to the neighbouring texels' hits are ``dX/dj = 1 + d(dx)/dj``, ``dX/di = d(dx)/di``
    (and the same for Y), by the five-point difference.  The cell's image is the
    parallelogram those steps span; the box with its variance along x has width
    ``hypot(dX/dj, dX/di)``, along y ``hypot(dY/dj, dY/di)``; at least :data:`MIN_WIDTH`.
    """
    dXj, dXi = 1.0 + _five_point(dx, 1), _five_point(dx, 0)
    dYj, dYi = _five_point(dy, 1), 1.0 + _five_point(dy, 0)
    return np.maximum(np.hypot(dXj, dXi), MIN_WIDTH), np.maximum(np.hypot(dYj, dYi), MIN_WIDTH)


def beams_from_heights(scene: Scene, h: np.ndarray, weight: str = "physical") -> FootprintBeams:
    """What the footprint pre-pass computes, in float64, from heights ``h``."""
    h = np.asarray(h, dtype=np.float64)
    hx, hy = fourth_order_slopes(h, scene.texel)
    l = scene.light.direction
    ox, oy = optics.ground_offset(l, hx, hy, scene.depth + h, scene.ior)
    facing = optics.refract(l, hx, hy, scene.ior)[3]
    w = optics.beam_weight(l, hx, hy, scene.ior, weight, scene.light.zenith)
    dx, dy = ox / scene.texel, oy / scene.texel
    wx, wy = footprint_widths(dx, dy)
    return FootprintBeams(dx, dy, w, int(np.count_nonzero(~facing)), wx, wy)


def box_overlap(e, width):
    """Length of the overlap of the box ``[e - width/2, e + width/2]`` with the pixel ``[-1/2, 1/2]``.

    ``clamp((1 + width)/2 - |e|, 0, min(1, width))``: written so that a narrow box
    loses no precision to the cancellation of its two edges.  ``width = 1`` gives the
    tent ``max(0, 1 - |e|)``.
    """
    return np.clip(0.5 * (1.0 + width) - np.abs(e), 0.0, np.minimum(1.0, width))


def box_fraction(e, width):
    """The part of a box of ``width`` pixels centred ``e`` pixels from a pixel's centre that lies in it."""
    return box_overlap(e, width) / width


def gather_oracle(beams: FootprintBeams, radius: int, centre: tuple[int, int] = (0, 0)) -> np.ndarray:
    """The ``N x N`` gather, N = 2R+1, of boxes, in float64.

    Pixel ``p`` sums, over texels ``t = p - centre + k`` (``k`` in ``[-R, R]^2``,
    wrapped periodically), the beam's weight times the part of its box in the pixel:
    ``box_fraction(dx + kx - cx, wx) * box_fraction(dy + ky - cy, wy)``.
    """
    n = beams.weight.shape[0]
    cx, cy = centre
    out = np.zeros((n, n))
    for ky in range(-radius, radius + 1):
        for kx in range(-radius, radius + 1):
            sx, sy = cx - kx, cy - ky   # roll so out[p] sees texel p - c + k (as caustics.beams.gather_oracle)
            roll = lambda a: np.roll(a, (sy, sx), axis=(0, 1))  # noqa: E731
            fx = box_fraction(roll(beams.dx) + (kx - cx), roll(beams.wx))
            fy = box_fraction(roll(beams.dy) + (ky - cy), roll(beams.wy))
            out += roll(beams.weight) * fx * fy
    return out


def _window_mass(d: np.ndarray, width: np.ndarray, c: int, radii: np.ndarray) -> np.ndarray:
    """Part of boxes at offsets ``d`` (widths ``width``) on pixel offsets ``[c-R, c+R]``: (len(radii), d.size)."""
    lo = np.maximum(d[None, :] - 0.5 * width[None, :], c - radii[:, None] - 0.5)
    hi = np.minimum(d[None, :] + 0.5 * width[None, :], c + radii[:, None] + 0.5)
    return np.maximum(hi - lo, 0.0) / width[None, :]


def captured_fraction(scene: Scene, beams: FootprintBeams, radii) -> np.ndarray:
    """Fraction of the beams' light the footprint gather keeps at each radius in ``radii``."""
    d, wd = (beams.dx, beams.dy), (beams.wx, beams.wy)
    return window_capture(scene, beams, radii,
                          lambda axis, lit, c, r: _window_mass(d[axis].ravel()[lit], wd[axis].ravel()[lit], c, r))


def reach(scene: Scene, beams: FootprintBeams) -> int:
    """The smallest R whose window holds every lit beam's box whole (so the gather keeps all its light)."""
    cx, cy = search_centre(scene)
    lit = beams.weight > 0
    if not np.any(lit):
        return 0
    # Box [d - w/2, d + w/2] within pixel offsets [c - R - 1/2, c + R + 1/2].
    ex = np.abs(beams.dx[lit] - cx) + 0.5 * beams.wx[lit] - 0.5
    ey = np.abs(beams.dy[lit] - cy) + 0.5 * beams.wy[lit] - 0.5
    return max(0, int(math.ceil(float(max(ex.max(), ey.max())))))
