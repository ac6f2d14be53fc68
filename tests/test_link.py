"""The V2V link: perfect links change nothing, a lost link is the receiver alone, seeded draws,
the channel's statistics, delivered detections counted, and the fusion of delayed detections."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scenes import moving_cars

from trackenv import cli, tracker
from trackenv.data import v2v_link as link
from trackenv.data.v2v4real import SeqMapEntry, write_detections, write_seqmap
from trackenv.data.v2v_link import LinkConfig
from trackenv.envs import functional as core
from trackenv.envs import track_data as padded
from trackenv.envs import tracking_runs as sequence
from trackenv.geometry.ego_motion import relative_motion
from trackenv.tracker import TrackerConfig


@pytest.fixture()
def cavs(tmp_path):
    rng = np.random.default_rng(0)
    entries = [SeqMapEntry("0000", 0, 29), SeqMapEntry("0001", 0, 19)]
    folders = {}
    for cav in ("ego", "1"):
        folder = tmp_path / "det" / cav
        for e in entries:
            write_detections(folder / f"{e.name}.txt",
                             moving_cars(rng, e.num_frames, offset=0.2 * (cav == "1")))
        write_seqmap(folder / "seqmap.txt", entries)
        folders[cav] = folder
    return tmp_path, folders


def _files(folder):
    return {p.name: p.read_bytes() for p in sorted(folder.glob("*.txt"))}


def _track(root, folders, name, *extra):
    out = root / name
    assert cli.main(["track", "--preset", "dmstrack", "--detections", *map(str, folders),
                     "--out", str(out), *extra]) == 0
    return _files(out)


def test_a_perfect_link_gives_byte_identical_files(cavs):
    root, f = cavs
    plain = _track(root, [f["ego"], f["1"]], "plain")
    assert plain == _track(root, [f["ego"], f["1"]], "zero", "--latency-ms", "0",
                           "--packet-loss", "0")


def test_a_lost_link_gives_the_receiver_alone(cavs):
    root, f = cavs
    alone = _track(root, [f["ego"]], "alone")
    assert alone == _track(root, [f["ego"], f["1"]], "lost", "--packet-loss", "1")
    assert alone == _track(root, [f["ego"], f["1"]], "lost_ge", "--packet-loss", "1",
                           "--loss-model", "gilbert_elliott", "--burst-length", "4")


def test_seeded_links_are_deterministic_and_seeds_differ(cavs):
    root, f = cavs
    args = ("--latency-ms", "150", "--jitter-ms", "50", "--packet-loss", "0.3")
    a = _track(root, [f["ego"], f["1"]], "a", *args, "--seed", "1")
    assert a == _track(root, [f["ego"], f["1"]], "b", *args, "--seed", "1")
    assert a != _track(root, [f["ego"], f["1"]], "c", *args, "--seed", "2")


def test_delivery_delays_and_drops_messages_and_counts_what_arrived(cavs):
    root, f = cavs
    entries = [SeqMapEntry("0000", 0, 29), SeqMapEntry("0001", 0, 19)]
    cfg = TrackerConfig.preset("dmstrack")
    full = sequence.track_sequences([f["ego"], f["1"]], entries, cfg)
    delayed = sequence.track_sequences([f["ego"], f["1"]], entries, cfg,
                                       links=(LinkConfig(latency_ms=200, packet_loss=0.5),))
    assert 0.3 < delayed.comm_mb / full.comm_mb < 0.7  # about half the messages arrive
    rng = np.random.default_rng(5)
    table = moving_cars(rng, 30)
    got, age = link.deliver(table, 0, 30, LinkConfig(latency_ms=250), link.link_rng(0, "s", 1))
    assert (age == 3).all()  # ceil(250 ms / 100 ms)
    np.testing.assert_array_equal(got.frame, table.frame[table.frame < 27] + 3)
    np.testing.assert_array_equal(got.box3d, table.box3d[table.frame < 27])


def test_delayed_boxes_move_into_the_receivers_frame_at_arrival():
    rng = np.random.default_rng(6)
    table = moving_cars(rng, 20)
    cfg, gen = LinkConfig(latency_ms=200), (lambda: link.link_rng(0, "s", 1))
    plain, _ = link.deliver(table, 0, 20, cfg, gen())
    still, _ = link.deliver(table, 0, 20, cfg, gen(), motion=np.zeros((20, 5)))
    np.testing.assert_array_equal(still.box3d, plain.box3d)
    poses = np.zeros((20, 4))
    poses[:, 0] = np.arange(20) * 0.5  # the receiver drives +0.5 m per frame along x
    motion = relative_motion(poses, "v2v4real")
    moved, age = link.deliver(table, 0, 20, cfg, gen(), motion=motion)
    np.testing.assert_allclose(moved.box3d[:, 3], plain.box3d[:, 3] - 0.5 * age)  # x, file order
    np.testing.assert_allclose(moved.box3d[:, [4, 5, 6]], plain.box3d[:, [4, 5, 6]])


@pytest.mark.parametrize("p, burst", [(0.3, 1.0), (0.3, 5.0), (0.1, 3.0)])
def test_loss_models_reach_their_rate_and_burst_length(p, burst):
    model = "bernoulli" if burst == 1.0 else "gilbert_elliott"
    lost = link.message_lost(LinkConfig(packet_loss=p, loss_model=model, burst_length=burst),
                             200_000, np.random.default_rng(0))
    assert lost.mean() == pytest.approx(p, abs=0.01)
    starts = np.flatnonzero(lost[1:] & ~lost[:-1]) + 1
    ends = np.flatnonzero(~lost[1:] & lost[:-1]) + 1
    n = min(len(starts), len(ends[ends > starts[0]]))
    mean_burst = (ends[ends > starts[0]][:n] - starts[:n]).mean()
    expect = burst if model == "gilbert_elliott" else 1.0 / (1.0 - p)
    assert mean_burst == pytest.approx(expect, rel=0.05)


def test_link_config_is_validated():
    for bad in ({"latency_ms": -1.0}, {"packet_loss": 1.5}, {"loss_model": "markov"},
                {"burst_length": 0.5}, {"frame_rate_hz": 0.0}, {"jitter_ms": float("nan")}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            LinkConfig(**bad)
    with pytest.raises(ValueError, match="unknown"):
        LinkConfig.from_dict({"latency": 1})


def _moving_track(age: int, lag_aware: bool, seen: bool = True):
    """A track moving +1 m/frame along x, confirmed by the receiver for 8 frames; then CAV 1's
    detection of frame 8 arrives at frame 8 + age - 1 (the receiver sees nothing then)."""
    cfg = TrackerConfig.preset("dmstrack", dtype="float64")
    state = tracker.init_state(1, cfg)
    box = [0.0, -1.0, 10.0, 0.0, 4.0, 2.0, 1.5]
    for t in range(8):
        b = torch.tensor([[[box]]], dtype=torch.float64)
        b[..., 0] = float(t)
        state, _ = tracker.step(state, b, torch.ones(1, 1, 1), torch.ones(1, 1, 1, dtype=bool),
                                cfg)
    for t in range(8, 8 + age):
        stale = torch.zeros(1, 2, 1, 7, dtype=torch.float64)
        stale[..., 4:] = 1.0
        mask = torch.zeros(1, 2, 1, dtype=bool)
        if seen and t == 8 + age - 1:  # CAV 1's box of frame 8 arrives now
            stale[0, 1, 0] = torch.tensor(box, dtype=torch.float64)
            stale[0, 1, 0, 0] = 8.0
            mask[0, 1, 0] = True
        ages = torch.full((1, 2, 1), age - 1 if lag_aware else 0)
        state, out = tracker.step(state, stale, torch.ones(1, 2, 1), mask, cfg, age=ages)
    return state, out


def test_a_delayed_detection_is_fused_at_its_capture_time():
    """Treated as fresh, a box one frame old drags the track back; fused with its age it is
    matched to the track's past position and confirms the present one (the track, not updated
    in frame 8, still lives in frame 9: max_age 2)."""
    aware, out = _moving_track(2, lag_aware=True)
    naive, _ = _moving_track(2, lag_aware=False)
    coasting, _ = _moving_track(2, lag_aware=True, seen=False)
    x_pred = float(coasting["x"][0, 0, 0])  # the prediction for frame 9 (the object: x = 9)
    assert 8.5 < x_pred < 9.0
    assert out["det_track"][0, 1, 0] >= 0 and not out["det_born"][0, 1, 0]
    assert float(aware["x"][0, 0, 0]) >= x_pred - 1e-9  # the box of frame 8 + 1 frame of v
    assert float(naive["x"][0, 0, 0]) < x_pred - 0.3  # dragged back towards x = 8
    assert float(aware["Pc"][0, 0, 0]) < float(coasting["Pc"][0, 0, 0])  # it still informs


@pytest.mark.parametrize("preset", ["dmstrack", "ab3dmot"])
def test_delayed_fusion_numpy_and_torch_paths_are_bitwise_equal(preset):
    cfg = TrackerConfig.preset(preset, capacity=2)
    gen = torch.Generator().manual_seed(2)
    n_env, n_cav, n_det = 2, 3, 4
    residuals = (0.1 * torch.randn(8, n_env, n_cav, n_det, 10, generator=gen)).requires_grad_()
    base = torch.zeros(n_env, n_cav, n_det, 7, dtype=torch.float64)
    base[..., [0, 2]] = 12 * torch.randn(n_env, n_cav, n_det, 2, generator=gen,
                                         dtype=torch.float64)
    base[..., 4:] = torch.tensor([4.0, 2.0, 1.5], dtype=torch.float64)
    with_grad, without = tracker.init_state(n_env, cfg), tracker.init_state(n_env, cfg)
    for t in range(8):
        boxes = base + 0.4 * t + 0.05 * torch.randn(base.shape, generator=gen,
                                                    dtype=torch.float64)
        score = torch.rand(n_env, n_cav, n_det, generator=gen)
        mask = torch.rand(n_env, n_cav, n_det, generator=gen) > 0.2
        age = torch.randint(0, 3, (n_env, n_cav, n_det), generator=gen)
        age[:, 0] = 0  # the receiver's own detections are fresh
        with_grad, out = tracker.step(with_grad, boxes, score, mask, cfg,
                                      residuals=residuals[t], age=age)
        with torch.no_grad():
            without, out_np = tracker.step(without, boxes, score, mask, cfg,
                                           residuals=residuals[t], age=age)
    assert with_grad["x"].requires_grad
    for key in ("x", "Pc", "score", "alive", "track_id", "hits", "since_update"):
        assert torch.equal(with_grad[key].detach(), without[key]), key
    assert torch.equal(out["det_track"], out_np["det_track"])
    with_grad["x"].sum().backward()
    assert torch.isfinite(residuals.grad).all() and residuals.grad.abs().sum() > 0


def test_the_envs_observe_each_detections_age_over_a_link():
    import gymnasium as gym
    from gymnasium.utils.env_checker import check_env
    from torchrl.envs.utils import check_env_specs

    import trackenv.envs  # noqa: F401
    from trackenv.envs.torchrl_env import TrackEnv

    env = gym.make("trackenv/CoopTrack-v0", latency_ms=200, packet_loss=0.3, link_seed=3)
    check_env(env.unwrapped, skip_render_check=True)
    ages = []
    obs, _ = env.reset(seed=0)
    for _ in range(8):
        ages.append(obs["age"][obs["det_mask"]])
        assert (obs["age"][0][obs["det_mask"][0]] == 0).all()  # the receiver's are fresh
        obs, *_ = env.step(np.zeros(env.action_space.shape, np.float32))
    assert (np.concatenate(ages) == 2).any()  # ceil(200 ms / 100 ms) frames old
    plain = gym.make("trackenv/CoopTrack-v0")
    assert "age" not in plain.observation_space.spaces  # a perfect link adds nothing
    torchrl_env = TrackEnv(batch_size=[2], config=core.EnvConfig(latency_ms=100), seed=0)
    check_env_specs(torchrl_env)
    td = torchrl_env.rollout(3)
    age = td["age"][td["det_mask"]]
    assert set(age.unique().tolist()) <= {0, 1} and (age == 1).any()


def test_the_shipped_age_aware_covariance_beats_the_constant_one_over_a_bad_link():
    """Issue 18's bar: at 200 ms / 30 % loss on the synthetic test seed, the covariance PPO
    learned with the link on (configs/ppo_link_synthetic.yaml) beats the constant one."""
    from trackenv.data import synthetic
    from trackenv.metrics import evaluate
    from trackenv.policy.covariance_network import (
        checkpoint_actions,
        covariance_module,
        load_policy,
    )

    scen = synthetic.generate(synthetic.SynthConfig.default(sequences=4), seed=1000,
                              split="test")
    actions = checkpoint_actions(torch.load("checkpoints/synthetic_link_ppo.pt",
                                            weights_only=True))  # its map: DMSTrack's
    config = core.EnvConfig(latency_ms=200, packet_loss=0.3, link_seed=0, **actions)
    data = core.from_scenario(scen).to(config.torch_dtype)
    policy = covariance_module(load_policy("checkpoints/synthetic_link_ppo.pt").eval())
    amota = {}
    for name, actor in (("constant", None), ("learned", policy)):
        tables = core.rollout_tracks(data, config=config, policy=actor)
        amota[name] = [evaluate(tables, dict(scen.labels), list(scen.seqmap), protocol=p)["AMOTA"]
                       for p in ("reference", "strict")]
    assert amota["learned"][0] > amota["constant"][0] and amota["learned"][1] > amota["constant"][1]


def test_env_data_over_a_link_keeps_each_delivered_detections_bev_map_and_labels():
    data = core.default_data()
    linked = padded.with_link(data, (LinkConfig(latency_ms=200, packet_loss=0.3),), seed=5)
    assert torch.equal(linked.gt_boxes, data.gt_boxes) and linked.age is not None
    for i in range(data.num_sequences):
        old_rows = {int(r): k for k, r in enumerate(data.row[i].reshape(-1)) if r >= 0}
        flat_old = data.bev[i].reshape((-1,) + data.bev.shape[4:])
        tables = data.tables[i]
        offsets = np.cumsum([0] + [len(t) for t in tables[:-1]])
        got = linked.tables[i]
        new_offsets = np.cumsum([0] + [len(t) for t in got[:-1]])
        valid = linked.row[i] >= 0
        for pos in np.flatnonzero(valid.reshape(-1).numpy())[:200]:
            new_row = int(linked.row[i].reshape(-1)[pos])
            c = int(np.searchsorted(new_offsets, new_row, side="right") - 1)
            box = got[c].box3d[new_row - new_offsets[c]]
            same = np.flatnonzero((tables[c].box3d == box).all(1))  # the original row
            assert len(same) >= 1
            old = old_rows[int(offsets[c] + same[0])]
            assert torch.equal(linked.bev[i].reshape((-1,) + data.bev.shape[4:])[pos],
                               flat_old[old])
