"""The manifest by which a command recognises its own result folder: ``OUT/trackenv-run.json``.

Every folder ``trackenv track`` or ``trackenv synth`` writes carries it::

    {"format": "trackenv.run/1", "command": "track", "version": "0.1.0",
     "files": {"0000.txt": {"size": 5120, "sha256": "9f86d0..."}, "car/0000.txt": ...}}

``files``: every file of the folder but the manifest, by its path relative to the folder (``/``
separated), with its size in bytes and its SHA-256. Nothing else (no time, no path) is in it, so
the same run writes the same bytes. A folder is a command's own (:func:`foreign_entry` is None)
when it is empty, or when it holds a manifest of that command and every other entry is a file
listed there with the listed size and SHA-256, or a folder of such files. A file added, changed
or linked since the run wrote the folder, a manifest of another command, or no manifest at all
makes the folder someone else's: nothing in it is ever replaced. Listed files that are missing
(deleted by the user) do not matter: what is there is still the run's.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Iterable
from pathlib import Path

__all__ = ["MANIFEST", "MANIFEST_FORMAT", "write_manifest", "foreign_entry"]

MANIFEST = "trackenv-run.json"
MANIFEST_FORMAT = "trackenv.run/1"
_MAX_MANIFEST_BYTES = 64 * 2**20  # a manifest lists files; anything bigger is not one
_CHUNK = 2**20


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        while chunk := fh.read(_CHUNK):
            digest.update(chunk)
    return digest.hexdigest()


def _entries(folder: Path, prefix: str = ""):
    """``(relative name, DirEntry)`` of everything under ``folder``, sorted, depth first; links
    are not followed."""
    with os.scandir(folder) as it:
        entries = sorted(it, key=lambda e: e.name)
    for entry in entries:
        name = prefix + entry.name
        yield name, entry
        if entry.is_dir(follow_symlinks=False):
            yield from _entries(Path(entry.path), name + "/")


def write_manifest(folder, command: str, *, exclude: Iterable[str] = ()) -> Path:
    """Write ``folder/trackenv-run.json`` listing every file of ``folder`` but those named in
    ``exclude`` (module docstring); ``command``: the command that wrote them (``track``,
    ``synth``)."""
    from trackenv import __version__

    folder = Path(folder)
    skip = {MANIFEST, *exclude}
    files = {name: {"size": entry.stat(follow_symlinks=False).st_size,
                    "sha256": _sha256(Path(entry.path))}
             for name, entry in _entries(folder)
             if entry.is_file(follow_symlinks=False) and name not in skip}
    payload = {"format": MANIFEST_FORMAT, "command": command, "version": __version__,
               "files": files}
    path = folder / MANIFEST
    path.write_text(json.dumps(payload, indent=1) + "\n", encoding="utf-8")
    return path


def _read_manifest(folder: Path, command: str) -> tuple[dict | None, str | None]:
    """``(files, None)`` of ``folder``'s manifest of ``command``, or ``(None, why not)``."""
    path = folder / MANIFEST
    if path.is_symlink() or not path.is_file():
        return None, f"no {MANIFEST} of trackenv {command}"
    if path.stat().st_size > _MAX_MANIFEST_BYTES:
        return None, f"{MANIFEST} is not a trackenv run manifest (too large)"
    try:
        payload = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        return None, f"{MANIFEST} is not a trackenv run manifest ({exc})"
    if not isinstance(payload, dict) or payload.get("format") != MANIFEST_FORMAT:
        return None, f"{MANIFEST} is not a trackenv run manifest (no format {MANIFEST_FORMAT!r})"
    if payload.get("command") != command:
        return None, (f"{MANIFEST} says trackenv {payload.get('command')!r} wrote it, not"
                      f" trackenv {command}")
    files = payload.get("files")
    if not isinstance(files, dict):
        return None, f"{MANIFEST} is not a trackenv run manifest (no files)"
    return files, None


def foreign_entry(folder, command: str) -> str | None:
    """None when ``folder`` is missing, empty or ``command``'s own (module docstring); else
    ``"NAME (why)"`` for the first file (relative paths, sorted) that is not the command's, or
    else the first such folder (``NAME/``)."""
    folder = Path(folder)
    if not folder.is_dir():
        return None
    entries = list(_entries(folder))
    if not entries:
        return None
    files, why = _read_manifest(folder, command)
    folders = [(n, e) for n, e in entries if e.is_dir(follow_symlinks=False)]
    others = [(n, e) for n, e in entries if n != MANIFEST and not e.is_dir(follow_symlinks=False)]
    if files is None:
        first = others[0][0] if others else f"{folders[0][0]}/" if folders else MANIFEST
        return f"{first} ({why})"
    for name, entry in others:  # files first: the user's file is named, not its folder
        listed = files.get(name)
        if not entry.is_file(follow_symlinks=False) or not isinstance(listed, dict):
            return f"{name} (not in {MANIFEST})"
        if (entry.stat(follow_symlinks=False).st_size != listed.get("size")
                or _sha256(Path(entry.path)) != listed.get("sha256")):
            return f"{name} (changed since trackenv {command} wrote it)"
    listed_folders = {n.rsplit("/", k)[0] for n in files for k in range(1, n.count("/") + 1)}
    for name, _ in folders:
        if name not in listed_folders:
            return f"{name}/ (not in {MANIFEST})"
    return None
