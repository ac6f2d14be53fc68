"""The life-cycle policy network: pass-through start, masked law, policy file."""

from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import InteractionType, set_interaction_type

from trackenv.policy.covariance_network import CovarianceNet, save_policy
from trackenv.policy.lifecycle_network import (
    LifecycleActor,
    LifecycleNet,
    LifecycleNetConfig,
    TrackActionDistribution,
    load_lifecycle_policy,
    save_lifecycle_policy,
)
from trackenv.tracker.existence_model import EXISTENCE_FEATURES

F = len(EXISTENCE_FEATURES)


def _obs(b=3, m=5, c=2, d=4, seed=0) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    mask = torch.rand(b, m, generator=g) > 0.4
    mask[0, 0] = True
    return TensorDict(
        track_features=torch.randn(b, m, F, generator=g, dtype=torch.float64),
        track_score=torch.rand(b, m, generator=g, dtype=torch.float64),
        track_mask=mask, track_track_id=torch.arange(m).expand(b, m).clone(),
        det_mask=torch.ones(b, c, d, dtype=torch.bool), batch_size=[b])


def _perturb(net: LifecycleNet, seed=1) -> LifecycleNet:
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in net.parameters():
            p.add_(0.5 * torch.randn(p.shape, generator=g))
    return net


def test_pass_through_init_mode_is_zero():
    obs = _obs()
    out = LifecycleActor(LifecycleNet())(obs.clone())
    assert out["action", "track"].shape == (3, 5, 3)
    assert torch.equal(out["action", "track"], torch.zeros(3, 5, 3, dtype=torch.float64))
    assert torch.equal(out["action", "residuals"], torch.zeros(3, 2, 4, 10, dtype=torch.float64))


def test_sampling_writes_log_prob_and_respects_mask():
    obs = _obs()
    actor = LifecycleActor(_perturb(LifecycleNet()))
    with set_interaction_type(InteractionType.RANDOM):
        out = actor(obs.clone())
    a, mask = out["action", "track"], obs["track_mask"]
    assert torch.equal(a[~mask], torch.zeros_like(a[~mask]))
    assert ((a[..., 0] > -1) & (a[..., 0] < 1)).all()
    assert set(a[..., 1:].unique().tolist()) <= {0.0, 1.0}
    lp = out["track_log_prob"]
    assert lp.shape == mask.shape and torch.equal(lp[~mask], torch.zeros_like(lp[~mask]))
    dist = actor.distribution(out)
    torch.testing.assert_close(dist.log_prob(out["action", "track"]), lp)
    now, term = dist.log_prob_parts(out["action", "track"])
    torch.testing.assert_close(now + term, lp)
    b_term = out["action", "track"][..., 1]
    p_term = torch.sigmoid(dist.logits[..., 0])
    torch.testing.assert_close(term, torch.where(mask, torch.where(b_term > 0, p_term,
                                                                   1 - p_term).log(), 0.0))


def test_initial_decision_rate_is_sigmoid_init_logit():
    cfg = LifecycleNetConfig(init_logit=-2.0)
    obs = _obs(b=400, m=50)
    with set_interaction_type(InteractionType.RANDOM):
        a = LifecycleActor(LifecycleNet(cfg))(obs.clone())["action", "track"]
    rate = a[..., 1:][obs["track_mask"]].mean()
    p = 1 / (1 + math.exp(2.0))
    n = int(obs["track_mask"].sum()) * 2
    assert abs(float(rate) - p) < 4 * math.sqrt(p * (1 - p) / n)


def test_log_prob_ignores_padded_slots():
    net = _perturb(LifecycleNet())
    obs = _obs()
    actor = LifecycleActor(net)
    with set_interaction_type(InteractionType.RANDOM):
        out = actor(obs.clone())
    lp = actor.distribution(out).log_prob(out["action", "track"])
    changed = out.clone()
    pad = ~obs["track_mask"]
    changed["track_features"][pad] = 1e3
    changed["track_score"][pad] = 0.5
    changed["action", "track"][pad] = torch.tensor([0.9, 1.0, 1.0], dtype=torch.float64)
    lp2 = actor.distribution(changed).log_prob(changed["action", "track"])
    torch.testing.assert_close(lp2, lp)
    assert torch.equal(lp[pad], torch.zeros_like(lp[pad]))


def test_slot_law_is_normalised():
    """exp(log pi) integrates to 1 over a_score in (-1, 1) and the four decision pairs."""
    x = torch.linspace(-6, 6, 4001, dtype=torch.float64)  # a = tanh(x), da = (1 - a^2) dx
    a, n = torch.tanh(x), len(x)
    dist = TrackActionDistribution(torch.full((n,), 0.3, dtype=torch.float64),
                                   torch.full((n,), 0.5, dtype=torch.float64),
                                   torch.tensor([-0.7, 1.2], dtype=torch.float64).expand(n, 2),
                                   torch.ones(n, dtype=torch.bool))
    total = 0.0
    for bt in (0.0, 1.0):
        for bc in (0.0, 1.0):
            act = torch.stack([a, torch.full_like(a, bt), torch.full_like(a, bc)], -1)
            total += float(torch.trapezoid(dist.log_prob(act).exp() * (1 - a ** 2), x))
    assert abs(total - 1.0) < 1e-3


