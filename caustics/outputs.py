"""Where commands write: checked before any work, written atomically, one writer per run folder.

Every command names its outputs and inputs up front; :func:`check_output_file` and
:func:`check_output_dir` refuse, as bad input (exit 2), an output that could not be
written or would destroy something: an empty path, a folder where a file is meant
(or a file where a folder is), a device, FIFO or socket, a place the user cannot
write in (read-only mount, permissions), or any of the command's own inputs (by
inode where both exist, by resolved path otherwise).  Nothing is created by the
checks.

:func:`atomic_path` writes through a temporary file unique to this writer (in the
same folder, so the final rename is atomic), gives it the permissions an ordinary
``open()`` would (``0666`` less the umask, not ``mkstemp``'s ``0600``), and only
ever renames over a regular file; :func:`atomic_write_text` and
:func:`atomic_write_bytes` are its one-call forms.  :func:`atomic_dir` does the same
for a whole folder (a report): built beside it, swapped in by renames.  Every file the
project writes goes through these.  :class:`RunLock` holds ``RUN/.lock`` (``flock``)
for as long as one process writes a run folder; a second writer is refused with the
first one's pid.
"""
from __future__ import annotations

import contextlib
import errno
import os
import stat
import tempfile
from pathlib import Path

from .errors import InputError


def _kind(mode: int) -> str:
    if stat.S_ISDIR(mode):
        return "a folder"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    if stat.S_ISFIFO(mode):
        return "a FIFO (named pipe)"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return "not a regular file"


def file_kind(path: Path) -> str | None:
    """What ``path`` is when it exists and is not a regular file ('a folder', 'a device', ...), else None."""
    try:
        st = os.stat(path)
    except OSError:
        return None
    return None if stat.S_ISREG(st.st_mode) else _kind(st.st_mode)


def _same(a: Path, b: Path) -> bool:
    try:
        if os.path.exists(a) and os.path.exists(b):
            return os.path.samefile(a, b)
    except OSError:
        pass
    return os.path.realpath(a) == os.path.realpath(b)


def _existing_ancestor(path: Path) -> Path:
    p = Path(os.path.abspath(path))
    while not p.exists():
        if p.parent == p:
            break
        p = p.parent
    return p


def _check_writable_folder(folder: Path, label: str, target: Path) -> None:
    """``folder`` (which may not exist yet) can be created and written in."""
    anc = _existing_ancestor(folder)
    if not anc.is_dir():
        raise InputError(f"{label}: cannot write '{target}': '{anc}' is {file_kind(anc) or 'a file'}, not a folder")
    if not os.access(anc, os.W_OK | os.X_OK):
        try:  # name the reason the way the system does (read-only file system, permission denied)
            st = os.statvfs(anc)
            reason = "read-only file system" if st.f_flag & os.ST_RDONLY else "permission denied"
        except OSError:
            reason = "permission denied"
        raise InputError(f"{label}: cannot write in '{anc}': {reason}")


def _check_not_input(path: Path, inputs, label: str) -> None:
    for what, p in inputs:
        if p is not None and str(p) != "" and _same(path, Path(p)):
            raise InputError(f"{label}: '{path}' is the {what} '{p}'; writing there would destroy it, "
                             "choose another output")


def check_output_file(path, inputs=(), label: str = "--out") -> Path:
    """Refuse (InputError) an output file that cannot be written or would replace something it must not.

    ``inputs`` is a sequence of ``(what, path)``: the command's input files.
    """
    if path is None or str(path).strip() == "":
        raise InputError(f"{label}: empty path")
    path = Path(path)
    if str(path).endswith(os.sep) or path.is_dir():
        raise InputError(f"{label}: '{path}' is a folder; name a file")
    kind = file_kind(path)
    if kind is not None:
        raise InputError(f"{label}: '{path}' is {kind}, not a regular file; only regular files are written")
    _check_not_input(path, inputs, label)
    _check_writable_folder(path.parent, label, path)
    return path


