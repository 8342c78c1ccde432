"""Shared fixtures and builders: one GL context per test session, seeded RNG, scenes, references.

Statistics used by the tests are explained once, in caustics/stats.py.

Markers (registered in pyproject.toml): ``slow`` (about half a second or more each:
Mitsuba references, sweeps, subprocesses, large maps; ``-m "not slow"`` is the quick
subset), ``mitsuba`` (renders with Mitsuba 3; always also ``slow``) and ``gl43`` (needs
OpenGL 4.3 compute shaders: skipped on a 3.3-only context, e.g.
``MESA_GL_VERSION_OVERRIDE=3.3``; a test parametrized over ``method`` gets it for the
methods of :data:`GL43_METHODS`).

Every test session writes only under pytest's temporary folder: the reference cache
(``CAUSTICS_CACHE``) points there, never at the repository's ``.cache/references``, and
a failing statistical check leaves its maps there (``CAUSTICS_STATS_FAILURES``).

Test modules do not import each other: what two of them share is here.
"""
from __future__ import annotations

import functools
import os
import time

import numpy as np
import pytest

from caustics import optics
from caustics.scene import scene_from_dict, surface_grid

pytest_plugins = ["pytester"]   # tests/test_markers.py runs the markers in a pytest of its own


# ------------------------------------------------------------------ session environment
@pytest.fixture(scope="session", autouse=True)
def _session_outputs(tmp_path_factory):
    """The reference cache and the statistical tests' failure folder, inside pytest's temporary folder.

    Set for the whole session (subprocesses inherit them), whatever the caller's
    environment says: a test never reads a stale reference from, or writes one into,
    a cache it does not own.
    """
    from caustics.stats import FAILURE_DIR_ENV
    base = tmp_path_factory.getbasetemp()
    saved = {k: os.environ.get(k) for k in ("CAUSTICS_CACHE", FAILURE_DIR_ENV)}
    os.environ["CAUSTICS_CACHE"] = str(base / "reference-cache")
    os.environ[FAILURE_DIR_ENV] = str(base / "statistical-failures")
    yield
    for k, v in saved.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v


# ------------------------------------------------------------------ GL
@pytest.fixture(scope="session")
def gl_ctx():
    from caustics.gl import get_context
    return get_context()


@pytest.fixture
def gl(gl_ctx):
    """The shared context; a test fails if it leaves a GL error behind (moderngl's own test style)."""
    before = gl_ctx.error  # reading the error also clears it: read once
    assert before == "GL_NO_ERROR", f"GL error before the test: {before}"
    yield gl_ctx
    after = gl_ctx.error
    assert after == "GL_NO_ERROR", f"GL error after the test: {after}"


def gl43_skip_reason(ctx) -> str | None:
    """Why a ``gl43`` test cannot run on ``ctx`` (None: it can)."""
    if ctx.version_code >= 430:
        return None
    return (f"needs OpenGL 4.3 (compute shaders); this context is "
            f"{ctx.version_code // 100}.{ctx.version_code % 100 // 10}")


#: The methods that need OpenGL 4.3 at their defaults (compute shaders; mesh-warp's exact coverage).
#: A test parametrized over ``method`` is ``gl43`` for these values (pinned by tests/test_markers.py).
GL43_METHODS = ("two-pass-compute", "two-pass-fused", "two-pass-footprint-compute", "mesh-warp", "scatter-compute",
                "naive-gather-compute", "two-pass-footprint-fused")


def pytest_collection_modifyitems(config, items):
    for item in items:
        params = getattr(getattr(item, "callspec", None), "params", {})
        if params.get("method") in GL43_METHODS:
            item.add_marker(pytest.mark.gl43)
        if item.get_closest_marker("mitsuba") is not None:
            item.add_marker(pytest.mark.slow)   # Dr.Jit compiles its kernels: seconds, whatever the size


def pytest_runtest_setup(item):
    if item.get_closest_marker("gl43") is not None:
        from caustics.gl import get_context
        reason = gl43_skip_reason(get_context())
        if reason:
            pytest.skip(reason)


class Context33:
    """The real context, reporting OpenGL 3.3 (an NVIDIA EGL context unless 4.3 is asked for)."""
    version_code = 330

    def __init__(self, real):
        self._real = real

    def __getattr__(self, name):
        return getattr(self._real, name)


# ------------------------------------------------------------------ randomness
@pytest.fixture
def rng():
    return np.random.default_rng(12345)


# ------------------------------------------------------------------ scenes
def make_scene(resolution=64, depth=0.25, ior=1.333, waves=(), zenith=0.0, azimuth=0.0, size=1.0, **surface):
    """A Scene from keyword arguments; ``waves`` as (amplitude, (cx, cy), phase) tuples."""
    d = {"surface": {"size": size, "resolution": resolution, "depth": depth, "ior": ior, **surface},
         "light": {"zenith": zenith, "azimuth": azimuth}}
    if waves:
        d["surface"]["waves"] = [{"amplitude": a, "cycles": list(c), "phase": p} for a, c, p in waves]
    return scene_from_dict(d)


