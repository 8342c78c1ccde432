"""A :class:`caustics.scene.Scene` as a Mitsuba 3 scene: water mesh, ground, sun, camera.

Only what the model of METHOD.md needs: sun -> one refraction -> diffuse ground.

Water
    A ``mi.Mesh`` of the *continuous* surface ``z = depth + h(x, y)`` with the
    heights and analytic normals of :func:`caustics.scene.surface_grid` at its
    vertices (exact sums for ``waves``; the periodic band-limited trigonometric
    interpolant of the samples, evaluated by FFT, for a ``heightmap``).  Mitsuba
    interpolates the vertex normals across each triangle (shading normals), so
    the refraction sees a smooth surface and the discretisation error is of
    second order in the vertex spacing (tests/test_reference_mesh.py measures
    it).  Vertices sit at ``x = j * size / m`` for integer ``j``: a mesh that
    reaches past the tile repeats the same vertices, so it stays exactly periodic.
    Wound counter-clockwise seen from above (normals up, into the air); BSDF
    ``dielectric`` with ``int_ior = ior``, ``ext_ior = 1``.
Ground
    A ``diffuse`` rectangle at ``z = 0`` of reflectance :data:`ALBEDO`.
Sun
    For ``ptracer``: a ``rectangle`` with a ``null`` BSDF carrying a
    ``directionalarea`` emitter of radiance ``E_perp = 1``, perpendicular to the
    beam just above the crests, covering the water that feeds the tile plus a
    margin.  (A ``directional`` emitter starts rays on a disk as large as the
    scene's bounding sphere, most of which miss the tile.)  The photon loop
    launches its own rays and needs no emitter.
Camera (``ptracer`` only)
    A pinhole inside the water layer, just below the lowest vertex, looking
    straight down, its field of view covering exactly the ground tile
    ``[0, size]^2``: its image plane is parallel to the ground, so pixel ``(r, c)``
    is exactly the ground square of caustic pixel ``(res-1-r, c)``.  ``box``
    reconstruction filter (the default Gaussian blurs and loses energy at the
    border), ``luminance`` pixels, ``max_depth = 3`` (emitter -> water -> ground
    -> camera; more would add inter-reflection the model leaves out).  The ground
    is Lambertian, so ``irradiance = pi * pixel / ALBEDO``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from caustics import optics
from caustics.errors import InputError
from caustics.scene import Scene, surface_grid

ALBEDO = 1.0
# 128 vertices per shortest wavelength, with the Richardson extrapolation against the
# half-density companion.  Measured: on a focusing scene (peaks 10x the mean, 64^2) the
# raw mesh's pixel bias is 0.4% RMS at 32 per wavelength and ~0.1% at 64; with 64 (and
# its companion at 32) the default preset's strongest scenes (4-16 cycles, 6 mm, 128^2,
# 4096 spp) still failed the per-pixel check against the continuous surface (85-89% of
# the pixels within 2 s.e.), with 128 they pass (92.7-92.8%, 98.8-98.9% within 3).
VERTICES_PER_WAVELENGTH = 128
# And at least 4 vertices per texel edge.  The mesh's lattice-dependent error (reference/README.md,
# the residual at the peaks) averages out over the mesh cells a pixel spans; with 2 per texel it did
# not on the gpu preset's 512^2, 8 cycles, 3 mm scene (86.1% / 95.9% of the pixels within 2 / 3 s.e.
# at 4096 spp, 1024 vertices); with 4 (2048) the same reference passes (93.1% / 99.0%), in about the
# same time.
VERTICES_PER_TEXEL = 4
# Where the pinhole's field of view would exceed this, the water is too shallow for
# the camera: pixels at the border then see the ground at grazing angles, their
# importance (and the variance) grows like 1/cos^4, and Mitsuba's perspective
# camera degenerates as the fov approaches 180 degrees.
MAX_FOV_DEG = 150.0
# Heightmap spectrum bins whose slope amplitude is below this fraction of the
# strongest one do not count towards the "shortest wavelength" of the density rule.
SPECTRUM_THRESHOLD = 1e-4


class ShallowWaterError(InputError):
    """The in-water pinhole would need a field of view near 180 degrees."""


# ------------------------------------------------------------------ ptracer frames
#: Mitsuba's ray-spawn offset: a ray leaving a surface starts ``RAY_EPSILON * (1 + max|p|)``
#: along the geometric normal (``Interaction::offset_p``, float32 ``RayEpsilon`` =
#: 1500 * 2^-24).  For ``ptracer`` the refracted ray's landing point, and so the caustic,
#: moves with it; only the ratio of two offsets enters the extrapolation below.
RAY_EPSILON = 1500.0 * 2.0 ** -24


@dataclass(frozen=True)
class Frame:
    """Where ``ptracer``'s scene sits in Mitsuba's coordinates: the tile centred on the
    z axis, ``scale`` Mitsuba units per tile edge, lifted by ``lift`` tiles.

    Lifted above every horizontal extent, the offset at the water is nearly uniform:
    relative to the tile it is ``RAY_EPSILON * (1/scale + lift + z/size)`` (z: the
    surface height above the ground, within the waves' amplitude of ``depth``), so two
    frames with different lifts give two known offsets of one shape.
    """
    scale: float
    lift: float

    def matrix(self, size: float) -> np.ndarray:
        k = self.scale / size
        return np.array([[k, 0, 0, -0.5 * self.scale], [0, k, 0, -0.5 * self.scale],
                         [0, 0, k, self.lift * self.scale], [0, 0, 0, 1.0]])

    def relative_offset(self, scene: Scene) -> float:
        """The spawn offset at the mean water surface, in tile edges."""
        return RAY_EPSILON * (1.0 / self.scale + self.lift + scene.depth / scene.size)


def connection_factor(scene: Scene, frame: "Frame | None", camera_origin, quadrature: int = 8) -> np.ndarray:
    """Per pixel [i, j], the factor by which ``ptracer`` weighs a uniformly lit ground low.

    ``connect_sensor`` takes the ground's cos(theta_o) along ``spawn_ray_to(camera)``,
    whose origin is the ground point raised by the spawn offset ``m``, while the
    pinhole's importance uses the true point: the ratio of the two cosines is
    ``k = [(z_c - m) / sqrt(r^2 + (z_c - m)^2)] / [z_c / sqrt(r^2 + z_c^2)]``
    (``r``: horizontal distance to the camera, ``z_c`` its height), ~``1 - (m / z_c)
    sin^2(theta)``.  A pinhole parallel to the ground weighs ground area uniformly, so a
    pixel's value is scaled by the mean of ``k`` over its square (Gauss-Legendre,
    ``quadrature``^2 points): on a 1 m tile in metres -3.9e-4 on the tile mean, what
    had been measured as ptracer's low flat-water mean.  It depends on the ground and
    the camera only, not on the light, so the map is divided by it whatever the waves.
    """
    L, n = scene.size, scene.resolution
    cx, cy, zc = camera_origin
    g, gw = np.polynomial.legendre.leggauss(quadrature)
    c = (np.arange(n)[:, None] + 0.5 + 0.5 * g[None, :]) * (L / n)
    X, Y = np.broadcast_arrays(c[None, :, None, :], c[:, None, :, None])     # [i, j, qy, qx]
    if frame is None:
        reach, per_metre = np.maximum(np.abs(X), np.abs(Y)), 1.0
    else:
        G = frame.matrix(L)
        per_metre = G[0, 0]
        reach = np.maximum(np.maximum(np.abs(per_metre * X + G[0, 3]), np.abs(per_metre * Y + G[1, 3])), abs(G[2, 3]))
    m = RAY_EPSILON * (1.0 + reach) / per_metre                                # metres
    r2 = (X - cx) ** 2 + (Y - cy) ** 2
    k = ((zc - m) / np.sqrt(r2 + (zc - m) ** 2)) / (zc / np.sqrt(r2 + zc * zc))
    w = np.outer(gw, gw)
    return np.einsum("ijab,ab->ij", k, w) / w.sum()


def ptracer_frames(scene: Scene, water_extent) -> tuple[Frame, Frame]:
    """Two frames for the offset extrapolation: lifted above the water's horizontal extent
    (in tiles, from the tile centre) so the offset is uniform, and 2 tiles higher."""
    L = scene.size
    reach = max(abs(water_extent[0] / L - 0.5), abs(water_extent[1] / L - 0.5),
                abs(water_extent[2] / L - 0.5), abs(water_extent[3] / L - 0.5))
    base = reach + 0.25
    return Frame(10.0, base), Frame(10.0, base + 2.0)


# ------------------------------------------------------------------ mesh density
def heightmap_max_cycles(scene: Scene, threshold: float = SPECTRUM_THRESHOLD) -> float:
    """Largest |k| (cycles per tile) of the height map's spectrum with a slope amplitude that matters."""
    F = np.fft.fft2(scene.heightmap_data)
    n = F.shape[0]
    k = np.fft.fftfreq(n, 1.0 / n)
    kk = np.hypot(k[None, :], k[:, None])
    slope_amp = np.abs(F) * kk
    top = float(slope_amp.max())
    if top == 0.0:
        return 0.0
    return float(kk[slope_amp > threshold * top].max())


