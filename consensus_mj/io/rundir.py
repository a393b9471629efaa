"""Run directories: built beside the target, then swapped in whole, one writer at a time.

A run writes into a sibling temporary directory ``.<name>.partial-<pid>``;
:meth:`RunDirectory.commit` moves it into place (an earlier run's directory,
with ``--force``, is moved aside first and then deleted), so nothing of an
earlier run survives and a killed run never leaves a half-filled target. A
lock file ``.<name>.lock`` beside the target, held with ``fcntl.flock`` for
the whole run, refuses a second writer; stale partial directories of killed
runs are removed by the next run into the same target.
"""

from __future__ import annotations

import errno
import fcntl
import os
import shutil
from pathlib import Path

from .outputs import OutputError

__all__ = ["RunDirectory", "lock_directory"]


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def lock_directory(target: Path, lock: Path, *, writer: str) -> int:
    """Create ``lock``'s directory and hold an exclusive ``flock`` on it; returns the descriptor.

    Raises
    ------
    OutputError
        Another ``writer`` holds it ("another run is writing this directory"),
        or the directory or lock file cannot be made: one line naming ``target``.
    """
    try:
        lock.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o666)
    except OSError as error:
        raise OutputError(f"{target}: cannot create output directory ({error.strerror or error})") from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as error:
        os.close(fd)
        if error.errno in (errno.EWOULDBLOCK, errno.EAGAIN):
            raise OutputError(f"{target}: another {writer} is writing this directory (lock {lock})") from None
        raise OutputError(f"{target}: cannot lock output directory ({error.strerror or error})") from None
    return fd


class RunDirectory:
    """The output directory of one run (a context manager).

    Parameters
    ----------
    target : Path
        Where the run's files end up.
    force : bool
        Replace an existing ``target`` as a whole.

    Attributes
    ----------
    path : Path
        The temporary directory to write into until :meth:`commit`.
    removed_stale : list of str
        Partial directories of killed runs removed on entry.
    """

    def __init__(self, target: Path, *, force: bool) -> None:
        self.target = Path(target)
        self.force = force
        self.path: Path | None = None
        self.removed_stale: list[str] = []
        self._lock_fd: int | None = None
        self._committed = False

    def __enter__(self) -> "RunDirectory":
        target = self.target
        if target.exists() and not target.is_dir():
            raise OutputError(f"{target}: exists and is not a directory")
        if target.exists() and not self.force:
            raise OutputError(f"{target}: output directory exists (pass --force to replace it, or --out DIR)")
        parent = target.parent
        self._lock_fd = lock_directory(target, parent / f".{target.name}.lock", writer="run")
        self._remove_stale()
        self.path = parent / f".{target.name}.partial-{os.getpid()}"
        try:
            if self.path.exists():
                shutil.rmtree(self.path)
            self.path.mkdir()
        except OSError as error:
            self._unlock()
            raise OutputError(f"{target}: cannot create output directory ({error.strerror or error})") from None
        if not os.access(self.path, os.W_OK):
            self._unlock()
            raise OutputError(f"{target}: output directory is not writable")
        return self

    def _remove_stale(self) -> None:
        """Delete partial and old directories left by killed runs (we hold the lock)."""
        for prefix in (f".{self.target.name}.partial-", f".{self.target.name}.old-"):
            for stale in self.target.parent.glob(prefix + "*"):
                pid = stale.name[len(prefix):]
                if pid.isdigit() and int(pid) != os.getpid() and not _pid_alive(int(pid)):
                    shutil.rmtree(stale, ignore_errors=True)
                    self.removed_stale.append(stale.name)

    def final_name(self, message: str) -> str:
        """``message`` with the temporary directory named as the target (what users know)."""
        return message.replace(str(self.path), str(self.target)) if self.path is not None else message

    def commit(self) -> Path:
        """Move the written directory into place; return the target."""
        target, old = self.target, None
        try:
            if target.exists():
                if not self.force:
                    raise OutputError(f"{target}: output directory appeared during the run (pass --force to replace it)")
                old = target.parent / f".{target.name}.old-{os.getpid()}"
                os.replace(target, old)
            os.replace(self.path, target)
        except OSError as error:
            raise OutputError(f"{target}: cannot move the run into place ({error.strerror or error})") from None
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
        self._committed = True
        return target

    def _unlock(self) -> None:
        if self._lock_fd is not None:
            fcntl.flock(self._lock_fd, fcntl.LOCK_UN)
            os.close(self._lock_fd)
            self._lock_fd = None

    def __exit__(self, *exc) -> None:
        try:
            if not self._committed and self.path is not None and self.path.exists():
                shutil.rmtree(self.path, ignore_errors=True)
        finally:
            self._unlock()
