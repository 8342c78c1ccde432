"""The scene file (CONTRACT.md) -> a validated, immutable :class:`Scene`.

A scene is a periodic tile ``[0, size)^2`` of water over a flat ground at
``z = 0``; the surface is ``z = depth + h(x, y)``.  ``h`` comes from one of the
surface sources:

* ``waves``: a sum of integer-cycle sinusoids (exactly periodic, analytic normals);
* ``spectrum``: a seeded random wave spectrum that *expands to* ``waves`` at load
  time, so every method and reference treats it as ``waves``;
* ``heightmap``: samples at texel centres (``.npy`` or ``.exr`` channel ``Y``).
  The continuous surface behind the samples is their periodic band-limited
  (trigonometric) interpolant, evaluated exactly by FFT; see :func:`surface_grid`.

Every validation error raises :class:`SceneError` whose message names the field.
"""
from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import tomli_w

from .errors import InputError, load_toml

G = 9.81  # m/s^2, for the dispersion relation of animated waves

# Limits beyond which a value is a mistake, not an experiment (each message says why).
MAX_RESOLUTION = 32768     # the largest GL_MAX_TEXTURE_SIZE of any driver (NVIDIA); llvmpipe has 16384
MAX_IOR = 5.0              # no transparent material has a refractive index near this (diamond 2.42)
SIZE_RANGE = (1e-6, 1e6)   # metres: a micrometre to a thousand kilometres
MAX_DEPTH_TEXELS = 2**20   # float32 GPU arithmetic cannot place a beam within a pixel from further away
MAX_SPECTRUM_CYCLES = 512  # the spectrum enumerates every wave vector up to max_cycles
MAX_SPECTRUM_COUNT = 4096
LOWEST_GRID_LIMIT = 4096   # largest grid (per edge) sampled for the lowest point of a wave surface


class SceneError(InputError):
    """Bad scene input. The CLI prints the message on one line and exits 2."""


@dataclass(frozen=True)
class Wave:
    amplitude: float
    cycles: tuple[int, int]
    phase: float = 0.0


@dataclass(frozen=True)
class Light:
    zenith: float = 0.0   # degrees from straight down
    azimuth: float = 0.0  # degrees from +x towards +y, direction the light travels

    @property
    def direction(self) -> np.ndarray:
        """Unit vector the light travels along (pointing down)."""
        th, ph = math.radians(self.zenith), math.radians(self.azimuth)
        return np.array([math.sin(th) * math.cos(ph), math.sin(th) * math.sin(ph), -math.cos(th)])


@dataclass(frozen=True)
class Spectrum:
    """A seeded random wave field (ocean-like), expanded to integer-cycle waves.

    Directional Phillips-like spectrum: for each integer wave vector with
    ``1 <= |cycles| <= max_cycles`` the amplitude is Rayleigh-distributed with
    variance proportional to ``|k|^-slope_exponent * cos^2(angle to wind)``, the
    phase uniform; the sum is rescaled so the RMS height equals ``rms_height``.
    """
    seed: int
    rms_height: float
    max_cycles: int = 8
    wind_direction: float = 0.0   # degrees
    slope_exponent: float = 4.0
    count: int = 24               # the strongest ``count`` components are kept

    def expand(self) -> tuple[Wave, ...]:
        rng = np.random.default_rng(self.seed)
        m = self.max_cycles
        ks = [(kx, ky) for kx in range(-m, m + 1) for ky in range(0, m + 1)
              if (ky > 0 or kx > 0) and 1 <= math.hypot(kx, ky) <= m]
        ks.sort()
        wind = np.array([math.cos(math.radians(self.wind_direction)), math.sin(math.radians(self.wind_direction))])
        var = []
        for kx, ky in ks:
            kn = math.hypot(kx, ky)
            c = (kx * wind[0] + ky * wind[1]) / kn
            var.append(kn ** (-self.slope_exponent) * (0.1 + c * c))
        var = np.array(var)
        amp = np.sqrt(var) * rng.rayleigh(size=len(ks))
        phase = rng.uniform(0, 2 * math.pi, size=len(ks))
        order = np.argsort(-amp, kind="stable")[: self.count]
        amp_kept = amp[order]
        scale = self.rms_height / math.sqrt(0.5 * float(np.sum(amp_kept ** 2)))
        return tuple(Wave(float(amp[i] * scale), (int(ks[i][0]), int(ks[i][1])), float(phase[i]))
                     for i in sorted(order))


