"""The covariance network over many frames at once (trackenv.policy.frame_batches): every
frame's action the same bits as the network on that frame alone through its TensorDict module
(shipped checkpoints, small layers whose matrix products round by row alignment, one head per
CAV, ages over a link), the runner's files unchanged, frames grouped by width."""

from __future__ import annotations

import dataclasses
import functools

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from trackenv.data import synthetic
from trackenv.envs import functional as core
from trackenv.envs import rollout
from trackenv.envs.features import PositionalConfig
from trackenv.policy import frame_batches
from trackenv.policy.actors import load_actor
from trackenv.policy.covariance_network import (
    CovarianceNet,
    CovarianceNetConfig,
    covariance_module,
    load_policy,
)

WIDE = 150  # the data's width: not a multiple of ROW_STEP (its frames run alone)


@functools.lru_cache(maxsize=2)
def _data(linked: bool) -> core.TrackData:
    scenario = synthetic.generate(synthetic.SynthConfig.default(sequences=3, frames=25), seed=3)
    config = core.EnvConfig(latency_ms=200, packet_loss=0.3) if linked else core.EnvConfig()
    return core.env_data(core.from_scenario(scenario).to(torch.float32), config).padded(WIDE)


def _random_net(**config) -> CovarianceNet:
    torch.manual_seed(2)
    net = CovarianceNet(CovarianceNetConfig(use_bev=False, **config))
    with torch.no_grad():
        for p in net.parameters():
            p.add_(0.5 * torch.randn_like(p))  # a fresh network acts 0
    return net.eval()


NETS = {
    "v2v4real_ppo.pt": lambda: load_policy("checkpoints/v2v4real_ppo.pt").eval(),
    "v2v4real_link_ppo.pt": lambda: load_policy("checkpoints/v2v4real_link_ppo.pt").eval(),
    "small layers": lambda: _random_net(hidden=(8,), positional=PositionalConfig(
        num_frequencies=2)),
    "one head per CAV": lambda: _random_net(hidden=(8, 5), shared=False, use_age=True),
}


class _FrameByFrame:
    """The network's TensorDict module on each frame's observation at the frame's width (the
    runner's path without ``planned_actions``), recording the actions."""

    any_width = True

    def __init__(self, net: CovarianceNet):
        self.module, self.actions = covariance_module(net), []

    def __call__(self, obs: TensorDict) -> TensorDict:
        out = TensorDict(action=self.module(obs.clone())["action"], batch_size=obs.batch_size)
        self.actions.append(out["action"].numpy().copy())
        return out


@pytest.mark.parametrize("linked", [False, True])
@pytest.mark.parametrize("name", list(NETS))
def test_every_frames_action_is_the_networks_on_that_frame_alone(name, linked, monkeypatch):
    net, data = NETS[name](), _data(linked)
    seqs = np.array([0, 2, 1])
    widths = rollout.frame_widths(data, seqs)
    widths[3] = WIDE  # a frame at the data's width (not a multiple of ROW_STEP): alone
    assert (widths % frame_batches.ROW_STEP == 0).sum() > 10
    monkeypatch.setattr(rollout, "frame_widths", lambda d, s: widths)
    reference = _FrameByFrame(net)
    rollout.run_batch(data, core.EnvConfig(window=None), sequences=seqs, policy=reference)
    planned = frame_batches.covariance_actions(net, data, seqs, widths)
    assert len(reference.actions) == len(widths)
    for t, expected in enumerate(reference.actions):
        np.testing.assert_array_equal(planned.frame(t), expected, err_msg=f"frame {t}")
    acted = sum(bool((a != 0).any()) for a in reference.actions)
    assert acted > len(widths) // 2  # the network acts (not the constant covariance)


def _tables_equal(a: dict, b: dict) -> None:
    assert a.keys() == b.keys() and sum(len(t) for t in a.values()) > 0
    for name in a:
        for f in ("frame", "track_id", "box3d", "score", "alpha", "box2d"):
            np.testing.assert_array_equal(getattr(a[name], f), getattr(b[name], f),
                                          err_msg=f"{name} {f}")


@pytest.mark.parametrize("batch_size", [1, 3])
@pytest.mark.parametrize("name", ["v2v4real_ppo.pt", "small layers"])
def test_the_runners_files_are_those_of_the_frame_by_frame_path(name, batch_size):
    net, data = NETS[name](), _data(False)
    config = core.EnvConfig(window=None)
    planned = core.rollout_tracks(data, config=config, policy=covariance_module(net),
                                  batch_size=batch_size)
    by_frame = core.rollout_tracks(data, config=config, policy=_FrameByFrame(net),
                                   batch_size=batch_size)
    _tables_equal(planned, by_frame)


def test_a_checkpoints_actor_plans_its_frames_and_a_bev_network_does_not():
    actor = load_actor("checkpoints/v2v4real_ppo.pt", factory=False)
    assert actor.planned_actions is not None
    data, seqs = _data(False), np.array([0])
    widths = rollout.frame_widths(data, seqs)
    assert isinstance(rollout._planned(actor, data, seqs, widths), frame_batches.FrameActions)
    no_features = dataclasses.replace(data, pos=None, pos_valid=None)
    assert rollout._planned(actor, no_features, seqs, widths) is None  # observed frame by frame
    bev = covariance_module(load_policy("checkpoints/synthetic_ppo.pt").eval())
    assert bev.planned_actions(data, seqs, widths) is None
    with pytest.raises(ValueError, match="without BEV maps"):
        frame_batches.covariance_actions(bev.module.net, data, seqs, widths)


def test_a_per_cav_network_of_another_cav_count_is_refused():
    net = _random_net(hidden=(4,), shared=False, num_cavs=3)
    with pytest.raises(ValueError, match="observation has 2 CAVs, the per-CAV network 3"):
        frame_batches.covariance_actions(net, _data(False), [0], np.array([16]))


def test_frames_are_grouped_by_width_within_the_chunk_and_odd_widths_run_alone(monkeypatch):
    monkeypatch.setattr(frame_batches, "CHUNK_ROWS", 128)
    widths = np.array([16, 32, 16, 40, 16, 16, 32, 40])
    groups = frame_batches._groups(widths, slots=2)  # 128 // (2 * 16) = 4 frames of 16
    assert [g.tolist() for g in groups] == [[0, 2, 4, 5], [1, 6], [3], [7]]
    assert [g.tolist() for g in frame_batches._groups(np.array([96, 96]), slots=2)] == [[0],
                                                                                        [1]]
