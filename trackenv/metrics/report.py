"""Presentation of evaluation results: the papers' table (percentages) and JSON (fractions).

The JSON of ``trackenv eval --json`` (:func:`eval_json`) starts with ``"format":
"trackenv.eval/1"`` (:data:`JSON_FORMAT`), by which eval recognises a file it wrote and may
replace; :func:`write_json` writes it atomically (a temporary file in the same folder, fsync,
``os.replace``): a failed write (a full disk) leaves the previous file as it was."""

from __future__ import annotations

import json
import math
import numbers
import os
import tempfile
from collections.abc import Mapping
from pathlib import Path

__all__ = ["TABLE_COLUMNS", "NUSC_COLUMNS", "JSON_FORMAT", "format_table", "format_nuscenes_table",
           "to_json", "eval_json", "write_json"]

JSON_FORMAT = "trackenv.eval/1"
"""the ``format`` field of :func:`eval_json`"""

# (metric key, is a fraction shown as a percentage)
TABLE_COLUMNS = (
    ("AMOTA", True), ("AMOTP", True), ("sAMOTA", True), ("MOTA", True), ("MOTP", True),
    ("IDS", False), ("FRAG", False), ("MT", True), ("ML", True), ("FP", False), ("FN", False),
    ("IDF1", True), ("IDP", True), ("IDR", True), ("HOTA", True), ("DetA", True), ("AssA", True),
    ("LocA", True),
)
PERCENT = 100.0
# the nuScenes table: (metric key, how it is shown: % of a fraction, metres, seconds, per 100
# frames, a count)
NUSC_COLUMNS = (
    ("AMOTA", "%"), ("AMOTP", "m"), ("MOTAR", "%"), ("MOTA", "%"), ("MOTP", "m"), ("Recall", "%"),
    ("MT", "n"), ("ML", "n"), ("FAF", "faf"), ("TP", "n"), ("FP", "n"), ("FN", "n"),
    ("IDS", "n"), ("FRAG", "n"), ("TID", "s"), ("LGD", "s"), ("GT", "n"),
)


def _cell(value, percent: bool) -> str:
    if percent:
        return f"{PERCENT * value:.2f}" if math.isfinite(value) else "n/a"
    return f"{int(value)}"


def _layout(header: list[str], body: list[list[str]]) -> str:
    """Columns padded to their widest cell: the first left-aligned, the rest right-aligned."""
    widths = [max(len(r[i]) for r in [header] + body) for i in range(len(header))]
    lines = []
    for r in [header] + body:
        cells = [r[0].ljust(widths[0])] + [c.rjust(w) for c, w in zip(r[1:], widths[1:],
                                                                     strict=True)]
        lines.append("  ".join(cells).rstrip())
    return "\n".join(lines)


def format_table(result: Mapping) -> str:
    """A text table like the papers' (fractions as percentages, 2 decimals).

    ``result``: one result of :func:`~trackenv.metrics.evaluate` (one row, labelled by its
    protocol), or a mapping ``{row label: result}`` (one row each).
    """
    rows = {str(result.get("protocol", "")): result} if "AMOTA" in result else dict(result)
    labels = list(rows)
    header = [""] + [key for key, _ in TABLE_COLUMNS]
    body = [[label] + [_cell(rows[label][key], pct) for key, pct in TABLE_COLUMNS]
            for label in labels]
    return _layout(header, body)


def _nusc_cell(value, unit: str) -> str:
    value = float(value)
    if not math.isfinite(value):
        return "n/a"
    if unit == "%":
        return f"{PERCENT * value:.2f}"
    if unit == "n":  # a count (the mean row's GT may be fractional: a mean over classes)
        return f"{int(value)}" if value == int(value) else f"{value:.1f}"
    return f"{value:.1f}" if unit == "faf" else f"{value:.3f}" if unit == "m" else f"{value:.2f}"


def format_nuscenes_table(result: Mapping) -> str:
    """The nuScenes metrics (``result["nuscenes"]`` of :func:`~trackenv.metrics.evaluate`): a row
    per class and the mean over the classes, under a line giving the units."""
    period = result["settings"]["sample_period"]
    rows = {**result["classes"], "mean": result["mean"]}
    header = ["class"] + [key for key, _ in NUSC_COLUMNS]
    body = [[label] + [_nusc_cell(fields[key], unit) for key, unit in NUSC_COLUMNS]
            for label, fields in rows.items()]
    units = (f"nuScenes tracking metrics: AMOTA, MOTAR, MOTA, Recall in %; AMOTP, MOTP in m;"
             f" TID, LGD in s ({period:g} s a frame); FAF per 100 frames; mean: MT, ML, TP, FP,"
             f" FN, IDS, FRAG summed over the classes")
    return units + "\n" + _layout(header, body)


def _plain(value):
    """JSON-ready copy: numpy scalars to Python, non-finite floats to ``None``."""
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    if value is None or isinstance(value, str | bool):
        return value
    if isinstance(value, numbers.Integral):
        return int(value)
    number = float(value)
    return number if math.isfinite(number) else None


def to_json(result: Mapping) -> dict:
    """The result as plain JSON types (fractions, integer counts; ``-inf`` MOTA becomes null)."""
    return _plain(result)


def eval_json(result: Mapping) -> dict:
    """``{"format": JSON_FORMAT, **to_json(result)}``: what ``trackenv eval --json`` writes."""
    return {"format": JSON_FORMAT, **to_json(result)}


def write_json(path: str | os.PathLike, result: Mapping) -> None:
    """Write :func:`eval_json` of ``result`` to ``path`` (indented, keys in result order)
    atomically: a temporary file beside it, fsync, ``os.replace`` (module docstring)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    data = (json.dumps(eval_json(result), indent=2) + "\n").encode("utf-8")
    umask = os.umask(0)
    os.umask(umask)
    mode = path.stat().st_mode & 0o777 if path.is_file() else 0o666 & ~umask
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.tmp-", dir=path.parent)
    try:
        try:
            view = memoryview(data)
            while view:
                view = view[os.write(fd, view):]
            os.fchmod(fd, mode)
            os.fsync(fd)  # the bytes are on disk before the name points at them
        finally:
            os.close(fd)
        os.replace(tmp, path)
    except BaseException as exc:
        Path(tmp).unlink(missing_ok=True)
        if isinstance(exc, OSError) and exc.filename is None:  # name the file (ENOSPC, EIO)
            raise OSError(exc.errno, exc.strerror, str(path)) from None
        raise