MAX_MESH_DENSITY = 16384   # vertices per tile edge


def default_mesh_density(scene: Scene) -> int:
    """Vertices per tile edge: max(4 x texel grid, 128 per shortest wavelength), per axis.

    The shortest wavelength of ``waves`` is ``size / max |cycles|``.  For a height
    map it is that of the highest spectral bin whose slope amplitude exceeds
    :data:`SPECTRUM_THRESHOLD` of the strongest (at most the Nyquist wavelength of
    2 texels); the density is rounded up to an even multiple of the resolution (the FFT
    interpolation needs a multiple, the half-density companion an even one).  Flat water needs no more than twice the texel grid.
    (:data:`VERTICES_PER_TEXEL` is a multiple of 2, so the floor is an even multiple too.)
    """
    res = scene.resolution
    if scene.heightmap_data is not None:
        kmax = min(heightmap_max_cycles(scene), res / 2)
        m = max(VERTICES_PER_TEXEL * res, math.ceil(VERTICES_PER_WAVELENGTH * kmax))
        return int(math.ceil(m / (2 * res)) * 2 * res)  # even multiple: the half-density companion exists
    if not scene.waves:
        return 2 * res
    kmax = max(math.hypot(*w.cycles) for w in scene.waves)
    return int(max(VERTICES_PER_TEXEL * res, math.ceil(VERTICES_PER_WAVELENGTH * kmax)))


