"""The functional env: data, episodes, reset/step, gradients, batched rollouts."""

from __future__ import annotations

import functools

import numpy as np
import pytest
import torch

from trackenv import tracker
from trackenv.data import synthetic
from trackenv.data.v2v4real import write_tracking
from trackenv.envs import functional as core
from trackenv.envs.rollout import run_batch
from trackenv.envs.track_data import pad_detections
from trackenv.policy.covariance_network import CovarianceNet, covariance_module

REFERENCE = "multisensor_constant_cov"  # the dmstrack preset, constant covariance (AMOTA 0.418)


@functools.lru_cache(maxsize=1)
def _scenario():
    return synthetic.generate(synthetic.SynthConfig.default(sequences=3, frames=30), seed=1)


@functools.lru_cache(maxsize=2)
def _data(dtype=torch.float32) -> core.TrackData:
    return core.from_scenario(_scenario()).to(dtype)


@functools.lru_cache(maxsize=1)
def _together() -> dict:
    """Zero-action tracks of the three synthetic sequences, run as one batch."""
    return core.rollout_tracks(_data(), config=core.EnvConfig())


def _zeros(obs):
    return torch.zeros(obs["boxes"].shape[:-1] + (core.ACTION_DIM,), dtype=obs["boxes"].dtype)


def _tables_equal(a, b) -> None:
    assert len(a) == len(b)
    for f in ("frame", "track_id", "box3d", "score", "alpha", "box2d", "truncation", "occlusion"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)
    assert list(a.type) == list(b.type)


def test_synthetic_data_layout():
    sc, data = _scenario(), _data()
    n, t, c, d = data.det_mask.shape
    assert (n, c) == (3, 2) and t == 30
    assert data.bev is not None and data.bev.shape[:4] == (n, t, c, d)
    seq = sc.sequences[1]
    det = seq.cav[1]
    frame = int(det.frame[5])
    rows = np.flatnonzero(det.frame == frame)
    k = len(rows)
    # CAV 1's detections of that frame, in file order, then padding
    np.testing.assert_allclose(data.boxes[1, frame, 1, :k].numpy(),
                               det.box[rows].astype(np.float32))
    assert data.det_mask[1, frame, 1].sum() == k
    np.testing.assert_array_equal(data.bev[1, frame, 1, :k].numpy(), det.bev[rows])
    np.testing.assert_allclose(data.pose[1, frame].numpy(),
                               seq.cav_pose[:, frame].astype(np.float32))
    assert data.pose_valid.all()
    n_labels = int((seq.labels.frame == frame).sum())
    assert data.gt_mask[1, frame].sum() == n_labels


def test_env_config_validation():
    for kwargs in ({"preset": "nope"}, {"window": 0}, {"action_scale": 0.0}, {"gate": -1.0},
                   {"dtype": "float16"}):
        with pytest.raises(ValueError):
            core.EnvConfig(**kwargs)
    assert core.EnvConfig(dtype="float64").torch_dtype == torch.float64
    assert core.EnvConfig().torch_dtype == torch.float32  # the dmstrack preset


def test_sample_episodes_cover_windows_and_are_seeded():
    data = _data()
    gen = lambda s: torch.Generator().manual_seed(s)  # noqa: E731
    a = core.sample_episodes(data, 200, window=10, generator=gen(0))
    b = core.sample_episodes(data, 200, window=10, generator=gen(0))
    assert (a == b).all()
    assert ((a["start"] >= 0) & (a["start"] + a["length"] <= data.length[a["seq"]])).all()
    assert (a["length"] == 10).all() and set(a["seq"].tolist()) == {0, 1, 2}
    whole = core.sample_episodes(data, 20, window=None, generator=gen(1))
    assert (whole["start"] == 0).all() and (whole["length"] == data.length[whole["seq"]]).all()
    with pytest.raises(ValueError, match="window"):
        core.sample_episodes(data, 2, window=31, generator=gen(0))
    with pytest.raises(ValueError):
        core.whole_sequences(data, [3])


