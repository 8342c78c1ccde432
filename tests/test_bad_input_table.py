"""Every command, every bad input and fault a new user tried: one line, status 2, nothing written.

Each row of ``ROWS`` is one mistake: the command line, the fragment its one-line
message must contain, and (optionally) an environment override.  For every row the
test proves the exit status is 2, stderr is exactly one line holding the fragment and
no traceback, and the whole working folder -- every input and every would-be output --
is byte-identical afterwards (nothing written, nothing destroyed).  Most rows call
``caustics.cli.main`` in-process (they fail before any rendering); the rows that need
the real process (its exit status, a foreign library loaded, a closed pipe) run as
subprocesses.  A read-only output location is a read-only tmpfs mount where this runs
as root and may mount, else a folder without write permission; as root without mount
that variant is skipped (root ignores permissions).
"""
from __future__ import annotations

import hashlib
import os
import shutil
import stat
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from caustics.cli import main
from caustics.exr import write_exr

SCENE = """[surface]
size = 1.0
resolution = {res}
depth = {depth}
ior = {ior}
{extra}
[[surface.waves]]
amplitude = {amp}
cycles = {cycles}

[light]
zenith = 10.0
"""

SWEEP = """[sweep]
name = {name}
repeats = 1
memory_budget = {budget}

[scene]
surface = {{ size = 1.0, resolution = 16, depth = 0.4, ior = 1.333, waves = [ {{ amplitude = 0.002, cycles = [1, 0] }} ] }}

[reference]
estimator = "{estimator}"
supersample = 2
{reference}

[axes]
{axes}
"""


def scene(res=32, depth=0.3, ior=1.333, amp=0.002, cycles="[2, 1]", extra="") -> str:
    return SCENE.format(res=res, depth=depth, ior=ior, amp=amp, cycles=cycles, extra=extra)


def heightmap_scene(path: str) -> str:
    return ('[surface]\nsize = 1.0\nresolution = 8\ndepth = 0.3\nior = 1.333\n'
            f'heightmap = "{path}"\n')


def sweep(axes="radius = [1]", name='"tiny"', budget='"4GiB"', estimator="stratified", reference="") -> str:
    return SWEEP.format(axes=axes, name=name, budget=budget, estimator=estimator, reference=reference)


# Files of the working folder: name -> text (str) or a builder taking the folder.
FILES = {
    "s.toml": scene(),
    "sw.toml": sweep(),
    "nonutf8.toml": None,         # built below: a scene with a Latin-1 byte
    "nonutf8-sweep.toml": None,
    "big-cycles.toml": scene(cycles="[1000000, 0]", amp=0.5),
    "big-cycles-32768.toml": scene(res=32768, cycles="[16384, 0]", amp=0.5),
    "huge-res.toml": scene(res=1000000),
    "auto-16384.toml": scene(res=16384, cycles="[1, 0]"),
    "deep.toml": scene(depth=1e30),
    "ior.toml": scene(ior=1e300),
    "cycles-max.toml": scene(cycles=f"[{2**63 - 1}, 0]"),
    "res-20000.toml": scene(res=20000, cycles="[1, 0]"),
    "complex.toml": heightmap_scene("complex.npy"),
    "hm-folder.toml": heightmap_scene("folder.npy"),
    "hm-fifo.toml": heightmap_scene("fifo.npy"),
    "hm-zero.toml": heightmap_scene("/dev/zero"),
    "sw-frequency.toml": sweep('frequency = ["a"]'),
    "sw-amplitude.toml": sweep('amplitude = ["x"]'),
    "sw-fraction.toml": sweep('radius = ["auto"]\nenergy_fraction = ["x"]'),
    "sw-waves5.toml": sweep('"surface.waves.5.amplitude" = [0.1]'),
    "sw-spp.toml": sweep(estimator="photon", reference='spp = "many"'),
    "sw-method.toml": sweep('method = ["bogus"]'),
    "sw-weight.toml": sweep('weight = ["heavy"]'),
    "sw-radius-x.toml": sweep('radius = ["x"]'),
    "sw-radius-neg.toml": sweep('radius = [-3]'),
    "sw-budget.toml": sweep(budget='"banana"'),
    "sw-passes.toml": sweep(estimator="photon", reference="spp = 64\npasses = 2"),
    "sw-escape.toml": sweep(name='"../../escape"'),
}