def check_output_dir(path, inputs=(), label: str = "--out", replaced_whole: bool = False) -> Path:
    """Refuse (InputError) an output folder that is a file, a device, an input, or not writable.

    ``replaced_whole``: the folder is swapped in by a rename, so its parent must be writable too.
    """
    if path is None or str(path).strip() == "":
        raise InputError(f"{label}: empty path")
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise InputError(f"{label}: '{path}' is {file_kind(path) or 'a file'}, not a folder")
    for what, p in inputs:
        if p is not None and str(p) != "" and _same(path, Path(p)):
            raise InputError(f"{label}: '{path}' is the {what} '{p}'; choose another output folder")
    if path.is_dir():
        _check_writable_folder(path, label, path)
    if replaced_whole or not path.is_dir():
        _check_writable_folder(Path(os.path.abspath(path)).parent, label, path)
    return path


# ------------------------------------------------------------------ atomic writes
def _umask() -> int:
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    old = os.umask(0o022)  # no /proc: read it by setting it (and put it back at once)
    os.umask(old)
    return old


def file_mode() -> int:
    """The mode an ordinary ``open(path, 'w')`` would create: 0666 less the umask."""
    return 0o666 & ~_umask()


@contextlib.contextmanager
def atomic_path(path, suffix: str = ""):
    """Yield a temporary path beside ``path``; on success it is renamed over ``path``.

    The temporary name is unique to this writer (``mkstemp``), so two processes never
    share one.  The final rename only replaces a regular file (or nothing): a device,
    FIFO or folder at ``path`` is refused, never replaced.  On any failure the
    temporary file is removed and ``path`` is untouched.
    """
    path = Path(path)
    kind = file_kind(path)
    if kind is not None:
        raise InputError(f"cannot write '{path}': it is {kind}, not a regular file")
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".tmp-{path.name}-", suffix=suffix or path.suffix, dir=path.parent)
    try:
        os.fchmod(fd, file_mode())
    finally:
        os.close(fd)
    try:
        yield Path(tmp)
        kind = file_kind(path)  # it may have appeared meanwhile
        if kind is not None:
            raise InputError(f"cannot write '{path}': it is {kind}, not a regular file")
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


@contextlib.contextmanager
def atomic_dir(path):
    """Yield a new temporary folder beside ``path``; on success it replaces ``path`` whole.

    The old folder, if any, is renamed aside first and removed after the swap, so
    ``path`` holds either the old contents or the new ones, never a mix; on any
    failure the temporary folder is removed and ``path`` is untouched.  The folder
    gets the permissions an ordinary ``mkdir`` would (``0777`` less the umask).
    """
    import shutil
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise InputError(f"cannot write '{path}': it is {file_kind(path) or 'a file'}, not a folder")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".tmp-{path.name}-", dir=path.parent))
    try:
        os.chmod(tmp, 0o777 & ~_umask())
        yield tmp
        old = None
        if path.exists():
            old = Path(tempfile.mkdtemp(prefix=f".old-{path.name}-", dir=path.parent))
            os.replace(path, old)   # an empty folder is replaced by the rename
        os.replace(tmp, path)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def atomic_write_bytes(path, data: bytes) -> None:
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def atomic_write_text(path, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


# ------------------------------------------------------------------ one writer per run folder
class RunLock:
    """An exclusive ``flock`` on ``FOLDER/.lock`` for as long as this process writes the folder.

    The kernel drops the lock when the holder dies, however it dies, so a killed run
    never leaves a stale lock.  The file itself stays (removing it would let a third
    process lock a fresh inode while a second still waits on the old one).
    """

    NAME = ".lock"

    def __init__(self, folder):
        self.folder = Path(folder)
        self.path = self.folder / self.NAME
        self.fd = None

    def acquire(self, what: str = "run folder") -> "RunLock":
        import fcntl
        kind = file_kind(self.path)
        if kind is not None:
            raise InputError(f"{what} '{self.folder}': its lock '{self.path}' is {kind}")
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, file_mode())
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as e:
            holder = ""
            try:
                holder = os.pread(fd, 64, 0).decode(errors="replace").strip()
            except OSError:
                pass
            os.close(fd)
            if e.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise InputError(f"{what} '{self.folder}' is being written by another process"
                                 f"{f' (pid {holder})' if holder else ''}; wait for it to finish or choose "
                                 "another --out") from None
            raise
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        self.fd = fd
        return self

    def release(self) -> None:
        if self.fd is not None:
            import fcntl
            try:
                os.ftruncate(self.fd, 0)
                fcntl.flock(self.fd, fcntl.LOCK_UN)
            finally:
                os.close(self.fd)
                self.fd = None

    def __enter__(self):
        return self.acquire()

    def __exit__(self, *exc):
        self.release()
