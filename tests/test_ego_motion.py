"""Ego-motion compensation: relative motion from poses, the move of the track bank, identity
motions, the numpy and torch steps bitwise equal, the CLI with identity poses, and the ``-0``
heading of a coasting track written as AB3DMOT writes it."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from trackenv import cli, tracker
from trackenv.data.poses import write_pose_file, write_pose_matrices
from trackenv.data.v2v4real import (
    DetectionTable,
    SeqMapEntry,
    read_tracking,
    write_detections,
    write_seqmap,
)
from trackenv.geometry import ego_motion
from trackenv.tracker import TrackerConfig


def _rot(a):
    """Ground-plane rotation of ``(x, z)`` by ``a``: ``(c x - s z, s x + c z)``."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s], [s, c]])


def _local(world_xz, world_ry, pose, h):
    """A world ground point / yaw in the frame of receiver ``pose`` (x, y, z, yaw); heading
    sign ``h`` (the inverse of ``p_world = Rot(h yaw) p + t``, ``ry_world = ry + yaw``)."""
    xz = _rot(-h * pose[3]) @ (np.asarray(world_xz) - pose[[0, 2]])
    return xz, world_ry - pose[3]


@pytest.mark.parametrize("axes", ["kitti", "v2v4real"])
def test_relative_motion_moves_a_world_box_from_one_frame_into_the_next(axes):
    h = ego_motion.HEADING[axes]
    rng = np.random.default_rng(3)
    poses = np.column_stack([rng.normal(0, 20, 4), rng.normal(0, 1, 4), rng.normal(0, 20, 4),
                             rng.uniform(-3, 3, 4)])
    motion = ego_motion.relative_motion(poses, axes)
    assert motion.shape == (4, ego_motion.MOTION_DIM) and not motion[0].any()
    world_xz, world_ry, world_v = np.array([7.0, -4.0]), 0.4, np.array([1.5, -0.5])
    for t in range(1, 4):
        xz_a, ry_a = _local(world_xz, world_ry, poses[t - 1], h)
        xz_b, ry_b = _local(world_xz, world_ry, poses[t], h)
        v_a = _rot(-h * poses[t - 1, 3]) @ world_v
        v_b = _rot(-h * poses[t, 3]) @ world_v
        x = np.zeros((1, 1, 10))
        x[0, 0, [0, 2]], x[0, 0, 3], x[0, 0, 1] = xz_a, ry_a, 2.0 - poses[t - 1, 1]
        x[0, 0, 4:7], x[0, 0, [7, 9]] = (4.0, 2.0, 1.5), v_a
        moved = ego_motion.move_states(x, np.ones((1, 1), bool), motion[t:t + 1])[0, 0]
        np.testing.assert_allclose(moved[[0, 2]], xz_b, atol=1e-9)
        np.testing.assert_allclose(moved[1], 2.0 - poses[t, 1], atol=1e-9)
        assert np.isclose(np.cos(moved[3] - ry_b), 1.0) and -np.pi <= moved[3] < np.pi
        np.testing.assert_allclose(moved[[7, 9]], v_b, atol=1e-9)
        np.testing.assert_array_equal(moved[4:7], x[0, 0, 4:7])


def test_only_live_slots_of_moving_environments_change():
    x = np.random.default_rng(0).normal(size=(2, 3, 10))
    alive = np.array([[True, False, True], [True, True, True]])
    ego = np.array([[1.0, 0.0, 0.5, 0.1, 0.1], [0.0, -0.0, 0.0, 0.0, 0.0]])
    moved = ego_motion.move_states(x, alive, ego)
    np.testing.assert_array_equal(moved[0, 1], x[0, 1])
    np.testing.assert_array_equal(moved[1], x[1])  # a zero motion: bit for bit
    assert not np.allclose(moved[0, [0, 2]], x[0, [0, 2]])
    with pytest.raises(ValueError, match="shape"):
        ego_motion.move_states(x, alive, ego[:1])
    with pytest.raises(ValueError, match="axes"):
        ego_motion.relative_motion(np.zeros((2, 4)), "lidar")


