"""PPO of the track life cycle: per-track credit, the update's direction, an end-to-end run."""

from __future__ import annotations

import dataclasses

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import InteractionType, set_interaction_type

from learners import ppo_lifecycle
from learners.ppo_lifecycle import (
    LifecycleConfig,
    build_agent,
    evaluate_lifecycle,
    ppo_update,
    track_advantage,
    track_returns,
)
from learners.sets import DataConfig, TrackerSpec, load_eval_sets
from trackenv.policy.lifecycle_network import LifecycleNetConfig, load_lifecycle_policy
from trackenv.tracker.existence_model import EXISTENCE_FEATURES

F = len(EXISTENCE_FEATURES)
EXISTENCE = "checkpoints/synthetic_existence.json"


def _config(tmp_path, **changes) -> LifecycleConfig:
    base = LifecycleConfig(
        data=DataConfig(synth_sequences=1, synth_val_sequences=1, synth_test_sequences=1,
                        synth_frames=20),
        tracker=TrackerSpec(overrides={"min_hits": 0}, existence=EXISTENCE),
        net=LifecycleNetConfig(hidden=(16,)), value_hidden=(16,), window=5, num_envs=4,
        frames_per_env=5, iterations=2, epochs=2, minibatch=10, eval_every=1,
        out_dir=str(tmp_path / "run"), progress=False)
    return dataclasses.replace(base, **changes)


def _batch(actor, b=4, t=3, m=6, seed=0) -> TensorDict:
    """A hand-built (B, T) batch of observations with actions sampled from ``actor``; the next
    observation keeps every track (same ids and slots), nothing is done."""
    g = torch.Generator().manual_seed(seed)
    mask = torch.rand(b, t, m, generator=g) > 0.3
    obs = TensorDict(track_features=torch.randn(b, t, m, F, generator=g),
                     track_score=torch.rand(b, t, m, generator=g), track_mask=mask,
                     track_track_id=torch.arange(m).expand(b, t, m).clone(),
                     det_mask=torch.ones(b, t, 2, 3, dtype=torch.bool),
                     t=torch.arange(t).expand(b, t).clone(), batch_size=[b, t])
    torch.manual_seed(seed)
    with set_interaction_type(InteractionType.RANDOM):
        batch = actor(obs)
    batch["next"] = obs.select("track_features", "track_score", "track_mask",
                               "track_track_id").clone()
    batch["next", "done"] = torch.zeros(b, t, 1, dtype=torch.bool)
    return batch


def _rewarded(batch, reward, scored):
    batch["next", "track_reward"] = torch.where(scored, reward, 0.0)
    batch["next", "track_scored"] = scored
    batch["next", "track_true"] = scored & (reward > 0)
    return batch


def test_advantages_only_on_credited_slots(tmp_path):
    net, actor, value = build_agent(_config(tmp_path))
    batch = _batch(actor)
    g = torch.Generator().manual_seed(3)
    scored = batch["track_mask"] & (torch.rand(batch["track_mask"].shape, generator=g) > 0.4)
    _rewarded(batch, torch.randn(scored.shape, generator=g), scored)
    track_advantage(batch, actor, value, gamma=0.9, burn_in=1)
    live = batch["track_mask"] & (batch["t"] >= 1).unsqueeze(-1)  # frame 0: burn-in
    scored = scored & live & ~(batch["action", "track"][..., 1] > 0)  # terminated: not acting
    for key, credited in (("adv_now", scored), ("adv_term", live)):
        adv = batch[key]
        assert torch.equal(adv[~credited], torch.zeros_like(adv[~credited]))
        assert abs(float(adv[credited].mean())) < 1e-5
        assert abs(float(adv[credited].std(unbiased=False)) - 1.0) < 1e-3
    assert torch.equal(batch["credit_now"], scored) and torch.equal(batch["credit_term"], live)


def test_track_returns_follow_each_track_by_id():
    """Two frames, tracks 7 and 9; at frame 0 track 9 sits in slot 1, at frame 1 (one track born
    before it) in slot 2; track 7 is terminated at frame 0 (reward 0, gone in frame 1)."""
    r = torch.tensor([[[0.0, 0.5, 0.0], [0.2, 0.0, -0.3]]])
    ids = torch.tensor([[[7, 9, -1], [11, 12, 9]]])
    mask = ids >= 0
    next_ids = torch.tensor([[[11, 12, 9], [11, 12, 9]]])
    batch = TensorDict(track_track_id=ids, track_mask=mask, next=TensorDict(
        track_reward=r, track_track_id=next_ids, track_mask=next_ids >= 0,
        done=torch.tensor([[[False], [True]]]), batch_size=[1, 2]), batch_size=[1, 2])
    v_next = torch.tensor([[[0.0, 0.0, 0.0], [1.0, 2.0, 4.0]]])
    g = track_returns(batch, v_next, 0.5)
    # frame 1 (done): G = r + 0.5 * V(next slot of the same id)
    expected_1 = [0.2 + 0.5 * 1.0, 0.0 + 0.5 * 2.0, -0.3 + 0.5 * 4.0]
    # frame 0: track 7 gone -> G = 0; track 9 -> 0.5 + 0.5 * G_1(track 9)
    expected_0 = [0.0, 0.5 + 0.5 * expected_1[2], 0.0]
    torch.testing.assert_close(g, torch.tensor([[expected_0, expected_1]]))


