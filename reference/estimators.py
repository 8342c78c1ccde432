"""The two Monte Carlo estimators of the ground irradiance, one pass at a time.

Both return, for one pass of ``spp`` samples per pixel, the caustic map as a
float64 array ``[i, j]`` (i = y index, row 0 at y = 0) in units of ``E_perp``.
Passes with different seeds are independent; :mod:`reference.progressive`
turns K of them into a mean and a standard error.

``ptracer``
    Mitsuba's own particle tracer (``mi.render`` with the ``ptracer``
    integrator) on the scene of :func:`reference.mitsuba_scene.build`: light
    paths from the sun rectangle, refracted (or reflected, chosen by Fresnel) by
    the ``dielectric``, connected from the ground to the in-water pinhole.
    ``spp`` is Mitsuba's samples per pixel: ``spp * res^2`` light paths.  This
    is the named ground truth; nothing of it is ours except the scene.

``photon``
    A periodic photon loop written with Dr.Jit over the same Mitsuba water mesh:
    photons start on a horizontal plane just above the crests over exactly one
    period ``[0, size)^2`` (stratified: ``spp`` photons per texel square on a
    rank-1 lattice with a random shift per texel and pass, so each photon is
    uniform over its texel and passes stay independent),
    travel along the sun direction, ``scene.ray_intersect`` the water, are
    refracted by the water BSDF's own ``sample`` (``TransportMode.Importance``,
    transmission lobe only, so the photon carries the Fresnel transmittance as its
    weight instead of being killed with probability R), ``ray_intersect`` again,
    and if they reach the ground their hit is wrapped modulo the tile and binned
    per pixel with ``dr.scatter_reduce``.  A photon carries
    ``E_perp * cos(zenith) * texel^2 / spp`` of flux, so a pixel's irradiance is
    ``cos(zenith) / spp * sum T``.  No camera, no slack around the tile, no
    Fresnel coin flip: about an order of magnitude less noise per unit time than
    ``ptracer`` (reference/README.md has the measurements).

Photons that miss the water (none should), hit the water a second time from
below (steep waves under a low sun) or leave the ground are counted and
dropped, as ``ptracer`` with ``max_depth = 3`` drops those paths.
"""
from __future__ import annotations

import hashlib
import math

import numpy as np

from caustics.errors import InputError
from caustics.scene import Scene

from . import mitsuba_scene, variants

ESTIMATORS = ("photon", "ptracer")
# Samples in one Mitsuba launch.  Mitsuba refuses a wavefront of 2^32 or more (its
# per-pass limit); far below that, a launch's memory and the granularity of the
# progress bar decide.  On the CPU a few million lanes keep both cores busy.
LAUNCH_CAP = {"cuda": 2**26, "llvm": 2**23, "scalar": 2**20}
# Bumped whenever a change to an estimator changes its output for the same seed;
# it is part of the cache key.
ALGORITHM_VERSION = {"photon": 4, "ptracer": 3}
_PHI = 0.6180339887498949  # golden-ratio conjugate: the lattice's second coordinate


def launch_seed(seed: int, pass_index: int, launch_index: int) -> int:
    """A 32-bit seed for one launch, hashed from (seed, pass, launch): streams never overlap."""
    h = hashlib.sha256(f"caustics-reference:{int(seed)}:{int(pass_index)}:{int(launch_index)}".encode()).digest()
    return int.from_bytes(h[:4], "little")


def _cap(variant: str) -> int:
    for k, v in LAUNCH_CAP.items():
        if variant.startswith(k):
            return v
    return LAUNCH_CAP["scalar"]


class Estimator:
    name = "?"

    def __init__(self, scene: Scene, mesh_density: int | None = None, variant: str | None = None, **build):
        self.scene = scene
        self.choice = variants.select_variant(variant)
        self.mi = variants.mitsuba(self.choice.variant)
        self.setup = mitsuba_scene.build(scene, self.name, mesh_density, self.choice.variant, **build)
        self.mesh_density = self.setup.mesh_density
        self.cap = _cap(self.choice.variant)
        self.lost = {}

    def run_pass(self, spp: int, seed: int, pass_index: int) -> np.ndarray:
        """One pass: the map [i, j] averaged over ``spp`` samples per pixel."""
        raise NotImplementedError

    def _ensure_variant(self) -> None:
        variants.select_variant(self.choice.variant)  # another caller may have switched it

    def attributes(self) -> dict:
        d = {"estimator": self.name, "estimator_version": str(ALGORITHM_VERSION[self.name])}
        d.update(self.setup.attributes())
        return d


