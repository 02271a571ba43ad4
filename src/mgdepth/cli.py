"""The ``mgdepth`` command line: sub-commands only. Each lives in ``mgdepth.commands.<name>`` and
exposes ``NAME``, ``HELP``, ``add_arguments(parser)`` and ``run(args) -> int``."""

from __future__ import annotations

import argparse
import importlib
import logging
import re
import sys

from mgdepth import __version__
from mgdepth.errors import MgdepthError, StopSignals

# Imported lazily so that `mgdepth --help` and light commands do not pay for torch start-up twice.
COMMAND_MODULES = [
    "mgdepth.commands.info",
    "mgdepth.commands.prepare",
    "mgdepth.commands.eval_pose", "mgdepth.commands.eval_depth",
    "mgdepth.commands.train",
    "mgdepth.commands.ablate",
    "mgdepth.commands.predict_depth", "mgdepth.commands.predict_trajectory", "mgdepth.commands.export",
    "mgdepth.commands.convert",
    "mgdepth.commands.demo", "mgdepth.commands.report",
]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="mgdepth", description=__doc__.splitlines()[0])
    parser.add_argument("--debug", action="store_true", help="show full tracebacks")
    parser.add_argument("--version", action="version", version=f"mgdepth {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        module = importlib.import_module(name)
        p = sub.add_parser(module.NAME, help=module.HELP, description=module.HELP)
        module.add_arguments(p)
        p.set_defaults(_run=module.run, _module=module)
    return parser


def user_message(err: MgdepthError) -> str:
    """The message of ``err``; a DataLoader worker's error arrives re-raised by torch with the worker's
    traceback in its text, of which only the original message is for the user (--debug shows it all)."""
    text = str(err)
    original = f"{MgdepthError.__module__}.{MgdepthError.__name__}: "
    if text.startswith("Caught MgdepthError") and original in text:
        return text.rsplit(original, 1)[1].strip()
    return text


class _StderrHandler(logging.StreamHandler):
    """Writes to whatever ``sys.stderr`` is at the time of the record (so redirection keeps working)."""

    def __init__(self) -> None:
        super().__init__(sys.stderr)

    @property
    def stream(self):
        return sys.stderr

    @stream.setter
    def stream(self, _value) -> None:
        pass


def _configure_logging(debug: bool) -> None:
    """The package's warnings (a skipped frame, a skipped scene) as plain lines on stderr."""
    logger = logging.getLogger("mgdepth")
    if not any(isinstance(h, _StderrHandler) for h in logger.handlers):
        handler = _StderrHandler()
        handler.setFormatter(logging.Formatter("%(message)s"))
        logger.addHandler(handler)
    logger.setLevel(logging.DEBUG if debug else logging.INFO)
    logger.propagate = False


OVERRIDE_RE = re.compile(r"[A-Za-z_][A-Za-z0-9_.]*=.*", re.DOTALL)


def parse_command_line(parser: argparse.ArgumentParser, argv: list[str]) -> argparse.Namespace:
    """``parser.parse_args``, except that a command taking ``KEY=VALUE`` overrides gets every one of
    them wherever it sits (argparse alone takes only the run before the first option)."""
    args, extra = parser.parse_known_args(argv)
    if extra and hasattr(args, "overrides") and all(OVERRIDE_RE.fullmatch(x) for x in extra):
        args.overrides = [*(args.overrides or []), *extra]
    elif extra:
        parser.error(f"unrecognized arguments: {' '.join(extra)}")
    return args


def _check_arguments(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """Checks shared by every command before it runs: size options within mgdepth.limits, and every path
    an option names through the one door (mgdepth.commands.paths: each path option declares its kind;
    inputs must be readable regular files or folders, outputs never alias inputs)."""
    from mgdepth.commands.paths import check_declared_paths
    from mgdepth.limits import check_options

    check_options(f"{args.command}", args)  # --height, --batch-size, ... against their bounds
    command = f"prepare {args.kind}" if args.command == "prepare" else args.command
    check_declared_paths(command, parser, args)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    stops = StopSignals()
    try:  # from the first line: Ctrl-C or SIGTERM while the modules load is no traceback either
        with stops:
            parser = build_parser()
            args = parse_command_line(parser, argv)
            _configure_logging(bool(getattr(args, "debug", False)))
            if not getattr(args, "_run", None):
                parser.print_help()
                return 2
            return _run_command(parser, args, stops)
    except KeyboardInterrupt:  # Ctrl-C, or SIGTERM (Terminated)
        return _interrupted(argv, stops.received)
    except Exception:  # e.g. numpy's ImportError when a signal broke its import
        if stops.received is None:
            raise
        return _interrupted(argv, stops.received)


def _interrupted(argv: list[str], signum: int | None) -> int:
    """The message and exit status of a stop by signal (130 SIGINT, 143 SIGTERM, as shells report)."""
    import signal

    command = next((a for a in argv if not a.startswith("-")), "")
    terminated = signum == signal.SIGTERM
    print(f"mgdepth {command}: {'terminated' if terminated else 'interrupted'}; files already written are "
          "complete, rerun the command to finish", file=sys.stderr)  # fmt: skip
    return 143 if terminated else 130


def _run_command(parser: argparse.ArgumentParser, args: argparse.Namespace, stops: StopSignals) -> int:
    """The command's exit status; errors the user can fix are one paragraph and status 2. An error
    that a stop signal caused (a child process it ended) is reported as the stop."""
    try:
        _check_arguments(parser, args)
        return int(args._run(args) or 0)
    except KeyboardInterrupt:
        raise
    except Exception:
        if stops.received is not None:
            raise KeyboardInterrupt from None
        return _error_status(args)


def _error_status(args: argparse.Namespace) -> int:
    """Print the exception being handled as the user should see it; its exit status."""
    err = sys.exc_info()[1]
    if args.debug:
        raise err
    if isinstance(err, MgdepthError):
        print(f"mgdepth {args.command}: error: {user_message(err)}", file=sys.stderr)
        return 2
    if isinstance(err, OSError):  # the file system said no (read-only, immutable, full, a file in the way)
        from mgdepth.safe_paths import os_error_message

        print(f"mgdepth {args.command}: error: {os_error_message(err)}", file=sys.stderr)
        return 2
    print(  # the last line of defence for users; --debug shows the traceback
        f"mgdepth {args.command}: internal error: {type(err).__name__}: {err}\n"
        "Rerun with --debug for the traceback and report it.",
        file=sys.stderr,
    )
    return 1


if __name__ == "__main__":
    sys.exit(main())
