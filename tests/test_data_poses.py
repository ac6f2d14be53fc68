"""Receiver pose files: plain, KITTI oxts and 4x4 pose-matrix readers (text, AB3DMOT's nuScenes
JSON), their errors, the writers' round trip, and the poses ``trackenv synth`` writes."""

from __future__ import annotations

import json

import numpy as np
import pytest

from trackenv.data.poses import (
    load_pose_folder,
    read_oxts,
    read_pose_file,
    read_pose_matrices,
    write_oxts,
    write_pose_file,
    write_pose_matrices,
)
from trackenv.data.synthetic import SynthConfig, generate, write_scenario
from trackenv.data.v2v4real import DataFormatError, SeqMapEntry


def test_plain_file_reads_any_order_and_names_bad_lines(tmp_path):
    path = tmp_path / "0000.txt"
    path.write_text("1 1.0 0.0 2.0 0.1\n0 0.5 0.0 1.0 0.0\n\n2 1.5 0.0 3.0 0.2\n")
    frames, poses = read_pose_file(path)
    assert frames.tolist() == [1, 0, 2] and poses.shape == (3, 4)
    entry = SeqMapEntry("0000", 0, 2)
    np.testing.assert_array_equal(load_pose_folder(tmp_path, [entry], "kitti")["0000"],
                                  poses[[1, 0, 2]])
    for text, where, what in [("0 1 2 3\n", ":1:", "expected 5 fields"),
                              ("0 1 2 3 4\n0 1 2 3 4\n", ":2:", "duplicate frame 0"),
                              ("0 1 2 north 4\n", ":1:", "'north'"),
                              ("0 1 2 3 nan\n", ":1:", "not finite")]:
        path.write_text(text)
        with pytest.raises(DataFormatError, match=rf"0000.txt{where}.*{what}"):
            read_pose_file(path)
    path.write_text("0 0 0 0 0\n2 0 0 0 0\n")
    with pytest.raises(DataFormatError, match="no pose for frame 1 of sequence 0000"):
        load_pose_folder(tmp_path, [entry], "kitti")
    with pytest.raises(DataFormatError, match="0001.txt: sequence 0001 .* no pose file"):
        load_pose_folder(tmp_path, [SeqMapEntry("0001", 0, 2)], "kitti")


@pytest.mark.parametrize("axes", ["kitti", "v2v4real"])
def test_oxts_round_trip_and_kitti_axes(tmp_path, axes):
    rng = np.random.default_rng(1)
    poses = np.column_stack([np.cumsum(rng.normal(0, 3, 20)), rng.normal(0, 0.5, 20),
                             np.cumsum(rng.normal(0, 3, 20)), rng.uniform(-3, 3, 20)])
    poses -= np.r_[poses[0, :3], 0.0]  # read_oxts gives positions relative to frame 0
    path = tmp_path / "0000.txt"
    write_oxts(path, poses, axes)
    assert all(len(line.split()) == 30 for line in path.read_text().splitlines())
    np.testing.assert_allclose(read_oxts(path, axes), poses, atol=1e-6)
    loaded = load_pose_folder(tmp_path, [SeqMapEntry("0000", 0, 9)], axes)["0000"]
    np.testing.assert_allclose(loaded, poses[:10], atol=1e-6)  # frames past the end ignored


