"""Per-frame receiver poses: plain ``frame x y z yaw`` files, KITTI oxts files, 4x4 pose matrices.

One file per sequence, ``DIR/NNNN.txt``, in one of these formats (told apart by the number of
fields of its first line), or ``DIR/NNNN.json``:

- **plain** (5 fields, space separated): ``frame x y z yaw``, the receiver's pose in a world
  frame, in the axes of the box files (``y`` vertical) with the yaw in the sense of the boxes'
  ``ry`` (:mod:`trackenv.geometry.ego_motion` defines both for ``--axes kitti`` and ``v2v4real``).
  One line per frame, any order; frames must be unique.
- **oxts** (30 fields): KITTI's GPS/IMU lines ``lat lon alt roll pitch yaw vn ve ...``, line
  ``i`` (0-based) is frame ``i``. Positions are KITTI devkit's Mercator projection (scale
  ``cos(lat_0)`` of the first line, earth radius 6378137 m) relative to the first line, heights
  ``alt``; the heading ``yaw`` (0 east, counter-clockwise, IMU axes x forward, y left, z up).
  Roll and pitch are dropped (the track bank moves in the ground plane). The IMU is mapped onto
  the box axes with the nominal axes: KITTI camera ``(x, y, z) = (-y_imu, -z_imu, x_imu)``,
  V2V4Real ``(x_imu, z_imu, y_imu)``; the small IMU-to-camera calibration rotation and lever arm
  are not applied (a 0.5 m lever arm under a 2 degree turn per frame is under 2 cm).
- **matrices** (16 or 12 fields): line ``i`` (0-based) is frame ``i``'s pose ``T`` (the
  receiver's IMU / ego frame, x forward, y left, z up, in a world frame with z up: what AB3DMOT's
  ``load_oxts`` gives for KITTI oxts and nuScenes ego poses), row-major, all 16 entries or the
  top 3 rows (12). ``T`` must be rigid: the rotation ``R`` orthonormal (``max |R^T R - I| <=``
  :data:`ORTHONORMAL_TOL`, ``det R > 0``), the bottom row ``0 0 0 1``. ``DIR/NNNN.json`` (when
  there is no ``NNNN.txt``): AB3DMOT's nuScenes ego poses, a JSON list of 4x4 matrices, item
  ``i`` frame ``i``. Position ``T[:3, 3]`` (east, north, up), heading ``atan2(R[1, 0], R[0,
  0])`` (unwrapped along the sequence); roll and pitch are dropped; mapped onto the box axes as
  the oxts IMU (nominal axes, no camera-to-ego calibration: nuScenes' front camera sits about
  1.5 m ahead of the ego origin, a 3 cm error under a 1 degree turn per frame).

Readers raise :class:`~trackenv.data.v2v4real.DataFormatError` naming the file, the line and
the value. :func:`load_pose_folder` returns the poses of exactly the frames of each sequence.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np

from trackenv.data.v2v4real import DataFormatError, SeqMapEntry, _lines, _parse_float, _parse_int

__all__ = [
    "OXTS_FIELDS",
    "AXES",
    "read_pose_file",
    "read_oxts",
    "read_pose_matrices",
    "load_pose_folder",
    "write_pose_file",
    "write_oxts",
    "write_pose_matrices",
]

PLAIN_FIELDS = 5
OXTS_FIELDS = 30
AXES = ("kitti", "v2v4real")
MATRIX_FIELDS = (16, 12)  # a 4x4 pose matrix, or its top 3 rows, row-major
ORTHONORMAL_TOL = 1e-4  # max |R^T R - I| of a pose matrix's rotation (6-decimal files pass)
_BOTTOM_TOL = 1e-9
EARTH_RADIUS = 6378137.0  # m, KITTI devkit's convertOxtsToPose
_REF_LAT, _REF_LON = 49.0, 8.4  # where write_oxts places frame 0 (Karlsruhe)


def _check_axes(axes: str) -> None:
    if axes not in AXES:
        raise ValueError(f"axes must be one of {AXES} ({axes!r})")


def _first_fields(path) -> int:
    for _, line in _lines(path):
        return len(line.split())
    raise DataFormatError(path, None, "pose file is empty")


def read_pose_file(path) -> tuple[np.ndarray, np.ndarray]:
    """A plain pose file: ``(frames (N,) int64, poses (N, 4) float64)`` in file order."""
    frames, poses, seen = [], [], {}
    for lineno, line in _lines(path):
        tokens = line.split()
        if len(tokens) != PLAIN_FIELDS:
            raise DataFormatError(path, lineno, f"expected {PLAIN_FIELDS} fields (frame x y z"
                                  f" yaw), got {len(tokens)}")
        frame = _parse_int(tokens[0], path, lineno, 0, minimum=0)
        if frame in seen:
            raise DataFormatError(path, lineno, f"duplicate frame {frame}, first on line"
                                  f" {seen[frame]}")
        seen[frame] = lineno
        frames.append(frame)
        poses.append([_parse_float(t, path, lineno, i + 1) for i, t in enumerate(tokens[1:])])
    return np.asarray(frames, dtype=np.int64), np.asarray(poses, dtype=np.float64).reshape(-1, 4)


def _oxts_values(path) -> np.ndarray:
    rows = []
    for lineno, line in _lines(path):
        tokens = line.split()
        if len(tokens) != OXTS_FIELDS:
            raise DataFormatError(path, lineno, f"expected {OXTS_FIELDS} oxts fields, got"
                                  f" {len(tokens)}")
        rows.append([_parse_float(t, path, lineno, i) for i, t in enumerate(tokens[:6])])
        if not -90.0 < rows[-1][0] < 90.0:
            raise DataFormatError(path, lineno, f"field 1: latitude out of (-90, 90)"
                                  f" ({tokens[0]!r})")
    return np.asarray(rows, dtype=np.float64).reshape(-1, 6)


def read_oxts(path, axes: str) -> np.ndarray:
    """A KITTI oxts file as poses ``(N, 4)`` in the box axes ``axes``, frame ``i`` on row ``i``."""
    _check_axes(axes)
    v = _oxts_values(path)
    if not len(v):
        raise DataFormatError(path, None, "oxts file is empty")
    scale = math.cos(v[0, 0] * math.pi / 180.0)
    # Mercator, as KITTI's devkit: mx = s r lon pi / 180, my = s r log(tan((90 + lat) pi / 360))
    mx = scale * EARTH_RADIUS * v[:, 1] * math.pi / 180.0
    my = scale * EARTH_RADIUS * np.log(np.tan((90.0 + v[:, 0]) * math.pi / 360.0))
    return _enu_to_axes(mx - mx[0], my - my[0], v[:, 2] - v[0, 2], v[:, 5], axes)


def _enu_to_axes(east, north, up, yaw, axes: str) -> np.ndarray:
    """Poses ``(N, 4)`` in the box axes from world positions (east, north, up) and headings
    (0 east, counter-clockwise) of an IMU with x forward, y left, z up (the nominal axes)."""
    if axes == "kitti":
        return np.stack([-north, -up, east, -yaw], axis=-1)
    return np.stack([east, up, north, yaw], axis=-1)


def _axes_to_enu(poses: np.ndarray, axes: str):
    """``(east, north, up, yaw)`` of poses ``(N, 4)`` in the box axes (the inverse)."""
    if axes == "kitti":
        return poses[:, 2], -poses[:, 0], -poses[:, 1], -poses[:, 3]
    return poses[:, 0], poses[:, 2], poses[:, 1], poses[:, 3]


def _check_rigid(path, where: int | None, matrix: np.ndarray, label: str = "") -> None:
    """Raise unless ``matrix (4, 4)`` is a rigid motion (``label``: where it is, for JSON)."""
    rot = matrix[:3, :3]
    err = float(np.abs(rot.T @ rot - np.eye(3)).max())
    if err > ORTHONORMAL_TOL:
        raise DataFormatError(path, where, f"{label}rotation not orthonormal (max |R^T R - I| ="
                              f" {err:.3g} > {ORTHONORMAL_TOL:g}) ({rot.tolist()})")
    if np.linalg.det(rot) <= 0:
        raise DataFormatError(path, where, f"{label}rotation is a reflection (det"
                              f" {np.linalg.det(rot):.3g}) ({rot.tolist()})")
    if np.abs(matrix[3] - [0.0, 0.0, 0.0, 1.0]).max() > _BOTTOM_TOL:
        raise DataFormatError(path, where, f"{label}bottom row must be 0 0 0 1"
                              f" ({matrix[3].tolist()})")


def _matrix_poses(matrices: np.ndarray, axes: str) -> np.ndarray:
    """Poses ``(N, 4)`` in the box axes of rigid pose matrices ``(N, 4, 4)``."""
    yaw = np.unwrap(np.arctan2(matrices[:, 1, 0], matrices[:, 0, 0]))  # no 2 pi jumps
    t = matrices[:, :3, 3]
    return _enu_to_axes(t[:, 0], t[:, 1], t[:, 2], yaw, axes)


def read_pose_matrices(path, axes: str) -> np.ndarray:
    """A file of pose matrices (16 or 12 numbers a line, every line alike) as poses ``(N, 4)``
    in the box axes ``axes``, frame ``i`` on row ``i``; ``NAME.json``: AB3DMOT's list of 4x4
    matrices."""
    _check_axes(axes)
    path = Path(path)
    if path.suffix == ".json":
        return _matrix_poses(_json_matrices(path), axes)
    matrices, first = [], None
    for lineno, line in _lines(path):
        tokens = line.split()
        first = first or (lineno, len(tokens))
        if len(tokens) != first[1] or len(tokens) not in MATRIX_FIELDS:
            raise DataFormatError(path, lineno, f"{len(tokens)} fields, but a pose matrix line has"
                                  f" 16 or 12 (line {first[0]}: {first[1]})")
        m = np.eye(4)
        m.flat[:len(tokens)] = [_parse_float(t, path, lineno, i) for i, t in enumerate(tokens)]
        _check_rigid(path, lineno, m)
        matrices.append(m)
    if not matrices:
        raise DataFormatError(path, None, "pose file is empty")
    return _matrix_poses(np.stack(matrices), axes)


def _json_matrices(path: Path) -> np.ndarray:
    """The 4x4 matrices ``(N, 4, 4)`` of a JSON pose list, each checked (errors name the item)."""
    try:
        items = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DataFormatError(path, None, f"not a JSON list of 4x4 pose matrices ({exc})") from None
    if not isinstance(items, list) or not items:
        raise DataFormatError(path, None, "not a non-empty JSON list of 4x4 pose matrices")
    out = []
    for i, item in enumerate(items):
        try:
            m = np.asarray(item, dtype=np.float64)
        except (TypeError, ValueError):
            m = np.zeros(0)
        if m.shape != (4, 4) or not np.isfinite(m).all():
            raise DataFormatError(path, None, f"matrix {i} (frame {i}) is not a finite 4x4 matrix"
                                  f" ({str(item)[:80]})")
        _check_rigid(path, None, m, f"matrix {i} (frame {i}): ")
        out.append(m)
    return np.stack(out)


def _sequence_poses(path: Path, entry: SeqMapEntry, axes: str) -> np.ndarray:
    """Poses ``(num_frames, 4)`` of frames ``first..last`` from one file of any format."""
    if not path.is_file() and path.with_suffix(".json").is_file():
        path = path.with_suffix(".json")
    if not path.is_file():
        raise DataFormatError(path, None, f"sequence {entry.name} of the sequence map has no"
                              " pose file (NAME.txt or NAME.json)")
    fields = None if path.suffix == ".json" else _first_fields(path)
    if fields == OXTS_FIELDS or fields is None or fields in MATRIX_FIELDS:  # line i: frame i
        poses = read_oxts(path, axes) if fields == OXTS_FIELDS else read_pose_matrices(path, axes)
        frames = np.arange(len(poses))
    else:
        frames, poses = read_pose_file(path)
    want = np.arange(entry.first, entry.last + 1)
    index = {int(f): i for i, f in enumerate(frames)}
    missing = [int(f) for f in want if int(f) not in index]
    if missing:
        raise DataFormatError(path, None, f"no pose for frame {missing[0]} of sequence"
                              f" {entry.name} (frames {entry.first}..{entry.last};"
                              f" {len(missing)} missing)")
    return poses[[index[int(f)] for f in want]]


def load_pose_folder(folder, seqmap: list[SeqMapEntry], axes: str) -> dict[str, np.ndarray]:
    """``{name: poses (num_frames, 4)}`` for every sequence of ``seqmap`` from
    ``folder/NAME.txt`` (plain, oxts or matrices) or ``folder/NAME.json``; frames past the
    sequence's end are ignored."""
    _check_axes(axes)
    return {e.name: _sequence_poses(Path(folder) / f"{e.name}.txt", e, axes) for e in seqmap}