def test_window_draws_are_uniform_over_windows_from_one_randint():
    """Each draw is window ``k`` of the ``total`` windows, ``k`` from one ``torch.randint``: the
    windows counted in creation order (sequence by sequence, start by start)."""
    data = _data()
    windows = [(s, t) for s in range(data.num_sequences)
               for t in range(int(data.length[s]) - 10 + 1)]
    drawn = core.sample_episodes(data, 300, window=10, generator=torch.Generator().manual_seed(4))
    k = torch.randint(len(windows), (300,), generator=torch.Generator().manual_seed(4))
    assert [(s, t) for s, t in zip(drawn["seq"].tolist(), drawn["start"].tolist(),
                                   strict=True)] == [windows[i] for i in k.tolist()]
    assert drawn["seq"].dtype == drawn["start"].dtype == drawn["length"].dtype == torch.int64


def test_reset_step_shapes_truncation_and_reward():
    data, cfg = _data(), core.EnvConfig(window=4)
    episodes = core.sample_episodes(data, 3, window=4, generator=torch.Generator().manual_seed(2))
    state, obs = core.reset(data, episodes, config=cfg)
    seq, start = episodes["seq"], episodes["start"]
    torch.testing.assert_close(obs["boxes"], data.boxes[seq, start])
    assert not obs["tracks_valid"].any() and (obs["t"] == 0).all()
    assert obs["pos"].shape == obs["boxes"].shape[:-1] + (18,) and "bev" in obs.keys()
    for k in range(4):
        state, obs, reward, done = core.step(data, state, _zeros(obs), config=cfg)
        assert reward.shape == (3, 1) and (reward <= 0).all()
        assert done.shape == (3, 1) and bool(done.all()) == (k == 3)
    assert (state["t"] == 4).all()
    # a done environment tracks nothing more
    state2, _, reward, done = core.step(data, state, _zeros(obs), config=cfg)
    assert (reward == 0).all() and done.all() and (state2["t"] == 4).all()


def test_reward_is_minus_mean_tracking_error():
    data, cfg = _data(), core.EnvConfig(window=3)
    episodes = core.whole_sequences(data, [0, 2])
    state, obs = core.reset(data, episodes, config=cfg)
    trk_cfg = cfg.tracker_config()
    trk = tracker.init_state(2, trk_cfg)
    for t in range(3):
        state, obs, reward, _ = core.step(data, state, _zeros(obs), config=cfg)
        trk, out = tracker.step(trk, data.boxes[[0, 2], t], data.score[[0, 2], t],
                                data.det_mask[[0, 2], t], trk_cfg)
        total, pairs = tracker.tracking_loss(out, data.gt_boxes[[0, 2], t],
                                             data.gt_mask[[0, 2], t], gate=cfg.gate)
        assert (pairs > 0).all()
        torch.testing.assert_close(reward[:, 0], -total / pairs)
        emitted = out["emit"].sum(1)
        assert torch.equal(obs["tracks_valid"].sum(1), emitted)


@pytest.mark.parametrize("kind", ["error", "iou"])
def test_detection_reward_is_the_term_of_the_track_it_updated(kind):
    data = _data()
    cfg = core.EnvConfig(window=4, detection_reward=kind)
    state, obs = core.reset(data, core.whole_sequences(data, [0, 1]), config=cfg)
    assert not obs["detection_scored"].any() and (obs["detection_reward"] == 0).all()
    trk_cfg = cfg.tracker_config()
    trk = tracker.init_state(2, trk_cfg)
    scored_updates = 0
    for t in range(4):
        plain = core.step(data, state, _zeros(obs), config=core.EnvConfig(window=4))
        state, obs, reward, _ = core.step(data, state, _zeros(obs), config=cfg)
        torch.testing.assert_close(reward, plain[2], rtol=0, atol=0)  # the scalar is unchanged
        trk, out = tracker.step(trk, data.boxes[:2, t], data.score[:2, t], data.det_mask[:2, t],
                                trk_cfg)
        _, _, value, paired = tracker.track_terms(out, data.gt_boxes[:2, t],
                                                  data.gt_mask[:2, t], gate=cfg.gate,
                                                  measure=kind)
        value = value if kind == "iou" else -value
        r, scored = obs["detection_reward"], obs["detection_scored"]
        k = out["det_track"]
        assert not (scored & (out["det_born"] | ~data.det_mask[:2, t])).any()
        assert (r[~scored] == 0).all()
        for b, c, d in scored.nonzero().tolist():
            assert paired[b, k[b, c, d]]
            assert float(r[b, c, d]) == float(value[b, k[b, c, d]])
        updated = (k >= 0) & ~out["det_born"]
        unpaired = updated & ~scored
        for b, c, d in unpaired.nonzero().tolist():
            assert not paired[b, k[b, c, d]]
        if kind == "iou":
            assert ((r[scored] >= 0) & (r[scored] <= 1)).all()
        scored_updates += int(scored.sum())
    assert scored_updates > 0