def _build(work: Path) -> None:
    for name, text in FILES.items():
        if text is not None:
            (work / name).write_text(text)
    (work / "nonutf8.toml").write_bytes(scene().replace("[light]", "# caf\xe9\n[light]").encode("latin-1"))
    (work / "nonutf8-sweep.toml").write_bytes(sweep().replace("[axes]", "# na\xefve\n[axes]").encode("latin-1"))
    np.save(work / "complex.npy", np.zeros((8, 8), dtype=complex) + 1e-3j)
    (work / "folder.npy").mkdir()
    os.mkfifo(work / "fifo.npy")
    rng = np.random.default_rng(0)
    y = 0.9 + 0.1 * rng.random((8, 8))
    write_exr(work / "m.exr", {"Y": y})
    write_exr(work / "r.exr", {"Y": y + 0.01, "Y_stderr": np.full((8, 8), 0.01)})
    (work / "outdir").mkdir()
    (work / "cache-file").write_text("not a folder\n")
    (work / "run").mkdir()
    (work / "run" / "run.json").write_text("{}")


def snapshot(folder: Path) -> dict:
    """Every entry below ``folder``: its kind, and for regular files the SHA-256 of the bytes."""
    out = {}
    for dirpath, dirnames, filenames in os.walk(folder):
        for name in dirnames + filenames:
            p = Path(dirpath) / name
            st = os.lstat(p)
            if stat.S_ISREG(st.st_mode):
                out[str(p.relative_to(folder))] = hashlib.sha256(p.read_bytes()).hexdigest()
            else:
                out[str(p.relative_to(folder))] = stat.S_IFMT(st.st_mode)
    return out


def _mount_readonly(path: Path) -> str | None:
    """Make ``path`` an unwritable place; returns how ('mount' or 'chmod'), None where impossible here."""
    path.mkdir()
    if os.geteuid() == 0 and shutil.which("mount"):
        r = subprocess.run(["mount", "-t", "tmpfs", "-o", "ro,size=64k", "tmpfs", str(path)], capture_output=True)
        if r.returncode == 0:
            return "mount"
        return None  # root ignores permissions: no honest read-only place without a mount
    path.chmod(0o555)
    return "chmod"


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    work = tmp_path_factory.mktemp("bad-input")
    _build(work)
    how = _mount_readonly(work / "ro")
    yield work, how
    if how == "mount":
        subprocess.run(["umount", str(work / "ro")], check=False)
    elif how == "chmod":
        (work / "ro").chmod(0o755)


