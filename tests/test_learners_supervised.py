"""Supervised learner: its loss is the env's reward, it learns through every tracker option,
checkpoints resume exactly."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from learners.sets import DataConfig, TrackerSpec, evaluate_policy, load_eval_sets
from learners.supervised import (
    SupervisedConfig,
    epoch_episodes,
    main,
    packed_policy,
    train,
    train_epoch,
)
from learners.supervised_nll import detection_pool, freeze_velocity, nll_epoch
from trackenv.data.v2v4real import (
    DetectionTable,
    SeqMapEntry,
    TrackTable,
    write_detections,
    write_seqmap,
    write_tracking,
)
from trackenv.envs import functional as core
from trackenv.envs.features import PositionalConfig
from trackenv.envs.supervision import detection_variances
from trackenv.policy.covariance_network import (
    CovarianceNet,
    CovarianceNetConfig,
    covariance_module,
    load_policy,
)

N_FRAMES = 24
N_CARS = 3
EXISTENCE = "checkpoints/v2v4real_existence.json"


def _file_order(internal: np.ndarray) -> np.ndarray:
    """Internal ``(x, y, z, ry, l, w, h)`` -> file order ``(h, w, l, x, y, z, ry)``."""
    return internal[:, [6, 5, 4, 0, 1, 2, 3]]


def _write_tiny_sequence(root, name: str, seed: int) -> None:
    """Three cars driving straight; the ego sees them well (score 0.9), CAV 1 badly (position
    noise 1 m, score 0.3): a learned covariance should trust the ego more. Written in the
    V2V4Real layout (split ``train``)."""
    rng = np.random.default_rng(seed)
    start = rng.uniform(-20, 20, size=(N_CARS, 2)) + np.array([[0, 0], [0, 8], [0, 16]])
    speed = rng.uniform(0.3, 1.0, size=N_CARS)
    frame, car = np.meshgrid(np.arange(N_FRAMES), np.arange(N_CARS), indexing="ij")
    frame, car = frame.ravel(), car.ravel()
    n = len(frame)
    x = start[car, 0] + speed[car] * frame
    truth = np.stack([x, np.full(n, 1.0), start[car, 1], np.zeros(n), np.full(n, 4.5),
                      np.full(n, 1.9), np.full(n, 1.6)], -1)
    write_tracking(root / "labels" / "train" / f"{name}.txt", TrackTable(
        frame=frame, track_id=car, type=np.full(n, "Car", dtype=object), truncation=np.zeros(n),
        occlusion=np.zeros(n), alpha=np.zeros(n), box2d=np.zeros((n, 4)),
        box3d=_file_order(truth), score=np.full(n, -1.0)), with_score=False)
    for cav, noise, score in (("ego", 0.1, 0.9), ("1", 1.0, 0.3)):
        box = truth.copy()
        box[:, [0, 2]] += rng.normal(0, noise, size=(n, 2))
        write_detections(root / "detections" / "pointpillars" / "train" / cav / f"{name}.txt",
                         DetectionTable(frame=frame, type=np.full(n, 2), box2d=np.zeros((n, 4)),
                                        score=np.full(n, score), box3d=_file_order(box),
                                        alpha=np.zeros(n)))


@pytest.fixture(scope="module")
def tiny_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("tiny_v2v4real")
    names = ["0000", "0001", "0002", "0100"]
    for i, name in enumerate(names):
        _write_tiny_sequence(root, name, 100 if name == "0100" else i)
    write_seqmap(root / "labels" / "train" / "seqmap.txt",
                 [SeqMapEntry(n, 0, N_FRAMES - 1) for n in names])
    return root


@pytest.fixture(scope="module")
def tiny(tiny_root):
    """``(train, val, None)``: three training sequences, one held out."""
    data = DataConfig(source="v2v4real", root=str(tiny_root), split="train",
                      val_sequences=("0100",))
    return load_eval_sets(data)


def _config(tmp_path, **changes):
    net = CovarianceNetConfig(hidden=(16,), positional=PositionalConfig(num_frequencies=4))
    base = SupervisedConfig(
        data=DataConfig(source="synthetic"), net=net, action_scale=1.0, window=6,
        segment_frames=12, batch_segments=4, epochs=2, lr=1e-2, gate=2.0, seed=3,
        out_dir=str(tmp_path), progress=False)
    return dataclasses.replace(base, **changes)


def _perturbed_net(config: SupervisedConfig) -> CovarianceNet:
    """A network whose residuals are far from 0 (a fresh one outputs exactly 0)."""
    torch.manual_seed(7)
    net = CovarianceNet(config.net)
    with torch.no_grad():
        for p in net.parameters():
            p.add_(0.3 * torch.randn_like(p))
    return net


def test_loss_is_minus_the_envs_summed_reward(tiny, tmp_path):
    """The learner's window loss equals minus the rewards of the same steps of a separate
    ``core.reset`` / ``core.step`` run with the same actions, over the window's env steps."""
    config = _config(tmp_path, tracker=TrackerSpec(overrides={"dtype": "float64"}))
    env = config.env_config()
    assert env.tracker_config().dtype == "float64"
    data = tiny[0].data.to(torch.float64)
    net = _perturbed_net(config).double().eval()
    learned = train_epoch(net, None, data, config, epoch=1, env=env)
    windows = []
    with torch.no_grad():
        for episodes in epoch_episodes(data, config, epoch=1):
            state, obs = core.reset(data, episodes, config=env)
            rewards, active = [], []
            while bool((state["t"] < state["length"]).any()):
                active.append(state["t"] < state["length"])
                action = torch.tanh(net(*(obs[k] for k in net.config.in_keys)))
                state, obs, reward, _ = core.step(data, state, action, config=env)
                rewards.append(reward.squeeze(-1))
            r, a = torch.stack(rewards), torch.stack(active)
            for w in range(0, len(r), config.window):
                rw = r[w:w + config.window]
                if bool((rw != 0).any()):
                    windows.append(-float(rw.sum()) / int(a[w:w + config.window].sum()))
    assert learned["updates"] == len(windows) > 0
    assert abs(learned["train_loss"] - sum(windows) / len(windows)) < 1e-9
    constant = train_epoch(None, None, data, config, epoch=1, env=env)["train_loss"]
    assert abs(constant - learned["train_loss"]) > 1e-3  # the residuals do change the loss