def test_where_reset_merges_per_environment():
    data, cfg = _data(), core.EnvConfig(window=5)
    old, obs = core.reset(data, core.whole_sequences(data, [0, 1]), config=cfg)
    for _ in range(3):
        old, obs, _, _ = core.step(data, old, _zeros(obs), config=cfg)
    fresh, _ = core.reset(data, core.whole_sequences(data, [2, 2]), config=cfg)
    merged = core.where_reset(torch.tensor([True, False]), fresh, old)
    assert merged["seq"].tolist() == [2, 1] and merged["t"].tolist() == [0, 3]
    assert not merged["tracker", "alive"][0].any()
    k = old["tracker", "alive"].shape[1]
    for key in (("tracker", "alive"), ("tracker", "x"), ("tracker", "extra", "row")):
        assert torch.equal(merged[key][1, :k], old[key][1]), key
    assert (old["tracker", "extra", "row"][1][old["tracker", "alive"][1]] >= 0).all()
    with pytest.raises(ValueError, match="same keys"):
        core.where_reset(torch.tensor([True, False]), fresh.exclude(("tracker", "extra")), old)


def test_rollout_tracks_do_not_depend_on_batching_and_untrained_policy_is_zero():
    data, cfg = _data(), core.EnvConfig()
    together = _together()
    alone = core.rollout_tracks(data, config=cfg, batch_size=1)
    assert together.keys() == alone.keys() == {"0000", "0001", "0002"}
    for name in together:
        _tables_equal(together[name], alone[name])
    policy = covariance_module(CovarianceNet())
    with_net = core.rollout_tracks(data, config=cfg, sequences=[0], policy=policy)
    _tables_equal(with_net["0000"], together["0000"])  # ids start afresh with the first one


def test_rollout_tracks_equal_the_sequence_runner_on_synthetic_data():
    cfg = core.EnvConfig()
    sc = _scenario()
    batch = pad_detections([(e, list(s.detections)) for e, s in zip(sc.seqmap, sc.sequences,
                                                                   strict=True)])
    tables, _ = run_batch(batch, cfg.tracker_config())
    ours = _together()
    for entry, table in zip(sc.seqmap, tables, strict=True):
        _tables_equal(ours[entry.name], table)


def _rebased_lines(path) -> list[list[str]]:
    """A result file's fields per line, the id made relative to the file's smallest id."""
    rows = [line.split() for line in path.read_text().splitlines()]
    first = min((int(r[1]) for r in rows), default=0)
    return [[r[0], str(int(r[1]) - first)] + r[2:] for r in rows]


def test_zero_actions_reproduce_the_constant_covariance_tracks_on_v2v4real(v2v4real, tmp_path):
    """The whole test split through the env with zero actions, as one batch: line for line the
    reference multi-sensor KF (the ``dmstrack`` preset; ids there restart at 0 per sequence,
    ours run on across sequences, so ids are compared relative to each file's first)."""
    data = core.load_v2v4real(v2v4real, split="test").to(torch.float32)
    assert not data.pose_valid[:, :, 1].any() and data.bev is None
    ours = core.rollout_tracks(data, config=core.EnvConfig(window=None))
    assert list(ours) == [e.name for e in data.entries]
    ref_dir = v2v4real / "reference" / "tracks" / REFERENCE
    for name, table in ours.items():
        write_tracking(tmp_path / f"{name}.txt", table)
        assert _rebased_lines(tmp_path / f"{name}.txt") == _rebased_lines(ref_dir / f"{name}.txt")