# id -> (argv with {w} for the working folder, fragment of the one-line message, env overrides)
ROWS = {
    # outputs
    "render --out read-only": (["render", "{w}/s.toml", "--out", "{w}/ro/m.exr"], "cannot write in", {}),
    "reference --out read-only": (["reference", "{w}/s.toml", "--out", "{w}/ro/r.exr"], "cannot write in", {}),
    "compare --diff read-only": (["compare", "{w}/m.exr", "{w}/r.exr", "--diff", "{w}/ro/d.exr"], "cannot write in", {}),
    "sweep --out read-only": (["sweep", "{w}/sw.toml", "--out", "{w}/ro/run", "--no-progress"], "cannot write in", {}),
    "report --out read-only": (["report", "{w}/run", "--out", "{w}/ro/report"], "cannot write in", {}),
    "render --out DIR": (["render", "{w}/s.toml", "--out", "{w}/outdir"], "is a folder", {}),
    "render --out empty": (["render", "{w}/s.toml", "--out", ""], "empty path", {}),
    "reference --out DIR": (["reference", "{w}/s.toml", "--out", "{w}/outdir"], "is a folder", {}),
    "sweep --out FILE": (["sweep", "{w}/sw.toml", "--out", "{w}/m.exr", "--no-progress"], "not a folder", {}),
    "sweep --out a folder of other files": (["sweep", "{w}/sw.toml", "--out", "{w}", "--no-progress"],
                                            "not a run folder", {}),
    "sweep --out the sweep file": (["sweep", "{w}/sw.toml", "--out", "{w}/sw.toml", "--no-progress"], "not a folder", {}),
    "report --out the run folder": (["report", "{w}/run", "--out", "{w}/run"], "is the run folder", {}),
    "report --out FILE": (["report", "{w}/run", "--out", "{w}/m.exr"], "not a folder", {}),
    "CAUSTICS_CACHE a file": (["reference", "{w}/s.toml", "--out", "{w}/x.exr"], "not a folder",
                              {"CAUSTICS_CACHE": "{w}/cache-file"}),
    # inputs that would be destroyed
    "render --out the scene": (["render", "{w}/s.toml", "--out", "{w}/s.toml"], "is the scene file", {}),
    "reference --out the scene": (["reference", "{w}/s.toml", "--out", "{w}/s.toml"], "is the scene file", {}),
    "compare --diff the reference": (["compare", "{w}/m.exr", "{w}/r.exr", "--diff", "{w}/r.exr"], "is the reference", {}),
    "compare --diff the map": (["compare", "{w}/m.exr", "{w}/r.exr", "--diff", "{w}/m.exr"], "is the map", {}),
    "render --out /dev/full": (["render", "{w}/s.toml", "--out", "/dev/full"], "a device", {}),
    "render --out a FIFO": (["render", "{w}/s.toml", "--out", "{w}/fifo.npy"], "FIFO", {}),
    # sweep files
    "sweep frequency = ['a']": (["sweep", "{w}/sw-frequency.toml", "--out", "{w}/o"], "axis 'frequency'", {}),
    "sweep amplitude = ['x']": (["sweep", "{w}/sw-amplitude.toml", "--out", "{w}/o"], "axis 'amplitude'", {}),
    "sweep energy_fraction = ['x']": (["sweep", "{w}/sw-fraction.toml", "--out", "{w}/o"], "axis 'energy_fraction'", {}),
    "sweep waves.5 of one wave": (["sweep", "{w}/sw-waves5.toml", "--out", "{w}/o"], "indices 0..0", {}),
    "sweep spp = 'many'": (["sweep", "{w}/sw-spp.toml", "--out", "{w}/o"], "reference.spp", {}),
    "sweep non-UTF-8 file": (["sweep", "{w}/nonutf8-sweep.toml", "--out", "{w}/o"], "not UTF-8", {}),
    "sweep method = ['bogus']": (["sweep", "{w}/sw-method.toml", "--out", "{w}/o"], "unknown method", {}),
    "sweep weight = ['heavy']": (["sweep", "{w}/sw-weight.toml", "--out", "{w}/o"], "axis 'weight'", {}),
    "sweep radius = ['x']": (["sweep", "{w}/sw-radius-x.toml", "--out", "{w}/o"], "axis 'radius'", {}),
    "sweep radius = [-3]": (["sweep", "{w}/sw-radius-neg.toml", "--out", "{w}/o"], "axis 'radius'", {}),
    "sweep memory_budget = 'banana'": (["sweep", "{w}/sw-budget.toml", "--out", "{w}/o"], "sweep.memory_budget", {}),
    "sweep photon passes = 2": (["sweep", "{w}/sw-passes.toml", "--out", "{w}/o"], "passes", {}),
    "sweep --workers 0": (["sweep", "{w}/sw.toml", "--out", "{w}/o", "--workers", "0"], "--workers", {}),
    "sweep --scheduler without dask": (["sweep", "{w}/sw.toml", "--out", "{w}/o", "--scheduler", "tcp://127.0.0.1:1"],
                                       "--backend dask", {}),
    "sweep name escapes runs/": (["sweep", "{w}/sw-escape.toml"], "sweep.name", {}),
    "render non-UTF-8 scene": (["render", "{w}/nonutf8.toml", "--out", "{w}/o.exr"], "not UTF-8", {}),
    "reference non-UTF-8 scene": (["reference", "{w}/nonutf8.toml", "--out", "{w}/o.exr"], "not UTF-8", {}),
    "render scene is a folder": (["render", "{w}/outdir", "--out", "{w}/o.exr"], "is a folder", {}),
    "render scene is a FIFO": (["render", "{w}/fifo.npy", "--out", "{w}/o.exr"], "FIFO", {}),
    # sizes and absurd values
    "cycles [1000000, 0] above depth": (["render", "{w}/big-cycles.toml", "--out", "{w}/o.exr"], "Nyquist", {}),
    "cycles at Nyquist of 32768, above depth": (["render", "{w}/big-cycles-32768.toml", "--out", "{w}/o.exr"],
                                                "ground", {}),
    "--radius auto at resolution 1e6": (["render", "{w}/huge-res.toml", "--radius", "auto", "--out", "{w}/o.exr"],
                                        "surface.resolution", {}),
    "--radius auto at 16384^2": (["render", "{w}/auto-16384.toml", "--radius", "auto", "--out", "{w}/o.exr"],
                                 "--memory-budget", {}),
    "--radius auto, depth 1e30": (["render", "{w}/deep.toml", "--radius", "auto", "--out", "{w}/o.exr"],
                                  "surface.depth", {}),
    "--memory-budget inf": (["render", "{w}/s.toml", "--memory-budget", "inf", "--out", "{w}/o.exr"], "finite", {}),
    "--memory-budget banana": (["render", "{w}/s.toml", "--memory-budget", "banana", "--out", "{w}/o.exr"],
                               "--memory-budget", {}),
    "sweep --memory-budget-like 1e400": (["render", "{w}/s.toml", "--memory-budget", "1e400", "--out", "{w}/o.exr"],
                                         "finite", {}),
    "ior 1e300": (["render", "{w}/ior.toml", "--out", "{w}/o.exr"], "surface.ior", {}),
    "cycles 2^63-1": (["render", "{w}/cycles-max.toml", "--out", "{w}/o.exr"], "Nyquist", {}),
    "reference at resolution 20000": (["reference", "{w}/res-20000.toml", "--out", "{w}/o.exr"],
                                      "surface.resolution", {}),
    # environment
    "CAUSTICS_EGL_DEVICE=abc": (["render", "{w}/s.toml", "--out", "{w}/o.exr"], "CAUSTICS_EGL_DEVICE",
                                {"CAUSTICS_EGL_DEVICE": "abc"}),
    "CAUSTICS_EGL_DEVICE=abc sweep": (["sweep", "{w}/sw.toml", "--out", "{w}/o"], "CAUSTICS_EGL_DEVICE",
                                      {"CAUSTICS_EGL_DEVICE": "abc"}),
    # height maps
    "complex height map": (["render", "{w}/complex.toml", "--out", "{w}/o.exr"], "complex", {}),
    "height map is a folder": (["render", "{w}/hm-folder.toml", "--out", "{w}/o.exr"], "a folder", {}),
    "height map is a FIFO": (["render", "{w}/hm-fifo.toml", "--out", "{w}/o.exr"], "FIFO", {}),
    "height map is /dev/zero": (["render", "{w}/hm-zero.toml", "--out", "{w}/o.exr"], "a device", {}),
    # report
    "report of no run folder": (["report", "{w}/nothing-here", "--out", "{w}/rep"], "nothing-here", {}),
}

