"""The sequence runner at tracker speed (issue 30): one torch thread and inference mode around
the loop (restored after), each frame padded to its own detections, and the files unchanged by
either (shipped policies included)."""

from __future__ import annotations

import dataclasses
import functools

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from trackenv import tracker
from trackenv.data import synthetic
from trackenv.envs import functional as core
from trackenv.envs import rollout
from trackenv.policy.actors import Actor, actor_config, load_actor
from trackenv.policy.covariance_network import covariance_module, load_policy
from trackenv.policy.lifecycle_network import LifecycleActor, LifecycleNet, LifecycleNetConfig

WIDE = 150  # the synthetic frames hold far fewer detections: most of this is padding


@functools.lru_cache(maxsize=1)
def _data() -> core.TrackData:
    scenario = synthetic.generate(synthetic.SynthConfig.default(sequences=3, frames=25), seed=3)
    return core.from_scenario(scenario).to(torch.float32)


def _tables_equal(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for name in a:
        for f in ("frame", "track_id", "box3d", "score", "alpha", "box2d"):
            np.testing.assert_array_equal(getattr(a[name], f), getattr(b[name], f),
                                          err_msg=f"{name} {f}")


def test_frame_widths_follow_the_last_real_detection_in_steps():
    mask = torch.zeros(2, 4, 2, 40, dtype=torch.bool)  # (N, T, C, D)
    mask[0, 0, 1, 16] = True     # slot 16: 17 slots -> 32
    mask[1, 1, 0, :3] = True     # 3 slots -> 16
    mask[0, 2, 0, 39] = True     # the last slot: D itself (40, not 48)
    data = dataclasses.replace(_data(), det_mask=mask)
    np.testing.assert_array_equal(rollout.frame_widths(data, np.array([0, 1])),
                                  [32, 16, 40, 16])  # frame 3: nothing, one step
    np.testing.assert_array_equal(rollout.frame_widths(data, np.array([1])), [16, 16, 16, 16])


def test_narrowed_data_are_views_of_the_first_slots():
    data = _data().padded(WIDE)
    cut = data.narrowed(16)
    assert cut.boxes.shape[3] == cut.det_mask.shape[3] == cut.row.shape[3] == 16
    assert cut.boxes.data_ptr() == data.boxes.data_ptr()
    assert data.narrowed(WIDE) is data and data.narrowed(WIDE + 1) is data


def _full_width(monkeypatch):
    """The runner as it was: every frame at the data's width."""
    monkeypatch.setattr(rollout, "frame_widths",
                        lambda data, seqs: np.full(data.det_mask.shape[1], data.max_detections))


def _pass_through(obs: TensorDict) -> TensorDict:
    action = TensorDict(residuals=torch.zeros(obs["boxes"].shape[:-1] + (core.ACTION_DIM,)),
                        track=torch.full(obs["track_mask"].shape + (3,), 0.3),
                        batch_size=obs.batch_size)
    return TensorDict(action=action, batch_size=obs.batch_size)


@pytest.mark.parametrize("case", ["rule", "synthetic_ppo.pt", "v2v4real_ppo.pt",
                                  "v2v4real_link_ppo.pt", "v2v4real_lifecycle_ppo.pt",
                                  "track actions"])
def test_padding_per_frame_gives_the_files_of_the_full_width(case, monkeypatch):
    """Tables of the runner with each frame at its own width equal (bitwise) those of every
    frame at the data's (padded) width: the rule, shipped policies, life-cycle actions."""
    policy, config = None, core.EnvConfig(window=None)
    if case == "track actions":
        policy, config = _pass_through, core.EnvConfig(window=None, track_actions=True)
    elif case == "synthetic_ppo.pt":  # with BEV maps, which only the synthetic data have
        policy = covariance_module(load_policy(f"checkpoints/{case}").eval())
    elif case != "rule":  # as trackenv track --policy loads and runs them
        policy = load_actor(f"checkpoints/{case}", factory=False)
        config = actor_config(policy, config.tracker_config())
    data = core.env_data(_data(), config).padded(WIDE)  # positional features padded too
    per_frame = core.rollout_tracks(data, config=config, policy=policy)
    _full_width(monkeypatch)
    full = core.rollout_tracks(data, config=config, policy=policy)
    _tables_equal(per_frame, full)
    assert sum(len(t) for t in full.values()) > 0


def test_the_loop_runs_on_one_thread_in_inference_mode_and_restores_the_threads():
    seen = []

    def policy(obs: TensorDict) -> TensorDict:
        seen.append((torch.get_num_threads(), torch.is_inference_mode_enabled()))
        return TensorDict(action=torch.zeros(obs["boxes"].shape[:-1] + (core.ACTION_DIM,)),
                          batch_size=obs.batch_size)

    data = core.env_data(_data(), core.EnvConfig())
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        rollout.run_batch(data, core.EnvConfig(), sequences=[0], policy=policy)
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)
    assert seen and set(seen) == {(1, True)}
    assert not torch.is_inference_mode_enabled()


class _WidthRecorder:
    """A policy that may see each frame at its own width, recording the widths it saw."""

    any_width = True

    def __init__(self):
        self.widths = []

    def __call__(self, obs: TensorDict) -> TensorDict:
        self.widths.append(obs["boxes"].shape[2])
        return TensorDict(action=torch.zeros(obs["boxes"].shape[:-1] + (core.ACTION_DIM,)),
                          batch_size=obs.batch_size)