@pytest.mark.parametrize("preset", ["ab3dmot", "dmstrack"])
def test_step_with_ego_motion_numpy_and_gradient_paths_bitwise_equal(preset):
    cfg = TrackerConfig.preset(preset, capacity=2)
    gen = torch.Generator().manual_seed(5)
    n_env, n_cav, n_det = 2, 2, 4
    residuals = (0.1 * torch.randn(6, n_env, n_cav, n_det, 10, generator=gen)).requires_grad_()
    base = torch.zeros(n_env, n_cav, n_det, 7, dtype=torch.float64)
    base[..., [0, 2]] = 15 * torch.randn(n_env, n_cav, n_det, 2, generator=gen,
                                         dtype=torch.float64)
    base[..., 4:] = torch.tensor((4.0, 2.0, 1.5), dtype=torch.float64)
    ego = torch.randn(6, n_env, 5, generator=gen, dtype=torch.float64) * 0.2
    ego[:, 1] = 0.0  # environment 1 stands still
    with_grad, without = tracker.init_state(n_env, cfg), tracker.init_state(n_env, cfg)
    plain = tracker.init_state(n_env, cfg)
    for t in range(6):
        boxes = base + 0.3 * t + 0.05 * torch.randn(n_env, n_cav, n_det, 7, generator=gen,
                                                     dtype=torch.float64)
        score = torch.rand(n_env, n_cav, n_det, generator=gen)
        mask = torch.rand(n_env, n_cav, n_det, generator=gen) > 0.2
        with_grad, out = tracker.step(with_grad, boxes, score, mask, cfg,
                                      residuals=residuals[t], ego=ego[t])
        with torch.no_grad():
            without, out_np = tracker.step(without, boxes, score, mask, cfg,
                                           residuals=residuals[t], ego=ego[t])
            plain, _ = tracker.step(plain, boxes, score, mask, cfg, residuals=residuals[t])
    assert with_grad["x"].requires_grad
    for key in ("x", "Pc", "score", "alive", "track_id", "hits", "since_update"):
        assert torch.equal(with_grad[key].detach(), without[key]), key
    assert torch.equal(out["emit"], out_np["emit"])
    assert torch.equal(without["x"][1], plain["x"][1])  # zero motion: as without ego
    assert not torch.equal(without["x"][0], plain["x"][0])


def _detections(rng, n_frames):
    rows = []
    for f in range(n_frames):
        for o in range(3):
            x, z = 12.0 * o + 0.6 * f + rng.normal(0, 0.1), 8.0 + rng.normal(0, 0.1)
            rows.append([f, 2, 0, 0, 0, 0, 0.7, 1.6, 1.9, 4.3, x, -1.0, z, 0.1, 0.0])
    v = np.asarray(rows, dtype=np.float64)
    return DetectionTable(v[:, 0].astype(np.int64), v[:, 1].astype(np.int64), v[:, 2:6],
                          v[:, 6], v[:, 7:14], v[:, 14])


def test_identity_poses_give_byte_identical_files(tmp_path, capsys):
    rng = np.random.default_rng(0)
    entries = [SeqMapEntry("0000", 0, 14), SeqMapEntry("0001", 0, 9)]
    det, poses, moving = tmp_path / "det", tmp_path / "poses", tmp_path / "moving"
    for e in entries:
        write_detections(det / f"{e.name}.txt", _detections(rng, e.num_frames))
        frames = np.arange(e.num_frames)
        write_pose_file(poses / f"{e.name}.txt", frames, np.tile([3.0, 1.0, -2.0, 0.7],
                                                                 (len(frames), 1)))
        write_pose_file(moving / f"{e.name}.txt", frames,
                        np.column_stack([0.5 * frames, 0 * frames, 0 * frames, 0.05 * frames]))
    write_seqmap(det / "seqmap.txt", entries)
    base = ["track", "--detections", str(det), "--out"]
    assert cli.main(base + [str(tmp_path / "a")]) == 0
    assert cli.main(base + [str(tmp_path / "b"), "--poses", str(poses), "--axes", "kitti"]) == 0
    assert cli.main(base + [str(tmp_path / "c"), "--poses", str(moving), "--axes", "kitti"]) == 0
    for e in entries:
        a = (tmp_path / "a" / f"{e.name}.txt").read_bytes()
        assert a == (tmp_path / "b" / f"{e.name}.txt").read_bytes()
        assert a != (tmp_path / "c" / f"{e.name}.txt").read_bytes()
    capsys.readouterr()
    assert cli.main(base + [str(tmp_path / "d"), "--poses", str(poses)]) == 2
    assert "--axes" in capsys.readouterr().err