# Rows that must run as a real process: a foreign library is loaded, or a service is dialled.
SUBPROCESS_ROWS = {
    "DRJIT_LIBLLVM_PATH not LLVM": (["reference", "{w}/s.toml", "--out", "{w}/o.exr"], "DRJIT_LIBLLVM_PATH",
                                    {"DRJIT_LIBLLVM_PATH": "{w}/m.exr"}),
    "render --out the scene (real process)": (["render", "{w}/s.toml", "--out", "{w}/s.toml"], "is the scene file", {}),
    "sweep unreachable scheduler": (["sweep", "{w}/sw.toml", "--out", "{w}/o", "--backend", "dask", "--scheduler",
                                     "tcp://127.0.0.1:1", "--scheduler-timeout", "2", "--no-progress"],
                                    "cannot connect", {}),
    "sweep spp = 'many' (real process)": (["sweep", "{w}/sw-spp.toml", "--out", "{w}/o"], "reference.spp", {}),
}

READ_ONLY_ROWS = {k for k in ROWS if "read-only" in k}


def _fill(row, w: Path):
    argv, needle, env = row
    return [a.replace("{w}", str(w)) for a in argv], needle, {k: v.replace("{w}", str(w)) for k, v in env.items()}


def _check(status, err, needle, before, after):
    assert status == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err and needle.lower() in lines[0].lower(), err
    assert after == before, {k: (before.get(k), after.get(k)) for k in set(before) | set(after)
                             if before.get(k) != after.get(k)}