def test_oxts_heading_east_then_north_in_camera_axes(tmp_path):
    # IMU: drive 10 m east heading east (yaw 0), then 10 m north heading north (yaw pi/2).
    # KITTI camera axes (x = -y_imu, y = -z_imu, z = x_imu), ry turning clockwise seen from
    # above: the second pose is at (x, z) = (-10, 10) with yaw -pi/2.
    scale = np.cos(np.radians(49.0))
    dlon = np.degrees(10.0 / (6378137.0 * scale))
    lat1 = np.degrees(2 * np.arctan(np.exp(np.log(np.tan(np.radians(90 + 49.0) / 2))
                                           + 10.0 / (6378137.0 * scale)))) - 90
    rest = " ".join(["0"] * 24)
    path = tmp_path / "oxts.txt"
    path.write_text(f"49.0 8.4 100 0 0 0 {rest}\n49.0 {8.4 + dlon:.15f} 100 0 0 0 {rest}\n"
                    f"{lat1:.15f} {8.4 + dlon:.15f} 100 0 0 {np.pi / 2:.15f} {rest}\n")
    poses = read_oxts(path, "kitti")
    np.testing.assert_allclose(poses[1], [0.0, 0.0, 10.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(poses[2], [-10.0, 0.0, 10.0, -np.pi / 2], atol=1e-6)
    path.write_text(f"49.0 8.4 100 0 0 0 {rest}\n95 8.4 100 0 0 0 {rest}\n")
    with pytest.raises(DataFormatError, match=r"oxts.txt:2: field 1: latitude"):
        read_oxts(path, "kitti")
    path.write_text("49.0 8.4 100\n")
    with pytest.raises(DataFormatError, match=r"oxts.txt:1: expected 30 oxts fields, got 3"):
        read_oxts(path, "kitti")


def test_synth_writes_the_receiver_pose_in_both_formats(tmp_path):
    scenario = generate(SynthConfig.default(sequences=1, frames=30), seed=2, split="test")
    root = write_scenario(scenario, tmp_path / "data")
    seq = scenario.sequences[0]
    entry = scenario.seqmap
    plain = load_pose_folder(root / "poses" / "test", entry, "v2v4real")["0000"]
    oxts = load_pose_folder(root / "oxts" / "test", entry, "v2v4real")["0000"]
    np.testing.assert_allclose(plain, seq.receiver_pose, atol=1e-8)
    np.testing.assert_allclose(oxts, plain - np.r_[plain[0, :3], 0.0], atol=1e-6)
    # the receiver's frame: each other CAV's pose in it is its world pose seen from the receiver
    c, s = np.cos(plain[:, 3]), np.sin(plain[:, 3])
    cav = seq.cav_pose_true[1]  # (T, 4) in the receiver's frame
    world_x = plain[:, 0] + c * cav[:, 0] - s * cav[:, 2]
    world_z = plain[:, 2] + s * cav[:, 0] + c * cav[:, 2]
    moved = np.hypot(np.diff(world_x), np.diff(world_z))
    assert np.all(moved < 4.0)  # under 40 m/s: a plausible world trajectory
    write_pose_file(tmp_path / "p.txt", [0], plain[:1])
    np.testing.assert_allclose(read_pose_file(tmp_path / "p.txt")[1], plain[:1], atol=1e-9)


def _rz(yaw, t):
    """A 4x4 pose: rotation about z by ``yaw``, translation ``t`` (east, north, up)."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0, t[0]], [s, c, 0, t[1]], [0, 0, 1, t[2]], [0, 0, 0, 1.0]])


@pytest.mark.parametrize("axes", ["kitti", "v2v4real"])
@pytest.mark.parametrize("name, fields", [("0000.txt", 16), ("0000.txt", 12),
                                          ("0000.json", 16)])
def test_pose_matrices_round_trip_and_match_the_oxts_axes(tmp_path, axes, name, fields):
    rng = np.random.default_rng(2)
    poses = np.cumsum(rng.normal(0, 1, (12, 4)), 0)
    poses[:, 3] = np.linspace(2.5, 4.5, 12) * (-1 if axes == "kitti" else 1)  # crosses +-pi
    write_pose_matrices(tmp_path / name, poses, axes, fields=fields)
    np.testing.assert_allclose(read_pose_matrices(tmp_path / name, axes), poses, atol=1e-9)
    entry = SeqMapEntry("0000", 2, 9)
    np.testing.assert_allclose(load_pose_folder(tmp_path, [entry], axes)["0000"], poses[2:10],
                               atol=1e-9)
    # the same motion as the oxts file of these poses (the nominal IMU axes of both readers)
    write_oxts(tmp_path / "oxts.txt", poses, axes)
    oxts = read_oxts(tmp_path / "oxts.txt", axes)
    np.testing.assert_allclose(oxts[:, 3], poses[:, 3], atol=1e-9)


def test_a_heading_east_then_north_in_camera_axes(tmp_path):
    # the ego drives east (world x) facing east, then faces north: in KITTI camera axes it
    # moves along +z first, and its yaw about the camera's y (down) turns by -pi/2
    lines = [_rz(0.0, (0, 0, 0)), _rz(0.0, (2.0, 0, 0)), _rz(np.pi / 2, (2.0, 1.0, 0))]
    (tmp_path / "0000.txt").write_text("".join(" ".join(f"{v:.12f}" for v in m.flat) + "\n"
                                               for m in lines))
    got = read_pose_matrices(tmp_path / "0000.txt", "kitti")
    np.testing.assert_allclose(got, [[0, 0, 0, 0], [0, 0, 2, 0], [-1, 0, 2, -np.pi / 2]],
                               atol=1e-12)


def _matrix_lines(*matrices, fields=16):
    return "".join(" ".join(repr(float(v)) for v in np.asarray(m).flat[:fields]) + "\n"
                   for m in matrices)


@pytest.mark.parametrize("text, where, what", [
    (_matrix_lines(np.eye(4), np.eye(4) + np.diag([0.01, 0, 0, 0])), ":2:",
     r"rotation not orthonormal \(max \|R\^T R - I\| = 0\.0201 > 0\.0001\) \(\[\[1\.01"),
    (_matrix_lines(np.diag([1.0, 1.0, -1.0, 1.0])), ":1:", r"rotation is a reflection \(det -1\)"),
    (_matrix_lines(_rz(0.3, (1, 2, 3)) + np.outer([0, 0, 0, 1], [0, 0, 1, 0])), ":1:",
     r"bottom row must be 0 0 0 1 \(\[0\.0, 0\.0, 1\.0, 1\.0\]\)"),
    (_matrix_lines(np.eye(4)) + _matrix_lines(np.eye(4), fields=12), ":2:",
     "12 fields, but a pose matrix line has 16 or 12 \\(line 1: 16\\)"),
    (_matrix_lines(np.eye(4)).replace("0.0", "nan", 1), ":1:", "field 2 is not finite"),
    (_matrix_lines(np.eye(4)).replace("0.0", "east", 1), ":1:", "field 2 is not a number"),
])
def test_pose_matrix_errors_name_the_line_and_the_value(tmp_path, text, where, what):
    path = tmp_path / "0000.txt"
    path.write_text(text)
    with pytest.raises(DataFormatError, match=rf"^{path}{where} {what}"):
        read_pose_matrices(path, "kitti")
    with pytest.raises(DataFormatError, match=rf"^{path}{where} {what}"):
        load_pose_folder(tmp_path, [SeqMapEntry("0000", 0, 0)], "kitti")


@pytest.mark.parametrize("payload, what", [
    ({"poses": []}, "not a non-empty JSON list of 4x4 pose matrices"),
    ([np.eye(4).tolist(), np.eye(3).tolist()], r"matrix 1 \(frame 1\) is not a finite 4x4"),
    ([np.eye(4).tolist(), (2 * np.eye(4)).tolist()],
     r"matrix 1 \(frame 1\): rotation not orthonormal"),
])
def test_pose_json_errors_name_the_matrix(tmp_path, payload, what):
    path = tmp_path / "0000.json"
    path.write_text(json.dumps(payload))
    with pytest.raises(DataFormatError, match=rf"^{path}: {what}"):
        load_pose_folder(tmp_path, [SeqMapEntry("0000", 0, 0)], "kitti")
    path.write_text("[[[1, 0")
    with pytest.raises(DataFormatError, match=rf"^{path}: not a JSON list of 4x4 pose matrices"):
        read_pose_matrices(path, "kitti")