def _write(path, lines: list[str]) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text("".join(line + "\n" for line in lines), encoding="utf-8")
    os.replace(tmp, path)


def write_pose_file(path, frames, poses) -> None:
    """Write a plain pose file, ``frame x y z yaw`` with 9 decimals."""
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 4)
    _write(path, [f"{int(f)} " + " ".join(f"{v:.9f}" for v in p)
                  for f, p in zip(frames, poses, strict=True)])


def write_oxts(path, poses, axes: str) -> None:
    """Write poses ``(T, 4)`` (box axes ``axes``) as a KITTI oxts file, frame 0 at latitude 49,
    longitude 8.4 (the inverse of :func:`read_oxts`: it reads back the same poses relative to
    frame 0's position); roll, pitch, velocities and the status fields are 0."""
    _check_axes(axes)
    east, north, up, yaw = _axes_to_enu(np.asarray(poses, dtype=np.float64).reshape(-1, 4), axes)
    scale = math.cos(_REF_LAT * math.pi / 180.0)
    my0 = scale * EARTH_RADIUS * math.log(math.tan((90.0 + _REF_LAT) * math.pi / 360.0))
    lat = np.arctan(np.exp((my0 + north - north[0]) / (scale * EARTH_RADIUS))) * 360.0 / math.pi
    lat -= 90.0
    lon = _REF_LON + (east - east[0]) * 180.0 / (math.pi * scale * EARTH_RADIUS)
    rest = " ".join(["0"] * (OXTS_FIELDS - 6))
    _write(path, [f"{a:.14f} {o:.14f} {u:.9f} 0 0 {y:.12f} {rest}"
                  for a, o, u, y in zip(lat, lon, up - up[0], yaw, strict=True)])


