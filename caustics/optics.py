"""The physics, once, in float64: Snell refraction, Fresnel transmittance,
the beam weight and where a refracted beam lands on the ground.

The GLSL pre-passes (methods/shaders/optics.glsl) state the same formulas;
tests/test_prepass_matches_optics.py pins the two equal.

Conventions: the light travels along ``l`` (unit, pointing down); the surface
normal is the unnormalised ``N = (-h_x, -h_y, 1)`` pointing up into the air.
"""
from __future__ import annotations

import math

import numpy as np


def fresnel_transmittance(cos_i, cos_t, ior):
    """Unpolarised Fresnel transmittance from air (n=1) into a medium of index ``ior``."""
    rs = (cos_i - ior * cos_t) / (cos_i + ior * cos_t)
    rp = (ior * cos_i - cos_t) / (ior * cos_i + cos_t)
    return 1.0 - 0.5 * (rs * rs + rp * rp)


def refracted_angle(zenith_deg: float, ior: float) -> float:
    """Refracted angle (radians) of the sun through flat water (Snell)."""
    return math.asin(math.sin(math.radians(zenith_deg)) / ior)


def flat_irradiance(zenith_deg: float, ior: float) -> float:
    """Ground irradiance under flat water, in units of E_perp: cos(zenith) * T(zenith)."""
    ci = math.cos(math.radians(zenith_deg))
    ct = math.cos(refracted_angle(zenith_deg, ior))
    return ci * float(fresnel_transmittance(ci, ct, ior))


def refract(l, hx, hy, ior):
    """Refract direction ``l`` (3,) at surfaces of slopes ``hx, hy`` (arrays).

    Returns ``(t, cos_i, cos_t, facing)``: the unit refracted direction (..., 3),
    the cosines of incidence and refraction, and whether the surface faces the
    sun (``-l . N > 0``).  Where it does not, ``cos_i`` is clamped to 0.
    """
    hx = np.asarray(hx, dtype=np.float64)
    hy = np.asarray(hy, dtype=np.float64)
    inv_len = 1.0 / np.sqrt(hx * hx + hy * hy + 1.0)
    nx, ny, nz = -hx * inv_len, -hy * inv_len, inv_len
    cos_i_raw = -(l[0] * nx + l[1] * ny + l[2] * nz)
    facing = cos_i_raw > 0
    cos_i = np.maximum(cos_i_raw, 0.0)
    eta = 1.0 / ior
    cos_t = np.sqrt(np.maximum(1.0 - eta * eta * (1.0 - cos_i * cos_i), 0.0))
    k = eta * cos_i - cos_t
    t = np.stack([eta * l[0] + k * nx, eta * l[1] + k * ny, eta * l[2] + k * nz], axis=-1)
    return t, cos_i, cos_t, facing


def beam_weight(l, hx, hy, ior, weight: str = "physical", zenith_deg: float = 0.0):
    """Light a beam of unit horizontal cross-section carries, in units of E_perp.

    ``physical``: ``T(local angle) * (-l . N)`` with the unnormalised ``N``
    (the projected area of the surface patch), clamped at 0 where the patch
    faces away from the sun.  ``unit``: the talk's equal beams, each
    ``cos(zenith) * T(zenith)`` so flat water comes out right.
    """
    hx = np.asarray(hx, dtype=np.float64)
    if weight == "unit":
        return np.full(np.shape(hx), flat_irradiance(zenith_deg, ior))
    if weight != "physical":
        raise ValueError(f"unknown beam weight '{weight}' (expected 'physical' or 'unit')")
    _, cos_i, cos_t, facing = refract(l, hx, hy, ior)
    proj = l[0] * np.asarray(hx) + l[1] * np.asarray(hy) - l[2]  # -l . N
    T = fresnel_transmittance(cos_i, cos_t, ior)
    return np.where(facing, T * np.maximum(proj, 0.0), 0.0)


def ground_offset(l, hx, hy, height_above_ground, ior):
    """Horizontal offset (dx, dy), in metres, from a surface point to where its refracted beam lands."""
    t, _, _, _ = refract(l, hx, hy, ior)
    s = np.asarray(height_above_ground) / np.maximum(-t[..., 2], 1e-12)
    return s * t[..., 0], s * t[..., 1]


def flat_offset_pixels(zenith_deg: float, azimuth_deg: float, ior: float, depth: float, texel: float):
    """The offset o = depth * tan(theta_t) along the sun's azimuth, in pixels (x, y)."""
    tt = math.tan(refracted_angle(zenith_deg, ior))
    a = math.radians(azimuth_deg)
    return depth * tt * math.cos(a) / texel, depth * tt * math.sin(a) / texel


def central_slopes(h: np.ndarray, texel: float):
    """dh/dx, dh/dy by central differences with periodic wrap (array [i, j], i = y)."""
    hx = (np.roll(h, -1, axis=1) - np.roll(h, 1, axis=1)) / (2 * texel)
    hy = (np.roll(h, -1, axis=0) - np.roll(h, 1, axis=0)) / (2 * texel)
    return hx, hy


def surface_tile_mean(scene, samples: int | None = None) -> float:
    """The closed-form tile mean of the ground irradiance: sum of T * (-l . N) dA / L^2.

    Energy conservation over a periodic tile (METHOD.md): every photon entering the
    tile's water lands on the tile's ground (wrapped), so the ground's mean equals
    the light transmitted through the surface per unit horizontal area.  Evaluated
    with the exact slopes on a ``samples x samples`` midpoint grid (default 8 per
    texel and 64 per shortest wavelength; the integrand is smooth and periodic, so
    the midpoint rule converges spectrally).  Valid while no texel faces away from
    the sun and no crest shadows another.
    """
    from .scene import surface_grid
    if samples is None:
        per_wave = 64 * scene.resolution / max(scene.shortest_wavelength_texels(), 1e-9)
        samples = int(max(8 * scene.resolution, per_wave))
        samples += (-samples) % scene.resolution  # height maps need a multiple of the resolution
    _, hx, hy = surface_grid(scene, samples, 0.5)
    return float(np.mean(beam_weight(scene.light.direction, hx, hy, scene.ior, "physical")))