def test_score_only_never_decides():
    net = _perturb(LifecycleNet(LifecycleNetConfig(score_only=True)))
    obs = _obs(b=50, m=20)
    actor = LifecycleActor(net)
    with set_interaction_type(InteractionType.RANDOM):
        out = actor(obs.clone())
    assert torch.equal(out["action", "track"][..., 1:], torch.zeros(50, 20, 2,
                                                                    dtype=torch.float64))
    assert not torch.equal(out["action", "track"][..., 0], torch.zeros(50, 20,
                                                                       dtype=torch.float64))


def test_config_validation_names_the_value():
    with pytest.raises(ValueError, match="init_logit.*0.5"):
        LifecycleNetConfig(init_logit=0.5)
    with pytest.raises(ValueError, match="hidden.*0"):
        LifecycleNetConfig(hidden=(0,))


def test_policy_file_round_trip(tmp_path):
    net = _perturb(LifecycleNet(LifecycleNetConfig(hidden=(8,))))
    net.set_standardisation(torch.arange(F) * 0.1, torch.full((F,), 2.0))
    path = tmp_path / "policy.pt"
    save_lifecycle_policy(path, net, extra={"iteration": 3})
    loaded = load_lifecycle_policy(path)
    obs = _obs()
    torch.testing.assert_close(loaded(obs.clone())["action", "track"],
                               LifecycleActor(net.eval())(obs.clone())["action", "track"])
    assert loaded.net.config == net.config


def test_foreign_files_are_one_line_errors(tmp_path):
    cov = tmp_path / "cov.pt"
    save_policy(cov, CovarianceNet())
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint")
    for path in (cov, junk):
        with pytest.raises(ValueError) as info:
            load_lifecycle_policy(path)
        msg = str(info.value)
        assert str(path) in msg and "\n" not in msg


@pytest.mark.parametrize("name", ["synthetic_lifecycle_ppo.pt", "v2v4real_lifecycle_ppo.pt"])
def test_shipped_policies_load_with_their_tracker(name):
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "checkpoints" / name
    actor = load_lifecycle_policy(path)
    payload = torch.load(path, weights_only=True)
    assert payload["tracker"]["overrides"] == {"min_hits": 0}
    assert (path.parents[1] / payload["tracker"]["existence"]).is_file()
    out = actor(_obs())
    a = out["action", "track"]
    assert ((a[..., 0] >= -1) & (a[..., 0] <= 1)).all()


def test_trackenv_track_runs_a_lifecycle_policy_file(tmp_path):
    """``trackenv track --config (min_hits 0 + existence) --policy`` the shipped synthetic
    life-cycle policy writes the files of core.rollout_tracks with it, and they differ from
    the plain tracker's."""
    from pathlib import Path

    from trackenv import cli
    from trackenv.data.v2v4real import load_detection_folders, read_seqmap, write_tracking
    from trackenv.envs import functional as core
    from trackenv.envs.track_data import pad_detections
    from trackenv.tracker import TrackerConfig
    from trackenv.tracker.existence_model import load_existence

    repo = Path(__file__).resolve().parents[1]
    root = tmp_path / "synth"
    assert cli.main(["synth", "--out", str(root), "--seed", "4", "--sequences", "2",
                     "--frames", "20", "--splits", "train"]) == 0
    folders = [root / "detections" / "train" / c for c in ("ego", "1")]
    seqmap = read_seqmap(root / "labels" / "train" / "seqmap.txt")
    existence = repo / "checkpoints" / "synthetic_existence.json"
    path = repo / "checkpoints" / "synthetic_lifecycle_ppo.pt"
    run_config = tmp_path / "run.yaml"
    run_config.write_text(f"preset: dmstrack\noverrides:\n  min_hits: 0\n"
                          f"existence: {existence}\n")
    out = tmp_path / "out"
    assert cli.main(["track", "--config", str(run_config), "--policy", str(path),
                     "--detections", *map(str, folders), "--seqmap",
                     str(root / "labels" / "train" / "seqmap.txt"), "--out", str(out)]) == 0
    params, hidden = load_existence(existence)
    tracker = TrackerConfig.preset("dmstrack", min_hits=0, existence=params,
                                   existence_hidden=hidden)
    cfg = core.EnvConfig(tracker=tracker, window=None, track_actions=True)
    dets = load_detection_folders(folders, seqmap)
    data = core.env_data(pad_detections([(e, dets[e.name]) for e in seqmap]), cfg)
    tables = core.rollout_tracks(data, config=cfg, policy=load_lifecycle_policy(path))
    plain = core.rollout_tracks(data, config=cfg)
    changed = False
    for entry in seqmap:
        write_tracking(tmp_path / "env.txt", tables[entry.name])
        write_tracking(tmp_path / "rule.txt", plain[entry.name])
        env = (tmp_path / "env.txt").read_bytes()
        assert env == (out / f"{entry.name}.txt").read_bytes()
        changed |= env != (tmp_path / "rule.txt").read_bytes()
    assert changed


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_deterministic_action_is_the_deterministic_forward_without_a_tensordict(dtype):
    obs = _obs(b=4, m=40, seed=3)
    obs["track_features"] = obs["track_features"].to(dtype)
    obs["track_score"] = obs["track_score"].to(dtype)
    actor = LifecycleActor(_perturb(LifecycleNet()))
    with set_interaction_type(InteractionType.DETERMINISTIC):
        want = actor(obs.clone())["action"]
    got = actor.deterministic_action({k: v.numpy() for k, v in obs.items()})
    assert set(got) == {"residuals", "track"}
    for key in got:
        assert got[key].dtype == want[key].numpy().dtype
        assert (got[key] == want[key].numpy()).all()
    assert (got["track"][..., 1:] != 0).any()  # decisions taken, not only zeros
