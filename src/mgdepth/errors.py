"""The project's one error type for problems a user can fix (bad file, bad value, bad path)."""


class MgdepthError(Exception):
    """A user-facing error: the message names the file or value and says how to fix it.

    The CLI prints it as one paragraph and exits with status 2 (no traceback unless --debug).
    """


class Terminated(KeyboardInterrupt):
    """SIGTERM (a batch system's or ``kill``'s stop), raised like Ctrl-C's KeyboardInterrupt: the
    ``finally`` blocks run, so atomic writes remove their temporaries and nothing half-written keeps a
    final name. Python's default for SIGTERM ends the process where it stands."""


def _raise_terminated(signum, frame) -> None:
    raise Terminated


class sigterm_raises:  # noqa: N801 - used as a context manager, like contextlib's
    """Within the block (main thread only), SIGTERM raises :class:`Terminated`; the previous handler
    is put back on leaving. The training loop installs its own handler inside (finish the step, save)."""

    def __enter__(self) -> None:
        import signal
        import threading

        self._previous = None
        if threading.current_thread() is threading.main_thread():
            self._previous = signal.signal(signal.SIGTERM, _raise_terminated)

    def __exit__(self, *exc) -> None:
        import signal

        if self._previous is not None:
            signal.signal(signal.SIGTERM, self._previous)
