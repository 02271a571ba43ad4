"""Suite-wide guards so a run always ends: no test may leave a process or a thread behind.

Several tests start real processes (``mgdepth train`` killed with SIGKILL, DDP workers, Chromium). A
descendant that outlives pytest keeps the caller's stdout open, and a CI runner that waits for it would
wait forever; so at the end of the session every descendant still alive is named and killed, and if
the interpreter then fails to exit within two minutes (a stuck non-daemon thread), every thread's stack
is printed and the process exits with an error instead of hanging.
"""

from __future__ import annotations

import faulthandler
import os
import shutil
import signal
import sys
import tempfile
import threading
import time
from pathlib import Path

import pytest

EXIT_GRACE_S = 120

# The suite sends Ctrl-C to itself and to the commands it starts. Run in the background (a script's
# `pytest &`, nohup) it starts with SIGINT ignored, which mgdepth keeps and its children inherit; the
# SIGINT tests would then test nothing. A test that wants it ignored sets that itself.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)
_FIRST_SEEN_AFTER: dict[int, str] = {}  # leftover pid -> the test after which it was first seen


def _descendants(root: int) -> list[int]:
    """PIDs of every live process below ``root`` (Linux /proc; empty elsewhere)."""
    children: dict[int, list[int]] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            text = stat.read_text()
        except OSError:
            continue
        # The command name (field 2) may hold spaces and parentheses: split after its closing one.
        fields = text[text.rfind(")") + 2 :].split()
        if len(fields) > 1 and fields[0] != "Z":
            children.setdefault(int(fields[1]), []).append(int(stat.parent.name))
    found, todo = [], [root]
    while todo:
        for pid in children.get(todo.pop(), []):
            found.append(pid)
            todo.append(pid)
    return found


def _command_line(pid: int) -> str:
    try:
        raw = Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return "?"
    return raw.replace(b"\0", b" ").decode(errors="replace").strip()[:200]


@pytest.fixture(autouse=True)
def _note_leftover_processes(request):
    yield
    for pid in _descendants(os.getpid()):
        _FIRST_SEEN_AFTER.setdefault(pid, request.node.nodeid)


def pytest_sessionfinish(session, exitstatus):
    leftovers = _descendants(os.getpid())
    if leftovers:
        lines = [
            f"  {pid}: {_command_line(pid)}  (alive since {_FIRST_SEEN_AFTER.get(pid, 'the last test')})"
            for pid in leftovers
        ]
        heading = "\nconftest: processes left running by the tests, now killed:\n"
        print(heading + "\n".join(lines), file=sys.stderr)
        for pid in leftovers:
            try:
                os.kill(pid, signal.SIGKILL)
            except OSError:
                pass
        time.sleep(0.2)
    stuck = [t.name for t in threading.enumerate() if t is not threading.main_thread() and not t.daemon]
    if stuck:
        print(f"\nconftest: non-daemon threads still alive at the end: {stuck}", file=sys.stderr)


def pytest_unconfigure(config):
    # Arms a watchdog for interpreter shutdown; a normal exit takes well under a second.
    faulthandler.dump_traceback_later(EXIT_GRACE_S, exit=True)


class _ModuleTemp:
    """``tmp_path_factory.mktemp`` for module-scoped fixtures: folders under one per test module."""

    def __init__(self, root: Path):
        self.root = root

    def mktemp(self, name: str) -> Path:
        return Path(tempfile.mkdtemp(prefix=name, dir=self.root))


@pytest.fixture(scope="module")
def module_tmp(tmp_path_factory, request):
    """Removed when its module ends unless a test there failed: kept, the suite's full-size checkpoints
    filled a CI runner's /tmp (12 GB a run). Function-scoped ``tmp_path`` follows the same rule
    (``tmp_path_retention_policy`` in pyproject.toml)."""
    root = tmp_path_factory.mktemp(request.module.__name__.rsplit(".", 1)[-1])
    failed_before = request.session.testsfailed
    yield _ModuleTemp(root)
    if request.session.testsfailed == failed_before:
        shutil.rmtree(root, ignore_errors=True)


@pytest.fixture(scope="module")
def tiny_run(module_tmp) -> Path:
    """A run folder with an untrained tiny checkpoint (``checkpoints/last``; tests.helpers.save_tiny_run),
    one per test module."""
    from tests.helpers import save_tiny_run

    return save_tiny_run(module_tmp.mktemp("api") / "run")


@pytest.fixture
def one_thread():
    """One torch thread for the test: the sandbox's 2 shared cores stall when threads oversubscribe."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)
