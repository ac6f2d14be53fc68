"""The ``trackenv`` command line: one entry point, one module per sub-command.

Each module in :mod:`trackenv.commands` exposes ``HELP`` (one line), ``add_arguments(parser)``
and ``run(args) -> int``. Bad input (:class:`~trackenv.data.v2v4real.DataFormatError` or a
``ValueError`` from validation) prints one line to stderr and exits with status 2, no traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys

COMMANDS = ("track", "eval", "synth", "plot")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="trackenv", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    for name in COMMANDS:
        module = importlib.import_module(f"trackenv.commands.{name}")
        p = sub.add_parser(name, help=module.HELP, description=module.HELP)
        module.add_arguments(p)
        p.set_defaults(_run=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args._run(args) or 0)
    except (ValueError, FileNotFoundError) as exc:
        print(f"trackenv {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