def _window_loss(data, cfg, episodes, actions):
    """Summed reward of one episode driven by ``actions (T, B, C, D, 10)``, and its tracks."""
    state, obs = core.reset(data, episodes, config=cfg)
    total, ids = 0.0, []
    for a in actions:
        state, obs, reward, _ = core.step(data, state, a, config=cfg)
        total = total + reward.sum()
        ids.append(obs["tracks_track_id"].clone())
    return total, torch.stack(ids)


def test_summed_reward_gradient_matches_finite_differences():
    data = _data(torch.float64)
    cfg = core.EnvConfig(window=10, dtype="float64")
    episodes = core.sample_episodes(data, 1, window=10, generator=torch.Generator().manual_seed(5))
    c, d = data.num_cavs, data.max_detections
    gen = torch.Generator().manual_seed(0)
    base = 0.3 * (2 * torch.rand(10, 1, c, d, core.ACTION_DIM, generator=gen,
                                 dtype=torch.float64) - 1)
    actions = base.clone().requires_grad_(True)
    total, ids = _window_loss(data, cfg, episodes, actions)
    (grad,) = torch.autograd.grad(total, actions)
    assert grad.abs().sum() > 0
    seq, start = int(episodes["seq"][0]), int(episodes["start"][0])
    mask = data.det_mask[seq, start:start + 10].unsqueeze(1).unsqueeze(-1)
    assert (grad[~mask.expand_as(grad)] == 0).all()  # padded entries are ignored
    eps = 1e-6
    for k in range(3):
        direction = torch.randn(base.shape, generator=gen, dtype=torch.float64) * mask
        with torch.no_grad():
            plus, ids_p = _window_loss(data, cfg, episodes, base + eps * direction)
            minus, ids_m = _window_loss(data, cfg, episodes, base - eps * direction)
        assert torch.equal(ids_p, ids) and torch.equal(ids_m, ids), k  # same associations
        fd = (plus - minus) / (2 * eps)
        analytic = (grad * direction).sum()
        assert float(analytic) == pytest.approx(float(fd), rel=1e-5, abs=1e-8)


def test_track_data_to_keeps_masks_and_changes_floats():
    data = _data()
    d64 = data.to(torch.float64)
    assert d64.boxes.dtype == torch.float64 and d64.bev.dtype == torch.float64
    assert d64.det_mask is data.det_mask
    torch.testing.assert_close(d64.boxes, data.boxes.to(torch.float64), rtol=0, atol=0)


def test_partial_reset_restarts_only_the_masked_envs():
    data, cfg = _data(), core.EnvConfig(window=5, detection_reward="error")
    state, obs = core.reset(data, core.whole_sequences(data, [0, 1]), config=cfg)
    for _ in range(3):
        state, obs, _, _ = core.step(data, state, _zeros(obs), config=cfg)
    mask = torch.tensor([True, False])
    new_state, new_obs = core.partial_reset(data, state, obs, mask,
                                            core.whole_sequences(data, [2, 2]), config=cfg)
    fresh_state, fresh_obs = core.reset(data, core.whole_sequences(data, [2]), config=cfg)
    assert new_obs.keys() == obs.keys()
    for key in obs.keys():
        assert torch.equal(new_obs[key][1], obs[key][1]), key  # kept, step-made keys included
        assert torch.equal(new_obs[key][0], fresh_obs[key][0]), key
    assert new_state["t"].tolist() == [0, 3] and new_state["seq"].tolist() == [2, 1]
    # the kept env goes on exactly as without the reset
    a = core.step(data, new_state, _zeros(obs), config=cfg)
    b = core.step(data, state, _zeros(obs), config=cfg)
    assert torch.equal(a[2][1], b[2][1])
    assert torch.equal(a[1]["tracks_box"][1], b[1]["tracks_box"][1])
    all_state, _ = core.partial_reset(data, state, obs, None, core.whole_sequences(data, [2, 2]),
                                      config=cfg)
    assert (all_state["t"] == 0).all() and fresh_state["seq"].item() == 2


