"""One writer per run folder: an advisory lock held while ``train``, ``demo`` or ``ablate`` writes it.

The lock is ``flock`` on ``RUN/.lock``, which the kernel drops when the holder exits in any way (kill -9
included): a lock file left behind by a dead process is stale by construction and is simply taken
over. The file records the holder's pid, host and command for the message the second process prints.
Filesystems without ``flock`` (some network mounts) fall back to the recorded pid: a lock whose
process no longer exists on this host is stale and taken over.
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


def _holder(path: Path) -> str:
    try:
        text = path.read_bytes()[:500].decode("utf-8", "replace").strip()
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


def _stale_by_pid(path: Path) -> bool:
    """Without flock: stale when the recorded process is gone (same host only; another host's is kept)."""
    try:
        fields = dict(
            line.split("=", 1) for line in path.read_text(encoding="utf-8").splitlines() if "=" in line
        )
        pid, host = int(fields["pid"]), fields.get("host", "")
    except (OSError, ValueError, KeyError, UnicodeDecodeError):
        return True  # unreadable or half-written: nobody can be identified as holding it
    return host == socket.gethostname() and not _pid_alive(pid)


def _busy(run_dir: Path, lock: Path, command: str) -> MgdepthError:
    return MgdepthError(
        f"{command}: run folder {run_dir} is in use by {_holder(lock)}; two processes writing one run "
        "would overwrite each other's checkpoints and logs. Wait for it to finish, stop it, or choose "
        f"another folder. (A lock left by a process that has ended is taken over automatically: {lock}.)"
    )


def _acquire(run_dir: Path, lock: Path, command: str) -> int:
    """An open descriptor of ``lock`` holding its flock. The file is removed on release, so after taking
    the flock the path must still name the same file (else another process removed or replaced it
    meanwhile, and the lock taken is on a dead file: try again)."""
    import fcntl

    for _ in range(100):
        fd = os.open(lock, os.O_RDWR | os.O_CREAT | getattr(os, "O_CLOEXEC", 0), 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as err:
            if err.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES) or not _stale_by_pid(lock):
                os.close(fd)
                raise _busy(run_dir, lock, command) from None
            # no flock on this filesystem and the recorded holder is gone: take it over
        try:
            same = os.path.samestat(os.fstat(fd), os.stat(lock))
        except OSError:
            same = False
        if same:
            return fd
        os.close(fd)
    raise _busy(run_dir, lock, command)


def run_folder_in_use(run_dir: str | os.PathLike) -> bool:
    """Whether a process holds ``run_dir``'s lock now (a lock file left by a killed process is not held)."""
    import fcntl

    lock = Path(run_dir) / LOCK_FILE
    try:
        fd = os.open(lock, os.O_RDONLY | getattr(os, "O_CLOEXEC", 0))
    except OSError:
        return False  # no lock file: nobody writes the run
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as err:
        return err.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES) or not _stale_by_pid(lock)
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
