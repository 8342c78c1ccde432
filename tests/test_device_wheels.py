"""scripts/device_wheels.py cuts the Mitsuba wheel to what the references load: the plugin list holds
every plugin the process maps while both estimators' scenes are built and rendered, and the repack
keeps a valid wheel (RECORD hashes of what is left) without what it drops."""
from __future__ import annotations

import base64
import hashlib
import importlib.util
import re
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
spec = importlib.util.spec_from_file_location("device_wheels", ROOT / "scripts" / "device_wheels.py")
device_wheels = importlib.util.module_from_spec(spec)
spec.loader.exec_module(device_wheels)


def mapped_plugins() -> set[str]:
    """The Mitsuba plugin libraries this process has loaded (Linux: its memory map)."""
    return set(re.findall(r"mitsuba/plugins/([a-z0-9_]+)\.so", Path("/proc/self/maps").read_text()))


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc/self/maps")
def test_the_cut_wheel_keeps_every_plugin_the_references_load():
    import numpy as np
    from caustics.scene import scene_from_dict
    from reference import mitsuba_scene
    scene = scene_from_dict({"surface": {"size": 1.0, "resolution": 16, "depth": 0.3, "ior": 1.333,
                                         "waves": [{"amplitude": 0.003, "cycles": [1, 1]}]},
                             "light": {"zenith": 30.0, "azimuth": 40.0}})
    built = [mitsuba_scene.build(scene, "photon"), mitsuba_scene.build(scene, "ptracer"),
             mitsuba_scene.build(scene, "ptracer", frame=0)]
    import mitsuba as mi
    img = np.array(mi.render(built[1].mi_scene, spp=2))
    assert img.shape[:2] == (16, 16) and np.isfinite(img).all()
    loaded = mapped_plugins()
    assert {"ptracer", "dielectric", "directionalarea"} <= loaded       # the map does show what loads
    assert loaded <= set(device_wheels.MITSUBA_PLUGINS), sorted(loaded - set(device_wheels.MITSUBA_PLUGINS))


def test_what_the_cut_drops():
    drop = device_wheels.mitsuba_member_dropped
    for name in ("mitsuba/llvm_ad_mono.cpython-312-x86_64-linux-gnu.so", "mitsuba/cuda_ad_rgb.cpython-312-x86_64-linux-gnu.so",
                 "mitsuba/plugins/volpath.so", "mitsuba/data/srgb.coeff"):
        assert drop(name), name
    for name in ("mitsuba/cuda_ad_mono.cpython-312-x86_64-linux-gnu.so", "mitsuba/scalar_rgb.cpython-312-x86_64-linux-gnu.so",
                 "mitsuba/plugins/ptracer.so", "mitsuba/libmitsuba.so", "mitsuba/libembree3.so", "mitsuba/__init__.py"):
        assert not drop(name), name


def test_repack_leaves_a_wheel_whose_record_matches(tmp_path):
    wheel = tmp_path / "pkg-1.0-py3-none-any.whl"
    files = {"pkg/__init__.py": b"x = 1\n", "pkg/big.bin": b"\0" * 1000, "pkg/keep.txt": b"kept"}
    with zipfile.ZipFile(wheel, "w") as z:
        for n, data in files.items():
            z.writestr(n, data)
        z.writestr("pkg-1.0.dist-info/RECORD", "stale\n")
    device_wheels.repack(wheel, lambda n: n.endswith(".bin"))
    with zipfile.ZipFile(wheel) as z:
        assert z.testzip() is None
        names = set(z.namelist())
        assert names == {"pkg/__init__.py", "pkg/keep.txt", "pkg-1.0.dist-info/RECORD"}
        record = z.read("pkg-1.0.dist-info/RECORD").decode().splitlines()
        for line in record[:-1]:
            name, digest, size = line.split(",")
            data = z.read(name)
            assert digest == "sha256=" + base64.urlsafe_b64encode(hashlib.sha256(data).digest()).rstrip(b"=").decode()
            assert int(size) == len(data)
        assert record[-1] == "pkg-1.0.dist-info/RECORD,,"