def test_env_data_pads_to_max_detections_without_changing_the_episode():
    data = _data()
    d = data.max_detections
    cfg = core.EnvConfig(window=4, max_detections=d + 7, max_tracks=4 * d + 3)
    wide = core.env_data(data, cfg)
    assert wide.max_detections == d + 7 and wide.pos.shape[:4] == wide.det_mask.shape
    assert not wide.det_mask[..., d:].any() and (wide.row[..., d:] == -1).all()
    episodes = core.whole_sequences(data, [0, 1])
    runs = []
    for dat, c in ((data, core.EnvConfig(window=4)), (wide, cfg)):
        state, obs = core.reset(dat, episodes, config=c)
        rewards = []
        for _ in range(4):
            state, obs, reward, _ = core.step(dat, state, _zeros(obs), config=c)
            rewards.append(reward)
        runs.append((torch.cat(rewards), obs))
    assert torch.equal(runs[0][0], runs[1][0])
    assert torch.equal(runs[0][1]["pos"], runs[1][1]["pos"][:, :, :d])
    assert runs[1][1]["tracks_box"].shape == (2, 4 * d + 3, 7)
    with pytest.raises(ValueError, match=f"more than max_detections = {d - 1}"):
        core.env_data(data, core.EnvConfig(max_detections=d - 1))
    with pytest.raises(ValueError, match="max_tracks"):
        core.EnvConfig(max_tracks=0)


def test_step_rejects_a_wrong_action_shape():
    data, cfg = _data(), core.EnvConfig(window=4)
    state, obs = core.reset(data, core.whole_sequences(data, [0, 1]), config=cfg)
    for bad in (torch.zeros(core.ACTION_DIM), _zeros(obs)[:1], _zeros(obs)[:, :, :1]):
        with pytest.raises(ValueError, match="action must have shape"):
            core.step(data, state, bad, config=cfg)


def _assert_same(numpy_tree: dict, torch_tree, path: str = "") -> None:
    """Every array of a numpy state / observation equals (bitwise) the torch one's tensor."""
    reference = (torch_tree if isinstance(torch_tree, (dict, tracker.TrackBank))
                 else core.to_numpy(torch_tree))
    numpy_tree, reference = (t.to_dict() if isinstance(t, tracker.TrackBank) else t
                             for t in (numpy_tree, reference))
    assert set(numpy_tree) == set(reference), path
    for key, value in numpy_tree.items():
        if isinstance(value, (dict, tracker.TrackBank)):
            _assert_same(value, reference[key], f"{path}/{key}")
            continue
        other = reference[key]
        other = other.detach().numpy() if isinstance(other, torch.Tensor) else other
        assert value.dtype == other.dtype, f"{path}/{key}"
        np.testing.assert_array_equal(value, other, err_msg=f"{path}/{key}")


def _track_tracker(kind: str | None):
    """None (no track actions), the dmstrack rule, or the strict configuration (min_hits 0 +
    the shipped synthetic existence model)."""
    if kind != "existence":
        return None
    from pathlib import Path

    from trackenv.tracker.existence_model import load_existence

    params, hidden = load_existence(Path(__file__).resolve().parents[1] / "checkpoints"
                                    / "synthetic_existence.json")
    return tracker.TrackerConfig.preset("dmstrack", min_hits=0, existence=params,
                                        existence_hidden=hidden)


@pytest.mark.parametrize("dtype, detection_reward, link, gate, track", [
    ("float32", None, False, 4.0, None), ("float64", "error", False, 2.7, None),
    ("float32", "iou", True, 3.3, None), ("float32", None, False, 4.0, "rule"),
    ("float64", "error", True, 4.0, "existence")])
