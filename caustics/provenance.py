"""What every output file records about how it was made."""
from __future__ import annotations

import datetime
import subprocess
from pathlib import Path

from . import __version__
from .scene import Scene


REVISION_FILE = Path(__file__).resolve().parent / "_revision.txt"


def code_revision() -> str:
    """The git commit of this code (``-dirty+<hash of the diff>`` when tracked files changed).

    A copy of the tree made for another machine (a device's, with no ``.git`` or with a
    ``.git`` of some other state) reads ``caustics/_revision.txt``, which ``python -m
    caustics.provenance`` writes from git with the hash of the code's files.  A clean git
    answer wins (a leftover file must not name an older state of committed code); otherwise
    the file is believed when this copy's code hashes the same, and reported as STALE when it
    does not and git cannot answer."""
    rev = git_revision()
    if rev is not None and "-dirty" not in rev:
        return rev
    recorded = _recorded_revision()
    if recorded is not None and recorded[1] == code_hash():
        return recorded[0]
    if rev is not None:
        return rev
    if recorded is None:
        return "unknown"
    # Written for another state of the code than this copy's (a stale file carried along).
    return (f"{recorded[0]} (from caustics/_revision.txt, no .git; STALE: this copy's code hashes to "
            f"{code_hash()[:12]}, not {str(recorded[1])[:12]})")


def git_revision() -> str | None:
    """What git says of this checkout (``-dirty+<hash of the diff>`` with uncommitted changes); None without git."""
    root = Path(__file__).resolve().parent.parent
    try:
        rev = subprocess.run(["git", "-C", str(root), "rev-parse", "--short=12", "HEAD"],
                             capture_output=True, text=True, timeout=5).stdout.strip()
        if not rev:
            return None
        diff = subprocess.run(["git", "-C", str(root), "diff", "HEAD"], capture_output=True, timeout=10).stdout
        if diff.strip():  # the diff's hash tells two dirty trees apart
            import hashlib
            rev += "-dirty+" + hashlib.sha256(diff).hexdigest()[:8]
        return rev
    except (OSError, subprocess.SubprocessError):
        return None


def _recorded_revision() -> tuple[str, str | None] | None:
    """(revision, code hash) from caustics/_revision.txt; None without one."""
    try:
        words = REVISION_FILE.read_text().split()
    except OSError:
        return None
    if not words:
        return None
    return words[0], words[1] if len(words) > 1 else None


CODE_GLOBS = ("caustics/**/*.py", "caustics/**/*.glsl", "experiments/**/*.py", "experiments/**/*.toml",
              "reference/**/*.py", "scripts/*")


def code_hash() -> str:
    """sha256 over the code's files (paths and contents), so a copy can tell whether the recorded revision is its own."""
    import hashlib
    root = Path(__file__).resolve().parent.parent
    h = hashlib.sha256()
    files = sorted({f for g in CODE_GLOBS for f in root.glob(g) if f.is_file() and "__pycache__" not in f.parts})
    for f in files:
        h.update(str(f.relative_to(root)).encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()


def write_revision_file() -> str:
    """Record the git revision and the code's hash beside the package, for copies of the tree that have no ``.git``."""
    rev = git_revision()
    if rev is None:             # no git here: leave a carried file as it is
        return code_revision()
    REVISION_FILE.write_text(f"{rev}\n{code_hash()}\n")
    return rev


def scene_attributes(scene: Scene) -> dict:
    """The scene's identity as CONTRACT.md fixes it: canonical TOML plus height-map SHA-256."""
    d = {"scene": scene.canonical_toml(), "scene_id": scene.identity()}
    if scene.heightmap_sha256():
        d["heightmap_sha256"] = scene.heightmap_sha256()
    return d


def map_attributes(scene: Scene, extra: dict) -> dict:
    d = scene_attributes(scene)
    d.update(extra)
    d["software"] = f"caustics-harness {__version__}"
    d["code_revision"] = code_revision()
    d["created"] = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
    return d


if __name__ == "__main__":  # python -m caustics.provenance: write caustics/_revision.txt, print the revision
    print(write_revision_file())
