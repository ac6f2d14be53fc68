"""Readers and writers of the V2V4Real / AB3DMOT / KITTI-tracking text files.

Three formats (``docs/tracker-spec.md`` and ``docs/evaluation-spec.md``, Inputs):

| file | separator | fields |
|---|---|---|
| detection | ``,`` | ``frame, type, x1, y1, x2, y2, score, h, w, l, x, y, z, ry, alpha`` (15) |
| label / result | space | ``frame id type trunc occ alpha x1 y1 x2 y2 h w l x y z ry [score]`` |
| sequence map | space | ``seq empty first_frame last_frame`` (4) |

Label lines have 17 fields, result lines 17 or 18 (the last is the score). Every reader
validates each line and raises :class:`DataFormatError` naming the file, the line number
(1-based) and the offending value. Nothing is silently dropped. Empty files are valid (a
sequence without detections). Boxes keep the file order ``(h, w, l, x, y, z, ry)``; the tracker
converts to its internal ``(x, y, z, ry, l, w, h)``.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = [
    "TYPE_NAMES",
    "DETECTION_TYPES",
    "DataFormatError",
    "DetectionTable",
    "TrackTable",
    "SeqMapEntry",
    "read_detections",
    "read_tracking",
    "read_seqmap",
    "write_tracking",
    "write_detections",
    "write_seqmap",
    "load_detection_folders",
    "load_label_folder",
]

N_DET_FIELDS = 15
N_TRK_FIELDS = 17  # labels; results may add a score (18)
MAX_FRAME = 1_000_000  # last frame a sequence map may name (refused past it, before any work)
MAX_ABS_POSITION = 1e4  # |x|, |y|, |z| of a detection (m)
MAX_SIZE = 1e3  # h, w, l of a detection (m)
MAX_ABS_YAW = 1e3  # |ry| of a detection (rad): far past any wrapping convention
# type id -> class name of each dataset convention: AB3DMOT's ``det_id2str``
# (``AB3DMOT_libs/utils.py``, ``get_subfolder_seq``); the results are written with these names
TYPE_NAMES = {
    "kitti": {1: "Pedestrian", 2: "Car", 3: "Cyclist"},
    "nuscenes": {1: "Pedestrian", 2: "Car", 3: "Bicycle", 4: "Motorcycle", 5: "Bus",
                 6: "Trailer", 7: "Truck"},
}
DETECTION_TYPES = TYPE_NAMES["kitti"]  # the default class table (KITTI, V2V4Real)


class DataFormatError(ValueError):
    """A malformed input file; the message is one line: ``file:line: problem (value)``."""

    def __init__(self, path: str | os.PathLike, line: int | None, message: str):
        where = f"{path}:{line}" if line is not None else f"{path}"
        super().__init__(f"{where}: {message}")
        self.path = str(path)
        self.line = line


@dataclass(frozen=True)
class SeqMapEntry:
    """One sequence of a sequence map: frames ``first..last`` (both included)."""

    name: str
    first: int
    last: int

    @property
    def num_frames(self) -> int:
        return self.last - self.first + 1


@dataclass(frozen=True)
class DetectionTable:
    """All detections of one sequence from one CAV, ``N`` rows in file order.

    Fields: ``frame (N,) int64``, ``type (N,) int64``, ``box2d (N, 4)``, ``score (N,)``,
    ``box3d (N, 7)`` in file order ``(h, w, l, x, y, z, ry)``, ``alpha (N,)`` (float64).
    """

    frame: np.ndarray
    type: np.ndarray
    box2d: np.ndarray
    score: np.ndarray
    box3d: np.ndarray
    alpha: np.ndarray

    def __len__(self) -> int:
        return int(self.frame.shape[0])

    def select(self, rows: np.ndarray) -> DetectionTable:
        """The rows ``rows`` (index or boolean array) as a new table."""
        return DetectionTable(*(getattr(self, f)[rows] for f in _DET_FIELDS))


_DET_FIELDS = ("frame", "type", "box2d", "score", "box3d", "alpha")


@dataclass(frozen=True)
class TrackTable:
    """A label file or a tracking-result file of one sequence, ``N`` rows in file order.

    Fields: ``frame (N,) int64``, ``track_id (N,) int64``, ``type (N,)`` str,
    ``truncation (N,)``, ``occlusion (N,)``, ``alpha (N,)``, ``box2d (N, 4)``,
    ``box3d (N, 7)`` in file order ``(h, w, l, x, y, z, ry)``, ``score (N,)`` (-1 where the file
    has no score column). Floats are float64.
    """

    frame: np.ndarray
    track_id: np.ndarray
    type: np.ndarray
    truncation: np.ndarray
    occlusion: np.ndarray
    alpha: np.ndarray
    box2d: np.ndarray
    box3d: np.ndarray
    score: np.ndarray

    def __len__(self) -> int:
        return int(self.frame.shape[0])


def _parse_float(token: str, path, lineno: int, column: int) -> float:
    try:
        value = float(token)
    except ValueError:
        raise DataFormatError(
            path, lineno, f"field {column + 1} is not a number ({token!r})"
        ) from None
    if not math.isfinite(value):
        raise DataFormatError(path, lineno, f"field {column + 1} is not finite ({token!r})")
    return value


def _parse_int(token: str, path, lineno: int, column: int, *, minimum: int | None = None) -> int:
    value = _parse_float(token, path, lineno, column)
    if value != int(value):
        raise DataFormatError(path, lineno, f"field {column + 1} is not an integer ({token!r})")
    if minimum is not None and value < minimum:
        raise DataFormatError(path, lineno, f"field {column + 1} is below {minimum} ({token!r})")
    return int(value)


def _lines(path):
    """Yield ``(lineno, stripped_line)`` for the non-blank lines of ``path``."""
    path = Path(path)
    if not path.is_file():
        raise DataFormatError(path, None, "file not found")
    with open(path, encoding="utf-8") as fh:
        for lineno, line in enumerate(fh, start=1):
            line = line.strip()
            if line:
                yield lineno, line


def read_detections(path, types=DETECTION_TYPES) -> DetectionTable:
    """Read one AB3DMOT detection file (comma separated, 15 fields a line).

    Besides the format (every field finite), each line must be physically plausible: type id
    in the class table ``types`` (``{id: name}``, :data:`TYPE_NAMES`; default KITTI's), sizes in
    ``(0, MAX_SIZE]``, ``|x|, |y|, |z| <= MAX_ABS_POSITION`` and ``|ry| <= MAX_ABS_YAW``. The
    score may be any finite number: detectors write probabilities or logits (AB3DMOT's KITTI
    PointRCNN files: -0.85 .. 16.3); it is kept as it is.
    """
    fast = _fast_numeric(path, ",", N_DET_FIELDS, int_columns=(0, 1))
    values, linenos = fast if fast is not None else _slow_detections(path)
    _check_positive_dims(path, values[:, 7:10], linenos)
    _check_types(path, values[:, 1], linenos, types)
    _check_plausible(path, values, linenos)
    return DetectionTable(
        frame=values[:, 0].astype(np.int64),
        type=values[:, 1].astype(np.int64),
        box2d=values[:, 2:6].copy(),
        score=values[:, 6].copy(),
        box3d=values[:, 7:14].copy(),
        alpha=values[:, 14].copy(),
    )


def _fast_numeric(path, sep: str | None, n_fields: int, *, int_columns=()):
    """All-numeric file parsed in bulk, or None if any line is off (the slow path then says where).

    Returns ``(values (N, n_fields) float64, line numbers)``.
    """
    linenos, tokens = [], []
    for lineno, line in _lines(path):
        linenos.append(lineno)
        tokens.append(line.split(sep))
    if any(len(t) != n_fields for t in tokens):
        return None
    try:
        values = np.array(tokens, dtype=np.float64).reshape(-1, n_fields)
    except ValueError:
        return None
    if not np.isfinite(values).all():
        return None
    ints = values[:, list(int_columns)]
    if (ints != np.round(ints)).any() or (values[:, 0] < 0).any():
        return None
    return values, linenos


def _slow_detections(path):
    """Line-by-line parse of a detection file that raises on the first bad line."""
    rows, linenos = [], []
    for lineno, line in _lines(path):
        linenos.append(lineno)
        tokens = [t.strip() for t in line.split(",")]
        if len(tokens) != N_DET_FIELDS:
            raise DataFormatError(
                path, lineno, f"expected {N_DET_FIELDS} comma-separated fields, got {len(tokens)}"
            )
        frame = _parse_int(tokens[0], path, lineno, 0, minimum=0)
        dtype = _parse_int(tokens[1], path, lineno, 1)
        rows.append([frame, dtype] + [_parse_float(t, path, lineno, i + 2) for i, t in
                                      enumerate(tokens[2:])])
    return np.asarray(rows, dtype=np.float64).reshape(-1, N_DET_FIELDS), linenos


def _check_positive_dims(path, hwl: np.ndarray, linenos: list[int]) -> None:
    bad = np.flatnonzero((hwl <= 0).any(axis=1))
    if bad.size:
        i = int(bad[0])
        raise DataFormatError(path, linenos[i], f"box size h, w, l must be > 0 ({hwl[i].tolist()})")


def _check_types(path, kind: np.ndarray, linenos: list[int], types) -> None:
    bad = np.flatnonzero(~np.isin(kind, list(types)))
    if bad.size:
        i = int(bad[0])
        table = ", ".join(f"{k} {v}" for k, v in types.items())
        raise DataFormatError(path, linenos[i], f"type id not in the class table ({table};"
                              f" trackenv track --dataset) ({kind[i]:g})")


_PLAUSIBLE = (  # (what, columns, bad(values) -> bool per row)
    (f"box size h, w, l above {MAX_SIZE:g} m", [7, 8, 9], lambda v: (v > MAX_SIZE).any(axis=1)),
    (f"|x|, |y| or |z| above {MAX_ABS_POSITION:g} m", [10, 11, 12],
     lambda v: (np.abs(v) > MAX_ABS_POSITION).any(axis=1)),
    (f"|ry| above {MAX_ABS_YAW:g} rad", [13], lambda v: np.abs(v[:, 0]) > MAX_ABS_YAW),
)


def _check_plausible(path, values: np.ndarray, linenos: list[int]) -> None:
    """Raise on the first detection line out of the plausible ranges (:data:`_PLAUSIBLE`)."""
    for what, columns, bad in _PLAUSIBLE:
        rows = np.flatnonzero(bad(values[:, columns]))
        if rows.size:
            i = int(rows[0])
            raise DataFormatError(path, linenos[i], f"{what} ({values[i, columns].tolist()})")


def read_tracking(path, *, allow_score: bool = True, check_duplicates: bool = True) -> TrackTable:
    """Read a KITTI-tracking label or result file (space separated, 17 or 18 fields a line).

    ``allow_score=False`` rejects 18-field lines (ground truth has no score). With
    ``check_duplicates`` a repeated ``(frame, track_id)`` with ``track_id >= 0`` is an error
    (KITTI's DontCare rows use id -1 and may repeat).
    """
    allowed = (N_TRK_FIELDS, N_TRK_FIELDS + 1) if allow_score else (N_TRK_FIELDS,)
    fast = _fast_tracking(path, allowed, check_duplicates=check_duplicates)
    if fast is not None:
        return fast
    frame, track_id, types, floats, score, linenos = [], [], [], [], [], []
    seen: dict[tuple[int, int], int] = {}
    first: tuple[int, int] | None = None  # (line, fields) of the first line
    for lineno, line in _lines(path):
        tokens = line.split()
        if len(tokens) not in allowed:
            want = " or ".join(str(n) for n in allowed)
            raise DataFormatError(path, lineno, f"expected {want} fields, got {len(tokens)}")
        first = first or (lineno, len(tokens))
        if len(tokens) != first[1]:
            raise DataFormatError(path, lineno, f"{len(tokens)} fields, but line {first[0]} has"
                                                f" {first[1]} (a score on some lines only)")
        f = _parse_int(tokens[0], path, lineno, 0, minimum=0)
        tid = _parse_int(tokens[1], path, lineno, 1, minimum=-1)
        if check_duplicates and tid >= 0:
            if (f, tid) in seen:
                raise DataFormatError(
                    path, lineno,
                    f"duplicate (frame, track_id) ({f}, {tid}), first on line {seen[(f, tid)]}",
                )
            seen[(f, tid)] = lineno
        frame.append(f)
        track_id.append(tid)
        types.append(tokens[2])
        floats.append([_parse_float(t, path, lineno, i + 3) for i, t in enumerate(tokens[3:17])])
        score.append(_parse_float(tokens[17], path, lineno, 17) if len(tokens) == 18 else -1.0)
        linenos.append(lineno)
    values = np.asarray(floats, dtype=np.float64).reshape(-1, 14)
    # KITTI's DontCare regions carry no 3D box (sizes -1 or -1000): only 2D boxes are checked
    sized = np.array([t.lower() != "dontcare" for t in types], dtype=bool)
    sized_lines = [n for n, k in zip(linenos, sized, strict=True) if k]
    _check_positive_dims(path, values[sized, 7:10], sized_lines)
    return TrackTable(
        frame=np.asarray(frame, dtype=np.int64),
        track_id=np.asarray(track_id, dtype=np.int64),
        type=np.asarray(types, dtype=object),
        truncation=values[:, 0].copy(),
        occlusion=values[:, 1].copy(),
        alpha=values[:, 2].copy(),
        box2d=values[:, 3:7].copy(),
        box3d=values[:, 7:14].copy(),
        score=np.asarray(score, dtype=np.float64),
    )


def _fast_tracking(path, allowed: tuple[int, ...], *, check_duplicates: bool):
    """A well-formed tracking file parsed in bulk, or None (the slow path then says where)."""
    tokens = [line.split() for _, line in _lines(path)]
    if not tokens:
        return None
    n = len(tokens[0])
    if n not in allowed or any(len(t) != n for t in tokens):
        return None
    try:
        numeric = np.array([t[:2] + t[3:] for t in tokens], dtype=np.float64)
    except ValueError:
        return None
    if not np.isfinite(numeric).all():
        return None
    ids = numeric[:, :2]
    if (ids != np.round(ids)).any() or (ids[:, 0] < 0).any() or (ids[:, 1] < -1).any():
        return None
    types = np.array([t[2] for t in tokens], dtype=object)
    sized = np.array([t.lower() != "dontcare" for t in types], dtype=bool)
    if (numeric[sized][:, 9:12] <= 0).any():
        return None
    frame, track_id = ids[:, 0].astype(np.int64), ids[:, 1].astype(np.int64)
    if check_duplicates:
        keyed = track_id >= 0
        keys = frame[keyed] * (int(track_id.max()) + 1) + track_id[keyed]
        if np.unique(keys).size != keys.size:
            return None
    values = numeric[:, 2:16]
    return TrackTable(
        frame=frame, track_id=track_id, type=types,
        truncation=values[:, 0].copy(), occlusion=values[:, 1].copy(), alpha=values[:, 2].copy(),
        box2d=values[:, 3:7].copy(), box3d=values[:, 7:14].copy(),
        score=numeric[:, 16].copy() if n == N_TRK_FIELDS + 1 else np.full(len(tokens), -1.0),
    )


def read_seqmap(path) -> list[SeqMapEntry]:
    """Read a sequence map: ``seq empty first last`` per line.

    A sequence name is a plain file stem (no ``/``, ``\\``, ``..``, drive or absolute path): it
    names ``NAME.txt`` inside the input and output folders and never leaves them. Frames past
    :data:`MAX_FRAME` are refused.
    """
    entries: list[SeqMapEntry] = []
    names: set[str] = set()
    for lineno, line in _lines(path):
        tokens = line.split()
        if len(tokens) != 4:
            raise DataFormatError(path, lineno, f"expected 4 fields, got {len(tokens)}")
        _check_sequence_name(path, lineno, tokens[0])
        first = _parse_int(tokens[2], path, lineno, 2, minimum=0)
        last = _parse_int(tokens[3], path, lineno, 3, minimum=0)
        if last > MAX_FRAME:
            raise DataFormatError(path, lineno, f"last frame {last} above the limit {MAX_FRAME}")
        if last < first:
            raise DataFormatError(path, lineno, f"last frame {last} before first frame {first}")
        if tokens[0] in names:
            raise DataFormatError(path, lineno, f"duplicate sequence ({tokens[0]!r})")
        names.add(tokens[0])
        entries.append(SeqMapEntry(tokens[0], first, last))
    if not entries:
        raise DataFormatError(path, None, "sequence map is empty")
    return entries


def _check_sequence_name(path, lineno: int, name: str) -> None:
    if (not name or name in (".", "..") or any(c in name for c in "/\\:")
            or name.startswith("~") or Path(name).is_absolute()):
        raise DataFormatError(path, lineno, f"sequence name {name!r} is not a plain file stem"
                                            " (no '/', '\\', ':', '..')")


def check_frames_in_range(path, frames: np.ndarray, entry: SeqMapEntry) -> None:
    """Raise if any frame of ``path`` lies outside ``entry``'s ``first..last``."""
    bad = np.flatnonzero((frames < entry.first) | (frames > entry.last))
    if bad.size:
        raise DataFormatError(
            path, None,
            f"frame {int(frames[bad[0]])} outside the sequence map's {entry.first}..{entry.last}"
            f" for sequence {entry.name}",
        )


def _sequence_file(folder, name: str) -> Path:
    path = Path(folder) / f"{name}.txt"
    if not path.is_file():
        raise DataFormatError(path, None, f"sequence {name} of the sequence map has no file")
    return path


def load_detection_folders(folders, seqmap: list[SeqMapEntry], types=DETECTION_TYPES
                           ) -> dict[str, list[DetectionTable]]:
    """Detections of every sequence of ``seqmap`` for each CAV folder, in the given order
    (``types``: the class table, :func:`read_detections`).

    Returns ``{seq_name: [table_cav0, table_cav1, ...]}``. A missing sequence file is an error.
    """
    out: dict[str, list[DetectionTable]] = {}
    for entry in seqmap:
        tables = []
        for folder in folders:
            path = _sequence_file(folder, entry.name)
            table = read_detections(path, types)
            check_frames_in_range(path, table.frame, entry)
            tables.append(table)
        out[entry.name] = tables
    return out


def load_label_folder(folder, seqmap: list[SeqMapEntry]) -> dict[str, TrackTable]:
    """Ground truth of every sequence of ``seqmap`` (``{seq_name: table}``)."""
    out: dict[str, TrackTable] = {}
    for entry in seqmap:
        path = _sequence_file(folder, entry.name)
        table = read_tracking(path, allow_score=False)
        check_frames_in_range(path, table.frame, entry)
        out[entry.name] = table
    return out


def write_tracking(path, table: TrackTable, *, with_score: bool = True) -> None:
    """Write a tracking-result (or label) file in the evaluation's format, 6 decimals.

    Written to a temporary file first and renamed, so a reader never sees half a file.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # columns as Python lists first: formatting Python numbers is several times faster than
    # formatting numpy scalars, with the same text
    ints = [np.asarray(c).astype(np.int64).tolist()
            for c in (table.frame, table.track_id, table.truncation, table.occlusion)]
    floats = [table.alpha.tolist(), *np.asarray(table.box2d).T.tolist(),
              *np.asarray(table.box3d).T.tolist()]
    if with_score:
        floats.append(table.score.tolist())
    line = "{} {} {} {} {} " + " ".join(["{:f}"] * len(floats))
    lines = [line.format(f, t, str(k), tr, oc, *v) for f, t, k, tr, oc, *v in zip(
        ints[0], ints[1], table.type.tolist(), ints[2], ints[3], *floats, strict=True)]
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text("".join(line + "\n" for line in lines), encoding="utf-8")
    os.replace(tmp, path)


def write_detections(path, table: DetectionTable) -> None:
    """Write an AB3DMOT detection file (comma separated)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    lines = []
    for i in range(len(table)):
        fields = [f"{int(table.frame[i])}", f"{int(table.type[i])}"]
        fields += [f"{v:.6f}" for v in table.box2d[i]]
        fields.append(f"{table.score[i]:.6f}")
        fields += [f"{v:.6f}" for v in table.box3d[i]]
        fields.append(f"{table.alpha[i]:.6f}")
        lines.append(",".join(fields))
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text("".join(line + "\n" for line in lines), encoding="utf-8")
    os.replace(tmp, path)


def write_seqmap(path, entries: list[SeqMapEntry]) -> None:
    """Write a sequence map in the V2V4Real layout (``NNNN empty 000000 LAST``)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    text = "".join(f"{e.name} empty {e.first:06d} {e.last:06d}\n" for e in entries)
    path.write_text(text, encoding="utf-8")
