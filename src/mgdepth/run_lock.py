"""One writer per run folder: an advisory lock held while ``train``, ``demo`` or ``ablate`` writes it.

The lock is ``flock`` on ``RUN/.lock``, which the kernel drops when the holder exits in any way (kill -9
included): a lock file left behind by a dead process is stale by construction and is simply taken
over. The file records the holder's pid, host and command for the message the second process prints.
Filesystems without ``flock`` (some network mounts) fall back to the recorded pid: a lock whose
process no longer exists on this host is stale and taken over.

The lock is never written through a link: it is created with ``O_CREAT | O_EXCL | O_NOFOLLOW`` and an
existing one opened with ``O_NOFOLLOW``, so a ``RUN/.lock`` that is a symlink (live or dangling), a hard
link of a file elsewhere, a FIFO or a device is refused (:func:`mgdepth.safe_paths.open_marker`) before
anything is truncated or written.
"""

from __future__ import annotations

import contextlib
import errno
import os
import socket
import sys
from collections.abc import Iterator
from pathlib import Path

from mgdepth.errors import MgdepthError
from mgdepth.run_folder import LOCK_FILE
from mgdepth.safe_paths import open_marker


def _holder(fd: int) -> str:
    """What the lock file open on ``fd`` records (read from the descriptor: the path is never reopened)."""
    try:
        text = os.pread(fd, 500, 0).decode("utf-8", "replace").strip()
    except OSError:
        return "another process"
    return text.replace("\n", ", ") or "another process"


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _stale_by_pid(fd: int) -> bool:
    """Without flock: stale when the recorded process is gone (same host only; another host's is kept)."""
    try:
        text = os.pread(fd, 4096, 0).decode("utf-8")
        fields = dict(line.split("=", 1) for line in text.splitlines() if "=" in line)
        pid, host = int(fields["pid"]), fields.get("host", "")
    except (OSError, ValueError, KeyError, UnicodeDecodeError):
        return True  # unreadable or half-written: nobody can be identified as holding it
    return host == socket.gethostname() and not _pid_alive(pid)


def _busy(run_dir: Path, fd: int, lock: Path, command: str) -> MgdepthError:
    return MgdepthError(
        f"{command}: run folder {run_dir} is in use by {_holder(fd)}; two processes writing one run "
        "would overwrite each other's checkpoints and logs. Wait for it to finish, stop it, or choose "
        f"another folder. (A lock left by a process that has ended is taken over automatically: {lock}.)"
    )


def _acquire(run_dir: Path, lock: Path, command: str) -> int:
    """An open descriptor of ``lock`` holding its flock. The file is removed on release, so after taking
    the flock the path must still name the same file (else another process removed or replaced it
    meanwhile, and the lock taken is on a dead file: try again)."""
    import fcntl

    for _ in range(100):
        fd = open_marker(lock, f"{command}: the run folder's lock file", write=True)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as err:
            if err.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES) or not _stale_by_pid(fd):
                busy = _busy(run_dir, fd, lock, command)
                os.close(fd)
                raise busy from None
            # no flock on this filesystem and the recorded holder is gone: take it over
        try:
            same = os.path.samestat(os.fstat(fd), os.lstat(lock))
        except OSError:
            same = False
        if same:
            return fd
        os.close(fd)
    raise MgdepthError(
        f"{command}: the lock file {lock} of run folder {run_dir} kept being replaced while it was taken "
        "(100 tries); another process is creating and removing it. Stop it, or choose another folder."
    )


def run_folder_in_use(run_dir: str | os.PathLike) -> bool:
    """Whether a process holds ``run_dir``'s lock now (a lock file left by a killed process is not held)."""
    import fcntl

    lock = Path(run_dir) / LOCK_FILE
    flags = os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_CLOEXEC", 0)
    try:
        fd = os.open(lock, flags)
    except OSError:
        return False  # no lock file (or a symlink, which no mgdepth process holds): nobody writes the run
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as err:
        return err.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES) or not _stale_by_pid(fd)
    else:
        fcntl.flock(fd, fcntl.LOCK_UN)
        return False
    finally:
        os.close(fd)


@contextlib.contextmanager
def run_folder_lock(run_dir: str | os.PathLike, command: str) -> Iterator[Path]:
    """Hold the lock of ``run_dir`` (created if needed) for the ``with`` block, or raise
    :class:`MgdepthError` naming the holder. The lock file is removed when the block ends."""
    run_dir = Path(run_dir)
    lock = run_dir / LOCK_FILE
    created = not run_dir.exists()
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
        fd = _acquire(run_dir, lock, command)
    except OSError as err:
        raise MgdepthError(
            f"{command}: cannot create the run folder {run_dir} or its lock: {err.strerror or err}. "
            "Check that the folder is writable and the disk not full."
        ) from None
    try:
        record = f"pid={os.getpid()}\nhost={socket.gethostname()}\ncommand={' '.join(sys.argv)[:300]}\n"
        with contextlib.suppress(OSError):
            os.ftruncate(fd, 0)
            os.pwrite(fd, record.encode("utf-8"), 0)
        yield lock
    finally:
        with contextlib.suppress(OSError):
            lock.unlink()  # while still holding the flock: a waiter re-checks the path (see _acquire)
        os.close(fd)
        if created:
            with contextlib.suppress(OSError):
                run_dir.rmdir()  # only if the command left it empty (it failed before writing)
