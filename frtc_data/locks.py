"""One writer per folder: an exclusive ``flock`` of a lock file inside it.

Used by ``frtc-data cache-latents`` (its ``--output``) and ``frtc-train`` (its ``output_dir``).
The lock file names its holder (``pid N on HOST``) for the error of a second run. The OS drops
the lock when the holding process ends, however it ends (Ctrl-C, an error, SIGKILL), so a
killed run never leaves the folder locked; a file left behind by one is simply locked again.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
import socket
from pathlib import Path
from typing import IO

# file systems without flock (some network mounts): the run goes on unlocked
_NO_LOCKS = (errno.ENOLCK, errno.EOPNOTSUPP, errno.ENOSYS)


class LockHeldError(Exception):
    """Another process holds the lock; ``holder`` is what its lock file says (``pid N on H``).

    Not a user error by itself: each caller words the one-line message for its own command.
    """

    def __init__(self, path: Path, holder: str) -> None:
        super().__init__(f"{path} is locked by {holder}")
        self.path, self.holder = path, holder


class FolderLock:
    """Hold ``path`` (a lock file inside the locked folder, which must exist) exclusively.

    Raises :class:`LockHeldError` at once (never waits) when another process holds it.
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        self._file: IO[str] | None = self._acquire()
        self._file.seek(0)
        self._file.truncate()
        self._file.write(f"pid {os.getpid()} on {socket.gethostname()}\n")
        self._file.flush()

    def _acquire(self) -> IO[str]:
        while True:
            handle = self.path.open("a+")
            try:
                fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                handle.seek(0)
                holder = handle.read().strip() or "unknown process"
                handle.close()
                raise LockHeldError(self.path, holder) from None
            except OSError as err:
                if err.errno not in _NO_LOCKS:
                    handle.close()
                    raise
            if _is_current(handle, self.path):
                return handle
            # the holder removed the file between our open and our lock: lock the new one
            handle.close()

    def release(self, *, remove: bool = False) -> None:
        """Unlock; ``remove`` deletes the lock file first (while still holding it)."""
        if self._file is None:
            return
        if remove:
            with contextlib.suppress(FileNotFoundError):
                self.path.unlink()
        self._file.close()  # closing the file drops the lock
        self._file = None


def _is_current(handle: IO[str], path: Path) -> bool:
    """Whether ``handle`` is still the file at ``path`` (not one unlinked after it was opened)."""
    try:
        named = path.stat()
    except FileNotFoundError:
        return False
    mine = os.fstat(handle.fileno())
    return (named.st_dev, named.st_ino) == (mine.st_dev, mine.st_ino)
