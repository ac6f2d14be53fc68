"""Output folders that are always one whole run of their command, or refused.

:func:`check_out` refuses, before any work, an output folder that is empty (``''``), is, contains
or lies inside one of the input folders, holds an input file, is a file, or is not the command's
own: a folder is replaced only when it is empty or holds that command's manifest and nothing but
the files listed there (:mod:`trackenv.commands.run_manifest`). :func:`atomic_folder` gives the
command a fresh temporary folder beside the output; when the command finishes, the manifest of
what it wrote is added and the folder is renamed into place (the previous run is removed after the
swap, and only if it is still the command's own), so an interrupted run leaves the previous
folder as it was and two concurrent runs never mix: swaps are serialised by a lock on the parent
folder and each leaves one whole run (the last to finish wins)::

    out = check_out(args.out, inputs, command="track")
    with atomic_folder(out, command="track") as tmp:
        write_everything(tmp)

Interruptions: Ctrl-C (``KeyboardInterrupt``) and, under :func:`sigterm_raises` (the CLI),
SIGTERM (:class:`Terminated`) remove the temporary folder on the way out; both are deferred
while the folders are swapped. A run killed outright (``kill -9``) leaves ``.OUT.tmp-XXXX``
beside ``OUT``: it holds a marker file that its run keeps locked (``flock``) while it lives, and
the next run into ``OUT`` removes every such folder whose marker nobody holds, and every
``.OUT.old-XXXX`` holding only a previous run of the same command (put back as ``OUT`` if the
kill came between the two renames of the swap and ``OUT`` is missing).
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import shutil
import signal
import tempfile
import threading
from collections.abc import Iterable, Iterator
from pathlib import Path

from trackenv.commands.run_manifest import foreign_entry, write_manifest

__all__ = ["check_out", "atomic_folder", "check_file_out", "Terminated", "sigterm_raises"]

PARTIAL_MARKER = ".trackenv-partial"  # inside a temporary folder while its run writes it
REFUSAL_ADVICE = "choose a new or empty folder"


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread by :func:`sigterm_raises` (handled as Ctrl-C is)."""


@contextlib.contextmanager
def sigterm_raises() -> Iterator[None]:
    """SIGTERM raises :class:`Terminated` in the main thread inside the block (elsewhere the
    block runs unchanged); the previous handler is restored afterwards."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        raise Terminated(f"signal {signum}")

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, signal.SIG_DFL if previous is None else previous)


def _overlap_error(flag: str, path: Path, inputs: Iterable, files: Iterable) -> str | None:
    """Why ``path`` (the target of ``flag``) may not be written: it is, lies inside or holds an
    input folder, or is or holds an input file; None when it may."""
    target = path.resolve()
    for item in inputs:
        if item is None:
            continue
        inp = Path(item).resolve()
        if target == inp or target.is_relative_to(inp) or inp.is_relative_to(target):
            return (f"{flag} {path} overlaps the input folder {item}: results are never written"
                    " into an input folder")
    for item in files:
        if item is not None and Path(item).resolve().is_relative_to(target):
            return f"{flag} {path} is or holds the input file {item}"
    return None


def check_out(out, inputs: Iterable = (), *, files: Iterable = (), command: str) -> Path:
    """``out`` as a path, or ``ValueError`` naming the reason: ``''``, a file, the same folder
    as an input folder (``inputs``), inside one or holding one, holding an input file
    (``files``), or an existing folder that is not ``command``'s own (its first foreign entry
    named; :func:`trackenv.commands.run_manifest.foreign_entry`)."""
    if out is None or not str(out).strip():
        raise ValueError(f"--out must name a folder, got {out!r}")
    path = Path(out)
    problem = _overlap_error("--out", path, inputs, files)
    if problem is not None:
        raise ValueError(problem)
    if path.exists() and not path.is_dir():
        raise ValueError(f"--out {path} exists and is not a folder: {REFUSAL_ADVICE}")
    _refuse_foreign(path, command)
    return path


def check_file_out(flag: str, path, inputs: Iterable = (), files: Iterable = ()) -> Path:
    """``path`` (a file the command writes, named by ``flag``) as a path, or ``ValueError`` if it
    is, or lies inside, an input folder (``inputs``) or is an input file (``files``)."""
    path = Path(path)
    problem = _overlap_error(flag, path, inputs, files)
    if problem is not None:
        raise ValueError(problem)
    return path


def _refuse_foreign(path: Path, command: str) -> None:
    foreign = foreign_entry(path, command)
    if foreign is not None:
        raise ValueError(f"--out {path} is not a folder trackenv {command} wrote: it holds"
                         f" {foreign}; nothing in it is replaced: {REFUSAL_ADVICE}")


@contextlib.contextmanager
def _locked(folder: Path) -> Iterator[None]:
    fd = os.open(folder, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # releases the lock


@contextlib.contextmanager
def _signals_deferred() -> Iterator[None]:
    """Ctrl-C and SIGTERM arriving in the block take effect when it ends (main thread only;
    Python runs signal handlers in the main thread alone)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    pending: list[int] = []
    previous = {s: signal.signal(s, lambda n, _: pending.append(n))
                for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, signal.SIG_DFL if handler is None else handler)
        if pending:
            signal.raise_signal(pending[0])


