"""The notice of numba compilation: trackenv's kernels are compiled on their first call and cached
on disk (``cache=True``; ``NUMBA_CACHE_DIR``, else the package's ``__pycache__``), so the first
run after an install or an update spends tens of seconds compiling before its first frame.
:func:`announce_compilation` says so on stderr, once, the moment numba starts compiling one of
trackenv's functions (numba's ``"numba:compile"`` event, which fires on a cache miss only: a warm
cache loads the kernels silently, and no message appears)."""

from __future__ import annotations

import sys
from collections.abc import Iterator
from contextlib import contextmanager

from numba.core import event

__all__ = ["NOTICE", "announce_compilation"]

NOTICE = ("{prog}: compiling trackenv's numba kernels (the first run after an install or an "
          "update; this can take a minute, and the timings of this run include it; later runs "
          "load them from the cache)")


class _Notice(event.Listener):
    """Prints :data:`NOTICE` at the start of the first compilation of a trackenv function."""

    def __init__(self, prog: str, stream):
        self.prog, self.stream, self.said = prog, stream, False

    def on_start(self, ev: event.Event) -> None:
        dispatcher = (ev.data or {}).get("dispatcher")
        module = getattr(getattr(dispatcher, "py_func", None), "__module__", "") or ""
        if not self.said and module.split(".")[0] == "trackenv":
            print(NOTICE.format(prog=self.prog), file=self.stream or sys.stderr, flush=True)
            self.said = True

    def on_end(self, ev: event.Event) -> None:
        pass


@contextmanager
def announce_compilation(prog: str, *, stream=None) -> Iterator[_Notice]:
    """Within the block, the first compilation of a trackenv kernel prints :data:`NOTICE` (with
    ``prog``) to ``stream`` (default: ``sys.stderr`` at the time); ``.said`` tells whether it
    did."""
    notice = _Notice(prog, stream)
    with event.install_listener("numba:compile", notice):
        yield notice
