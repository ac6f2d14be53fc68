"""The ``trackenv`` command line: one entry point, one module per sub-command.

Each module in :mod:`trackenv.commands` exposes ``HELP`` (one line), ``add_arguments(parser)``
and ``run(args) -> int``; only the module of the command being run is imported. Bad input
(:class:`~trackenv.data.v2v4real.DataFormatError` or a ``ValueError`` from validation), a file
that cannot be read or written (``OSError``: permissions, a folder where a file is expected,
...) and, as a last resort, ``MemoryError`` / ``OverflowError`` / ``ZeroDivisionError`` print one
line ``trackenv CMD: error: ...`` to stderr and exit with status 2, no traceback. SIGTERM (a
scheduler, ``timeout``) is handled as Ctrl-C is
(:func:`trackenv.commands.output_folders.sigterm_raises`: temporary output folders and files are
removed, the previous output is left as it was) and ends with one line ``trackenv CMD:
terminated by SIGTERM`` and exit status 143 (128 + 15).
"""

from __future__ import annotations

import argparse
import importlib
import signal
import sys

from trackenv import __version__

COMMANDS = {
    "track": "track detections (or a synthetic scenario) and write result files",
    "eval": "evaluate tracking results against labels (AMOTA, MOTA, ...)",
    "synth": "generate a synthetic cooperative-driving scenario",
    "plot": "draw one frame in bird's-eye view as a PNG",
    "sweep": "train one run per seed on Ray, evaluate each on the test split (mean, std)",
}
DESCRIPTION = (
    "trackenv: 3D multi-object cooperative tracking (the DMSTrack / AB3DMOT multi-sensor Kalman"
    " filter) with the AB3DMOT / KITTI evaluation, as gymnasium and TorchRL environments."
)
EPILOG = "Run 'trackenv COMMAND --help' for the options of a command."


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The parser, with the full arguments of ``command`` only (none when None: the top-level
    help and ``--version`` import no command module)."""
    parser = argparse.ArgumentParser(prog="trackenv", description=DESCRIPTION, epilog=EPILOG)
    parser.add_argument("--version", action="version", version=f"trackenv {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, help_text in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        if name == command:
            module = importlib.import_module(f"trackenv.commands.{name}")
            module.add_arguments(p)
            p.set_defaults(_run=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    command = next((a for a in argv if not a.startswith("-")), None)
    args = build_parser(command if command in COMMANDS else None).parse_args(argv)
    from trackenv.commands.output_folders import Terminated, sigterm_raises

    try:
        with sigterm_raises():
            return int(args._run(args) or 0)
    except (ValueError, OSError, MemoryError, OverflowError, ZeroDivisionError) as exc:
        print(f"trackenv {args.command}: error: {error_line(exc)}", file=sys.stderr)
        return 2
    except Terminated:
        print(f"trackenv {args.command}: terminated by SIGTERM", file=sys.stderr)
        return 128 + signal.SIGTERM


def error_line(exc: BaseException) -> str:
    """One line for ``exc``: an ``OSError`` as ``FILE: reason``; the limits the commands check
    up front make ``MemoryError`` / ``OverflowError`` / ``ZeroDivisionError`` a last resort."""
    if isinstance(exc, OSError) and exc.filename is not None and exc.strerror:
        text = f"{exc.filename}: {exc.strerror}"
    elif isinstance(exc, ValueError | OSError):
        text = str(exc)
    else:
        text = f"{type(exc).__name__}: {exc}"
    return " ".join(text.split()) or type(exc).__name__


if __name__ == "__main__":
    sys.exit(main())
