"""Shared fixtures: one GL context per test session, seeded RNG, scene builders.

Statistics used by the tests are explained once, in caustics/stats.py.
"""
from __future__ import annotations

import numpy as np
import pytest

from caustics.scene import scene_from_dict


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


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


def make_scene(resolution=64, depth=0.25, ior=1.333, waves=(), zenith=0.0, azimuth=0.0, size=1.0, **surface):
    """A Scene from keyword arguments; ``waves`` as (amplitude, (cx, cy), phase) tuples."""
    d = {"surface": {"size": size, "resolution": resolution, "depth": depth, "ior": ior, **surface},
         "light": {"zenith": zenith, "azimuth": azimuth}}
    if waves:
        d["surface"]["waves"] = [{"amplitude": a, "cycles": list(c), "phase": p} for a, c, p in waves]
    return scene_from_dict(d)