def _hold_marker(tmp: Path) -> int:
    """Create ``tmp``'s partial-run marker and lock it for as long as the descriptor is open."""
    fd = os.open(tmp / PARTIAL_MARKER, os.O_RDWR | os.O_CREAT, 0o600)
    fcntl.flock(fd, fcntl.LOCK_EX)
    return fd


def _is_stale_partial(folder: Path) -> bool:
    """Whether ``folder`` is a temporary folder of a run that no longer lives: its marker exists
    and nobody holds its lock."""
    try:
        fd = os.open(folder / PARTIAL_MARKER, os.O_RDONLY | os.O_NOFOLLOW)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        return True
    except OSError:
        return False
    finally:
        os.close(fd)


def _remove_stale(out: Path, command: str | None) -> None:
    """Remove the temporary folders of killed runs into ``out`` (and the previous runs of
    ``command`` they had moved aside; module docstring); call with the parent folder locked."""
    beside = [p for p in out.parent.iterdir() if p.is_dir() and not p.is_symlink()]
    for entry in beside:  # no glob: the name may hold glob characters
        if entry.name.startswith(f".{out.name}.tmp-") and _is_stale_partial(entry):
            shutil.rmtree(entry, ignore_errors=True)
    for entry in beside if command is not None else ():
        if not entry.name.startswith(f".{out.name}.old-"):
            continue
        try:
            inside = list(entry.iterdir())
        except FileNotFoundError:  # a live run removing its own, outside the lock
            continue
        if not inside:
            with contextlib.suppress(OSError):
                entry.rmdir()
        elif [p.name for p in inside] == [out.name] and foreign_entry(inside[0], command) is None:
            if not out.exists():  # killed inside the swap: the previous run goes back
                os.replace(inside[0], out)
                entry.rmdir()
            else:
                shutil.rmtree(entry, ignore_errors=True)


def _swap(tmp: Path, out: Path, command: str | None) -> Path | None:
    """Rename ``tmp`` to ``out`` under the parent's lock, the previous ``out`` (checked again to
    be ``command``'s own) moved into a folder that is returned for removal."""
    with _locked(out.parent):
        if command is not None:
            _refuse_foreign(out, command)  # it may have changed while this run worked
        old = None
        os.unlink(tmp / PARTIAL_MARKER)  # the last moment a killed run's folder is recognised
        if out.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-", dir=out.parent))
            os.replace(out, old / out.name)
        try:
            os.replace(tmp, out)
        except OSError:
            if old is not None:  # put the previous run back
                os.replace(old / out.name, out)
                old.rmdir()
            raise
    return old


@contextlib.contextmanager
def atomic_folder(out, *, command: str | None = None) -> Iterator[Path]:
    """A fresh temporary folder beside ``out``, renamed to ``out`` with ``command``'s manifest
    when the block ends without an error (the previous ``out``, checked to be ``command``'s own,
    removed after the swap), removed when it raises (module docstring). ``command`` None: no
    manifest and no check, the caller owns ``out`` (the commands always name themselves)."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = marker = old = None
    try:
        with _locked(out.parent):
            _remove_stale(out, command)
            tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.parent))
            marker = _hold_marker(tmp)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o777 & ~umask)  # mkdtemp's 0700 would outlive the swap
        yield tmp
        if command is not None:
            write_manifest(tmp, command, exclude=[PARTIAL_MARKER])
        with _signals_deferred():  # a signal takes effect once old is known (and removed)
            old = _swap(tmp, out, command)
    finally:
        for folder in (tmp, old):
            if folder is not None and folder.exists():
                shutil.rmtree(folder, ignore_errors=True)
        if marker is not None:
            os.close(marker)
