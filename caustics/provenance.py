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

    A copy without ``.git`` (a device machine's) reads ``caustics/_revision.txt``, which
    ``python -m caustics.provenance`` writes from git before the copy is made."""
    root = Path(__file__).resolve().parent.parent
    try:
        rev = subprocess.run(["git", "-C", str(root), "rev-parse", "--short=12", "HEAD"],
                             capture_output=True, text=True, timeout=5).stdout.strip()
        if rev:
            diff = subprocess.run(["git", "-C", str(root), "diff", "HEAD"], capture_output=True,
                                  timeout=10).stdout
            if diff.strip():  # the diff's hash tells two dirty trees apart
                import hashlib
                rev += "-dirty+" + hashlib.sha256(diff).hexdigest()[:8]
            return rev
    except (OSError, subprocess.SubprocessError):
        pass
    try:
        recorded = REVISION_FILE.read_text().strip()
    except OSError:
        return "unknown"
    return f"{recorded} (from caustics/_revision.txt, no .git)" if recorded else "unknown"


def write_revision_file() -> str:
    """Record the git revision beside the package, for copies of the tree that have no ``.git``."""
    rev = code_revision()
    if rev != "unknown" and "_revision.txt" not in rev:
        REVISION_FILE.write_text(rev + "\n")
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