@pytest.mark.parametrize("case", list(ROWS))
def test_bad_input_exits_2_with_one_line_writing_nothing(case, work, capsys, monkeypatch):
    w, how = work
    if case in READ_ONLY_ROWS and how is None:
        pytest.skip("running as root without mount: no read-only place can be made (root ignores permissions)")
    argv, needle, env = _fill(ROWS[case], w)
    for k, v in env.items():
        monkeypatch.setenv(k, v)
    monkeypatch.chdir(w)
    before = snapshot(w)
    capsys.readouterr()
    status = main(argv)
    err = capsys.readouterr().err
    _check(status, err, needle, before, snapshot(w))
    assert stat.S_ISCHR(os.stat("/dev/full").st_mode), "/dev/full must stay a device"


@pytest.mark.slow
@pytest.mark.parametrize("case", list(SUBPROCESS_ROWS))
def test_bad_input_as_a_real_process(case, work):
    w, _ = work
    argv, needle, env = _fill(SUBPROCESS_ROWS[case], w)
    before = snapshot(w)
    r = subprocess.run([sys.executable, "-m", "caustics.cli", *argv], capture_output=True, text=True, cwd=w,
                       env={**os.environ, **env}, timeout=120)
    _check(r.returncode, r.stderr, needle, before, snapshot(w))


@pytest.mark.slow
def test_llvm_15_under_a_versionless_name_is_refused_before_drjit(work, tmp_path):
    """Dr.Jit aborts (status 134) on LLVM 15; the library is asked for its version first."""
    w, _ = work
    old = next((p for p in ("/usr/lib/x86_64-linux-gnu/libLLVM-15.so.1", "/usr/lib/x86_64-linux-gnu/libLLVM-15.so",
                            "/usr/lib/llvm-15/lib/libLLVM-15.so") if os.path.isfile(p)), None)
    if old is None:
        pytest.skip("no libLLVM 15 on this machine")
    alias = tmp_path / "libLLVM.so"
    try:
        os.link(old, alias)
    except OSError:
        shutil.copyfile(old, alias)
    before = snapshot(w)
    r = subprocess.run([sys.executable, "-m", "caustics.cli", "reference", str(w / "s.toml"), "--out",
                        str(w / "o.exr")], capture_output=True, text=True, cwd=w,
                       env={**os.environ, "DRJIT_LIBLLVM_PATH": str(alias)}, timeout=120)
    _check(r.returncode, r.stderr, "older than 16", before, snapshot(w))


@pytest.mark.slow
def test_closed_stdout_is_a_quiet_exit(work):
    """``| head``: stdout closed before the command writes: no traceback, status 141."""
    w, _ = work
    rfd, wfd = os.pipe()
    os.close(rfd)  # every write now fails with EPIPE, deterministically
    try:
        r = subprocess.run([sys.executable, "-m", "caustics.cli", "compare", str(w / "m.exr"), str(w / "r.exr")],
                           stdout=wfd, stderr=subprocess.PIPE, text=True, timeout=120)
    finally:
        os.close(wfd)
    assert r.returncode == 141 and r.stderr == "", r.stderr