def test_numpy_path_equals_the_torch_path(dtype, detection_reward, link, gate, track):
    """The inference path (numpy state, :func:`core.reset` on numpy episodes) gives the torch
    path's observations, rewards, done flags and tracker state bit for bit, through a partial
    reset and past an episode's end; the torch path runs with gradients (torch tracker). With
    random life-cycle actions too (``track``: behind the rule, or an existence model)."""
    cfg = core.EnvConfig(window=4, dtype=dtype, detection_reward=detection_reward, gate=gate,
                         latency_ms=150.0 if link else 0.0, jitter_ms=60.0 if link else 0.0,
                         track_actions=track is not None, tracker=_track_tracker(track))
    data = core.env_data(_data(), cfg)
    draw = functools.partial(core.sample_episodes, data, 3, window=4)
    episodes = draw(generator=torch.Generator().manual_seed(0))
    state_t, obs_t = core.reset(data, episodes, config=cfg)
    state_n, obs_n = core.reset(data, core.to_numpy(episodes), config=cfg)
    gen = torch.Generator().manual_seed(1)
    rewarded = False
    for k in range(6):  # the step after the end of the episodes tracks nothing
        _assert_same(obs_n, obs_t)
        if k == 2:  # environment 1 restarts
            fresh = draw(generator=torch.Generator().manual_seed(2))
            mask = torch.tensor([False, True, False])
            state_t, obs_t = core.partial_reset(data, state_t, obs_t, mask, fresh, config=cfg)
            state_n, obs_n = core.partial_reset(data, state_n, obs_n, mask.numpy(),
                                                core.to_numpy(fresh), config=cfg)
            _assert_same(obs_n, obs_t)
        action = 2 * torch.rand(obs_t["score"].shape + (core.ACTION_DIM,), generator=gen,
                                dtype=cfg.torch_dtype) - 1
        action_t, action_n = action.requires_grad_(), action.detach().numpy()
        if track is not None:
            decision = 2 * torch.rand(obs_t["track_mask"].shape + (3,), generator=gen,
                                      dtype=cfg.torch_dtype) - 1
            action_t = {"residuals": action_t, "track": decision}
            action_n = {"residuals": action_n, "track": decision.numpy()}
        state_t, obs_t, reward_t, done_t = core.step(data, state_t, action_t, config=cfg)
        assert obs_t["tracks_box"].requires_grad  # the torch tracker ran
        state_n, obs_n, reward_n, done_n = core.step(data, state_n, action_n, config=cfg)
        assert isinstance(reward_n, np.ndarray)
        assert isinstance(state_n["tracker"], tracker.TrackBank)
        np.testing.assert_array_equal(reward_n, reward_t.detach().numpy())
        np.testing.assert_array_equal(done_n, done_t.numpy())
        _assert_same(state_n, state_t)
        rewarded |= bool((reward_n < 0).any() and obs_n["tracks_valid"].any())
    assert rewarded and done_n.all()


def test_tracking_loss_on_numpy_outputs_equals_torch():
    """:func:`trackenv.tracker.track_terms` on a numpy step output gives the torch output's
    values (float64: bit for bit, every measure)."""
    cfg = tracker.TrackerConfig.preset("dmstrack", dtype="float64")
    data = _data(torch.float64)
    bank = tracker.TrackBank.empty(2, cfg)
    for t in range(5):
        frame = tracker.FrameInputs(data.boxes[:2, t].numpy(), data.score[:2, t].numpy(),
                                    data.det_mask[:2, t].numpy())
        bank, out = tracker.step_frame(bank, frame, cfg)
    gt, gt_mask = data.gt_boxes[:2, 4], data.gt_mask[:2, 4]
    out_t = {k: torch.from_numpy(v) for k, v in out.items() if k in ("box", "alive")}
    for measure in tracker.TRACK_TERMS:
        got = tracker.track_terms(out, gt.numpy(), gt_mask.numpy(), measure=measure)
        want = tracker.track_terms(out_t, gt, gt_mask, measure=measure)
        assert got[1].sum() > 0  # pairs exist
        for g, w in zip(got, want, strict=True):
            np.testing.assert_array_equal(g, w.numpy())
