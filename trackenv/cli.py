"""The ``trackenv`` command line: one entry point, one module per sub-command.

Each module in :mod:`trackenv.commands` exposes ``HELP`` (one line), ``add_arguments(parser)``
and ``run(args) -> int``; only the module of the command being run is imported. Bad input
(:class:`~trackenv.data.v2v4real.DataFormatError` or a ``ValueError`` from validation) prints one
line to stderr and exits with status 2, no traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys

COMMANDS = {
    "track": "track detections (or a synthetic scenario) and write result files",
    "eval": "evaluate tracking results against labels (AMOTA, MOTA, ...)",
    "synth": "generate a synthetic cooperative-driving scenario",
    "plot": "draw one frame in bird's-eye view as a PNG",
    "sweep": "train one run per seed on Ray, evaluate each on the test split (mean, std)",
}


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The parser; the full arguments of ``command`` (all of them when None)."""
    parser = argparse.ArgumentParser(prog="trackenv", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    for name, help_text in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        if command is None or name == command:
            module = importlib.import_module(f"trackenv.commands.{name}")
            module.add_arguments(p)
            p.set_defaults(_run=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    command = next((a for a in argv if not a.startswith("-")), None)
    args = build_parser(command if command in COMMANDS else None).parse_args(argv)
    try:
        return int(args._run(args) or 0)
    except (ValueError, FileNotFoundError) as exc:
        print(f"trackenv {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
