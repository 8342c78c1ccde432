"""The GLSL pre-pass states the physics of caustics/optics.py: read-back hits
within 1e-4 px and weights within 1e-5 of the float64 module."""
import numpy as np
import pytest

from caustics.beams import beams_from_heights
from caustics.methods import MethodParams
from caustics.render import MethodPool, render
from conftest import make_scene

POOL = MethodPool()


@pytest.mark.parametrize("weight", ["physical", "unit"])
@pytest.mark.parametrize("zenith,azimuth", [(0.0, 0.0), (40.0, 33.0), (70.0, 200.0)])
def test_prepass_hits_and_weights_match_float64(gl, weight, zenith, azimuth):
    waves = [(0.012, (3, 1), 0.2), (0.008, (-2, 5), 1.3), (0.004, (7, -4), 2.0)]
    scene = make_scene(64, waves=waves, zenith=zenith, azimuth=azimuth)
    render(scene, radius=2, weight=weight, repeats=1, pool=POOL)
    got = POOL.get("two-pass", 64, MethodParams(radius=2, weight=weight)).read_beams()
    want = beams_from_heights(scene, scene.heights().astype(np.float32), weight)
    assert np.max(np.abs(got.dx - want.dx)) <= 1e-4
    assert np.max(np.abs(got.dy - want.dy)) <= 1e-4
    assert np.max(np.abs(got.weight - want.weight)) <= 1e-5
    assert got.facing_away == want.facing_away
    if zenith == 70.0:
        assert got.facing_away > 0, "this grazing scene has texels facing away: the count must see them"