def test_an_any_width_policy_sees_each_frame_at_its_own_width():
    data = core.env_data(_data(), core.EnvConfig()).padded(WIDE)
    policy = _WidthRecorder()
    rollout.run_batch(data, core.EnvConfig(), sequences=[0, 1], policy=policy)
    expected = rollout.frame_widths(data, np.array([0, 1]))
    assert policy.widths == expected.tolist() and max(expected) < WIDE


def _crowded(frame: int = 8, crowd: int = 600) -> core.TrackData:
    """The synthetic data with ``crowd`` extra far-apart boxes in sequence 0's ``frame`` (CAV
    0): a crowd of tracks born at once, which then dies."""
    data = _data().padded(WIDE + crowd)
    n_real = int(data.det_mask[0, frame, 0].sum())
    slots = slice(n_real, n_real + crowd)
    boxes, score, mask, row = (x.clone() for x in (data.boxes, data.score, data.det_mask,
                                                   data.row))
    boxes[0, frame, 0, slots] = boxes[0, frame, 0, 0]
    boxes[0, frame, 0, slots, 0] = 1000.0 + 20.0 * torch.arange(crowd)  # x: 20 m apart
    score[0, frame, 0, slots], mask[0, frame, 0, slots] = 0.01, True
    row[0, frame, 0, slots] = row[0, frame, 0, 0]
    return dataclasses.replace(data, boxes=boxes, score=score, det_mask=mask, row=row)


def test_the_bank_shrinks_after_a_crowd_and_the_files_stay(monkeypatch):
    data, config = _crowded(), core.EnvConfig(window=None)
    capacities = []

    def collect(bank, out):
        capacities.append(bank.capacity)
        return np.zeros(bank.alive.shape + (0,))

    tables, _, _ = rollout.run_batch(data, config, collect=collect)
    assert max(capacities) >= 600 > capacities[-1]  # grown for the crowd, cut back after
    monkeypatch.setattr(tracker.TrackBank, "shrunk", lambda bank, cfg: bank)
    kept, _, _ = rollout.run_batch(data, config, collect=collect)
    _tables_equal(dict(enumerate(tables)), dict(enumerate(kept)))


def test_an_action_of_another_width_than_observed_is_an_error():
    data = core.env_data(_data(), core.EnvConfig()).padded(WIDE)

    def policy(obs: TensorDict) -> TensorDict:  # one detection slot short
        shape = obs["boxes"].shape[:2] + (WIDE - 1, core.ACTION_DIM)
        return TensorDict(action=torch.zeros(shape), batch_size=obs.batch_size)

    with pytest.raises(ValueError, match=f"D = {WIDE} .the observation's., got"):
        rollout.run_batch(data, core.EnvConfig(), sequences=[0], policy=policy)


def test_the_observed_track_width_keeps_each_row_in_its_place_modulo_16():
    for slots in (1, 5, 16, 17, 176, 301):
        for live in range(0, slots + 1):
            width = rollout.track_width(live, slots)
            assert width == slots or (width >= live + rollout.WIDTH_STEP
                                      and (slots - width) % rollout.WIDTH_STEP == 0)
            assert live <= width <= slots
    assert rollout.track_width(25, 176) == 48


def _small_lifecycle_actor() -> Actor:
    """A life-cycle actor of small layers (whose matrix products round by row alignment)."""
    torch.manual_seed(4)
    net = LifecycleNet(LifecycleNetConfig(hidden=(8,)))
    with torch.no_grad():
        for p in net.parameters():
            p.add_(0.7 * torch.randn_like(p))
    module = LifecycleActor(net.eval())
    return Actor(module, "small", track_score_scale=2.0, any_width=True,
                 frame_action=module.deterministic_action)


@pytest.mark.parametrize("batch_size", [1, 3])
@pytest.mark.parametrize("name", ["v2v4real_lifecycle_ppo.pt", "small layers"])
def test_a_lifecycle_actor_on_its_live_tracks_gives_the_files_of_all_slots(name, batch_size,
                                                                          monkeypatch):
    """A life-cycle policy observing each frame's live tracks only (its numpy
    ``frame_action``) gives the tables of it observing every one of the ``M`` slots through
    its TensorDict module."""
    actor = (_small_lifecycle_actor() if name == "small layers" else
             load_actor(f"checkpoints/{name}", factory=False))
    config = actor_config(actor, core.EnvConfig(window=None).tracker_config())
    data = core.env_data(_data(), config).padded(WIDE)
    widths = []
    cut = rollout.track_width
    monkeypatch.setattr(rollout, "track_width",
                        lambda live, slots: widths.append((cut(live, slots), slots)) or
                        cut(live, slots))
    live = core.rollout_tracks(data, config=config, policy=actor, batch_size=batch_size)
    assert any(w < slots for w, slots in widths)
    monkeypatch.setattr(rollout, "track_width", lambda live, slots: slots)
    every = core.rollout_tracks(data, config=config, batch_size=batch_size,
                                policy=dataclasses.replace(actor, frame_action=None))
    _tables_equal(live, every)


def test_a_track_action_of_another_width_than_observed_is_an_error():
    data = core.env_data(_data(), core.EnvConfig()).padded(WIDE)

    class _Short:  # one track slot short of what it observes
        any_width = True

        def frame_action(self, obs):
            return {"residuals": np.zeros(obs["det_mask"].shape + (core.ACTION_DIM,)),
                    "track": np.zeros((len(obs["t"]), obs["track_mask"].shape[1] - 1, 3))}

    with pytest.raises(ValueError, match=r"action\['track'\] must have shape \(B, M, 3\) "
                                         r"with M = \d+ \(the observation's\), got"):
        rollout.run_batch(data, core.EnvConfig(track_actions=True), sequences=[0],
                          policy=_Short())
