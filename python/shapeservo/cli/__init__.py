"""The shapeservo command line: one module per command (``NAME``, ``HELP``, ``EXAMPLE``, ``add_arguments``, ``run``).

Exit codes: 0 success; 1 a run that failed (did not converge, lost tracking, a
run-time error, standard output on a full disk); 2 bad input (a one-line ``shapeservo: error: ...``
on stderr, never a traceback); 130 interrupted by Ctrl-C; 141 standard output closed by its reader
(``| head``: nothing more is printed, as a program that SIGPIPE ends); 143 ended by SIGTERM and 129
by SIGHUP (its terminal closed, unless under ``nohup``), outputs removed as on Ctrl-C.

The ``shapeservo`` program is :func:`console`: :func:`main`, then an exit that skips the
interpreter's teardown (:func:`exit_now`). Tests and scripts call :func:`main`, which returns.
"""

from __future__ import annotations

import argparse
import atexit
import contextlib
import errno
import importlib
import os
import signal
import sys
import threading
from collections.abc import Sequence
from types import ModuleType
from typing import Any, NoReturn

from shapeservo._io import WRITE_ERRNOS
from shapeservo.errors import InputError, ShapeServoError, Terminated

__all__ = ["COMMANDS", "build_parser", "console", "exit_now", "main"]

#: The subcommands' modules (``shapeservo.cli.<module>``; the command is the name with ``-`` for ``_``),
#: in the order ``--help`` lists them. A new command is a module added here.
_MODULES = (
    "simulate",
    "sweep",
    "servo",
    "track",
    "view",
    "make_template",
    "calibrate",
    "calibrate_handeye",
    "cell_keys",
    "cell_server",
    "eval_sft",
    "eval_tracking",
    "demo",
)


def _command(module: str) -> ModuleType:
    return importlib.import_module(f"shapeservo.cli.{module}")


def __getattr__(name: str) -> Any:
    if name == "COMMANDS":  # the command modules, imported when asked for (main imports only the one it runs)
        return tuple(_command(m) for m in _MODULES)
    raise AttributeError(f"module 'shapeservo.cli' has no attribute {name!r}")


_DESCRIPTION = "Monocular visual shape tracking and servoing of deformable sheets (shapeservo)."


_EPILOG = (
    "example:\n  shapeservo simulate a4-sheet --out runs/a4\n\n`shapeservo COMMAND --help` lists a command's options."
)


class _HelpFormatter(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    """Shows "(default: X)" after an option's help unless the help already says its default or there is none."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text = action.help or ""
        if "default" in text or action.default in (None, False, argparse.SUPPRESS):
            return text
        return super()._get_help_string(action)


class _Version(argparse.Action):
    """``--version``: prints the core's version (imported only then: building the parser stays cheap)."""

    def __init__(self, option_strings: Sequence[str], dest: str, **kwargs: Any) -> None:
        super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS, **kwargs)

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace, *args: Any) -> None:
        from shapeservo._core import __version__

        print(f"shapeservo {__version__}")
        parser.exit()


