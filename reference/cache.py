"""Stored references: EXR files under a key hashed from everything that decides their numbers.

A reference is an EXR with channels ``Y`` (mean) and ``Y_stderr`` (its Monte
Carlo standard error) and a header recording the scene (canonical TOML and
``scene_id``), estimator, mesh density, samples, seed, Mitsuba version and
variant.  The file name is the SHA-256 of those fields (:func:`cache_key`), in
``$CAUSTICS_CACHE`` or ``<repo>/.cache/references``.

Integrity: the header also holds ``cache_key`` and ``data_sha256``, the SHA-256
of the two channels as stored (float32).  :func:`load` re-reads and re-hashes;
a file that cannot be read, lacks a channel, has the wrong key or shape, holds
non-finite numbers or fails its hash is reported with a :class:`CacheWarning`,
removed, and treated as missing -- never read as data.  Writes go to a
temporary file in the same folder and are renamed into place, so a crash leaves
either the old file or the new one.  A reference file the *user* names
(:func:`read_reference_file`) that fails the same checks is bad input
(:class:`caustics.errors.InputError`, exit 2).
"""
from __future__ import annotations

import hashlib
import json
import os
import warnings
from pathlib import Path

import numpy as np

from caustics.errors import InputError
from caustics.exr import CausticMap, ExrError, read_exr, write_exr

ENV = "CAUSTICS_CACHE"


class CacheWarning(UserWarning):
    """A damaged cache file was found and will be rendered again."""


def cache_dir() -> Path:
    env = os.environ.get(ENV)
    if env:
        return Path(env).expanduser()
    return Path(__file__).resolve().parent.parent / ".cache" / "references"


def check_cache_dir(folder: Path | None = None) -> bool:
    """Whether references can be stored in the cache folder (it may not exist yet).

    A cache path that is a file (or a device) is bad input (InputError: exit 2); a
    read-only one is only a warning: references are still read from it, just not stored.
    """
    from caustics.outputs import file_kind
    from_env = folder is None and bool(os.environ.get(ENV))
    folder = Path(folder) if folder is not None else cache_dir()
    label = f"{ENV}='{folder}'" if from_env else f"reference cache '{folder}'"
    p = folder.absolute()
    while not p.exists() and p.parent != p:
        p = p.parent
    if not p.is_dir():
        raise InputError(f"{label}: '{p}' is {file_kind(p) or 'a file'}, not a folder; "
                         f"point {ENV} at a folder")
    if not os.access(p, os.W_OK | os.X_OK):
        warnings.warn(f"reference cache '{folder}' is not writable: references are not stored", CacheWarning,
                      stacklevel=2)
        return False
    return True


def cache_key(fields: dict) -> str:
    """SHA-256 of the fields (JSON, sorted keys): the reference's identity."""
    return hashlib.sha256(json.dumps(fields, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def path_for(key: str, folder: Path | None = None) -> Path:
    return (folder or cache_dir()) / f"{key}.exr"


def checkpoint_path(key: str, folder: Path | None = None) -> Path:
    return (folder or cache_dir()) / f"{key}.partial.npz"


def data_digest(mean: np.ndarray, stderr: np.ndarray) -> str:
    """SHA-256 of the two channels as float32, the precision they are stored in."""
    h = hashlib.sha256()
    for a in (mean, stderr):
        h.update(np.ascontiguousarray(np.asarray(a, dtype=np.float32)).tobytes())
    return h.hexdigest()


def check_reference(cm: CausticMap, where: str, key: str | None = None) -> None:
    """Raise :class:`ExrError` unless ``cm`` is a complete, intact reference."""
    for ch in ("Y", "Y_stderr"):
        if ch not in cm.channels:
            raise ExrError(f"'{where}' is not a reference: no channel '{ch}'")
    Y, S = cm.channels["Y"], cm.channels["Y_stderr"]
    if Y.shape != S.shape or Y.ndim != 2 or Y.shape[0] != Y.shape[1]:
        raise ExrError(f"'{where}': channels Y {Y.shape} and Y_stderr {S.shape} are not one square map")
    if not (np.all(np.isfinite(Y)) and np.all(np.isfinite(S))) or np.any(S < 0):
        raise ExrError(f"'{where}': non-finite values or negative standard errors")
    if key is not None and cm.attributes.get("cache_key") != key:
        raise ExrError(f"'{where}': stored under another key")
    digest = cm.attributes.get("data_sha256")
    if digest is not None and digest != data_digest(Y, S):
        raise ExrError(f"'{where}': data does not match its checksum (damaged)")
    if key is not None and digest is None:
        raise ExrError(f"'{where}': no checksum")


def load(key: str, folder: Path | None = None) -> CausticMap | None:
    """The stored reference for ``key``, or None if absent or damaged (damaged: warn and remove)."""
    from caustics.outputs import file_kind
    path = path_for(key, folder)
    if not path.exists():
        return None
    kind = file_kind(path)
    if kind is not None:
        if path.is_dir() and not any(path.iterdir()):
            path.rmdir()
            warnings.warn(f"cache entry '{path}' was an empty folder: removed, rendering the reference again",
                          CacheWarning, stacklevel=2)
        else:
            warnings.warn(f"cache entry '{path}' is {kind}, not a file: left alone, rendering the reference "
                          "again without storing it", CacheWarning, stacklevel=2)
        return None
    try:
        cm = read_exr(path)
        check_reference(cm, str(path), key)
    except (ExrError, OSError, ValueError) as e:
        warnings.warn(f"damaged reference in the cache, rendering it again: {' '.join(str(e).split())}",
                      CacheWarning, stacklevel=2)
        try:
            path.unlink()
        except OSError:
            pass
        return None
    return cm


def store(key: str, mean: np.ndarray, stderr: np.ndarray, attributes: dict, folder: Path | None = None) -> Path | None:
    """Write the reference under ``key``; None (and nothing written) where a folder or device sits there."""
    from caustics.outputs import file_kind
    path = path_for(key, folder)
    if file_kind(path) is not None:
        return None
    attrs = dict(attributes)
    attrs["cache_key"] = key
    attrs["data_sha256"] = data_digest(mean, stderr)
    write_exr(path, {"Y": mean, "Y_stderr": stderr}, attrs)
    return path


def read_reference_file(path) -> CausticMap:
    """A reference EXR the user supplied; anything unreadable or incomplete is InputError."""
    try:
        cm = read_exr(path)
        check_reference(cm, str(path))
    except ExrError:
        raise
    except (OSError, ValueError) as e:
        raise InputError(f"cannot read reference '{path}': {e}")
    return cm