def test_count_return_counts_the_boxes(tmp_path):
    """``term_reward: count`` with ``gamma = 0``: the terminate target is +1 for a true
    positive output (``track_true``, also at ``p = 0``), -1 for a false positive output, 0 for
    a terminated track and one not output; ``signed`` keeps the env's ``+-p``."""
    net, actor, value = build_agent(_config(tmp_path))
    batch = _batch(actor, b=3, t=4, m=5, seed=2)
    g = torch.Generator().manual_seed(5)
    mask = batch["track_mask"]
    kill = mask & (torch.rand(mask.shape, generator=g) > 0.6)
    batch["action", "track"][..., 1] = torch.where(kill, 1.0, -1.0)
    output = mask & ~kill & (torch.rand(mask.shape, generator=g) > 0.3)
    true = output & (torch.rand(mask.shape, generator=g) > 0.5)
    p = torch.rand(mask.shape, generator=g)
    p[0, 0] = 0.0  # a true positive output with score 0: +0 in the env's reward
    _rewarded(batch, torch.where(true, p, -p), output | kill)
    batch["next", "track_true"] = true
    track_advantage(batch, actor, value, gamma=0.0, term_reward="count")
    expected = torch.where(true, 1.0, torch.where(output, -1.0, 0.0))
    torch.testing.assert_close(batch["target_term"], expected)
    track_advantage(batch, actor, value, gamma=0.0, term_reward="signed")
    signed = torch.where(mask, batch["next", "track_reward"], 0.0)
    torch.testing.assert_close(batch["target_term"], signed)


def test_update_raises_the_probability_of_rewarded_decisions(tmp_path):
    """Terminating is rewarded (+1), not terminating punished (-1): after one update the
    terminate probability of the same observations is higher."""
    config = _config(tmp_path, net=LifecycleNetConfig(hidden=(16,), init_logit=-1.0),
                     lr=1e-2, epochs=4, gamma=0.0)
    net, actor, value = build_agent(config)
    batch = _batch(actor, b=8, t=4, m=8)
    live = batch["track_mask"]
    _rewarded(batch, torch.where(batch["action", "track"][..., 1] > 0, 1.0, -1.0), live)
    with torch.no_grad():
        before = torch.sigmoid(actor.distribution(batch).logits[..., 0])[live].mean()
    optimizer = torch.optim.Adam(list(net.parameters()) + list(value.parameters()), lr=config.lr)
    track_advantage(batch, actor, value, gamma=config.gamma)
    stats = ppo_update(batch, actor=actor, value=value, optimizer=optimizer, config=config,
                       iteration=1)
    with torch.no_grad():
        after = torch.sigmoid(actor.distribution(batch).logits[..., 0])[live].mean()
    assert float(after) > float(before) + 0.05
    assert {"loss_objective", "loss_critic", "kl_approx", "clip_fraction"} <= stats.keys()


def test_pass_through_policy_reproduces_the_tracker(tmp_path):
    config = _config(tmp_path)
    _, val, _ = load_eval_sets(config.data)
    _, actor, _ = build_agent(config)
    assert evaluate_lifecycle(val, actor, config=config) == \
        evaluate_lifecycle(val, None, config=config)


def test_two_iterations_end_to_end_and_resume(tmp_path):
    config = _config(tmp_path)
    summary = ppo_lifecycle.run(config, log=lambda line: None)
    out = tmp_path / "run"
    for name in ("last.pt", "best_policy.pt", "last_policy.pt", "log.json", "log.csv",
                 "curve.png"):
        assert (out / name).is_file()
    hist = summary["history"]
    assert [r["iteration"] for r in hist] == [0, 1, 2]
    assert summary["env_steps"] == 2 * config.num_envs * config.frames_per_env
    assert all("val_strict" in r and "val_reference" in r for r in hist)
    load_lifecycle_policy(out / "best_policy.pt")
    resumed = ppo_lifecycle.run(config, resume=True, iterations=3, log=lambda line: None)
    assert [r["iteration"] for r in resumed["history"]] == [0, 1, 2, 3]
    # the TorchRL CSV logger holds the resumed curve (fractions), without duplicates
    scalars = out / "metrics" / "scalars"
    for key in ("val_strict", "val_reference"):
        lines = (scalars / f"{key}.csv").read_text().splitlines()
        assert lines == [f"{r['iteration']},{float(r[key])}" for r in resumed["history"]
                         if key in r], key


def test_cli_bad_set_is_exit_2(capsys):
    code = ppo_lifecycle.main(["--config", "configs/ppo_lifecycle_synthetic.yaml",
                               "--set", "net.init_logit=1.0"])
    assert code == 2
    err = capsys.readouterr().err
    assert "init_logit" in err and err.count("\n") == 1


@pytest.mark.parametrize("path", ["configs/ppo_lifecycle_synthetic.yaml",
                                  "configs/ppo_lifecycle_v2v4real.yaml"])
def test_configs_load_with_the_strict_tracker(path):
    from trackenv.config_io import load_config

    config = load_config(path, LifecycleConfig)
    tracker = config.tracker.tracker_config()
    assert tracker.min_hits == 0 and tracker.existence


@pytest.mark.parametrize("changes, match", [({"burn_in": 5}, "burn_in.*5.*window 5"),
                                            ({"score_reward": "brier"}, "score_reward.*brier"),
                                            ({"gamma": 1.5}, "gamma.*1.5"),
                                            ({"term_reward": "iou"}, "term_reward.*iou"),
                                            ({"protocol": "loose"}, "protocol.*loose")])
def test_config_validation_names_the_value(tmp_path, changes, match):
    with pytest.raises(ValueError, match=match):
        _config(tmp_path, **changes)
