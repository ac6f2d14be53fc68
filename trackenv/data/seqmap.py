"""The two meanings of a sequence map's last column, and which one a map uses.

A sequence map line is ``seq empty first N``. Two conventions are in use:

| convention | ``N`` means | frames | used by |
|---|---|---|---|
| ``inclusive`` | the last frame | ``first .. N`` | V2V4Real's maps, ``trackenv synth`` |
| ``count`` | the frame count | ``first .. first + N - 1`` | KITTI (``evaluate_tracking.seqmap``) |

(KITTI's maps all start at frame 0, where ``count`` is "``N`` is one past the last frame".)
:func:`read_seqmap_as` reads a map in either convention into
:class:`~trackenv.data.v2v4real.SeqMapEntry` values, whose ``last`` is always the last frame
that exists, so every reader downstream tracks, writes and evaluates exactly the frames the
sequence has.

``auto`` (:func:`detect_seqmap_last`) decides from the sequence files that come with the map
(detections, labels or tracks). The two conventions give one sequence the last frames ``N`` and
``first + N - 1``; a file line after the earlier of the two exists only under the other one (on
maps starting at frame 0: a line at frame ``N`` means ``inclusive``; every V2V4Real sequence has
detections and labels in its last frame). With no such line in any sequence the map is read in
the convention of the shorter range, ``count`` when a sequence starts at frame 0 (the longer one
would add a last frame that no file of any sequence mentions). Sequences that disagree are an
error. The commands print the convention used.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from trackenv.data.v2v4real import DataFormatError, SeqMapEntry, read_seqmap

__all__ = ["SEQMAP_LAST", "read_seqmap_as", "detect_seqmap_last", "resolve_seqmap"]

SEQMAP_LAST = ("auto", "inclusive", "count")


def read_seqmap_as(path, last: str) -> list[SeqMapEntry]:
    """Entries of the map at ``path`` read in convention ``last`` (``inclusive`` or ``count``);
    each entry's ``last`` is the last existing frame. A ``count`` of 0 is an error."""
    if last not in SEQMAP_LAST[1:]:
        raise ValueError(f"seqmap convention must be 'inclusive' or 'count' ({last!r})")
    entries = read_seqmap(path)
    if last == "inclusive":
        return entries
    out = []
    for lineno, entry in enumerate(entries, start=1):
        if entry.last < 1:
            raise DataFormatError(path, _line_of(path, lineno),
                                  f"field 4: a frame count must be >= 1 ({entry.last})")
        out.append(SeqMapEntry(entry.name, entry.first, entry.first + entry.last - 1))
    return out


def _line_of(path, index: int) -> int:
    """File line number of the ``index``-th (1-based) non-blank line of ``path``."""
    with open(path, encoding="utf-8") as fh:
        seen = 0
        for lineno, line in enumerate(fh, start=1):
            seen += bool(line.strip())
            if seen == index:
                return lineno
    return index


def _max_frame(path: Path) -> int:
    """The largest first field of a detection (comma separated) or tracking file; -1 if none."""
    top = -1
    with open(path, encoding="utf-8") as fh:
        for line in fh:
            head = line.replace(",", " ").split(maxsplit=1)
            if head and head[0].isdigit():
                top = max(top, int(head[0]))
    return top


def detect_seqmap_last(path, folders: Sequence) -> str:
    """The convention of the map at ``path`` that the sequence files ``FOLDER/NAME.txt`` of
    ``folders`` imply (see the module docstring); a map whose sequences disagree is an error."""
    votes: dict[str, str] = {}
    entries = read_seqmap(path)
    for entry in entries:
        ends = {"inclusive": entry.last, "count": entry.first + entry.last - 1}
        shorter = min(ends, key=ends.get)
        longer = "count" if shorter == "inclusive" else "inclusive"
        files = [Path(f) / f"{entry.name}.txt" for f in folders]
        top = max([_max_frame(f) for f in files if f.is_file()] + [-1])
        if ends[longer] != ends[shorter] and top > ends[shorter]:
            votes.setdefault(longer, f"sequence {entry.name} has a line at frame {top}")
    if len(votes) > 1:
        raise DataFormatError(path, None, "its sequences disagree on the last column: "
                              + " (inclusive) but ".join([votes["inclusive"], votes["count"]])
                              + " (count); pass --seqmap-last")
    if votes:
        return next(iter(votes))
    return "count" if any(e.first == 0 for e in entries) else "inclusive"


def resolve_seqmap(path, last: str, folders: Sequence) -> tuple[list[SeqMapEntry], str]:
    """``(entries, convention)``: the map read in ``last``, or with ``last="auto"`` in the
    convention :func:`detect_seqmap_last` finds in ``folders``."""
    if last not in SEQMAP_LAST:
        raise ValueError(f"--seqmap-last must be one of {SEQMAP_LAST} ({last!r})")
    if last == "auto":
        last = detect_seqmap_last(path, folders)
    return read_seqmap_as(path, last), last