def test_the_env_observes_the_receiver_pose_and_compensates_on_request():
    from trackenv.envs import functional as core

    data = core.default_data()
    episodes = core.whole_sequences(data, [0, 1])
    rewards = {}
    for ego in (False, True):
        config = core.EnvConfig(ego_motion=ego, window=None)
        env_data = core.env_data(data, config)
        state, obs = core.reset(env_data, episodes, config=config)
        total = 0.0
        for t in range(40):
            pose = env_data.receiver_pose[episodes["seq"], t]
            torch.testing.assert_close(obs["receiver_pose"], pose)
            action = torch.zeros(obs["boxes"].shape[:-1] + (10,), dtype=obs["boxes"].dtype)
            state, obs, reward, _ = core.step(env_data, state, action, config=config)
            total += float(reward.sum())
        rewards[ego] = total
    assert rewards[True] != rewards[False]  # the synthetic receiver moves
    runner = core.rollout_tracks(data, config=core.EnvConfig(ego_motion=True), sequences=[0])
    plain = core.rollout_tracks(data, config=core.EnvConfig(), sequences=[0])
    assert not np.array_equal(runner["0000"].box3d, plain["0000"].box3d)


@pytest.mark.parametrize("torch_path", [False, True])
def test_a_motion_without_turn_keeps_the_sign_of_a_minus_zero_heading(torch_path):
    x = np.zeros((2, 1, 10))
    x[:, 0, 3] = -0.0
    motion = np.array([[1.0, 0.0, 2.0, 0.0, 0.0], [1.0, 0.0, 2.0, 0.1, 0.1]])  # a turn in env 1
    xs = torch.from_numpy(x) if torch_path else x
    moved = ego_motion.move_states(xs, np.ones((2, 1), dtype=bool) if not torch_path
                                   else torch.ones((2, 1), dtype=torch.bool), motion)
    yaw = np.asarray(moved)[:, 0, 3]
    assert np.signbit(yaw[0]) and yaw[1] == 0.1  # -0 kept where the yaw does not turn


def test_coasting_track_born_with_minus_zero_heading_writes_minus_zero(tmp_path):
    # AB3DMOT moves positions only and writes '%f' % -0.0 = -0.000000; a receiver driving
    # straight (4x4 poses, same rotation every frame) must not turn -0 into 0.000000
    rows = [[0, 1, 0, 0, 0, 0, 0.9, 1.7, 0.7, 0.8, 2.0, 1.6, 10.0, -0.0, 0.0],
            [3, 1, 0, 0, 0, 0, 0.9, 1.7, 0.7, 0.8, 12.0, 1.6, 30.0, 0.4, 0.0]]
    v = np.asarray(rows)
    det = tmp_path / "det"
    write_detections(det / "0000.txt", DetectionTable(v[:, 0].astype(np.int64),
                                                      v[:, 1].astype(np.int64), v[:, 2:6],
                                                      v[:, 6], v[:, 7:14], v[:, 14]))
    assert "10.000000,-0.000000," in (det / "0000.txt").read_text()
    write_seqmap(det / "seqmap.txt", [SeqMapEntry("0000", 0, 3)])
    t = np.arange(4.0)
    write_pose_matrices(tmp_path / "poses" / "0000.txt", np.stack([0 * t, 0 * t, 1.5 * t,
                                                                   0 * t + 0.3], -1), "kitti")
    out = tmp_path / "out"
    assert cli.main(["track", "--detections", str(det), "--category", "pedestrian", "--poses",
                     str(tmp_path / "poses"), "--axes", "kitti", "--out", str(out)]) == 0
    lines = (out / "0000.txt").read_text().splitlines()
    first = [ln.split(" ") for ln in lines if ln.split(" ")[1] == "1"]
    assert [int(f[0]) for f in first] == [0, 1, 2, 3]  # born, then coasting (max_age 4)
    assert [f[16] for f in first] == ["-0.000000"] * 4
    table = read_tracking(out / "0000.txt")
    assert np.signbit(table.box3d[table.track_id == 1, 6]).all()