def random_waves(rng, count=6, max_cycles=5):
    """``count`` waves of random integer cycles (never (0, 0)), relative amplitudes 0.3-1 and phases."""
    waves = []
    for _ in range(count):
        c = (0, 0)
        while c == (0, 0):
            c = tuple(int(v) for v in rng.integers(-max_cycles, max_cycles + 1, size=2))
        waves.append((float(rng.uniform(0.3, 1.0)), c, float(rng.uniform(0, 2 * np.pi))))
    return waves


def scene_with_displacement(rng, target_px, resolution, zenith=0.0, azimuth=0.0):
    """A random periodic wave scene scaled so its largest displacement is ``target_px``."""
    from caustics.beams import beams_from_heights, largest_displacement
    base = random_waves(rng)
    # Deep enough that gentle slopes (~0.3) reach the target: displacement ~ depth * slope * (1 - 1/n).
    depth = max(0.25, target_px / resolution / (0.3 * 0.25))
    scale = 1e-3
    for _ in range(6):  # displacement is nearly linear in amplitude: a few secant steps suffice
        sc = make_scene(resolution, depth=depth, waves=[(a * scale, c, p) for a, c, p in base],
                        zenith=zenith, azimuth=azimuth)
        d = largest_displacement(sc, beams_from_heights(sc, sc.heights()))
        scale *= target_px / d
    return sc


# ------------------------------------------------------------------ scene files (bad input)
SCENE_TEXT = """
[surface]
size = 1.0
resolution = 32
depth = 0.25
ior = 1.333
{extra_surface}
{waves}
[light]
zenith = {zenith}
"""
WAVE = "[[surface.waves]]\namplitude = 0.004\ncycles = {cycles}\n"


def scene_text(extra_surface="", waves=WAVE.format(cycles="[2, 1]"), zenith=10.0, replace=None):
    """A good 32^2 scene file's text (one wave, sun at 10 degrees), optionally edited."""
    t = SCENE_TEXT.format(extra_surface=extra_surface, waves=waves, zenith=zenith)
    if replace:
        t = t.replace(*replace)
    return t


#: Bad scene files and a word the one-line error must contain (the files they name: :func:`write_scene_inputs`).
BAD_SCENES = {
    "malformed TOML": ("[surface\nsize = 1", "malformed TOML"),
    "missing field": (scene_text(replace=("depth = 0.25\n", "")), "'depth'"),
    "unknown field": (scene_text(extra_surface="colour = 3"), "'colour'"),
    "unknown light field": (scene_text(replace=("zenith =", "elevation =")), "'elevation'"),
    "non-integer cycles": (scene_text(waves=WAVE.format(cycles="[2.5, 1]")), "cycles"),
    "cycles 0 0": (scene_text(waves=WAVE.format(cycles="[0, 0]")), "cycles"),
    "waves and heightmap": (scene_text(extra_surface='heightmap = "h.npy"'), "heightmap"),
    "time with heightmap": (scene_text(extra_surface='heightmap = "h.npy"\ntime = 1.0', waves=""), "time"),
    "size <= 0": (scene_text(replace=("size = 1.0", "size = 0.0")), "size"),
    "resolution < 2": (scene_text(replace=("resolution = 32", "resolution = 1")), "resolution"),
    "depth <= 0": (scene_text(replace=("depth = 0.25", "depth = -0.1")), "depth"),
    "surface reaches ground": (scene_text(replace=("depth = 0.25", "depth = 0.003")), "ground"),
    "ior <= 1": (scene_text(replace=("ior = 1.333", "ior = 1.0")), "ior"),
    "zenith >= 90": (scene_text(zenith=90.0), "zenith"),
    "zenith < 0": (scene_text(zenith=-5.0), "zenith"),
    "nan heights": (scene_text(extra_surface='heightmap = "nan.npy"', waves=""), "NaN"),
    "inf heights": (scene_text(extra_surface='heightmap = "inf.npy"', waves=""), "infinite"),
    "unreadable heightmap": (scene_text(extra_surface='heightmap = "corrupt.npy"', waves=""), "cannot read"),
    "missing heightmap": (scene_text(extra_surface='heightmap = "absent.npy"', waves=""), "no such file"),
    "corrupt exr heightmap": (scene_text(extra_surface='heightmap = "corrupt.exr"', waves=""), "cannot read"),
    "wrong shape heightmap": (scene_text(extra_surface='heightmap = "small.npy"', waves=""), "shape"),
}


