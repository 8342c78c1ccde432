"""Beams of the height texture in float64: the pre-pass's mirror and the brute-force oracle.

Every height texel is a beam of one-texel square cross-section.  ``Beams``
holds, per texel, where it lands relative to the texel's own centre (pixels) and
the light it carries (units of E_perp per pixel area).  :func:`gather_oracle` is
the ``N x N`` gather written as plainly as possible; the tests prove the GLSL
passes against it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import optics
from .scene import Scene


@dataclass
class Beams:
    dx: np.ndarray        # ground hit minus texel centre, x, pixels  [i, j]
    dy: np.ndarray        # ... y
    weight: np.ndarray    # light carried (0 where the texel faces away from the sun)
    facing_away: int      # texels with -l . N <= 0 (weight clamped to 0)


def search_centre(scene: Scene) -> tuple[int, int]:
    """Per-axis shift of the search window: ``floor(o + 0.5)`` of the flat-water offset (METHOD.md)."""
    ox, oy = optics.flat_offset_pixels(scene.light.zenith, scene.light.azimuth, scene.ior, scene.depth, scene.texel)
    return int(math.floor(ox + 0.5)), int(math.floor(oy + 0.5))


def beams_from_heights(scene: Scene, h: np.ndarray, weight: str = "physical") -> Beams:
    """What the pre-pass computes, in float64, from heights ``h`` (normals by periodic central differences)."""
    h = np.asarray(h, dtype=np.float64)
    hx, hy = optics.central_slopes(h, scene.texel)
    l = scene.light.direction
    ox, oy = optics.ground_offset(l, hx, hy, scene.depth + h, scene.ior)
    w_phys = optics.beam_weight(l, hx, hy, scene.ior, "physical")
    facing = optics.refract(l, hx, hy, scene.ior)[3]
    w = w_phys if weight == "physical" else optics.beam_weight(l, hx, hy, scene.ior, weight, scene.light.zenith)
    return Beams(ox / scene.texel, oy / scene.texel, w, int(np.count_nonzero(~facing)))


def largest_displacement(scene: Scene, beams: Beams) -> float:
    """max(|dx|, |dy|) in pixels of the beams' hits from where flat water would put them, over beams of positive weight."""
    ox, oy = optics.flat_offset_pixels(scene.light.zenith, scene.light.azimuth, scene.ior, scene.depth, scene.texel)
    lit = beams.weight > 0
    if not np.any(lit):
        return 0.0
    return float(max(np.max(np.abs(beams.dx[lit] - ox)), np.max(np.abs(beams.dy[lit] - oy))))


def radius_over_displacement(radius, displacement):
    """R / D, the window radius over the largest displacement (pixels); infinite where D <= 0 (flat
    water: no light leaves any window).  Scalars or arrays (then elementwise)."""
    r, d = np.asarray(radius, dtype=np.float64), np.asarray(displacement, dtype=np.float64)
    out = np.where(d > 0, r / np.where(d > 0, d, 1.0), np.inf)
    return float(out) if out.ndim == 0 else out


def window_capture(scene: Scene, beams: Beams, radii, axis_mass) -> np.ndarray:
    """Fraction of the beams' light a window of each radius in ``radii`` keeps.

    The weight-averaged product, over lit beams, of the part of each beam inside the
    window along x and along y; ``axis_mass(axis, lit, c, radii)`` gives that part for
    axis 0 (x) or 1 (y), the window centred on ``c``, shape ``(len(radii), lit beams)``.
    """
    radii = np.asarray(radii, dtype=np.int64)
    cx, cy = search_centre(scene)
    w = beams.weight.ravel()
    lit = w > 0
    total = float(np.sum(w))
    if total <= 0:
        return np.ones(radii.shape)
    return (axis_mass(0, lit, cx, radii) * axis_mass(1, lit, cy, radii)) @ w[lit] / total


def gather_oracle(beams: Beams, radius: int, centre: tuple[int, int] = (0, 0)) -> np.ndarray:
    """The ``N x N`` gather, N = 2R+1, in float64.

    Pixel ``p`` sums, over texels ``t = p - centre + k`` (``k`` in ``[-R, R]^2``,
    wrapped periodically), the beam's weight times the overlap of a unit square at
    its hit with the pixel: ``max(0, 1-|dx|) * max(0, 1-|dy|)``.
    """
    n = beams.weight.shape[0]
    cx, cy = centre
    out = np.zeros((n, n))
    for ky in range(-radius, radius + 1):
        for kx in range(-radius, radius + 1):
            # Texel t = p - c + k sits at [i, j] = [p_y - cy + ky, p_x - cx + kx]: roll so out[p] sees it.
            sx, sy = cx - kx, cy - ky
            w = np.roll(beams.weight, (sy, sx), axis=(0, 1))
            dx = np.roll(beams.dx, (sy, sx), axis=(0, 1)) + (kx - cx)
            dy = np.roll(beams.dy, (sy, sx), axis=(0, 1)) + (ky - cy)
            out += w * np.maximum(0.0, 1.0 - np.abs(dx)) * np.maximum(0.0, 1.0 - np.abs(dy))
    return out
