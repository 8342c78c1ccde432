"""The noise-free reference of the continuous surface: stratified beams, binned.

Every height texel is split into ``s x s`` sub-beams at the cell centres of the
fine grid ``m = s * resolution`` (``x = (j + 0.5) * size / m``).  Each sub-beam
carries ``T(local angle) * (-l . N) dA`` (:func:`caustics.optics.beam_weight`,
clamped at 0 where the surface faces away from the sun), refracts once
(:func:`caustics.optics.ground_offset`), and is deposited into the ground pixels
where it lands, wrapped periodically, accumulated in float64 with ``np.bincount``:
as a point into the pixel its centre lands in (``deposit="point"``, nearest
pixel), or (``deposit="area"``, the default) as a square of its own cross-section
split over the pixels it overlaps.  The map is in units of ``E_perp``: a sub-beam
of horizontal area ``(texel / s)^2`` adds ``weight / s^2``.

What this computes is the box filter over each pixel of the ground irradiance of
the continuous surface, by a midpoint rule over the surface: each pixel value is
``(1 / texel^2) * integral of w over the surface points that land in the pixel``,
sampled at ``m^2`` points.  It converges as ``s`` grows (the error is set by the
sub-beams near the preimage of a pixel edge), needs no random numbers, and
conserves the tile's energy exactly: the tile mean is the midpoint sum of ``w``
over the surface, spectrally accurate for the smooth periodic surfaces of the
project.

The surface is the project's one continuous surface (:mod:`caustics.scene`):
``waves`` analytically (:func:`caustics.scene.surface_points`, the same sums as
``surface_grid``), a height map through its periodic band-limited interpolant
(:func:`caustics.scene.surface_grid`), which is also what the Mitsuba mesh samples.

The model (METHOD.md) holds only while the light takes one refraction and no crest
gets in the way.  Beyond it this reference is *not* the physical answer, so it
checks and reports (``flags``, and the ``validity`` attribute) rather than
silently returning a wrong map:

* sub-beams whose surface faces away from the sun (``-l . N <= 0``, weight 0);
* sun shadowing: the incoming sun ray to a surface point hits the surface upstream
  (marched back along the sun's azimuth over the periodic surface until the ray
  rises above the highest crest);
* re-hits: the refracted ray meets the surface again between its start and the
  ground (marched along the ray until it is below the lowest trough).

Both marches are skipped where a slope bound proves them empty (a surface whose
slope along the path stays below the ray's own slope cannot cross it), and run on a
strided subset of the sub-beams when there are more than ``max_check_points``.
"""
from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass

import numpy as np
from scipy.ndimage import maximum_filter

from caustics import optics
from caustics.provenance import map_attributes
from caustics.scene import Scene, surface_grid, surface_points

from .result import ReferenceResult

METHOD_NAME = "stratified"
CHUNK_ELEMENTS = 1 << 20          # sub-beams processed at once (bounds memory to ~100 MB)
DEFAULT_MAX_CHECK_POINTS = 1 << 16
MARCH_STEP_TEXELS = 0.125         # horizontal march step of the validity checks, in texels


@dataclass
class ValidityFlags:
    """What the validity checks found; ``valid`` is True only when all counts are 0."""
    sub_beams: int
    facing_away: int                  # sub-beams with -l . N <= 0 (weight clamped to 0), all sub-beams counted
    sun_shadowed: int                 # checked points whose incoming sun ray hits the surface upstream
    sun_shadow_checked: int           # points checked for that (0: ruled out by the slope bound)
    refracted_rehit: int              # checked points whose refracted ray meets the surface again
    refracted_rehit_checked: int      # points marched for that (the rest were ruled out by the slope bound)
    check_stride: int                 # sub-beams checked: every check_stride-th along each axis
    affected_energy_fraction: float   # of the checked points' light, the part carried by flagged beams
    max_upstream_slope: float         # max over the sub-beams of the surface's rise towards the sun, -(a . grad h)
    cot_zenith: float                 # the bound on that slope under which the model holds (inf at zenith 0)

    @property
    def valid(self) -> bool:
        return self.facing_away == 0 and self.sun_shadowed == 0 and self.refracted_rehit == 0

    @property
    def facing_away_fraction(self) -> float:
        return self.facing_away / self.sub_beams

    def problems(self) -> list[str]:
        """One readable line per problem found (empty when valid)."""
        out = []
        if self.facing_away:
            out.append(f"{self.facing_away} of {self.sub_beams} sub-beams face away from the sun "
                       f"(max upstream slope {self.max_upstream_slope:.4g} >= cot(zenith) {self.cot_zenith:.4g}); "
                       "their light is clamped to 0")
        if self.sun_shadowed:
            out.append(f"{self.sun_shadowed} of {self.sun_shadow_checked} checked surface points lie in a crest's shadow")
        if self.refracted_rehit:
            out.append(f"{self.refracted_rehit} of {self.refracted_rehit_checked} marched refracted rays hit the surface again")
        return out

    def to_dict(self) -> dict:
        d = asdict(self)
        d["valid"] = self.valid
        d["facing_away_fraction"] = self.facing_away_fraction
        d["problems"] = self.problems()
        return d