class PtracerEstimator(Estimator):
    """Mitsuba's ``ptracer``, rendered in two frames and extrapolated to a zero ray offset.

    Two of Mitsuba's ray-spawn offsets move the light.  The camera connection's, at the
    ground, is pure geometry and is divided out exactly
    (:func:`reference.mitsuba_scene.connection_factor`).  The refraction's is not:
    Mitsuba starts the refracted ray a distance ``~1e-4 (1 + max|p|)`` below the
    water, so its landing point and the caustic move with that offset (~4% RMS on a
    10 cm tile, half the peak at worst).  No placement makes the offset vanish, but
    it can be made uniform and known: frame 0 and frame 1 (:func:`ptracer_frames`)
    put the scene above every horizontal extent at two heights, so the offset at the
    water is the same shape with magnitudes ``rho_0 < rho_1``.  The caustic's error is
    smooth in the offset, so each launch, rendered in both frames with the same seed
    (the same light paths but for the offset), is extrapolated linearly to zero:
    ``x = x_0 - (x_1 - x_0) * rho_0 / (rho_1 - rho_0)``.  The residual is of second
    order in ``rho``; the two renders share their samples, so the difference adds
    little noise, and the pass-to-pass spread covers what it adds.
    """
    name = "ptracer"

    def __init__(self, scene: Scene, mesh_density: int | None = None, variant: str | None = None):
        super().__init__(scene, mesh_density, variant, frame=0)
        self.setup_far = mitsuba_scene.build(scene, self.name, self.mesh_density, self.choice.variant, frame=1)
        r0 = self.setup.frame.relative_offset(scene)
        r1 = self.setup_far.frame.relative_offset(scene)
        self.offset_factor = r0 / (r1 - r0)
        self.connection = {id(st): mitsuba_scene.connection_factor(scene, st.frame, st.camera["origin"])
                           for st in (self.setup, self.setup_far)}

    def _render(self, setup, spp: int, seed: int, pass_index: int) -> np.ndarray:
        mi = self.mi
        res = self.scene.resolution
        per_launch = max(1, self.cap // (res * res))
        acc = np.zeros((res, res))
        done, j = 0, 0
        while done < spp:
            n = min(per_launch, spp - done)
            img = mi.render(setup.mi_scene, spp=n, seed=launch_seed(seed, pass_index, j))
            acc += n * np.array(img, dtype=np.float64).reshape(res, res)
            done += n
            j += 1
        # Film row 0 is the y = size edge; the camera looks down with +y up, +x right.  The
        # ground-to-camera connection's own offset bias is known exactly: divide it out.
        return (math.pi / mitsuba_scene.ALBEDO) * acc[::-1, :] / spp / self.connection[id(setup)]

    def run_pass(self, spp: int, seed: int, pass_index: int) -> np.ndarray:
        self._ensure_variant()
        near = self._render(self.setup, spp, seed, pass_index)
        far = self._render(self.setup_far, spp, seed, pass_index)
        return near - self.offset_factor * (far - near)

    def attributes(self) -> dict:
        d = super().attributes()
        d["ray_offset_extrapolation"] = {
            "frames": [{"scale": f.scale, "lift": f.lift, "relative_offset": f.relative_offset(self.scene)}
                       for f in (self.setup.frame, self.setup_far.frame)],
            "factor": self.offset_factor,
            "connection_factor_tile_mean": float(np.mean(self.connection[id(self.setup)])),
            "note": "each launch rendered in both frames (same seed) and extrapolated linearly to a zero "
                    "ray-spawn offset"}
        return d


class PhotonEstimator(Estimator):
    name = "photon"

    def __init__(self, *a, **k):
        super().__init__(*a, **k)
        if not variants.is_vectorized(self.choice.variant):
            raise InputError(f"--estimator photon needs a vectorised variant (cuda_ad_mono or llvm_ad_mono), "
                             f"not '{self.choice.variant}'")
        self.lost = {"missed_water": 0, "not_ground": 0}

    def run_pass(self, spp: int, seed: int, pass_index: int) -> np.ndarray:
        self._ensure_variant()
        res = self.scene.resolution
        cells = res * res
        total = cells * spp
        acc = np.zeros(cells)
        start = 0
        pass_seed = launch_seed(seed, pass_index, 0)  # one lattice shift per texel and pass
        while start < total:
            n = min(self.cap, total - start)
            acc += self._launch(start, n, spp, pass_seed)
            start += n
        return acc.reshape(res, res)

    def _launch(self, start: int, n: int, spp: int, seed: int) -> np.ndarray:
        mi = self.mi
        import drjit as dr
        sc = self.scene
        res, L = sc.resolution, sc.size
        cells = res * res
        texel = L / res
        l = sc.light.direction
        z_cut = 0.5 * self.setup.z_min  # water hits lie above it, ground hits at z = 0

        # Values that change between launches enter as opaque variables, not literals,
        # so Dr.Jit compiles the kernel once rather than once per pass size or seed.
        g = dr.arange(mi.UInt32, n) + dr.opaque(mi.UInt32, start)  # photon index within the pass
        # A texel's photons are consecutive lanes, so neighbouring lanes trace the same part
        # of the mesh's BVH and deposit into the same pixels: 3-3.5x the photons per second
        # of a texel-minor order on the CPU at 512^2-1024^2 mesh vertices (caches).
        spp_u = dr.opaque(mi.UInt32, spp)
        cell = g // spp_u
        sub = mi.Float(g % spp_u)                     # 0 .. spp-1 within its texel
        ci = mi.Float(cell // res)
        cj = mi.Float(cell % res)
        # A randomly shifted rank-1 lattice per texel: ((k + 1/2)/spp, k * phi) mod 1,
        # shifted by a uniform offset drawn per (texel, pass) (Cranley-Patterson
        # rotation).  Each photon is uniform over its texel, so a pass is unbiased
        # and passes are independent; within a pass the photons cover the texel
        # evenly, so the count landing in a pixel fluctuates far less than with
        # independent points.
        ux = mi.sample_tea_float32(cell, dr.opaque(mi.UInt32, seed), 8)
        uy = mi.sample_tea_float32(cell, dr.opaque(mi.UInt32, seed ^ 0x9E3779B9), 8)
        lx = (sub + 0.5) * dr.opaque(mi.Float, 1.0 / spp) + ux
        ly = sub * _PHI + uy
        lx = lx - dr.floor(lx)
        ly = ly - dr.floor(ly)
        o = mi.Point3f((cj + lx) * texel, (ci + ly) * texel, self.setup.launch_z)
        ray = mi.Ray3f(o, mi.Vector3f(float(l[0]), float(l[1]), float(l[2])))
        si = self.setup.mi_scene.ray_intersect(ray)
        hit_water = si.is_valid() & (si.p.z > z_cut)
        ctx = mi.BSDFContext(mi.TransportMode.Importance, mi.BSDFFlags.DeltaTransmission, 1)
        bsdf = si.bsdf(ray)
        bs, w = bsdf.sample(ctx, si, mi.Float(0.5), mi.Point2f(0.5, 0.5), hit_water)
        ok = hit_water & (bs.pdf > 0)
        # To the ground plane z = 0, from the exact intersection si.p.  Not from the
        # spawned ray's origin: Mitsuba moves that along the normal by an absolute
        # ~(1 + max|p|) * 9e-5, which acts like another depth and lens and biases the
        # caustic peaks (~4% RMS on a 10 cm tile).  The offset ray only serves the
        # shadow test of whether the photon meets the water again before the ground.
        d2 = si.to_world(bs.wo)
        t_ground = -si.p.z / d2.z
        down = ok & (d2.z < 0)
        ray2 = si.spawn_ray(d2)
        ray2.maxt = (-ray2.o.z / d2.z) * (1.0 - 1e-4)
        ground = down & ~self.setup.mi_scene.ray_test(ray2, down)
        fx = (si.p.x + t_ground * d2.x) / L
        fy = (si.p.y + t_ground * d2.y) / L
        ix = mi.UInt32(mi.Int32(dr.floor((fx - dr.floor(fx)) * res))) % res
        iy = mi.UInt32(mi.Int32(dr.floor((fy - dr.floor(fy)) * res))) % res
        idx = iy * res + ix
        wf = w[0] if dr.size_v(w) == 1 else mi.luminance(w)
        weight = wf * dr.opaque(mi.Float, math.cos(math.radians(sc.light.zenith)) / spp)
        img = dr.zeros(mi.Float, cells)
        dr.scatter_reduce(dr.ReduceOp.Add, img, weight, idx, ground)
        missed = ~hit_water
        not_ground = hit_water & ~ground
        dr.eval(img, missed, not_ground)  # one kernel: counting first would trace the photons twice
        self.lost["missed_water"] += int(np.count_nonzero(np.array(missed)))
        self.lost["not_ground"] += int(np.count_nonzero(np.array(not_ground)))
        return np.array(img, dtype=np.float64)


def make(name: str, scene: Scene, mesh_density: int | None = None, variant: str | None = None) -> Estimator:
    if name == "photon":
        return PhotonEstimator(scene, mesh_density, variant)
    if name == "ptracer":
        return PtracerEstimator(scene, mesh_density, variant)
    raise InputError(f"--estimator: unknown '{name}' (known: {', '.join(ESTIMATORS)})")