def test_packed_policy_equals_the_covariance_module(tiny, tmp_path):
    """The training policy (network on the valid detections only) gives the evaluation policy's
    actions, gradients included, and blanks what it is told to."""
    config = _config(tmp_path)
    data = tiny[0].data.to(torch.float64)
    env = dataclasses.replace(config.env_config(), dtype="float64")
    _, obs = core.reset(data, epoch_episodes(data, config, epoch=1)[0], config=env)
    mask = obs["det_mask"].clone()
    mask[0, 1] = False  # padding: environment 0 sees nothing from CAV 1, environment 1 ...
    mask[1, 0, 2] = False  # ... two detections from the ego
    obs["det_mask"] = mask
    net = _perturbed_net(config).double()
    packed = packed_policy(net)(obs)["action"]
    full = covariance_module(net)(obs.clone())["action"]
    assert bool(obs["det_mask"].any()) and not bool(obs["det_mask"].all())
    torch.testing.assert_close(packed, full, rtol=0, atol=1e-12)
    g_packed, = torch.autograd.grad(packed.sum(), net.heads[0].mlp[-1].bias)
    g_full, = torch.autograd.grad(full.sum(), net.heads[0].mlp[-1].bias)
    torch.testing.assert_close(g_packed, g_full, rtol=0, atol=1e-10)
    blank = obs.clone()
    blank["score"] = torch.zeros_like(obs["score"])
    torch.testing.assert_close(packed_policy(net, ("score",))(obs)["action"],
                               covariance_module(net)(blank)["action"], rtol=0, atol=1e-12)


