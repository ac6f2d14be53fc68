"""Output folders that are always one whole run, or refused.

:func:`check_out` refuses, before any work, an output folder that is empty (``''``), is,
contains or lies inside one of the input folders, is a file, or already holds files that the
command does not write (someone else's data). :func:`atomic_folder` gives the command a fresh
temporary folder beside the output; when the command finishes it is renamed into place (the
previous run is removed after the swap), so an interrupted run leaves the previous folder as it
was and two concurrent runs never mix: swaps are serialised by a lock on the parent folder and
each leaves one whole run (the last to finish wins)::

    out = check_out(args.out, inputs, owns=is_track_file)
    with atomic_folder(out) as tmp:
        write_everything(tmp)
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import shutil
import tempfile
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path

__all__ = ["check_out", "atomic_folder", "is_track_file", "is_synth_entry", "SYNTH_FOLDERS"]


def is_track_file(entry: Path) -> bool:
    """Whether ``entry`` of an existing ``--out`` is something ``trackenv track`` writes."""
    return entry.is_file() and entry.suffix in (".txt", ".npz")


SYNTH_FOLDERS = ("labels", "detections", "poses", "oxts")  # what trackenv synth writes


def is_synth_entry(entry: Path) -> bool:
    """Whether ``entry`` of an existing ``--out`` is something ``trackenv synth`` writes."""
    return entry.is_dir() and entry.name in SYNTH_FOLDERS


def check_out(out, inputs: Iterable = (), *, files: Iterable = (),
              owns: Callable[[Path], bool]) -> Path:
    """``out`` as a path, or ``ValueError`` naming the reason: ``''``, a file, the same folder
    as an input folder (``inputs``), inside one or holding one, holding an input file
    (``files``), or an existing folder with entries that ``owns`` does not recognise as the
    command's own."""
    if out is None or not str(out).strip():
        raise ValueError(f"--out must name a folder, got {out!r}")
    path = Path(out)
    target = path.resolve()
    for item in inputs:
        if item is None:
            continue
        inp = Path(item).resolve()
        if target == inp or target.is_relative_to(inp) or inp.is_relative_to(target):
            raise ValueError(f"--out {path} overlaps the input folder {item}: results are never"
                             " written into an input folder")
    for item in files:
        if Path(item).resolve().is_relative_to(target):
            raise ValueError(f"--out {path} holds the input file {item}")
    if path.exists() and not path.is_dir():
        raise ValueError(f"--out {path} exists and is not a folder")
    if path.is_dir():
        foreign = sorted(e.name for e in path.iterdir() if not owns(e))
        if foreign:
            raise ValueError(f"--out {path} holds files this command does not write ({foreign[0]}"
                             f"{', ...' if len(foreign) > 1 else ''}): choose a new or empty"
                             " folder")
    return path


@contextlib.contextmanager
def _locked(folder: Path) -> Iterator[None]:
    fd = os.open(folder, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # releases the lock


@contextlib.contextmanager
def atomic_folder(out) -> Iterator[Path]:
    """A fresh temporary folder beside ``out``, renamed to ``out`` when the block ends without
    an error (the previous ``out`` removed after the swap), removed when it raises."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.parent))
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o777 & ~umask)  # mkdtemp's 0700 would outlive the swap
    try:
        yield tmp
        with _locked(out.parent):
            old = None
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
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
