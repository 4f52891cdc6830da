"""Command line of the service: ``eps-rt SUBCOMMAND``.

One module per subcommand, each with ``add_subparser(subparsers)`` binding its handler with
``set_defaults(func=...)`` (the cantools layout). Heavy imports happen inside the handlers so
``--help`` stays fast.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from eps_rt import __version__
from eps_rt.errors import EpsRtError

SUBCOMMANDS = ("demo", "run", "hil", "replay", "report", "convert", "bench")


def check_output_file(path: str, flag: str) -> None:
    """Refuse an output file that cannot be written, before the run rather than after it.

    Raises
    ------
    ConfigError
        ``path`` is a directory, its folder does not exist, or it cannot be written (a
        read-only folder or file: found by opening it, which a run's end found only after
        the run; ``flag`` names the option).
    """
    from pathlib import Path

    from eps_rt.errors import ConfigError

    file = Path(path)
    if file.is_dir():
        raise ConfigError(f"{flag} {path}: is a directory")
    if not file.parent.is_dir():
        # the nearest part of the path that exists: a file there is no missing folder
        part = next((q for q in file.parents if q.exists()), None)
        if part is not None and not part.is_dir():
            raise ConfigError(f"{flag} {path}: {part} is a file, not a folder")
        raise ConfigError(f"{flag} {path}: folder {file.parent} does not exist")
    import os

    existed = file.exists()
    try:                                # appends nothing: an existing file stays as it is
        os.close(os.open(file, os.O_WRONLY | os.O_APPEND | os.O_CREAT | os.O_NONBLOCK,
                         0o666))        # (non-blocking: a FIFO would wait for a reader)
    except OSError as error:
        raise ConfigError(f"{flag} {path}: {error.strerror}") from None
    if not existed:     # made only to try: written at the end. The file made, not the
        # name given: for a symlink to a missing file the link was removed and an empty
        # target left behind
        Path(os.path.realpath(file)).unlink(missing_ok=True)


def path_arg(text: str) -> str:
    """An argparse ``type`` for a file or folder argument: refuses an empty one (a script's
    unset variable, ``eps-rt report "$LOG"``), which was a traceback (report, convert), the
    current folder (replay), or the option's default without a word (``--controller ""``:
    re-execution instead of a comparison)."""
    if not text.strip():
        raise argparse.ArgumentTypeError("empty path (an unset variable in a script?)")
    return text


def build_parser(prog: str, description: str, package: str,
                 subcommands: tuple[str, ...]) -> argparse.ArgumentParser:
    """Top-level parser with ``--debug``/``--version`` and one subparser per module."""
    parser = argparse.ArgumentParser(prog=prog, description=description)
    parser.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in subcommands:
        importlib.import_module(f"{package}.{name}").add_subparser(sub)
    return parser


EXIT_INTERRUPTED = 130
"""Exit status after Ctrl-C (SIGINT) outside a handler's own shutdown: 128 + 2, as a shell."""


class Terminated(KeyboardInterrupt):
    """SIGTERM before a command's own handlers are up (`eps-rt run`'s start-up): a stop that
    was asked for (``systemctl stop``, a script's timeout), so it ends the start cleanly,
    exit 0, as issue 4 has SIGTERM end the running service; SIGINT stays ``interrupted``."""


def _interrupted() -> int:
    print("interrupted", file=sys.stderr)
    return EXIT_INTERRUPTED


def _stopped_in_start_up() -> int:
    print("stopped by SIGTERM during the start-up: nothing was sent", file=sys.stderr)
    return 0


def stop_start_on_sigterm() -> None:
    """SIGTERM raises :class:`Terminated` from here on, until a command installs its own
    handler: ``eps-rt run`` calls it before its parser's imports (numpy, python-can: about
    0.3 s here), which a SIGTERM would otherwise end as a kill (-15, a failed unit)."""
    import signal

    def terminated(signum: int, frame: object) -> None:
        raise Terminated

    signal.signal(signal.SIGTERM, terminated)


EXIT_BROKEN_PIPE = 141
"""Exit status when the reader of the output went away (``eps-rt report LOG | head``): 128 +
SIGPIPE, what a shell shows for a C tool killed by it."""


def _output_closed() -> bool:
    """Whether the reader of stdout or stderr went away: the write end of a pipe whose reader
    closed it polls POLLERR (a socket whose peer did, POLLHUP). A BrokenPipeError from any
    other pipe (a child process's stdin, such as the log writer's) is not the output's."""
    import select

    for stream in (sys.stdout, sys.stderr):
        try:
            fd = stream.fileno()
        except (AttributeError, OSError, ValueError):   # closed, or not a file (captured)
            continue
        poller = select.poll()
        poller.register(fd, select.POLLOUT)
        if any(events & (select.POLLERR | select.POLLHUP) for _, events in poller.poll(0)):
            return True
    return False


def _broken_pipe() -> int:
    """The reader of stdout (or stderr) closed it: stop quietly, as ``cat | head`` does.
    Both streams go to /dev/null first, so neither the interpreter's flush at exit nor a
    message raises (and prints a traceback) again."""
    import os

    devnull = os.open(os.devnull, os.O_WRONLY)
    for stream in (sys.stdout, sys.stderr):
        try:
            os.dup2(devnull, stream.fileno())
        except (OSError, ValueError):   # a closed or replaced stream: nothing to silence
            pass
    return EXIT_BROKEN_PIPE


def run_main(parser: argparse.ArgumentParser, argv: list[str] | None) -> int:
    """Parse, dispatch, and turn the project's own errors into ``error: ...`` and exit 1."""
    try:
        args = parser.parse_args(argv)
    except Terminated:
        return _stopped_in_start_up()
    except KeyboardInterrupt:
        return _interrupted()
    try:            # (argparse's --help and usage errors ignore a write that fails)
        return int(args.func(args) or 0)
    except BrokenPipeError:
        if not _output_closed():        # another pipe's: the program's failure, shown
            raise
        return _broken_pipe()
    except EpsRtError as error:
        if args.debug:
            raise
        print(f"error: {error}", file=sys.stderr)
        return 1
    except Terminated:
        return _stopped_in_start_up()
    except KeyboardInterrupt:
        return _interrupted()


def cli_main(prog: str, description: str, package: str, subcommands: tuple[str, ...],
             argv: list[str] | None) -> int:
    """``build_parser`` then ``run_main``; a Ctrl-C while the subcommands' modules (and
    python-can with them) are still being imported is ``interrupted`` too, not a traceback."""
    try:
        parser = build_parser(prog, description, package, subcommands)
    except Terminated:
        return _stopped_in_start_up()
    except KeyboardInterrupt:
        return _interrupted()
    return run_main(parser, argv)


def stop_start_of(command: str, argv: list[str] | None) -> None:
    """:func:`stop_start_on_sigterm` when ``argv`` (default ``sys.argv[1:]``) names
    ``command``: the long-running ``run`` of eps-rt and eps-sim, whose start-up a
    ``systemctl stop`` may interrupt."""
    words = sys.argv[1:] if argv is None else argv
    if next((w for w in words if not w.startswith("-")), None) == command:
        stop_start_on_sigterm()


def main(argv: list[str] | None = None) -> int:
    stop_start_of("run", argv)
    return cli_main("eps-rt", "Real-time EPS steering-torque controller service.",
                    "eps_rt.cli", SUBCOMMANDS, argv)


if __name__ == "__main__":
    sys.exit(main())
