"""What every output file records about how it was made."""
from __future__ import annotations

import datetime
import subprocess
from pathlib import Path

from . import __version__
from .scene import Scene


def code_revision() -> str:
    root = Path(__file__).resolve().parent.parent
    try:
        rev = subprocess.run(["git", "-C", str(root), "rev-parse", "--short=12", "HEAD"],
                             capture_output=True, text=True, timeout=5).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=5).stdout.strip()
        return (rev + ("-dirty" if dirty else "")) if rev else "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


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