# ---------------------------------------------------------------- the surface
class _Surface:
    """Heights and slopes of the scene's continuous surface on the fine grid, by rows, and at any point."""

    def __init__(self, scene: Scene, m: int):
        self.scene, self.m = scene, m
        self.cell = scene.size / m
        self.centres = (np.arange(m) + 0.5) * self.cell
        self._grid = surface_grid(scene, m, 0.5) if scene.heightmap_data is not None else None

    def rows(self, r0: int, r1: int):
        """(h, h_x, h_y) of fine-grid rows [r0, r1) (arrays (r1-r0, m))."""
        if self._grid is not None:
            return tuple(g[r0:r1] for g in self._grid)
        return surface_points(self.scene, self.centres[None, :], self.centres[r0:r1, None])

    def patch(self, r0: int, r1: int, c0: int, c1: int):
        """Fine-grid rows [r0, r1) and columns [c0, c1), indices taken periodically: their
        unwrapped coordinates (x of the columns, y of the rows) and (h, h_x, h_y)."""
        xs = (np.arange(c0, c1) + 0.5) * self.cell
        ys = (np.arange(r0, r1) + 0.5) * self.cell
        if self._grid is not None:
            ix = np.ix_(np.arange(r0, r1) % self.m, np.arange(c0, c1) % self.m)
            return xs, ys, tuple(g[ix] for g in self._grid)
        return xs, ys, surface_points(self.scene, xs[None, :], ys[:, None])

    def subgrid(self, idx: np.ndarray):
        """(h, h_x, h_y) at the fine-grid points of rows and columns ``idx``."""
        if self._grid is not None:
            return tuple(g[np.ix_(idx, idx)] for g in self._grid)
        c = self.centres[idx]
        return surface_points(self.scene, c[None, :], c[:, None])

    def height_at(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """h at arbitrary points (periodic): exact for waves, bilinear on the fine grid for height maps."""
        if self._grid is None:
            return surface_points(self.scene, x, y)[0]
        g = self._grid[0]
        u = np.mod(x, self.scene.size) / self.cell - 0.5
        v = np.mod(y, self.scene.size) / self.cell - 0.5
        j0, i0 = np.floor(u).astype(np.int64), np.floor(v).astype(np.int64)
        fu, fv = u - j0, v - i0
        m = self.m
        j0, i0 = j0 % m, i0 % m
        j1, i1 = (j0 + 1) % m, (i0 + 1) % m
        return ((g[i0, j0] * (1 - fu) + g[i0, j1] * fu) * (1 - fv)
                + (g[i1, j0] * (1 - fu) + g[i1, j1] * fu) * fv)

    def bounds(self, a: np.ndarray):
        """(highest h, lowest h, steepest |grad h|, steepest rise towards the sun -(a . grad h)), upper bounds.

        Waves: sums over the waves (exact bounds).  Height maps: those of the bilinear
        interpolation of the fine grid, which is the surface the check marches see.
        """
        sc = self.scene
        if self._grid is None:
            k = [(abs(w.amplitude) * 2 * math.pi / sc.size, w.cycles) for w in sc.waves]
            amp = sum(abs(w.amplitude) for w in sc.waves)
            return (amp, -amp, sum(ak * math.hypot(*c) for ak, c in k),
                    sum(ak * abs(a[0] * c[0] + a[1] * c[1]) for ak, c in k))
        g = self._grid[0]
        grad = math.hypot(float(np.max(np.abs(np.roll(g, -1, 1) - g))),
                          float(np.max(np.abs(np.roll(g, -1, 0) - g)))) / self.cell
        return float(g.max()), float(g.min()), grad, grad


# ---------------------------------------------------------------- the reference
DEPOSITS = ("footprint", "area", "point")


def stratified_reference(scene: Scene, supersample: int = 16, *, deposit: str = "footprint", check: bool = True,
                         max_check_points: int = DEFAULT_MAX_CHECK_POINTS) -> ReferenceResult:
    """The noise-free caustic map of ``scene`` with ``supersample^2`` sub-beams per texel.

    ``deposit``: how a sub-beam's light reaches the pixels.  ``"point"``: all of it
    into the pixel its centre lands in (nearest pixel), an ``O(1/s)`` error per pixel
    from the sub-beams whose preimage straddles a pixel edge.  ``"area"`` (default):
    the sub-beam is a square of its own cross-section (``texel/s``) at its landing
    point, split over the pixels by overlap area; the squares of flat water tile the
    ground exactly, and the error left is the footprint's distortion across a pixel
    edge, ``O(|dX/dx - 1| / s)``: measured against the closed form it is 10-20 times
    smaller than ``"point"`` at the same ``s`` (``s = 16``: ~0.1% relative L1 vs
    ~2%).  Both conserve the tile's energy exactly.

    ``"footprint"`` (default): the sub-beam is the axis-aligned box with the mean and
    the variance, along x and along y, of its cell's image on the ground (the
    parallelogram spanned by the landing point's steps to the neighbouring sub-beams,
    by central differences): focusing sub-beams land narrow and diverging ones wide,
    so a focal line is not smeared by a whole cell.  Measured on three crossing waves
    under an oblique sun (64^2, peaks 2.8x the mean) against s = 128: 5.9e-5 RMS of
    the mean at s = 16 (area: 2.7e-3), 1.7e-5 at 32, converging at about second order.

    ``check=False`` skips the shadow and re-hit marches (facing-away sub-beams are
    always counted); the flags then report 0 points checked for them.
    """
    s = int(supersample)
    if s < 1:
        raise ValueError(f"supersample must be >= 1, got {supersample}")
    if deposit not in DEPOSITS:
        raise ValueError(f"deposit must be one of {DEPOSITS}, got {deposit!r}")
    n = scene.resolution
    texel = scene.texel
    m = s * n
    l = scene.light.direction
    surf = _Surface(scene, m)
    acc = np.zeros(n * n)
    facing_away = 0
    max_up = -math.inf
    a = np.array([math.cos(math.radians(scene.light.azimuth)), math.sin(math.radians(scene.light.azimuth))])
    rows_per_chunk = max(1, CHUNK_ELEMENTS // m)
    halo = 1 if deposit == "footprint" else 0     # the footprint needs the neighbours' landing points
    for r0 in range(0, m, rows_per_chunk):
        r1 = min(m, r0 + rows_per_chunk)
        xs, ys, (h, hx, hy) = surf.patch(r0 - halo, r1 + halo, -halo, m + halo)
        ox, oy = optics.ground_offset(l, hx, hy, scene.depth + h, scene.ior)
        X = (xs[None, :] + ox) / texel     # landing point, pixels (unwrapped: neighbours stay neighbours)
        Y = (ys[:, None] + oy) / texel
        if halo:
            inner = (slice(1, -1), slice(1, -1))
            # Per fine cell, the landing point's steps along j and i (central differences).
            dXj, dYj = 0.5 * (X[1:-1, 2:] - X[1:-1, :-2]), 0.5 * (Y[1:-1, 2:] - Y[1:-1, :-2])
            dXi, dYi = 0.5 * (X[2:, 1:-1] - X[:-2, 1:-1]), 0.5 * (Y[2:, 1:-1] - Y[:-2, 1:-1])
            X, Y, hx, hy = X[inner], Y[inner], hx[inner], hy[inner]
        w = optics.beam_weight(l, hx, hy, scene.ior)
        facing = optics.refract(l, hx, hy, scene.ior)[3]
        facing_away += int(np.count_nonzero(~facing))
        max_up = max(max_up, float(np.max(-(a[0] * hx + a[1] * hy))))
        if deposit == "point":
            idx = (np.floor(Y).astype(np.int64) % n) * n + np.floor(X).astype(np.int64) % n
            acc += np.bincount(idx.ravel(), weights=w.ravel(), minlength=n * n)
        elif deposit == "area":
            acc += _area_deposit(X, Y, w, 1.0 / s, n)
        else:
            # The cell's image is (to first order) the parallelogram spanned by its two
            # steps; the box with the same mean and variance along x and along y puts the
            # same light across every pixel edge to second order, and shrinks with the
            # beam where it focuses (a fixed square smears a focal line by a whole cell).
            acc += _box_deposit(X, Y, np.hypot(dXj, dXi), np.hypot(dYj, dYi), w, n)
    mean = acc.reshape(n, n) / (s * s)

    flags = _check_validity(scene, surf, l, a, facing_away, max_up, check, max_check_points)
    attrs = map_attributes(scene, {
        "method": METHOD_NAME,
        "method_parameters": {"supersample": s, "sub_beams": m * m, "deposit": deposit,
                              "normals": "analytic" if scene.heightmap_data is None else "band-limited interpolant"},
        "estimator": "stratified (deterministic, noise-free)",
        "valid": "true" if flags.valid else "false",
        "validity": flags.to_dict(),
    })
    return ReferenceResult(mean=mean, stderr=None, attributes=attrs, estimator=METHOD_NAME, samples=s * s,
                           flags=flags)


#: Sub-beams beyond which :func:`converged_reference` stops doubling (about 40 s at 64^2).
MAX_SUB_BEAMS = 1 << 28


def converged_reference(scene: Scene, tolerance, *, start: int = 16, max_sub_beams: int = MAX_SUB_BEAMS,
                        quantile: float = 0.995) -> ReferenceResult:
    """The footprint reference with its supersampling doubled until it has converged.

    ``tolerance``: the per-pixel error allowed (a scalar or a map, e.g. a fraction of
    a Mitsuba reference's ``Y_stderr``).  The error of the map at ``s`` is bounded per
    pixel by its change from ``s / 2`` taken at its largest over the pixel and its 8
    neighbours, ``max_3x3 |M_s - M_{s/2}|``.  The change of one pixel alone is no bound
    (the sub-beam lattice beats against the pixel edges, so a pixel's error is not
    monotone in ``s``: it fell short of the true error at 18% of the pixels of three
    crossing waves at 32^2); the neighbourhood's largest change bounded it at 99.8-100%
    (s = 8 to 32, against s = 128), about 10x above it in RMS.  The doubling stops once the
    estimate is within ``tolerance`` at all but ``1 - quantile`` of the pixels (and
    nowhere above 4x it), or before the sub-beams would exceed ``max_sub_beams``; the
    result carries the estimate (``error``, channel ``Y_error`` when written) and
    whether it ``converged``, so a check against it can add its error in quadrature.
    """
    n = scene.resolution
    s = max(1, int(start))
    prev = stratified_reference(scene, s, check=True)
    flags = prev.flags
    tol = np.broadcast_to(np.asarray(tolerance, dtype=np.float64), prev.mean.shape)
    history = []
    cur, err, ok = prev, None, False
    while (2 * s * n) ** 2 <= max_sub_beams:
        s *= 2
        cur = stratified_reference(scene, s, check=False)
        err = maximum_filter(np.abs(cur.mean - prev.mean), size=3, mode="wrap")
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.where(tol > 0, err / np.where(tol > 0, tol, 1.0), np.where(err > 0, np.inf, 0.0))
        q = float(np.quantile(ratio, quantile))
        history.append({"supersample": s, "ratio_quantile": q, "ratio_max": float(ratio.max()),
                        "error_rel_rms": float(np.sqrt(np.mean(err * err)) / max(float(cur.mean.mean()), 1e-300))})
        ok = q <= 1.0 and float(ratio.max()) <= 4.0
        if ok:
            break
        prev = cur
    if err is None:  # not even one doubling fits: no estimate, not converged
        err = np.full(cur.mean.shape, np.inf)
    attrs = dict(cur.attributes)
    attrs["validity"] = flags.to_dict()
    attrs["valid"] = "true" if flags.valid else "false"
    attrs["convergence"] = {"converged": ok, "quantile": quantile, "steps": history,
                            "error": "max over the pixel and its 8 neighbours of |M_s - M_(s/2)|, a bound of "
                                     "the error (measured: >= 99.8% of pixels, ~10x above it in RMS)"}
    return ReferenceResult(mean=cur.mean, stderr=None, attributes=attrs, estimator=METHOD_NAME, samples=cur.samples,
                           flags=flags, error=err, converged=ok)


#: :func:`noise_free_reference` refines until its per-pixel error bound is below this
#: fraction of the tile mean.
NOISE_FREE_TOLERANCE = 1e-3
#: Sub-beams at which :func:`noise_free_reference` stops refining (s = 64 at 128^2, ~1 minute on 2 cores).
NOISE_FREE_MAX_SUB_BEAMS = 1 << 26


def noise_free_reference(scene: Scene, supersample: int = 16, target_rel_error: float | None = None,
                         tolerance=None) -> ReferenceResult:
    """The noise-free reference as :func:`reference.get_reference` serves it (``estimator="stratified"``).

    :func:`converged_reference` from ``supersample`` up, to ``tolerance`` (absolute,
    scalar or per pixel), which defaults to ``target_rel_error`` (default
    :data:`NOISE_FREE_TOLERANCE`) of the tile mean, within :data:`NOISE_FREE_MAX_SUB_BEAMS`.
    """
    if tolerance is None:
        rel = NOISE_FREE_TOLERANCE if target_rel_error is None else target_rel_error
        tolerance = rel * optics.surface_tile_mean(scene)
    t0 = time.perf_counter()
    r = converged_reference(scene, tolerance, start=supersample, max_sub_beams=NOISE_FREE_MAX_SUB_BEAMS)
    r.seconds = time.perf_counter() - t0
    return r


def _area_deposit(X, Y, w, side: float, n: int) -> np.ndarray:
    """Per-pixel sums of ``w`` times the overlap fraction of a ``side x side`` square at ``(X, Y)`` (pixels, side <= 1)."""
    x0, y0 = X - 0.5 * side, Y - 0.5 * side
    j0, i0 = np.floor(x0), np.floor(y0)
    fx = np.minimum(1.0, (j0 + 1.0 - x0) / side)     # the part in pixel column j0 (the rest is in j0 + 1)
    fy = np.minimum(1.0, (i0 + 1.0 - y0) / side)
    j0, i0 = j0.astype(np.int64), i0.astype(np.int64)
    out = np.zeros(n * n)
    for di, wy in ((0, fy), (1, 1.0 - fy)):
        for dj, wx in ((0, fx), (1, 1.0 - fx)):
            idx = ((i0 + di) % n) * n + (j0 + dj) % n
            out += np.bincount(idx.ravel(), weights=(w * wx * wy).ravel(), minlength=n * n)
    return out


def _box_deposit(X, Y, wx, wy, w, n: int) -> np.ndarray:
    """Per-pixel sums of ``w`` times the overlap fraction of the axis-aligned box of widths
    ``(wx, wy)`` centred at ``(X, Y)`` (all in pixels; any width, zero included)."""
    fx, jx = _box_fractions(X, wx)
    fy, iy = _box_fractions(Y, wy)
    out = np.zeros(n * n)
    for ty in range(len(fy)):
        for tx in range(len(fx)):
            f = fy[ty] * fx[tx]
            keep = f > 0
            idx = ((iy[keep] + ty) % n) * n + (jx[keep] + tx) % n
            out += np.bincount(idx, weights=(w[keep] * f[keep]), minlength=n * n)
    return out


def _box_fractions(c, width):
    """For boxes ``[c - width/2, c + width/2]`` on the unit pixel grid: the fraction of each
    box in pixels ``first + t`` for ``t = 0 .. T-1`` (a list of T arrays) and ``first``."""
    half = 0.5 * np.maximum(width, 1e-12)
    a, b = c - half, c + half
    first = np.floor(a)
    taps = int(np.ceil(float(np.max(b - first)))) if np.size(c) else 1
    out = []
    for t in range(max(taps, 1)):
        lo = np.maximum(a, first + t)
        hi = np.minimum(b, first + t + 1)
        out.append(np.maximum(hi - lo, 0.0) / (b - a))
    return out, first.astype(np.int64)


def _check_validity(scene, surf: _Surface, l, a, facing_away, max_up, check, max_check_points) -> ValidityFlags:
    m = surf.m
    zen = math.radians(scene.light.zenith)
    cot = math.inf if zen == 0 else 1.0 / math.tan(zen)
    stride = max(1, math.ceil(m / math.sqrt(max_check_points)))
    result = dict(sub_beams=m * m, facing_away=facing_away, sun_shadowed=0, sun_shadow_checked=0,
                  refracted_rehit=0, refracted_rehit_checked=0, check_stride=stride,
                  affected_energy_fraction=0.0, max_upstream_slope=max_up, cot_zenith=cot)
    if not check:
        return ValidityFlags(**result)
    idx = np.arange(0, m, stride)
    px, py = (c.ravel() for c in np.meshgrid(surf.centres[idx], surf.centres[idx]))
    h, hx, hy = (v.ravel() for v in surf.subgrid(idx))
    hmax, hmin, grad_bound, up_bound = surf.bounds(a)
    step = MARCH_STEP_TEXELS * scene.texel
    w = optics.beam_weight(l, hx, hy, scene.ior)
    flagged = np.zeros(px.shape, dtype=bool)

    # Sun shadowing: impossible when the surface's rise towards the sun stays below cot(zenith).
    if zen > 0 and up_bound >= cot:
        extent = np.maximum(hmax - h, 0.0) * math.tan(zen)     # beyond it the ray is above every crest
        shadow = _march(surf, px, py, h, -a[0], -a[1], cot, extent, step, side=+1)
        result["sun_shadowed"] = int(np.count_nonzero(shadow))
        result["sun_shadow_checked"] = int(px.size)
        flagged |= shadow

    # Re-hits: a ray descending faster than the surface can fall cannot meet it.
    t = optics.refract(l, hx, hy, scene.ior)[0]
    txy = np.hypot(t[:, 0], t[:, 1])
    with np.errstate(divide="ignore"):
        descent = np.where(txy > 0, -t[:, 2] / np.maximum(txy, 1e-300), np.inf)  # ray's drop per horizontal metre
    cand = np.nonzero((descent <= grad_bound) & (w > 0))[0]
    if cand.size:
        ux, uy = t[cand, 0] / txy[cand], t[cand, 1] / txy[cand]
        extent = np.maximum(h[cand] - hmin, 0.0) / descent[cand]   # beyond it the ray is below every trough
        hit = _march(surf, px[cand], py[cand], h[cand], ux, uy, -descent[cand], extent, step, side=-1)
        result["refracted_rehit"] = int(np.count_nonzero(hit))
        flagged[cand[hit]] = True
    result["refracted_rehit_checked"] = int(cand.size)
    total = float(np.sum(w))
    result["affected_energy_fraction"] = float(np.sum(w[flagged]) / total) if total > 0 else 0.0
    return ValidityFlags(**result)


def _march(surf: _Surface, px, py, h0, ux, uy, rise, extent, step, *, side: int) -> np.ndarray:
    """Whether the line ``z = h0 + rise * d`` over ``(px, py) + d * (ux, uy)``, ``0 < d <= extent``,
    crosses to the wrong side of the surface (sampled every ``step`` or finer; ``rise`` per
    horizontal metre).  ``side=+1``: a ray in the air, blocked where the surface rises above it;
    ``side=-1``: a ray in the water, leaving it where the surface drops below it."""
    px, py, h0 = np.asarray(px), np.asarray(py), np.asarray(h0)
    ux, uy, rise = (np.broadcast_to(np.asarray(v, dtype=np.float64), px.shape) for v in (ux, uy, rise))
    extent = np.asarray(extent)
    hit = np.zeros(px.shape, dtype=bool)
    steps = np.ceil(extent / step).astype(np.int64)
    kmax = int(steps.max()) if steps.size else 0
    for k in range(1, kmax + 1):
        act = np.nonzero((steps >= k) & ~hit)[0]
        if act.size == 0:
            break
        d = extent[act] * (k / steps[act])
        zs = surf.height_at(px[act] + d * ux[act], py[act] + d * uy[act])
        hit[act] = side * (zs - (h0[act] + rise[act] * d)) > 0
    return hit


# ---------------------------------------------------------------- closed form
def closed_form_sinusoid(scene: Scene, order: int = 24) -> np.ndarray:
    """The exact box-filtered caustic map of one sinusoid under a vertical sun (METHOD.md).

    ``scene`` must hold one wave with cycles ``(c, 0)`` or ``(0, c)`` and zenith 0.
    Along the wave's axis a surface point ``x`` lands at ``X(x) = x + offset(x)``;
    the irradiance at ``X`` is ``w(x) / |dX/dx|`` with ``w = T * (-l . N)``.  Before
    the first focal line reaches the ground ``X`` is increasing, so the light of
    pixel ``[b_j, b_{j+1})`` is, by the change of variables ``dX = X'(x) dx``,
    ``(1 / texel) * integral of w over [X^-1(b_j), X^-1(b_{j+1})]``: the preimages of
    the pixel edges are found by bisection to machine precision and ``w`` (smooth)
    is integrated between them by Gauss-Legendre quadrature of ``order`` points.
    Raises ``ValueError`` once a focal line reaches the ground (``X`` not monotone).
    """
    if scene.heightmap_data is not None or len(scene.waves) != 1 or scene.light.zenith != 0:
        raise ValueError("closed_form_sinusoid needs one wave (no height map) and a vertical sun")
    cx, cy = scene.waves[0].cycles
    if cx != 0 and cy != 0:
        raise ValueError(f"closed_form_sinusoid needs cycles (c, 0) or (0, c), got {scene.waves[0].cycles}")
    along_x = cy == 0
    n, L, texel = scene.resolution, scene.size, scene.texel
    l = scene.light.direction

    def w_and_X(u):
        x, y = (u, np.zeros_like(u)) if along_x else (np.zeros_like(u), u)
        h, hx, hy = surface_points(scene, x, y)
        ox, oy = optics.ground_offset(l, hx, hy, scene.depth + h, scene.ior)
        return optics.beam_weight(l, hx, hy, scene.ior), u + (ox if along_x else oy)

    # Monotonicity and the largest displacement, sampled finely (64 points per wavelength at least).
    k = abs(cx or cy)
    dense = np.linspace(0.0, L, max(64 * k, 16 * n) + 1)
    _, Xd = w_and_X(dense)
    if np.any(np.diff(Xd) <= 0):
        raise ValueError("a focal line reaches the ground: X(x) is not monotone, the closed form does not apply")
    D = float(np.max(np.abs(Xd - dense))) + 2 * (dense[1] - dense[0])

    b = np.arange(n + 1) * texel
    lo, hi = b - D, b + D
    for _ in range(200):  # bisection, vectorised over the n+1 pixel edges
        mid = 0.5 * (lo + hi)
        below = w_and_X(mid)[1] < b
        lo, hi = np.where(below, mid, lo), np.where(below, hi, mid)
        if np.all(hi - lo <= 4 * np.spacing(np.maximum(np.abs(hi), L))):
            break
    xb = 0.5 * (lo + hi)
    nodes, weights = np.polynomial.legendre.leggauss(order)
    a0, a1 = xb[:-1, None], xb[1:, None]
    u = 0.5 * (a1 - a0) * nodes[None, :] + 0.5 * (a1 + a0)
    wu = w_and_X(u.ravel())[0].reshape(u.shape)
    profile = (0.5 * (a1 - a0)[:, 0]) * (wu @ weights) / texel
    return np.tile(profile[None, :], (n, 1)) if along_x else np.tile(profile[:, None], (1, n))