@dataclass(frozen=True)
class Scene:
    size: float
    resolution: int
    depth: float
    ior: float
    waves: tuple[Wave, ...] = ()
    light: Light = field(default_factory=Light)
    time: float = 0.0
    heightmap: str | None = None          # path as written in the file
    spectrum: Spectrum | None = None      # provenance only: already expanded into waves
    heightmap_data: np.ndarray | None = field(default=None, compare=False, repr=False)
    heightmap_source: str | None = field(default=None, compare=False, repr=False)  # the file read, resolved

    # ---------------------------------------------------------------- geometry
    @property
    def texel(self) -> float:
        return self.size / self.resolution

    def wave_omega(self, w: Wave) -> float:
        """Angular frequency from the finite-depth dispersion relation."""
        k = 2 * math.pi * math.hypot(*w.cycles) / self.size
        return math.sqrt(G * k * math.tanh(k * self.depth))

    def heights(self) -> np.ndarray:
        """h at texel centres, array ``[i, j]`` = (y index, x index), float64."""
        if self.heightmap_data is not None:
            return self.heightmap_data.astype(np.float64)
        return surface_grid(self, self.resolution)[0]

    def shortest_wavelength_texels(self) -> float:
        """Shortest wavelength of the surface, in texels (2 for a height map)."""
        if self.heightmap_data is not None or not self.waves:
            return 2.0
        return min(self.resolution / math.hypot(*w.cycles) for w in self.waves)

    def with_(self, **changes) -> "Scene":
        """A copy with some fields changed, re-validated."""
        s = replace(self, **changes)
        validate(s)
        return s

    # ---------------------------------------------------------------- identity
    def to_dict(self) -> dict:
        """The canonical resolved scene (defaults written out)."""
        surf: dict = {"size": float(self.size), "resolution": int(self.resolution),
                      "depth": float(self.depth), "ior": float(self.ior)}
        if self.heightmap is not None:
            surf["heightmap"] = self.heightmap
        else:
            surf["time"] = float(self.time)
            surf["waves"] = [{"amplitude": float(w.amplitude), "cycles": [int(c) for c in w.cycles],
                              "phase": float(w.phase)} for w in self.waves]
        d = {"surface": surf, "light": {"zenith": float(self.light.zenith), "azimuth": float(self.light.azimuth)}}
        return d

    def canonical_toml(self) -> str:
        return tomli_w.dumps(self.to_dict())

    def heightmap_sha256(self) -> str | None:
        """SHA-256 of the height-map data: the heights as little-endian float64, row-major in
        file order (row 0 = the y = size edge), i.e. ``sha256(np.load(f).astype('<f8').tobytes())``
        for a ``.npy`` file.  Independent of the file format, so .npy and .exr of the same
        heights share an identity."""
        if self.heightmap_data is None:
            return None
        return hashlib.sha256(np.ascontiguousarray(self.heightmap_data[::-1, :], dtype="<f8").tobytes()).hexdigest()

    def identity(self) -> str:
        """SHA-256 of the canonical TOML plus the height-map data's hash: the scene's identity."""
        h = hashlib.sha256(self.canonical_toml().encode())
        if self.heightmap_data is not None:
            h.update(self.heightmap_sha256().encode())
        return h.hexdigest()


# ------------------------------------------------------------------ evaluation
def surface_grid(scene: Scene, m: int, offset: float = 0.5):
    """h, dh/dx, dh/dy on the ``m x m`` grid ``x = (j + offset) * size / m``.

    Waves are summed exactly.  A height map is interpolated by its periodic
    trigonometric interpolant (needs ``m`` a multiple of the resolution): the FFT
    of the texel-centre samples, zero-padded, with the Nyquist bin split evenly
    between +-n/2 so the interpolant is real and passes through every sample.
    """
    L = scene.size
    if scene.heightmap_data is not None:
        return _fourier_grid(scene.heightmap_data.astype(np.float64), L, m, offset)
    c = (np.arange(m) + offset) * (L / m)
    return surface_points(scene, c[None, :], c[:, None])


