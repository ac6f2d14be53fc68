"""PPO learner: a tiny run raises the reward of its stochastic policy; checkpoints resume."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from learners.pg_common import (
    PGConfig,
    PGDataConfig,
    ValueNet,
    build_agent,
    detection_advantage,
    load_sets,
    run,
    save_pg_policy,
    subset,
)
from learners.ppo import PPOUpdate
from trackenv.envs import functional as core
from trackenv.envs.features import PositionalConfig
from trackenv.envs.torchrl_env import TrackEnv
from trackenv.policy.covariance_network import CovarianceNetConfig, gaussian_policy, load_policy

EVAL_SEED = 123
REPO = Path(__file__).resolve().parents[1]


def tiny_config(tmp_path, **changes) -> PGConfig:
    base = PGConfig(
        data=PGDataConfig(source="synthetic", synth_sequences=1, synth_val_sequences=1,
                          synth_frames=24),
        net=CovarianceNetConfig(use_bev=False, hidden=(16,),
                                positional=PositionalConfig(num_frequencies=2)),
        num_envs=16, frames_per_env=10, window=10, iterations=3, init_std=1.0, lr=3e-2,
        epochs=2, minibatch=80, eval_every=100, out_dir=str(tmp_path / "run"), progress=False,
    )
    return dataclasses.replace(base, **changes)


@pytest.fixture(scope="module")
def sets():
    cfg = PGDataConfig(source="synthetic", synth_sequences=1, synth_val_sequences=1,
                       synth_frames=24)
    train, val, _ = load_sets(cfg)
    return train, val


def stochastic_reward(config: PGConfig, policy_path, train) -> float:
    """Mean reward of the sampled policy around a policy file on fixed episodes and noise."""
    actor = gaussian_policy(load_policy(policy_path))
    env = TrackEnv(batch_size=[16], data=train, config=config.env_config(), seed=EVAL_SEED)
    torch.manual_seed(EVAL_SEED)
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        td = env.rollout(config.window, actor)
    return float(td["next", "reward"].mean())


@pytest.mark.parametrize("credit", ["frame", "detection"])
def test_ppo_improves_mean_reward(tmp_path, sets, credit):
    config = tiny_config(tmp_path, credit=credit, iterations=4)
    run(dataclasses.replace(config, iterations=0, out_dir=str(tmp_path / "init")),
        PPOUpdate(), data=sets, log=lambda *_: None)
    summary = run(config, PPOUpdate(), data=sets, log=lambda *_: None)
    rewards = [r["mean_reward"] for r in summary["history"] if "mean_reward" in r]
    assert len(rewards) == config.iterations
    before = stochastic_reward(config, tmp_path / "init" / "best_policy.pt", sets[0])
    net, *_ = build_agent(config)
    payload = torch.load(tmp_path / "run" / "last.pt", weights_only=True)
    net.load_state_dict(payload["modules"]["net"])
    save_pg_policy(tmp_path / "after.pt", net, action_scale=config.action_scale)
    after = stochastic_reward(config, tmp_path / "after.pt", sets[0])
    assert after > before
    assert net.log_std.exp().mean() < config.init_std  # the exploration noise shrank


def test_resume_continues_where_it_stopped(tmp_path, sets):
    config = tiny_config(tmp_path, iterations=2)
    first = run(config, PPOUpdate(), data=sets, log=lambda *_: None)
    assert [r["iteration"] for r in first["history"]] == [0, 1, 2]
    saved = torch.load(tmp_path / "run" / "last.pt", weights_only=True)
    assert saved["epoch"] == 2 and saved["extra"]["env_steps"] == 2 * 16 * 10
    lines = []
    second = run(config, PPOUpdate(), data=sets, resume=True, iterations=3, log=lines.append)
    assert lines[0] == "resumed after iteration 2"
    assert [r["iteration"] for r in second["history"]] == [0, 1, 2, 3]
    assert second["env_steps"] == 3 * 16 * 10
    assert second["history"][:3] == first["history"]
    # the TorchRL CSV logger holds the same curve (fractions), resumed without duplicates
    scalars = tmp_path / "run" / "metrics" / "scalars"
    for key in ("mean_reward", "val_amota", "kl_approx", "clip_fraction"):
        lines = (scalars / f"{key}.csv").read_text().splitlines()
        assert lines == [f"{r['iteration']},{float(r[key])}" for r in second["history"]
                         if key in r], key
    resumed = torch.load(tmp_path / "run" / "last.pt", weights_only=True)
    assert resumed["epoch"] == 3
    changed = [not torch.equal(saved["modules"]["net"][k], resumed["modules"]["net"][k])
               for k in saved["modules"]["net"]]
    assert any(changed)


def test_value_net_summary_ignores_padding():
    value = ValueNet((8,))
    b, c, d = 3, 2, 5
    pos = torch.randn(b, c, d, 18)
    valid = torch.ones(b, c, d, 18, dtype=torch.bool)
    score = torch.rand(b, c, d)
    mask = torch.zeros(b, c, d, dtype=torch.bool)
    mask[:, :, :2] = True
    t = torch.arange(b)
    out = value(pos, valid, score, mask, t)
    pos2, score2 = pos.clone(), score.clone()
    pos2[:, :, 2:] = 1e3
    score2[:, :, 2:] = 0.5
    assert out.shape == (b, 1)
    assert torch.equal(out, value(pos2, valid, score2, mask, t))


def test_detection_advantage_is_normalised_over_the_scored_detections(tmp_path, sets):
    config = tiny_config(tmp_path, credit="detection")
    _, actor, value, _ = build_agent(config)
    env = TrackEnv(batch_size=[4], data=sets[0], config=config.env_config(), seed=EVAL_SEED)
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        batch = env.rollout(config.window, actor)
    assert batch["action_log_prob"].shape == batch["det_mask"].shape  # one per detection
    detection_advantage(batch, value)
    adv, scored = batch["advantage"].squeeze(-1), batch["scored"]
    assert adv.shape == scored.shape == batch["det_mask"].shape and scored.any()
    assert (adv[~scored] == 0).all()
    assert float(adv[scored].mean()) == pytest.approx(0.0, abs=1e-5)
    assert float(adv[scored].std(unbiased=False)) == pytest.approx(1.0, abs=1e-3)
    assert torch.equal(batch["value_target"].squeeze(-1), batch["next", "detection_reward"])


def test_subset_and_config_validation(sets):
    train, _ = sets
    one = subset(train, [train.names[0]])
    assert one.names == (train.names[0],) and one.boxes.shape[1:] == train.boxes.shape[1:]
    with pytest.raises(ValueError, match="not in the data"):
        subset(train, ["nope"])
    with pytest.raises(ValueError, match="clip_epsilon"):
        PGConfig(clip_epsilon=1.5)
    with pytest.raises(ValueError, match="algorithm"):
        PGConfig(algorithm="sac")
    with pytest.raises(ValueError, match="credit"):
        PGConfig(credit="track")
    with pytest.raises(ValueError, match="detection_reward"):
        PGConfig(detection_reward="tp")
    with pytest.raises(ValueError, match="detection_reward"):
        core.EnvConfig(detection_reward="tp")
    with pytest.raises(ValueError, match="link: unknown"):
        PGConfig(link={"latency": 100})
    env = PGConfig(link={"latency_ms": 200.0, "packet_loss": 0.3}, seed=4).env_config()
    assert (env.latency_ms, env.packet_loss, env.link_seed) == (200.0, 0.3, 4)


def test_cli_rejects_unknown_override(tmp_path, capsys):
    from learners.pg_common import main

    cfg = tmp_path / "c.yaml"
    cfg.write_text("iterations: 1\n")
    assert main(["--config", str(cfg), "--set", "nope=1"], PPOUpdate(), "ppo") == 2
    assert "nope=1" in capsys.readouterr().err
    assert main(["--config", str(cfg), "--set", "clip_epsilon=3"], PPOUpdate(), "ppo") == 2
    assert "clip_epsilon" in capsys.readouterr().err
    assert main(["--config", str(cfg), "--set", "logger=wandb"], PPOUpdate(), "ppo") == 2
    assert "logger" in capsys.readouterr().err


def test_shipped_v2v4real_ppo_policy_on_the_test_split(v2v4real, tmp_path):
    """Issue 7's bar: ``reference`` AMOTA >= 0.4280 (constant covariance + 1 point) with the
    shipped checkpoint, through ``trackenv track --preset dmstrack --policy``."""
    from trackenv import cli
    from trackenv.metrics import evaluate_folders

    policy = REPO / "checkpoints" / "v2v4real_ppo.pt"
    assert policy.stat().st_size < 20_000_000
    det = v2v4real / "detections" / "pointpillars" / "test"
    out = tmp_path / "out"
    assert cli.main(["track", "--preset", "dmstrack", "--policy", str(policy), "--detections",
                     str(det / "ego"), str(det / "1"), "--out", str(out)]) == 0
    reference = evaluate_folders(out, v2v4real / "labels" / "test", protocol="reference")
    assert reference["AMOTA"] >= 0.4280