def test_a_covariance_trains_through_the_strict_configuration(tmp_path):
    """``min_hits 0`` + the existence score (plus other options the old copy lacked): the loss is
    finite and the parameters move."""
    data_cfg = DataConfig(synth_sequences=1, synth_val_sequences=1, synth_frames=20)
    spec = TrackerSpec(overrides={"min_hits": 0, "score_mode": "mean", "joseph": True,
                                  "capacity": 4}, existence=EXISTENCE)
    config = _config(tmp_path, data=data_cfg, tracker=spec, window=5, segment_frames=10,
                     batch_segments=2, action_scale=2.0)
    env = config.env_config()
    tracker = env.tracker_config()
    assert tracker.min_hits == 0 and tracker.existence and tracker.score_mode == "mean"
    train_set, _, _ = load_eval_sets(config.data)
    net = CovarianceNet(config.net)
    before = [p.detach().clone() for p in net.parameters()]
    opt = torch.optim.Adam(net.parameters(), lr=1e-2)
    stats = train_epoch(net, opt, train_set.data.to(env.torch_dtype), config, epoch=1, env=env)
    assert stats["updates"] > 0 and math.isfinite(stats["train_loss"])
    moved = max(float((a - p.detach()).abs().max()) for a, p in zip(before, net.parameters(),
                                                                      strict=True))
    assert moved > 0


def test_constant_covariance_tracks_the_tiny_scene(tiny, tmp_path):
    train_set = tiny[0]
    env = _config(tmp_path).env_config()
    metrics = evaluate_policy(train_set, None, config=env, protocol="strict")
    assert metrics["MOTA"] > 0.8
    assert train_set.data.names == ("0000", "0001", "0002")


def test_training_lowers_the_loss(tiny, tmp_path):
    config = _config(tmp_path)
    env = config.env_config()
    data = tiny[0].data.to(env.torch_dtype)
    torch.manual_seed(config.seed)
    net = CovarianceNet(config.net)
    before = train_epoch(net, None, data, config, epoch=1, env=env)["train_loss"]
    constant = train_epoch(None, None, data, config, epoch=1, env=env)["train_loss"]
    assert before == pytest.approx(constant, rel=1e-6)  # zero head: the constant covariance
    opt = torch.optim.Adam(net.parameters(), lr=config.lr)
    for epoch in range(1, 7):
        train_epoch(net, opt, data, config, epoch=epoch, env=env)
    after = train_epoch(net, None, data, config, epoch=1, env=env)["train_loss"]
    assert after < 0.9 * before


def test_resumed_run_equals_an_uninterrupted_one(tiny, tmp_path):
    full = train(_config(tmp_path / "full"), data=tiny, log=lambda *_: None)
    train(_config(tmp_path / "cut"), epochs=1, data=tiny, log=lambda *_: None)
    resumed = train(_config(tmp_path / "cut"), resume=True, data=tiny, log=lambda *_: None)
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
    lines = (tmp_path / "cut" / "metrics" / "scalars" / "val_amota.csv").read_text().splitlines()
    assert lines == [f"{r['epoch']},{r['val_amota']}" for r in resumed["history"]]


def test_config_rejects_bad_values():
    with pytest.raises(ValueError, match="blank_inputs"):
        SupervisedConfig(blank_inputs=("bev",))
    with pytest.raises(ValueError, match="source"):
        DataConfig(source="kitti")
    with pytest.raises(ValueError, match="segment_frames"):
        SupervisedConfig(window=10, segment_frames=5)
    with pytest.raises(ValueError, match="v2v4real"):
        DataConfig(source="v2v4real")
    with pytest.raises(ValueError, match="preset"):
        TrackerSpec(preset="sort")
    with pytest.raises(ValueError, match="min_hits"):
        SupervisedConfig(tracker=TrackerSpec(overrides={"min_hits": -1})).env_config()
    with pytest.raises(ValueError, match="tracker"):
        core.EnvConfig(tracker="dmstrack")


def test_env_config_takes_a_full_tracker_config():
    """``core.EnvConfig(tracker=...)``: the run's TrackerConfig (every option) replaces the
    preset; ``dtype`` still overrides its dtype."""
    spec = TrackerSpec(overrides={"min_hits": 0, "birth_score": 0.2}, existence=EXISTENCE)
    env = core.EnvConfig(tracker=spec.tracker_config(), dtype="float64")
    cfg = env.tracker_config()
    assert (cfg.min_hits, cfg.birth_score, cfg.dtype) == (0, 0.2, "float64")
    assert cfg.existence == spec.tracker_config().existence != ()
    assert env.torch_dtype == torch.float64
    assert core.EnvConfig().tracker_config() == core.EnvConfig(
        tracker=TrackerSpec().tracker_config()).tracker_config()