def companion_density(scene: Scene, m: int) -> int | None:
    """The coarser mesh the extrapolation pairs with density ``m``: about ``m / 2``
    (a multiple of the resolution for a height map), or None where there is none."""
    if scene.heightmap_data is not None:
        res = scene.resolution
        c = (m // 2) // res * res
        return c if c >= res else None
    c = m // 2
    return c if c >= 2 else None


def check_mesh_density(scene: Scene, m) -> int:
    if isinstance(m, bool) or not isinstance(m, (int, np.integer)) or m < 2:
        raise InputError(f"--mesh-density: must be an integer >= 2 (vertices per tile edge), got {m!r}")
    m = int(m)
    if scene.heightmap_data is not None and m % scene.resolution:
        raise InputError(f"--mesh-density: {m} is not a multiple of the height map's resolution "
                         f"{scene.resolution} (the band-limited interpolation needs one)")
    if m > MAX_MESH_DENSITY:
        raise InputError(f"--mesh-density: {m} is too large (at most {MAX_MESH_DENSITY} vertices per tile edge)")
    return m


# ------------------------------------------------------------------ geometry
@dataclass
class SurfaceGrid:
    """One period of the mesh's vertices: heights and slopes at ``x = j * size / m``."""
    m: int
    h: np.ndarray
    hx: np.ndarray
    hy: np.ndarray

    @classmethod
    def of(cls, scene: Scene, m: int) -> "SurfaceGrid":
        h, hx, hy = surface_grid(scene, m, offset=0.0)
        return cls(m, h, hx, hy)

    @property
    def z_range(self) -> tuple[float, float]:
        return float(self.h.min()), float(self.h.max())


def mesh_arrays(scene: Scene, grid: SurfaceGrid, i0: int, i1: int, j0: int, j1: int):
    """Vertices, unit normals and faces of the mesh over vertex rows ``i0..i1`` and columns ``j0..j1``.

    Vertex ``(i, j)`` is at ``(j*size/m, i*size/m, depth + h[i mod m, j mod m])``.
    """
    m, L = grid.m, scene.size
    ii = np.arange(i0, i1 + 1)
    jj = np.arange(j0, j1 + 1)
    ni, nj = len(ii), len(jj)
    hi = np.mod(ii, m)[:, None]
    hj = np.mod(jj, m)[None, :]
    h = grid.h[hi, hj]
    hx = grid.hx[hi, hj]
    hy = grid.hy[hi, hj]
    X = np.broadcast_to(jj[None, :] * (L / m), (ni, nj))
    Y = np.broadcast_to(ii[:, None] * (L / m), (ni, nj))
    pos = np.stack([X, Y, scene.depth + h], axis=-1).reshape(-1, 3)
    inv = 1.0 / np.sqrt(hx * hx + hy * hy + 1.0)
    nrm = np.stack([-hx * inv, -hy * inv, inv], axis=-1).reshape(-1, 3)
    v = np.arange(ni * nj, dtype=np.uint32).reshape(ni, nj)
    v00, v01, v10, v11 = v[:-1, :-1], v[:-1, 1:], v[1:, :-1], v[1:, 1:]
    # counter-clockwise seen from above: (0,0)->(1,0)->(1,1) and (0,0)->(1,1)->(0,1)
    faces = np.concatenate([np.stack([v00, v01, v11], -1).reshape(-1, 3),
                            np.stack([v00, v11, v10], -1).reshape(-1, 3)])
    return pos, nrm, faces


def _cells(a: float, b: float, L: float, m: int, slack: int = 2) -> tuple[int, int]:
    """Vertex index range covering the interval [a, b] with ``slack`` extra cells each side."""
    c = L / m
    return int(math.floor(a / c)) - slack, int(math.ceil(b / c)) + slack


@dataclass
class MitsubaScene:
    """What the estimators need: the Mitsuba scene plus the numbers that define it."""
    scene: Scene
    purpose: str                 # 'ptracer' or 'photon'
    mesh_density: int            # vertices per tile edge (cells per period)
    mi_scene: object             # mi.Scene
    water_extent: tuple          # (x0, x1, y0, y1) of the mesh, metres
    vertex_count: int
    face_count: int
    z_min: float                 # lowest/highest vertex (absolute z)
    z_max: float
    launch_z: float | None = None     # photon loop: height of the launch plane
    camera: dict = field(default_factory=dict)  # ptracer: origin, fov_deg
    emitter_area: float | None = None  # ptracer: area of the sun rectangle (power = area * E_perp)
    frame: "Frame | None" = None       # ptracer: where the scene sits in Mitsuba's coordinates

    def attributes(self) -> dict:
        d = {"mesh_density": str(self.mesh_density), "mesh_vertices": str(self.vertex_count),
             "mesh_faces": str(self.face_count), "water_extent": [round(v, 9) for v in self.water_extent]}
        if self.camera:
            d["camera"] = self.camera
        return d


def pinhole_fov(scene: Scene, z_cam: float) -> float:
    return math.degrees(2.0 * math.atan(0.5 * scene.size / z_cam))


def camera_height(z_min: float) -> float:
    """The pinhole sits just below the lowest vertex (the mesh is linear between vertices)."""
    return z_min * (1.0 - 1e-3)


def ptracer_feasible(scene: Scene, mesh_density: int | None = None) -> tuple[bool, float]:
    """Whether the in-water pinhole fits (fov <= MAX_FOV_DEG), and the fov it would need."""
    m = mesh_density or default_mesh_density(scene)
    lo = scene.depth + float(surface_grid(scene, m, offset=0.0)[0].min()) if (scene.waves or scene.heightmap_data is not None) else scene.depth
    fov = pinhole_fov(scene, camera_height(lo))
    return fov <= MAX_FOV_DEG, fov


def _water_mesh(mi, scene: Scene, grid: SurfaceGrid, ext, name="water", frame: np.ndarray | None = None):
    m, L = grid.m, scene.size
    j0, j1 = _cells(ext[0], ext[1], L, m)
    i0, i1 = _cells(ext[2], ext[3], L, m)
    if (i1 - i0 + 1) * (j1 - j0 + 1) > 2**31 // 3:
        raise InputError(f"--mesh-density: a mesh of {(i1 - i0 + 1) * (j1 - j0 + 1)} vertices is too large")
    pos, nrm, faces = mesh_arrays(scene, grid, i0, i1, j0, j1)
    if frame is not None:  # a similarity: normals keep their direction
        pos = pos @ frame[:3, :3].T + frame[:3, 3]
    props = mi.Properties()
    props["bsdf"] = mi.load_dict({"type": "dielectric", "int_ior": float(scene.ior), "ext_ior": 1.0})
    mesh = mi.Mesh(name, len(pos), len(faces), props, has_vertex_normals=True)
    params = mi.traverse(mesh)
    # the buffers' own types: mi.Float/UInt32 on vectorised variants, dr.scalar.ArrayX* on scalar ones
    params["vertex_positions"] = type(params["vertex_positions"])(pos.astype(np.float32).ravel())
    params["vertex_normals"] = type(params["vertex_normals"])(nrm.astype(np.float32).ravel())
    params["faces"] = type(params["faces"])(faces.ravel())
    params.update()
    extent = (j0 * L / m, j1 * L / m, i0 * L / m, i1 * L / m)
    return mesh, extent, len(pos), len(faces)


def _ground(mi, x0, x1, y0, y1, frame: np.ndarray | None = None):
    T = mi.ScalarTransform4f
    to_world = T().translate([(x0 + x1) / 2, (y0 + y1) / 2, 0.0]).scale([(x1 - x0) / 2, (y1 - y0) / 2, 1.0])
    if frame is not None:
        to_world = T(frame.tolist()) @ to_world
    return {"type": "rectangle", "to_world": to_world,
            "bsdf": {"type": "diffuse", "reflectance": {"type": "uniform", "value": ALBEDO}}}


def _ground_offsets(scene: Scene, grid: SurfaceGrid):
    """Horizontal displacement (dx, dy) of each vertex's refracted ray at the ground, metres."""
    l = scene.light.direction
    return optics.ground_offset(l, grid.hx, grid.hy, scene.depth + grid.h, scene.ior)


def build(scene: Scene, purpose: str, mesh_density: int | None = None, variant: str | None = None,
          gap: float | None = None, frame: int | None = None) -> MitsubaScene:
    """The Mitsuba scene for estimator ``purpose`` ('ptracer' or 'photon').

    ``frame`` (ptracer): 0 or 1, which of :func:`ptracer_frames` the scene sits in
    in Mitsuba's coordinates; default None: the scene's own metres.  The photon loop computes
    its landing points from the exact intersections and needs none.
    """
    from . import variants
    mi = variants.mitsuba(variant)
    m = check_mesh_density(scene, mesh_density) if mesh_density is not None else default_mesh_density(scene)
    grid = SurfaceGrid.of(scene, m)
    L, depth = scene.size, scene.depth
    hmin, hmax = grid.z_range
    z_min, z_max = depth + hmin, depth + hmax
    th = math.radians(scene.light.zenith)
    az = math.radians(scene.light.azimuth)
    a = np.array([math.cos(az), math.sin(az)])
    tan_th = math.tan(th)
    cell = L / m
    # The launch plane / sun rectangle sits this far above the crests: more than
    # Mitsuba's ray-spawn offset (about 1e-4 * (1 + |p|)), or a ray emitted by the
    # rectangle starts below the water and skips the refraction (seen: +2% at
    # zenith 0 with a gap of 2.5e-5).
    eps = 2e-3 * (1.0 + 2.0 * L + depth) if gap is None else float(gap)

    if purpose == "photon":
        # Photons start on a horizontal plane just above the crests over exactly one
        # period; the water must catch them after their drift down to the troughs.
        launch_z = z_max + eps
        drift = (launch_z - z_min) * tan_th * a
        ext = (min(0.0, drift[0]), L + max(0.0, drift[0]), min(0.0, drift[1]), L + max(0.0, drift[1]))
        mesh, wext, nv, nf = _water_mesh(mi, scene, grid, ext)
        # Refracted rays travel at most about the critical angle from the vertical
        # plus the normals' tilt; give the ground a generous margin and wrap hits.
        gm = 2.0 * depth + 0.5 * L
        d = {"type": "scene", "water": mesh,
             "ground": _ground(mi, wext[0] - gm, wext[1] + gm, wext[2] - gm, wext[3] + gm)}
        return MitsubaScene(scene, purpose, m, mi.load_dict(d), wext, nv, nf, z_min, z_max, launch_z=launch_z)

    if purpose != "ptracer":
        raise InputError(f"--estimator: unknown '{purpose}' (known: photon, ptracer)")
    z_cam = camera_height(z_min)
    fov = pinhole_fov(scene, z_cam)
    if fov > MAX_FOV_DEG:
        raise ShallowWaterError(f"ptracer: the in-water pinhole would need a {fov:.1f} degree field of view "
                                f"(> {MAX_FOV_DEG:g}); the water is too shallow")
    # Surface points whose light lands on the ground tile [0, L]^2.
    dx, dy = _ground_offsets(scene, grid)
    margin = 2 * cell + 0.01 * L
    S = (-float(dx.max()) - margin, L - float(dx.min()) + margin,
         -float(dy.max()) - margin, L - float(dy.min()) + margin)
    # The sun rectangle: perpendicular to l, its beam crossing the crest plane z_max
    # over the bounding rectangle F of S in the (a, p) frame of the azimuth.
    p = np.array([-a[1], a[0]])
    corners = np.array([[S[0], S[2]], [S[1], S[2]], [S[0], S[3]], [S[1], S[3]]])
    ca, cp = corners @ a, corners @ p
    amin, amax, pmin, pmax = ca.min(), ca.max(), cp.min(), cp.max()
    half_a = 0.5 * (amax - amin) * math.cos(th)   # rectangle half-size along u (tilted)
    half_p = 0.5 * (pmax - pmin)
    z_rect = z_max + eps + half_a * math.sin(th)   # its centre; lowest edge just above the crests
    foot = 0.5 * (amin + amax) * a + 0.5 * (pmin + pmax) * p
    centre_h = foot - (z_rect - z_max) * tan_th * a
    # Water under the whole beam: F, swept down from the crests to the troughs.
    Fc = np.array([amin * a + pmin * p, amax * a + pmin * p, amin * a + pmax * p, amax * a + pmax * p])
    Fc = np.concatenate([Fc, Fc + (z_max - z_min) * tan_th * a])
    ext = (min(Fc[:, 0].min(), S[0]), max(Fc[:, 0].max(), S[1]), min(Fc[:, 1].min(), S[2]), max(Fc[:, 1].max(), S[3]))
    if frame is not None:
        frame = ptracer_frames(scene, ext)[frame]
    G = frame.matrix(L) if frame is not None else None
    mesh, wext, nv, nf = _water_mesh(mi, scene, grid, ext, frame=G)
    l3 = scene.light.direction
    u3 = np.array([math.cos(th) * a[0], math.cos(th) * a[1], math.sin(th)])
    v3 = -np.array([p[0], p[1], 0.0])  # u x v = l: the rectangle's normal is the beam
    c3 = np.array([centre_h[0], centre_h[1], z_rect])
    M = np.eye(4)
    M[:3, 0], M[:3, 1], M[:3, 2], M[:3, 3] = u3 * half_a, v3 * half_p, l3, c3
    T = mi.ScalarTransform4f
    res = scene.resolution
    gm = 2.0 * depth + 0.5 * L
    k = 1.0 if G is None else frame.scale / L       # Mitsuba units per metre
    if G is not None:
        M = G @ M
    eye, target = np.array([L / 2, L / 2, z_cam, 1.0]), np.array([L / 2, L / 2, 0.0, 1.0])
    if G is not None:  # the camera's own transform may not scale: place it in the frame instead
        eye, target = G @ eye, G @ target
    cam = T().look_at(origin=eye[:3].tolist(), target=target[:3].tolist(), up=[0.0, 1.0, 0.0])
    d = {
        "type": "scene",
        "integrator": {"type": "ptracer", "max_depth": 3, "hide_emitters": True},
        "sensor": {
            "type": "perspective", "fov": fov, "fov_axis": "x",
            "near_clip": k * z_cam * 1e-3, "far_clip": k * z_cam * 10.0,
            "to_world": cam,
            "sampler": {"type": "independent", "sample_count": 1},
            "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"},
                     "pixel_format": "luminance", "component_format": "float32", "sample_border": False},
        },
        "water": mesh,
        "ground": _ground(mi, min(wext[0], 0.0) - gm, max(wext[1], L) + gm, min(wext[2], 0.0) - gm,
                          max(wext[3], L) + gm, frame=G),
        "sun": {"type": "rectangle", "to_world": T(M.tolist()), "bsdf": {"type": "null"},
                "emitter": {"type": "directionalarea", "radiance": {"type": "uniform", "value": 1.0}}},
    }
    ms = MitsubaScene(scene, purpose, m, mi.load_dict(d), wext, nv, nf, z_min, z_max,
                      camera={"origin": [L / 2, L / 2, z_cam], "fov_deg": fov,
                              **({"frame": {"scale": frame.scale, "lift": frame.lift}} if frame else {})},
                      emitter_area=4 * half_a * half_p, frame=frame)
    return ms