def surface_points(scene: Scene, x: np.ndarray, y: np.ndarray):
    """h, dh/dx, dh/dy at arbitrary points (waves only; height maps use grids)."""
    if scene.heightmap_data is not None:
        raise ValueError("surface_points needs an analytic surface; use surface_grid for height maps")
    L = scene.size
    x, y = np.broadcast_arrays(np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64))
    h = np.zeros(np.broadcast(x, y).shape)
    hx = np.zeros_like(h)
    hy = np.zeros_like(h)
    for w in scene.waves:
        kx = 2 * math.pi * w.cycles[0] / L
        ky = 2 * math.pi * w.cycles[1] / L
        arg = kx * x + ky * y + (w.phase - scene.wave_omega(w) * scene.time)
        s, co = np.sin(arg), np.cos(arg)
        h += w.amplitude * s
        hx += w.amplitude * kx * co
        hy += w.amplitude * ky * co
    return h, hx, hy


def _fourier_grid(samples: np.ndarray, L: float, m: int, offset: float):
    n = samples.shape[0]
    if m % n:
        raise ValueError(f"grid of {m} is not a multiple of the height map's {n}")
    # Coefficients relative to sample positions x_j = (j + 0.5) L / n.
    F = np.fft.fft2(samples)
    k = np.fft.fftfreq(n, 1.0 / n)  # integer cycles, Nyquist at -n/2
    if n % 2 == 0:
        # Split the Nyquist row/column between +n/2 and -n/2 (real interpolant).
        F = _split_nyquist(F, n)
        k = np.concatenate([k, [n // 2]])
    kk = k
    # Evaluate sum_k F_k exp(2 pi i k (x - x0)/L) / n^2 on the fine grid by direct
    # separable matrix products (exact for any offset; cost O(m n^2 + m^2 n)).
    t = (np.arange(m) + offset) / m - 0.5 / n  # (x - x0) / L
    E = np.exp(2j * math.pi * np.outer(t, kk))           # m x K
    dE = E * (2j * math.pi * kk / L)[None, :]
    scale = 1.0 / (n * n)
    h = (E @ F @ E.T).real * scale
    hx = (E @ F @ dE.T).real * scale
    hy = (dE @ F @ E.T).real * scale
    return h, hx, hy


def _split_nyquist(F: np.ndarray, n: int) -> np.ndarray:
    """Extend an n x n spectrum to (n+1) x (n+1) with the Nyquist bin halved at +-n/2."""
    q = n // 2
    G = np.zeros((n + 1, n + 1), dtype=complex)
    G[:n, :n] = F
    G[n, :n] = F[q, :] * 0.5
    G[q, :n] *= 0.5
    G[:, n] = G[:, q] * 0.5
    G[:, q] *= 0.5
    return G


# ------------------------------------------------------------------ loading
_SURFACE_KEYS = {"size", "resolution", "depth", "ior", "waves", "heightmap", "time", "spectrum"}
_WAVE_KEYS = {"amplitude", "cycles", "phase"}
_LIGHT_KEYS = {"zenith", "azimuth"}
_SPECTRUM_KEYS = {"seed", "rms_height", "max_cycles", "wind_direction", "slope_exponent", "count"}


def _num(table: dict, key: str, where: str, default=None, integer=False):
    if key not in table:
        if default is None:
            raise SceneError(f"{where}: missing required field '{key}'")
        return default
    v = table[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise SceneError(f"{where}.{key}: expected a number, got {v!r}")
    if integer and not (isinstance(v, int) or float(v).is_integer()):
        raise SceneError(f"{where}.{key}: expected an integer, got {v!r}")
    if not math.isfinite(float(v)):
        raise SceneError(f"{where}.{key}: must be finite, got {v!r}")
    return int(v) if integer else float(v)


def _unknown(table: dict, allowed: set, where: str):
    extra = sorted(set(table) - allowed)
    if extra:
        raise SceneError(f"{where}: unknown field '{extra[0]}'")


def scene_from_dict(d: dict, base_dir: Path | None = None) -> Scene:
    if not isinstance(d, dict):
        raise SceneError("scene: expected a table")
    _unknown(d, {"surface", "light"}, "scene")
    if "surface" not in d or not isinstance(d["surface"], dict):
        raise SceneError("scene: missing required table [surface]")
    s = d["surface"]
    _unknown(s, _SURFACE_KEYS, "surface")
    size = _num(s, "size", "surface")
    resolution = _num(s, "resolution", "surface", integer=True)
    depth = _num(s, "depth", "surface")
    ior = _num(s, "ior", "surface")
    sources = [k for k in ("waves", "heightmap", "spectrum") if k in s]
    if len(sources) > 1:
        raise SceneError(f"surface: '{sources[0]}' and '{sources[1]}' cannot both be given")
    if "time" in s and "heightmap" in s:
        raise SceneError("surface: 'time' cannot be used with 'heightmap'")
    time = _num(s, "time", "surface", default=0.0)
    waves: list[Wave] = []
    spectrum = None
    if "waves" in s:
        if not isinstance(s["waves"], list):
            raise SceneError("surface.waves: expected an array of tables [[surface.waves]]")
        for i, w in enumerate(s["waves"]):
            where = f"surface.waves[{i}]"
            if not isinstance(w, dict):
                raise SceneError(f"{where}: expected a table")
            _unknown(w, _WAVE_KEYS, where)
            amp = _num(w, "amplitude", where)
            if "cycles" not in w:
                raise SceneError(f"{where}: missing required field 'cycles'")
            cyc = w["cycles"]
            if (not isinstance(cyc, list) or len(cyc) != 2
                    or any(isinstance(c, bool) or not isinstance(c, int) for c in cyc)):
                raise SceneError(f"{where}.cycles: expected two integers, got {cyc!r}")
            if cyc[0] == 0 and cyc[1] == 0:
                raise SceneError(f"{where}.cycles: [0, 0] is not a wave")
            phase = _num(w, "phase", where, default=0.0)
            waves.append(Wave(amp, (cyc[0], cyc[1]), phase))
    if "spectrum" in s:
        sp = s["spectrum"]
        if not isinstance(sp, dict):
            raise SceneError("surface.spectrum: expected a table")
        _unknown(sp, _SPECTRUM_KEYS, "surface.spectrum")
        spectrum = Spectrum(
            seed=_num(sp, "seed", "surface.spectrum", integer=True),
            rms_height=_num(sp, "rms_height", "surface.spectrum"),
            max_cycles=_num(sp, "max_cycles", "surface.spectrum", default=8, integer=True),
            wind_direction=_num(sp, "wind_direction", "surface.spectrum", default=0.0),
            slope_exponent=_num(sp, "slope_exponent", "surface.spectrum", default=4.0),
            count=_num(sp, "count", "surface.spectrum", default=24, integer=True),
        )
        if spectrum.rms_height < 0 or spectrum.max_cycles < 1 or spectrum.count < 1:
            raise SceneError("surface.spectrum: rms_height must be >= 0, max_cycles and count >= 1")
        if spectrum.max_cycles > min(MAX_SPECTRUM_CYCLES, resolution // 2):
            raise SceneError(f"surface.spectrum.max_cycles: {spectrum.max_cycles} is above "
                             f"{min(MAX_SPECTRUM_CYCLES, resolution // 2)} (the resolution's Nyquist limit "
                             f"{resolution // 2} and at most {MAX_SPECTRUM_CYCLES})")
        if spectrum.count > MAX_SPECTRUM_COUNT:
            raise SceneError(f"surface.spectrum.count: at most {MAX_SPECTRUM_COUNT} components, got {spectrum.count}")
        waves = list(spectrum.expand())
    light = Light()
    if "light" in d:
        lt = d["light"]
        if not isinstance(lt, dict):
            raise SceneError("light: expected a table")
        _unknown(lt, _LIGHT_KEYS, "light")
        light = Light(_num(lt, "zenith", "light", default=0.0), _num(lt, "azimuth", "light", default=0.0))
    hm_path = None
    hm = None
    if "heightmap" in s:
        hm_path = s["heightmap"]
        if not isinstance(hm_path, str):
            raise SceneError("surface.heightmap: expected a file name")
        # Size checks come first so a bad resolution is named before the file is read.
        _check_resolution(resolution)
        hm_file = (base_dir or Path.cwd()) / hm_path
        hm = load_heightmap(hm_file, resolution)
    scene = Scene(size=size, resolution=resolution, depth=depth, ior=ior, waves=tuple(waves),
                  light=light, time=time, heightmap=hm_path, spectrum=spectrum, heightmap_data=hm,
                  heightmap_source=None if hm is None else str(hm_file))
    validate(scene)
    return scene


def _check_resolution(resolution: int) -> None:
    if resolution < 2:
        raise SceneError(f"surface.resolution: must be >= 2, got {resolution}")
    if resolution > MAX_RESOLUTION:
        raise SceneError(f"surface.resolution: {resolution} is above {MAX_RESOLUTION}, the largest texture "
                         "any OpenGL driver allows")


def validate(sc: Scene) -> None:
    if not sc.size > 0:
        raise SceneError(f"surface.size: must be > 0, got {sc.size}")
    if not SIZE_RANGE[0] <= sc.size <= SIZE_RANGE[1]:
        raise SceneError(f"surface.size: {sc.size:g} m is outside [{SIZE_RANGE[0]:g}, {SIZE_RANGE[1]:g}] m "
                         "(a micrometre to a thousand kilometres)")
    _check_resolution(sc.resolution)
    if not sc.depth > 0:
        raise SceneError(f"surface.depth: must be > 0, got {sc.depth}")
    if sc.depth / sc.texel > MAX_DEPTH_TEXELS:
        raise SceneError(f"surface.depth: {sc.depth:g} m is {sc.depth / sc.texel:.3g} texels, above "
                         f"{MAX_DEPTH_TEXELS} (float32 arithmetic on the GPU cannot place a beam within a pixel "
                         "from that far)")
    if not sc.ior > 1:
        raise SceneError(f"surface.ior: must be > 1 (water is denser than air), got {sc.ior}")
    if sc.ior > MAX_IOR:
        raise SceneError(f"surface.ior: {sc.ior:g} is above {MAX_IOR:g}; no transparent material refracts that "
                         "strongly (water 1.333, diamond 2.42)")
    if not 0 <= sc.light.zenith < 90:
        raise SceneError(f"light.zenith: must be in [0, 90) degrees (sun above the horizon), got {sc.light.zenith}")
    nyquist = sc.resolution // 2
    for i, w in enumerate(sc.waves):
        if w.cycles == (0, 0):
            raise SceneError(f"surface.waves[{i}].cycles: [0, 0] is not a wave")
        if max(abs(c) for c in w.cycles) > nyquist:
            raise SceneError(f"surface.waves[{i}].cycles: {list(w.cycles)} is above {nyquist} cycles per tile, "
                             f"the Nyquist limit of {sc.resolution} texels (a wave shorter than two texels "
                             "aliases)")
    if sc.heightmap_data is not None:
        lowest = float(np.min(sc.heightmap_data))
        if sc.depth + lowest < 0.25 * sc.depth:
            # Close to the ground: the references' band-limited surface between the
            # samples can dip below them, so check it on a twice finer grid too.
            if sc.resolution > LOWEST_GRID_LIMIT // 2:
                raise SceneError(f"surface.heightmap: dips to within 25% of the ground (lowest {lowest:.6g} m), "
                                 f"too close to check between the samples at {sc.resolution}^2; use more depth")
            lowest = min(lowest, float(np.min(surface_grid(sc, 2 * sc.resolution, 0.25)[0])))
    else:
        lowest = _lowest_wave_height(sc)
    if sc.depth + lowest <= 0:
        raise SceneError(f"surface: reaches the ground (depth {sc.depth} + lowest height {lowest:.6g} <= 0)")


def _lowest_wave_height(sc: Scene) -> float:
    """The lowest point of a wave surface, or a lower bound on it that decides ``depth + h > 0``.

    The sum of amplitudes bounds it; when that is inconclusive the surface is sampled
    on a fine grid (``16`` samples per shortest wave, at most ``LOWEST_GRID_LIMIT``
    per edge, a block of rows at a time).  Where the grid had to be capped, the sampled
    minimum is widened by the largest slope times half a grid diagonal (any point lies
    that close to a sample), and a surface that bound cannot decide is refused.
    """
    bound = sum(abs(w.amplitude) for w in sc.waves)
    if sc.depth - bound > 0:
        return -bound
    need = max(256, 16 * max([max(abs(c) for c in w.cycles) for w in sc.waves] + [1]))
    m = min(need, LOWEST_GRID_LIMIT)
    L = sc.size
    c = np.arange(m) * (L / m)
    lowest = math.inf
    for r0 in range(0, m, 256):
        y = c[r0:r0 + 256, None]
        h = np.zeros((y.shape[0], m))
        for w in sc.waves:
            kx, ky = 2 * math.pi * w.cycles[0] / L, 2 * math.pi * w.cycles[1] / L
            h += w.amplitude * np.sin(kx * c[None, :] + ky * y + (w.phase - sc.wave_omega(w) * sc.time))
        lowest = min(lowest, float(h.min()))
    if m == need or sc.depth + lowest <= 0:
        return lowest
    slope = sum(abs(w.amplitude) * 2 * math.pi * math.hypot(*w.cycles) / L for w in sc.waves)
    margin = slope * (L / m) * math.sqrt(0.5)
    if sc.depth + lowest - margin <= 0:
        raise SceneError(f"surface: cannot tell whether it stays above the ground (sampled lowest height "
                         f"{lowest:.6g} m, uncertain by {margin:.3g} m at depth {sc.depth}); use more depth")
    return lowest - margin


def load_heightmap(path: Path, resolution: int) -> np.ndarray:
    """Heights as array ``[i, j]`` (i = y index) from a file stored as seen from above."""
    if not path.is_file():
        from .outputs import file_kind
        kind = file_kind(path)
        raise SceneError(f"surface.heightmap: cannot read '{path}': "
                         + (f"it is {kind}, not a file" if kind else "no such file"))
    try:
        if path.suffix.lower() == ".npy":
            # Memory-mapped first: the shape and type are checked before the data is read.
            data = np.load(path, allow_pickle=False, mmap_mode="r")
        elif path.suffix.lower() == ".exr":
            from .exr import read_exr
            data = read_exr(path).channels["Y"][::-1, :]  # back to file order, like .npy
        else:
            raise SceneError(f"surface.heightmap: '{path.name}' is neither .npy nor .exr")
    except SceneError:
        raise
    except Exception as e:  # corrupt file: any reader failure is bad input
        raise SceneError(f"surface.heightmap: cannot read '{path}': {str(e).splitlines()[0] if str(e) else type(e).__name__}")
    data = np.asarray(data)
    if data.ndim != 2 or data.shape != (resolution, resolution):
        raise SceneError(f"surface.heightmap: shape {data.shape} does not match resolution {resolution}x{resolution}")
    if not np.issubdtype(data.dtype, np.number):
        raise SceneError(f"surface.heightmap: expected numbers, got dtype {data.dtype}")
    if np.issubdtype(data.dtype, np.complexfloating):
        raise SceneError(f"surface.heightmap: heights must be real numbers, got complex dtype {data.dtype}")
    data = np.array(data, dtype=np.float64)
    if not np.all(np.isfinite(data)):
        bad = int(np.count_nonzero(~np.isfinite(data)))
        raise SceneError(f"surface.heightmap: {bad} heights are NaN or infinite")
    return np.ascontiguousarray(data[::-1, :])  # file row 0 is the y = size edge


def load_scene(path: str | Path) -> Scene:
    path = Path(path)
    return scene_from_dict(load_toml(path, "scene file", SceneError), path.parent)
