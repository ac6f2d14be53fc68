"""Per-frame receiver poses: KITTI oxts files and plain ``frame x y z yaw`` files.

One file per sequence, ``DIR/NNNN.txt``, in either format (told apart by the number of fields
of its first line):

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

Readers raise :class:`~trackenv.data.v2v4real.DataFormatError` naming the file, the line and
the value. :func:`load_pose_folder` returns the poses of exactly the frames of each sequence.
"""

from __future__ import annotations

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
    "load_pose_folder",
    "write_pose_file",
    "write_oxts",
]

PLAIN_FIELDS = 5
OXTS_FIELDS = 30
AXES = ("kitti", "v2v4real")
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
    east, north, up, yaw = mx - mx[0], my - my[0], v[:, 2] - v[0, 2], v[:, 5]
    if axes == "kitti":
        return np.stack([-north, -up, east, -yaw], axis=-1)
    return np.stack([east, up, north, yaw], axis=-1)


def _sequence_poses(path: Path, entry: SeqMapEntry, axes: str) -> np.ndarray:
    """Poses ``(num_frames, 4)`` of frames ``first..last`` from one file of either format."""
    if not path.is_file():
        raise DataFormatError(path, None, f"sequence {entry.name} of the sequence map has no"
                              " pose file")
    if _first_fields(path) == OXTS_FIELDS:
        poses = read_oxts(path, axes)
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
    ``folder/NAME.txt`` (plain or oxts); frames past the sequence's end are ignored."""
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
    p = np.asarray(poses, dtype=np.float64).reshape(-1, 4)
    if axes == "kitti":
        east, north, up, yaw = p[:, 2], -p[:, 0], -p[:, 1], -p[:, 3]
    else:
        east, north, up, yaw = p[:, 0], p[:, 2], p[:, 1], p[:, 3]
    scale = math.cos(_REF_LAT * math.pi / 180.0)
    my0 = scale * EARTH_RADIUS * math.log(math.tan((90.0 + _REF_LAT) * math.pi / 360.0))
    lat = np.arctan(np.exp((my0 + north - north[0]) / (scale * EARTH_RADIUS))) * 360.0 / math.pi
    lat -= 90.0
    lon = _REF_LON + (east - east[0]) * 180.0 / (math.pi * scale * EARTH_RADIUS)
    rest = " ".join(["0"] * (OXTS_FIELDS - 6))
    _write(path, [f"{a:.14f} {o:.14f} {u:.9f} 0 0 {y:.12f} {rest}"
                  for a, o, u, y in zip(lat, lon, up - up[0], yaw, strict=True)])
