"""Sub-commands of the ``trackenv`` CLI (see :mod:`trackenv.cli`)."""

from __future__ import annotations

import functools
import sys

INTERRUPTED = 130  # exit status after Ctrl-C (128 + SIGINT), as a shell reports it


def exits_on_interrupt(command: str, left: str):
    """Decorate a command's ``run(args)``: Ctrl-C (``KeyboardInterrupt``) prints the one line
    ``trackenv COMMAND: interrupted (Ctrl-C); LEFT`` to stderr (``left``: what the interrupted
    run leaves behind) and returns :data:`INTERRUPTED`, no traceback."""

    def decorate(run):
        @functools.wraps(run)
        def wrapper(args):
            try:
                return run(args)
            except KeyboardInterrupt:
                print(f"trackenv {command}: interrupted (Ctrl-C); {left}", file=sys.stderr)
                return INTERRUPTED

        return wrapper

    return decorate