def write_pose_matrices(path, poses, axes: str, *, fields: int = 16) -> None:
    """Write poses ``(T, 4)`` (box axes ``axes``) as pose matrices, one a line (``fields`` 16
    or 12, 12 decimals; ``.json``: a JSON list of 4x4 matrices): the inverse of
    :func:`read_pose_matrices` (a rotation about z by the heading, no roll or pitch)."""
    _check_axes(axes)
    if fields not in MATRIX_FIELDS:
        raise ValueError(f"fields must be one of {MATRIX_FIELDS} ({fields!r})")
    east, north, up, yaw = _axes_to_enu(np.asarray(poses, dtype=np.float64).reshape(-1, 4), axes)
    m = np.zeros((len(yaw), 4, 4))
    c, s = np.cos(yaw), np.sin(yaw)
    m[:, 0, 0], m[:, 0, 1], m[:, 1, 0], m[:, 1, 1] = c, -s, s, c  # Rz(yaw)
    m[:, 2, 2] = m[:, 3, 3] = 1.0
    m[:, 0, 3], m[:, 1, 3], m[:, 2, 3] = east, north, up
    if Path(path).suffix == ".json":
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        Path(path).write_text(json.dumps(m.tolist()), encoding="utf-8")
        return
    _write(path, [" ".join(f"{v:.12f}" for v in row.flat[:fields]) for row in m])
