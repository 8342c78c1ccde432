"""What a device run carries, made in one step: ``.whl`` (cp312 wheels) and ``.gl`` (the GL loader .debs).

The device machine (NVIDIA, Python 3.12 with numpy, scipy, pandas, ...; nothing can be fetched
there) needs the harness's GL and image packages as wheels, and for the ``sweep`` and
``refbench`` stages of ``scripts/gpu_run.sh`` Mitsuba and Dr.Jit too.  A call carries at most
64 MiB with the tracked tree (about 31 MB, most of it ``reports/``), and the stock Mitsuba
wheel alone is 63 MB, so it is cut to what the references use: the variants ``cuda_ad_mono``
and ``scalar_rgb`` and the plugins in :data:`MITSUBA_PLUGINS` (22 MB).  colour-science loses
its coverage pages.  Versions are requirements.lock's pins.

Usage (from the repository root; needs network and apt-get):
    python scripts/device_wheels.py            # GL wheels only: every stage but sweep and refbench
    python scripts/device_wheels.py --mitsuba  # with the cut Mitsuba and Dr.Jit
Prints the carry's size against the limit.
"""
from __future__ import annotations

import argparse
import base64
import hashlib
import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
GL_PACKAGES = ("moderngl", "glcontext", "OpenEXR", "colour-science", "tomli-w", "tqdm")
MITSUBA_PACKAGES = ("mitsuba", "drjit")
GL_DEBS = ("libvulkan1", "libegl1", "libglvnd0", "libopengl0", "libgl1", "libglx0", "libgles2")
MITSUBA_VARIANTS = ("cuda_ad_mono", "scalar_rgb")
# The plugins Mitsuba loads for reference/mitsuba_scene.py's scenes (both estimators' scenes built
# and rendered; "merge" is the shape Mitsuba merges meshes into): tests/test_device_wheels.py reads
# the libraries the process has mapped against this list.
MITSUBA_PLUGINS = ("box", "dielectric", "diffuse", "directionalarea", "hdrfilm", "independent", "merge",
                   "null", "perspective", "ptracer", "rectangle", "uniform")
LIMIT = 64 * 2**20
PIP_PLATFORMS = ("manylinux_2_28_x86_64", "manylinux_2_27_x86_64", "manylinux_2_17_x86_64",
                 "manylinux2014_x86_64", "manylinux1_x86_64")


def pins() -> dict[str, str]:
    """requirements.lock's versions by lower-case name."""
    out = {}
    for line in (ROOT / "requirements.lock").read_text().splitlines():
        m = re.match(r"\s*([A-Za-z0-9_.-]+)==([^\s#]+)", line)
        if m:
            out[m.group(1).lower()] = m.group(2)
    return out


def repack(wheel: Path, drop) -> None:
    """Rewrite ``wheel`` without the members ``drop(name)`` is true for, its RECORD made anew."""
    tmp = wheel.with_suffix(".tmp")
    with zipfile.ZipFile(wheel) as zi, zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED, compresslevel=9) as zo:
        record, lines = None, []
        for info in zi.infolist():
            if info.filename.endswith(".dist-info/RECORD"):
                record = info.filename
                continue
            if drop(info.filename):
                continue
            data = zi.read(info.filename)
            zo.writestr(info, data, compress_type=zipfile.ZIP_DEFLATED, compresslevel=9)
            digest = base64.urlsafe_b64encode(hashlib.sha256(data).digest()).rstrip(b"=").decode()
            lines.append(f"{info.filename},sha256={digest},{len(data)}")
        if record is None:
            raise SystemExit(f"{wheel.name}: no RECORD, not a wheel")
        zo.writestr(record, "\n".join(lines + [f"{record},,"]) + "\n")
    tmp.replace(wheel)


def mitsuba_member_dropped(name: str) -> bool:
    """True for the variants and plugins the references do not load, and the spectral variants' data."""
    if name == "mitsuba/data/srgb.coeff":
        return True
    m = re.match(r"mitsuba/((?:cuda|llvm|scalar)_[a-z_]+)\.cpython", name)
    if m:
        return m.group(1) not in MITSUBA_VARIANTS
    m = re.match(r"mitsuba/plugins/([a-z0-9_]+)\.(so|dylib|dll)$", name)
    return bool(m) and m.group(1) not in MITSUBA_PLUGINS


def download(names, dest: Path) -> None:
    v = pins()
    specs = [f"{n}=={v[n.lower()]}" for n in names]
    cmd = [sys.executable, "-m", "pip", "download", "-q", "--no-deps", "--only-binary=:all:", "--python-version", "3.12",
           "--implementation", "cp", "-d", str(dest)] + [a for p in PIP_PLATFORMS for a in ("--platform", p)] + specs
    subprocess.run(cmd, check=True)


def exclude(*paths: str) -> None:
    """Keep the carried folders out of git (they travel by ``carry``), in a worktree too."""
    try:
        path = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--git-path", "info/exclude"],
                              capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return
    f = Path(path) if Path(path).is_absolute() else ROOT / path
    f.parent.mkdir(parents=True, exist_ok=True)
    have = f.read_text().splitlines() if f.exists() else []
    with f.open("a") as out:
        for p in paths:
            if p not in have:
                out.write(p + "\n")


def tracked_bytes() -> int:
    files = subprocess.run(["git", "-C", str(ROOT), "ls-files", "-z"], capture_output=True, check=True).stdout
    return sum((ROOT / p).stat().st_size for p in files.decode().split("\0") if p and (ROOT / p).is_file())


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--mitsuba", action="store_true", help="also the cut Mitsuba and Dr.Jit wheels (sweep, refbench)")
    a = p.parse_args(argv)
    whl, gl = ROOT / ".whl", ROOT / ".gl"
    exclude("/.whl/", "/.gl/")
    shutil.rmtree(whl, ignore_errors=True)
    whl.mkdir()
    download(GL_PACKAGES + (MITSUBA_PACKAGES if a.mitsuba else ()), whl)
    for w in whl.glob("colour_science-*.whl"):
        repack(w, lambda n: "htmlcov" in n)
    for w in whl.glob("mitsuba-*.whl"):
        repack(w, mitsuba_member_dropped)
    if not any(gl.glob("*.deb")):
        gl.mkdir(exist_ok=True)
        lists = Path("/tmp/amd64")
        (lists / "partial").mkdir(parents=True, exist_ok=True)
        opts = ["-oAPT::Architecture=amd64", "-oAPT::Architectures=amd64", f"-oDir::State::Lists={lists}"]
        subprocess.run(["apt-get", *opts, "-qq", "update"], check=True)
        subprocess.run(["apt-get", *opts, "-qq", "download", *GL_DEBS], cwd=gl, check=True)
    sizes = {"tracked tree": tracked_bytes(), ".whl": sum(f.stat().st_size for f in whl.iterdir()),
             ".gl": sum(f.stat().st_size for f in gl.iterdir())}
    total = sum(sizes.values())
    print(", ".join(f"{k} {v / 1e6:.1f} MB" for k, v in sizes.items())
          + f": {total / 2**20:.1f} MiB of the {LIMIT // 2**20} MiB a call carries")
    if total > LIMIT:
        print("over the limit: leave the Mitsuba wheels out (no --mitsuba) or carry less", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