class _Parser(argparse.ArgumentParser):
    """argparse with a usage error on one line, as every other error of the command line (argparse printed
    the whole usage block, 7 lines for ``simulate``, before it), and the way to the usage in it."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see: {self.prog} --help)\n")


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The argument parser with every subcommand of ``COMMANDS``, or only the command ``only``."""
    parser = _Parser(prog="shapeservo", description=_DESCRIPTION, epilog=_EPILOG, formatter_class=_HelpFormatter)
    parser.add_argument("--version", action=_Version, help="show the version and exit")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for cmd in (_command(m) for m in _MODULES if only is None or m == only.replace("-", "_")):
        p = sub.add_parser(
            cmd.NAME,
            help=cmd.HELP,
            description=cmd.HELP,
            epilog=f"example:\n  {cmd.EXAMPLE}",
            formatter_class=_HelpFormatter,
        )
        cmd.add_arguments(p)
        p.set_defaults(run=cmd.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Runs the command line; returns the exit code (see the module docs).

    A command's module is imported only when it runs (or for ``--help``): ``shapeservo sweep``
    resuming a finished study imports nothing of the other commands.
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    named = argv[0] if argv and argv[0].replace("-", "_") in _MODULES else None
    args = build_parser(only=named).parse_args(argv)
    try:
        return int(args.run(args))
    except InputError as exc:
        print(f"shapeservo: error: {exc}", file=sys.stderr)
        return 2
    except ShapeServoError as exc:
        print(f"shapeservo: error: {exc}", file=sys.stderr)
        return 1
    except Terminated as exc:
        print(f"shapeservo: terminated ({signal.Signals(exc.signum).name})", file=sys.stderr)
        return 128 + exc.signum
    except KeyboardInterrupt:
        print("shapeservo: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # the reader of the output closed it (`| head`): it wanted no more
        _discard_stdout()
        return 141
    except OSError as exc:  # the package's own outputs raise OutputError: this is a standard stream
        if exc.errno in (errno.EMFILE, errno.ENFILE):  # from wherever it ran out (a pipe, a font file)
            print(f"shapeservo: error: {exc.strerror}: raise the limit (ulimit -n)", file=sys.stderr)
            return 1
        if exc.errno not in WRITE_ERRNOS or exc.filename is not None:
            raise
        _discard_stdout()
        print(f"shapeservo: error: cannot write the standard output: {exc.strerror}", file=sys.stderr)
        return 1


def _discard_stdout() -> None:
    """Points the standard output at /dev/null, so that the exit's flush of what is still buffered
    does not fail a second time."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError):  # no file descriptor (a test's captured stream): nothing to flush there
        pass


def _terminate(signum: int, frame: object) -> None:
    raise Terminated(signum)


def console() -> None:
    """The ``shapeservo`` program (its console script and ``python -m shapeservo``): :func:`main`, then
    :func:`exit_now` with its code. An exception out of ``main`` (``--help``'s exit included) exits
    the usual way.

    Pydantic plugins are off unless ``PYDANTIC_DISABLE_PLUGINS`` says otherwise: looking for them
    scans the entry points of every installed distribution (20 ms before a scenario can be
    validated), and the scenario models are this package's own. SIGTERM ends a command as Ctrl-C does (outputs
    removed; exit status 143), and so does SIGHUP (129) unless it is ignored (``nohup``). OpenCV logs errors only unless
    ``OPENCV_LOG_LEVEL`` says otherwise: its warnings (a camera index that does not open, an image
    it cannot decode) would print lines of their own beside the one that names the problem; for the
    same reason its FFmpeg backend logs only fatal errors unless ``OPENCV_FFMPEG_LOGLEVEL`` says
    otherwise (a file that is not a video printed FFmpeg's "moov atom not found" twice)."""
    _usable_streams()
    os.environ.setdefault("PYDANTIC_DISABLE_PLUGINS", "__all__")
    os.environ.setdefault("OPENCV_LOG_LEVEL", "ERROR")
    os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "8")  # AV_LOG_FATAL
    signal.signal(signal.SIGTERM, _terminate)
    if signal.getsignal(signal.SIGHUP) is not signal.SIG_IGN:  # nohup's ignore stands
        signal.signal(signal.SIGHUP, _terminate)
    exit_now(main())


class _BestEffort:
    """The standard error of the program: a write or flush that fails (a full disk, a device error)
    is dropped, so that a run is not lost for the want of its progress bar (``2> log`` on a full disk
    stopped ``simulate`` at its first bar update and removed its outputs)."""

    def __init__(self, stream: Any) -> None:
        self._stream = stream

    def write(self, text: str) -> int:
        try:
            return int(self._stream.write(text))
        except OSError:
            return len(text)

    def flush(self) -> None:
        with contextlib.suppress(OSError):
            self._stream.flush()

    def __getattr__(self, name: str) -> Any:
        return getattr(self._stream, name)


def _usable_streams() -> None:
    """A closed standard output or error (``>&-``, ``2>&-``: Python sets it to None) becomes /dev/null,
    and the standard error drops failed writes (:class:`_BestEffort`). A closed standard error had
    stopped every command with a progress bar; a closed standard output made the exit a traceback."""
    if sys.stdout is None:
        sys.stdout = open(os.devnull, "w")  # noqa: SIM115 (the process's own stream, open until it ends)
    if sys.stderr is None:
        sys.stderr = open(os.devnull, "w")  # noqa: SIM115
    sys.stderr = _BestEffort(sys.stderr)


def exit_now(code: int) -> None:
    """Ends the process with ``code`` without the interpreter's teardown, as mypy does: freeing every
    module's objects costs 0.1 s after a sweep (NumPy, pydantic, Pinocchio, matplotlib loaded) and
    changes nothing outside the process. What a normal exit does that matters still happens: the
    ``atexit`` handlers run (multiprocessing's, logging's, Ray's shutdown) and the standard streams are
    flushed (a failed flush exits 120, as Python does). While a thread that is not a daemon still
    runs, it exits the usual way, which waits for it."""
    if any(t.is_alive() and not t.daemon for t in threading.enumerate() if t is not threading.main_thread()):
        sys.exit(code)
    atexit._run_exitfuncs()
    try:
        sys.stdout.flush()
        sys.stderr.flush()
    except (OSError, ValueError):  # a closed pipe (``| head``) or a closed stream
        code = 120
    os._exit(code)


if __name__ == "__main__":
    console()