def sweep_text(name: str, surface: str, axes: str, repeats: int = 2, budget: str | None = None,
               light: str | None = "{ zenith = 20.0, azimuth = 30.0 }",
               reference: str = 'estimator = "stratified"\nsupersample = 4') -> str:
    """A small sweep file's text: ``surface`` and ``light`` are TOML inline tables, ``reference``
    and ``axes`` the lines of their sections."""
    sweep = f'name = "{name}"\nrepeats = {repeats}\n' + (f'memory_budget = "{budget}"\n' if budget else "")
    scene = f"surface = {surface}\n" + (f"light = {light}\n" if light else "")
    return f"[sweep]\n{sweep}\n[scene]\n{scene}\n[reference]\n{reference}\n\n[axes]\n{axes}\n"


def write_scene_inputs(folder):
    """The height maps :data:`BAD_SCENES` name: good (zeros), NaN, infinite, wrong shape, corrupt."""
    np.save(folder / "h.npy", np.zeros((32, 32)))
    np.save(folder / "nan.npy", np.where(np.eye(32) > 0, np.nan, 0.0))
    np.save(folder / "inf.npy", np.where(np.eye(32) > 0, np.inf, 0.0))
    np.save(folder / "small.npy", np.zeros((16, 32)))
    (folder / "corrupt.npy").write_bytes(b"\x93NUMPY garbage")
    (folder / "corrupt.exr").write_bytes(b"v/1\x01" + b"\0" * 50)
    return folder


# ------------------------------------------------------------------ references (computed once per session)
# Sizes are kept small (32^2 and 64^2) so the whole reference suite runs in a few
# minutes on two CPU cores; the statistics of caustics.stats account for the noise that leaves.
IOR = 1.333
# Flat water: one vertical sun, two oblique ones, one of them at an azimuth
# that is not axis-aligned (so x and y both matter).
FLAT_CASES = [(0.0, 0.0), (30.0, 35.0), (60.0, 0.0)]
# Samples per pixel: ~1-3% per-pixel error at 32^2 in a second or two; ptracer needs more
# for the same noise (its tile mean has a ~0.07% standard error at 4096, well inside 0.3%).
FLAT_SPP = {"photon": 256, "ptracer": 4096}
# At 64^2: ptracer 1024 spp is 4 M paths (~3 s), per-pixel errors ~3%; photon 256 spp ~1.5%.
WAVE_SPP = {"photon": 256, "ptracer": 1024}


def flat_scene(zenith: float, azimuth: float, resolution: int = 32):
    return scene_from_dict({"surface": {"size": 1.0, "resolution": resolution, "depth": 0.25, "ior": IOR},
                            "light": {"zenith": zenith, "azimuth": azimuth}})


def wave_scene(resolution: int = 64):
    """Asymmetric in x and y (no mirror or transpose symmetry), oblique sun at a non-axis azimuth.

    Slopes up to ~0.4, far below cot(30 deg) = 1.7: the closed-form surface sum
    holds (no texel faces away, nothing is shadowed); curvatures focus the light
    to a contrasted caustic (focal distance ~2x the depth).
    """
    return scene_from_dict({"surface": {"size": 1.0, "resolution": resolution, "depth": 0.25, "ior": IOR,
                                        "waves": [{"amplitude": 0.01, "cycles": [2, 1]},
                                                  {"amplitude": 0.015, "cycles": [1, 3], "phase": 0.5}]},
                            "light": {"zenith": 30.0, "azimuth": 35.0}})


def closed_form_tile_mean(scene, m: int = 2048) -> float:
    """sum T * (-l . N) dA / L^2 on an m x m grid of the exact surface (caustics.optics)."""
    _, hx, hy = surface_grid(scene, m)
    return float(np.mean(optics.beam_weight(scene.light.direction, hx, hy, scene.ior, "physical")))


@functools.lru_cache(maxsize=None)
def flat_reference(zenith: float, azimuth: float, estimator: str):
    from reference import get_reference
    return get_reference(flat_scene(zenith, azimuth), estimator=estimator, spp=FLAT_SPP[estimator], seed=1,
                         cache=False, progress=False)


@functools.lru_cache(maxsize=None)
def wave_reference(estimator: str, seed: int = 2):
    from reference import get_reference
    return get_reference(wave_scene(), estimator=estimator, spp=WAVE_SPP[estimator], seed=seed,
                         cache=False, progress=False)


# ------------------------------------------------------------------ processes
def wait_for(condition, timeout_s: float, what: str, poll_s: float = 0.01):
    """Poll ``condition()`` until it returns something true, and return that; fail after ``timeout_s``.

    Tests wait on a state (a file, a process) this way, never on a fixed sleep: a busy
    machine makes them slower, not flaky.
    """
    deadline = time.monotonic() + timeout_s
    while True:
        value = condition()
        if value:
            return value
        if time.monotonic() >= deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(poll_s)