def test_cli_trains_one_epoch_and_rejects_a_bad_config(tiny_root, tmp_path, capsys):
    config = tmp_path / "tiny.yaml"
    config.write_text(
        f"data: {{source: v2v4real, root: '{tiny_root}', val_sequences: ['0100']}}\n"
        "net: {hidden: [8], positional: {num_frequencies: 2}}\n"
        "tracker: {preset: dmstrack, overrides: {min_hits: 0}}\n"
        "window: 6\nsegment_frames: 12\nepochs: 3\n", encoding="utf-8")
    out = tmp_path / "run"
    assert main(["--config", str(config), "--epochs", "1", "--out-dir", str(out),
                 "--no-progress"]) == 0
    assert (out / "best_policy.pt").is_file() and (out / "last.pt").is_file()
    assert main(["--config", str(config), "--epochs", "2", "--out-dir", str(out),
                 "--no-progress", "--resume"]) == 0
    assert "resumed after epoch 1" in capsys.readouterr().out
    config.write_text("tracker: {overrides: {min_hits: -1}}\n", encoding="utf-8")
    assert main(["--config", str(config), "--out-dir", str(out), "--no-progress"]) == 2
    assert "min_hits" in capsys.readouterr().err


@pytest.mark.parametrize("name", ["v2v4real_supervised.pt", "synthetic_supervised.pt"])
def test_shipped_policies_still_load_and_act(name):
    net = load_policy(f"checkpoints/{name}").eval()
    payload = torch.load(f"checkpoints/{name}", weights_only=True)
    assert payload["action_scale"] > 0
    c = net.config.num_cavs
    shape = (1, c, 3)
    obs = {"pos": torch.zeros(shape + (18,)), "pos_valid": torch.ones(shape + (18,), dtype=bool),
           "score": torch.full(shape, 0.5), "cav": torch.arange(c).view(1, c, 1).expand(shape),
           "det_mask": torch.ones(shape, dtype=torch.bool)}
    if net.config.use_bev:
        bev = net.config.bev
        obs["bev"] = torch.zeros((1, c, 3, bev.channels, bev.size, bev.size))
    action = covariance_module(net)(TensorDict(obs, batch_size=[1]))["action"]
    assert action.shape == (1, c, 3, 10) and bool((action.abs() <= 1).all())


def test_nll_loss_learns_that_cav1_is_noisier_and_velocity_can_stay_fixed(tiny, tmp_path):
    train_set = tiny[0]
    config = _config(tmp_path, loss="nll", nll_batch=32, action_scale=2.0)
    env = config.env_config()
    torch.manual_seed(0)
    net = CovarianceNet(config.net)
    freeze_velocity(net)
    pool = detection_pool(train_set, env, gate=config.gate)
    opt = torch.optim.Adam(net.parameters(), lr=1e-2)
    before = nll_epoch(net, None, pool, config, epoch=0, env=env)["train_loss"]
    for epoch in range(1, 15):
        nll_epoch(net, opt, pool, config, epoch=epoch, env=env)
    assert nll_epoch(net, None, pool, config, epoch=0, env=env)["train_loss"] < before
    obs = {k: torch.stack([pool[k][c][:8] for c in range(2)]).unsqueeze(0) for k in pool}
    obs["cav"] = torch.arange(2).view(1, 2, 1).expand(1, 2, 8)
    obs["det_mask"] = torch.ones((1, 2, 8), dtype=torch.bool)
    with torch.no_grad():
        z = net(*(obs[k] for k in net.config.in_keys))
        d = detection_variances(config.action_scale * torch.tanh(z), env.tracker_config())
    assert torch.all(z[..., 7:] == 0)  # velocity residuals frozen at 0: P0 velocity default
    assert d[0, 1, :, 0].mean() > 2 * d[0, 0, :, 0].mean()  # x variance: CAV 1 is noisier
