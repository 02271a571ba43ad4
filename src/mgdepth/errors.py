"""The project's one error type for problems a user can fix (bad file, bad value, bad path), and how
a stop signal reaches the code as an exception (so every ``finally`` and atomic write cleans up)."""

from __future__ import annotations


class MgdepthError(Exception):
    """A user-facing error: the message names the file or value and says how to fix it.

    The CLI prints it as one paragraph and exits with status 2 (no traceback unless --debug).
    """


class Terminated(KeyboardInterrupt):
    """SIGTERM (a batch system's or ``kill``'s stop), raised like Ctrl-C's KeyboardInterrupt: the
    ``finally`` blocks run, so atomic writes remove their temporaries and nothing half-written keeps a
    final name. Python's default for SIGTERM ends the process where it stands."""


class StopSignals:
    """Within the block (main thread only), SIGINT raises KeyboardInterrupt and SIGTERM
    :class:`Terminated`, and ``received`` keeps the signal's number: whatever exception the signal
    caused on its way (an import it broke, a child process it stopped, a pipe that ended) is then
    reported as the interruption it is. A signal the process was started ignoring (``nohup``, a
    background job) stays ignored. The training loop installs its own handlers inside (finish the
    step, save ``last``); the previous handlers are put back on leaving."""

    def __init__(self) -> None:
        self.received: int | None = None
        self._previous: dict = {}

    def _handle(self, signum: int, frame) -> None:
        import signal

        self.received = signum
        raise Terminated if signum == signal.SIGTERM else KeyboardInterrupt

    def __enter__(self) -> StopSignals:
        import signal

        self._previous = install_stop_handlers((signal.SIGINT, signal.SIGTERM), self._handle)
        return self

    def __exit__(self, *exc) -> None:
        restore_handlers(self._previous)


def install_stop_handlers(signals, handler) -> dict:
    """``handler`` for each of ``signals`` that is not ignored, from the main thread only (Python allows
    no other). A signal the process was started ignoring (``nohup``, a shell script's ``cmd &``) stays
    ignored, as Python itself leaves SIGINT then. Returns the handlers replaced, for
    :func:`restore_handlers`."""
    import signal
    import threading

    previous: dict = {}
    if threading.current_thread() is threading.main_thread():
        for sig in signals:
            if signal.getsignal(sig) is not signal.SIG_IGN:
                previous[sig] = signal.signal(sig, handler)
    return previous


def restore_handlers(previous: dict) -> None:
    """Put back the handlers :func:`install_stop_handlers` replaced."""
    import signal

    for sig, handler in previous.items():
        signal.signal(sig, handler)
    previous.clear()