@pytest.mark.slow
def test_internal_error_is_one_line_with_the_saved_traceback(work, tmp_path):
    w, _ = work
    code = ("import sys, caustics.render_cli as rc, caustics.cli as cli\n"
            "def boom(args):\n    raise RuntimeError('unexpected\\nthing')\n"
            "rc.run = boom\n"
            f"sys.exit(cli.main(['render', {str(w / 's.toml')!r}, '--out', {str(tmp_path / 'o.exr')!r}]))\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                       env={**os.environ, "TMPDIR": str(tmp_path)})
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 1 and len(lines) == 1 and "internal error: RuntimeError: unexpected thing" in lines[0], r.stderr
    saved = Path(lines[0].rsplit("traceback: ", 1)[1].rstrip(")"))
    assert saved.parent == tmp_path and "Traceback" in saved.read_text() and "boom" in saved.read_text()


def test_interrupt_is_status_130(work, capsys, monkeypatch):
    import caustics.render_cli as rc

    def interrupted(args):
        raise KeyboardInterrupt
    monkeypatch.setattr(rc, "run", interrupted)
    w, _ = work
    assert main(["render", str(w / "s.toml"), "--out", str(w / "o.exr")]) == 130
    assert capsys.readouterr().err.strip() == "caustics render: interrupted"


@pytest.mark.slow
def test_outputs_follow_the_umask(work, tmp_path):
    """Written maps get 0666 less the umask, as open() would (mkstemp alone gives 0600)."""
    w, _ = work
    old = os.umask(0o022)
    try:
        assert main(["compare", str(w / "m.exr"), str(w / "r.exr"), "--diff", str(tmp_path / "d.exr")]) == 0
        os.umask(0o077)
        assert main(["compare", str(w / "m.exr"), str(w / "r.exr"), "--diff", str(tmp_path / "d.png")]) == 0
    finally:
        os.umask(old)
    assert stat.S_IMODE(os.stat(tmp_path / "d.exr").st_mode) == 0o644
    assert stat.S_IMODE(os.stat(tmp_path / "d.png").st_mode) == 0o600
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".tmp-")]


def test_heightmap_outside_the_scene_folder_is_read(tmp_path):
    """Intended (README): a height-map path is relative to the scene file and may lead anywhere readable."""
    from caustics.scene import load_scene
    np.save(tmp_path / "h.npy", np.full((8, 8), 1e-3))
    (tmp_path / "scenes").mkdir()
    (tmp_path / "scenes" / "s.toml").write_text(heightmap_scene("../h.npy"))
    sc = load_scene(tmp_path / "scenes" / "s.toml")
    assert sc.heightmap == "../h.npy" and np.allclose(sc.heights(), 1e-3)


# ------------------------------------------------------------------ the reference cache
def test_read_only_cache_warns_and_is_not_written(work):
    from reference import cache
    w, how = work
    if how is None:
        pytest.skip("running as root without mount: no read-only place can be made")
    with pytest.warns(cache.CacheWarning, match="not writable"):
        assert cache.check_cache_dir(w / "ro") is False
    assert cache.check_cache_dir(w / "fresh-cache") is True and not (w / "fresh-cache").exists()


def test_cache_entry_that_is_a_folder_is_left_alone_and_rebuilt(tmp_path):
    from reference import cache
    key = "k" * 64
    full = cache.path_for(key, tmp_path)
    full.mkdir()
    (full / "keep.txt").write_text("user data")
    with pytest.warns(cache.CacheWarning, match="is a folder"):
        assert cache.load(key, tmp_path) is None
    assert cache.store(key, np.ones((4, 4)), np.zeros((4, 4)), {}, tmp_path) is None
    assert (full / "keep.txt").read_text() == "user data"
    empty_key = "e" * 64
    cache.path_for(empty_key, tmp_path).mkdir()
    with pytest.warns(cache.CacheWarning, match="empty folder"):
        assert cache.load(empty_key, tmp_path) is None
    assert cache.store(empty_key, np.ones((4, 4)), np.zeros((4, 4)), {}, tmp_path) is not None
    assert cache.load(empty_key, tmp_path) is not None
