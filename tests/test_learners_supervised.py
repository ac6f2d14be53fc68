"""Supervised learner: the differentiable filter learns, checkpoints resume exactly."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from learners.supervised import (
    DataConfig,
    FilterParams,
    SupervisedConfig,
    evaluate_sequences,
    run_tracker,
    sequence_tensors,
    train,
    train_epoch,
)
from trackenv import geometry
from trackenv.data.v2v4real import DetectionTable, TrackTable
from trackenv.features import PositionalConfig
from trackenv.policy import CovarianceNet, CovarianceNetConfig, load_policy

N_FRAMES = 24
N_CARS = 3


def _tiny_sequence(name: str, seed: int):
    """Three cars driving straight; the ego sees them well (score 0.9), CAV 1 badly (position
    noise 1 m, score 0.3): a learned covariance should trust the ego more."""
    rng = np.random.default_rng(seed)
    start = rng.uniform(-20, 20, size=(N_CARS, 2)) + np.array([[0, 0], [0, 8], [0, 16]])
    speed = rng.uniform(0.3, 1.0, size=N_CARS)
    frame, car = np.meshgrid(np.arange(N_FRAMES), np.arange(N_CARS), indexing="ij")
    frame, car = frame.ravel(), car.ravel()
    x = start[car, 0] + speed[car] * frame
    z = start[car, 1]
    truth = np.stack([x, np.full_like(x, 1.0), z, np.zeros_like(x), np.full_like(x, 4.5),
                      np.full_like(x, 1.9), np.full_like(x, 1.6)], -1)  # internal order
    labels = TrackTable(frame=frame.astype(np.int64), track_id=car.astype(np.int64),
                        type=np.full(len(frame), "Car"), truncation=np.zeros(len(frame)),
                        occlusion=np.zeros(len(frame)), alpha=np.zeros(len(frame)),
                        box2d=np.zeros((len(frame), 4)),
                        box3d=geometry.internal_to_file(truth), score=np.full(len(frame), -1.0))
    tables = []
    for noise, score in ((0.1, 0.9), (1.0, 0.3)):
        box = truth.copy()
        box[:, [0, 2]] += rng.normal(0, noise, size=(len(box), 2))
        tables.append(DetectionTable(frame=frame.astype(np.int64),
                                     type=np.full(len(frame), 2), box2d=np.zeros((len(frame), 4)),
                                     score=np.full(len(frame), score),
                                     box3d=geometry.internal_to_file(box),
                                     alpha=np.zeros(len(frame))))
    return sequence_tensors(name, N_FRAMES, tables, labels)


@pytest.fixture(scope="module")
def tiny():
    return [_tiny_sequence(f"{i:04d}", i) for i in range(3)], [_tiny_sequence("0100", 100)]


def _config(tmp_path, **changes):
    net = CovarianceNetConfig(hidden=(16,), positional=PositionalConfig(num_frequencies=4))
    base = SupervisedConfig(
        data=DataConfig(source="synthetic"), net=net, filter=FilterParams(capacity=24),
        action_scale=1.0, window=6, segment_frames=12, batch_segments=4, epochs=2, lr=1e-2,
        gate=2.0, seed=3, out_dir=str(tmp_path), progress=False)
    return dataclasses.replace(base, **changes)


def test_constant_covariance_tracks_the_tiny_scene(tiny):
    train_seqs, _ = tiny
    tables = run_tracker(train_seqs, net=None, params=FilterParams(capacity=24),
                         action_scale=1.0)
    metrics = evaluate_sequences(train_seqs, tables, protocol="strict")
    assert metrics["MOTA"] > 0.8
    assert set(tables) == {s.name for s in train_seqs}


def test_training_lowers_the_loss(tiny, tmp_path):
    train_seqs, _ = tiny
    config = _config(tmp_path)
    torch.manual_seed(config.seed)
    net = CovarianceNet(config.net)
    before = train_epoch(net, None, train_seqs, config, epoch=1)["train_loss"]
    constant = train_epoch(None, None, train_seqs, config, epoch=1)["train_loss"]
    assert before == pytest.approx(constant, rel=1e-6)  # zero head: the constant covariance
    opt = torch.optim.Adam(net.parameters(), lr=config.lr)
    for epoch in range(1, 7):
        train_epoch(net, opt, train_seqs, config, epoch=epoch)
    after = train_epoch(net, None, train_seqs, config, epoch=1)["train_loss"]
    assert after < 0.9 * before


def test_resumed_run_equals_an_uninterrupted_one(tiny, tmp_path):
    data = (tiny[0], tiny[1], [])
    full = train(_config(tmp_path / "full"), data=data, log=lambda *_: None)
    train(_config(tmp_path / "cut"), epochs=1, data=data, log=lambda *_: None)
    resumed = train(_config(tmp_path / "cut"), resume=True, data=data, log=lambda *_: None)
    assert [r["epoch"] for r in resumed["history"]] == [0, 1, 2]
    for key in ("train_loss", "val_amota"):
        assert [r[key] for r in resumed["history"][1:]] == [r[key] for r in full["history"][1:]]
    a = torch.load(tmp_path / "full" / "last.pt", weights_only=True)["modules"]["net"]
    b = torch.load(tmp_path / "cut" / "last.pt", weights_only=True)["modules"]["net"]
    for k in a:
        assert torch.equal(a[k], b[k]), k
    policy = load_policy(tmp_path / "cut" / "best_policy.pt")
    assert isinstance(policy, CovarianceNet)
    payload = torch.load(tmp_path / "cut" / "best_policy.pt", weights_only=True)
    assert payload["action_scale"] == 1.0
    assert (tmp_path / "cut" / "log.csv").is_file() and (tmp_path / "cut" / "curve.png").is_file()


def test_config_rejects_bad_values():
    with pytest.raises(ValueError, match="blank_inputs"):
        SupervisedConfig(blank_inputs=("bev",))
    with pytest.raises(ValueError, match="source"):
        DataConfig(source="kitti")
    with pytest.raises(ValueError, match="segment_frames"):
        SupervisedConfig(window=10, segment_frames=5)
    with pytest.raises(ValueError, match="v2v4real"):
        DataConfig(source="v2v4real")


def test_nll_loss_learns_that_cav1_is_noisier_and_velocity_can_stay_fixed(tiny, tmp_path):
    from learners.supervised import _detection_pool, freeze_velocity, nll_epoch, variances

    train_seqs, _ = tiny
    config = _config(tmp_path, loss="nll", nll_batch=32, action_scale=2.0)
    torch.manual_seed(0)
    net = CovarianceNet(config.net)
    freeze_velocity(net)
    pool = _detection_pool(train_seqs, config.gate)
    opt = torch.optim.Adam(net.parameters(), lr=1e-2)
    before = nll_epoch(net, None, pool, config, epoch=0)["train_loss"]
    for epoch in range(1, 15):
        nll_epoch(net, opt, pool, config, epoch=epoch)
    assert nll_epoch(net, None, pool, config, epoch=0)["train_loss"] < before
    obs = {k: torch.stack([pool[k][c][:8] for c in range(2)]).unsqueeze(0) for k in pool}
    obs["cav"] = torch.arange(2).view(1, 2, 1).expand(1, 2, 8)
    obs["det_mask"] = torch.ones((1, 2, 8), dtype=torch.bool)
    with torch.no_grad():
        z = net(*(obs[k] for k in net.config.in_keys))
        d = variances(net, obs, config.filter, action_scale=2.0)
    assert torch.all(z[..., 7:] == 0)  # velocity residuals frozen at 0: P0 velocity default
    assert d[0, 1, :, 0].mean() > 2 * d[0, 0, :, 0].mean()  # x variance: CAV 1 is noisier
