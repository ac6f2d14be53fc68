"""The life cycle as actions in the environment (``EnvConfig(track_actions=True)``): spaces and
specs, the observed tracks, the pass-through action against ``trackenv track``, the per-track
reward against the evaluation's matching, rollouts with a life-cycle policy."""

from __future__ import annotations

import functools
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from tensordict import TensorDict

import trackenv.envs  # noqa: F401  (registers the gymnasium ids)
from trackenv import cli, geometry, tracker
from trackenv.backend import NUMPY, TORCH
from trackenv.commands.track import load_run_config
from trackenv.data import synthetic
from trackenv.data.v2v4real import (
    SeqMapEntry,
    TrackTable,
    load_detection_folders,
    read_seqmap,
    write_seqmap,
    write_tracking,
)
from trackenv.envs import functional as core
from trackenv.envs import track_actions as lifecycle
from trackenv.envs.track_data import pad_detections
from trackenv.envs.tracking_runs import track_sequences
from trackenv.metrics.clear import EvalParams, match_run, prepare_run
from trackenv.metrics.matching import frame_true_positives
from trackenv.tracker import TrackBank

REPO = Path(__file__).resolve().parents[1]
CFG = core.EnvConfig(track_actions=True, window=6)
L, W, H = 4.0, 2.0, 1.5


@functools.lru_cache(maxsize=1)
def _data() -> core.TrackData:
    scenario = synthetic.generate(synthetic.SynthConfig.default(sequences=2, frames=16), seed=2)
    return core.env_data(core.from_scenario(scenario), core.EnvConfig(track_actions=True))


def _zero_action(obs: TensorDict) -> dict[str, torch.Tensor]:
    residuals = torch.zeros(obs["boxes"].shape[:-1] + (core.ACTION_DIM,))
    track = torch.zeros(obs["track_mask"].shape + (lifecycle.TRACK_ACTION_DIM,))
    return {"residuals": residuals, "track": track}


def _lifecycle_policy(obs: TensorDict) -> TensorDict:
    """A fixed life-cycle policy of the observation: score residual ``track_score - 0.5``,
    terminate the least confident tracks, confirm the confident tentative ones."""
    score, conf = obs["track_score"], obs["track_features"][..., 0]
    log_hits = obs["track_features"][..., 1]
    track = torch.stack([score - 0.5, torch.where(conf < 0.3, 1.0, -1.0),
                         torch.where((conf > 0.6) & (log_hits < 1.1), 1.0, -1.0)], -1)
    track = torch.where(obs["track_mask"][..., None], track, 0.0)
    action = TensorDict(residuals=torch.zeros(obs["boxes"].shape[:-1] + (core.ACTION_DIM,)),
                        track=track, batch_size=obs.batch_size)
    return TensorDict(action=action, batch_size=obs.batch_size)


def test_gymnasium_and_torchrl_checkers_pass_with_track_actions():
    from gymnasium.utils.env_checker import check_env
    from torchrl.envs.utils import check_env_specs

    from trackenv.envs.torchrl_env import TrackEnv

    env = gym.make("trackenv/CoopTrack-v0", data=_data(), window=3, track_actions=True)
    assert set(env.action_space.spaces) == {"residuals", "track"}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # unbounded Box warnings
        check_env(env.unwrapped, skip_render_check=True)
    m = core.num_output_slots(_data(), CFG)
    assert env.observation_space["track_features"].shape == (m, len(tracker.EXISTENCE_FEATURES))
    vec = gym.make_vec("trackenv/CoopTrack-v0", num_envs=2, data=_data(), window=3,
                       track_actions=True, vectorization_mode="vector_entry_point")
    vec.reset(seed=0)
    obs, _, _, _, info = vec.step(vec.action_space.sample())
    assert vec.observation_space.contains(obs) and info["track_reward"].shape == (2, m)
    with pytest.raises(ValueError, match="keys"):
        vec.step(vec.action_space.sample()["residuals"])
    for batch in ([2], []):
        env = TrackEnv(batch_size=batch, data=_data(), config=core.EnvConfig(
            track_actions=True, window=3), seed=0)
        check_env_specs(env)
        assert env.action_keys == [("action", "residuals"), ("action", "track")]
    plain = TrackEnv(batch_size=[2], data=_data(), config=core.EnvConfig(window=3), seed=0)
    assert plain.action_keys == ["action"]


def test_observed_tracks_are_the_live_bank_newest_first():
    data = _data()
    state, obs = core.reset(data, core.whole_sequences(data, [0, 1]), config=CFG)
    assert not obs["track_mask"].any() and not obs["track_scored"].any()
    assert not obs["track_true"].any()
    for _ in range(5):
        state, obs, _, _ = core.step(data, state, _zero_action(obs), config=CFG)
    bank = TrackBank.from_tensordict(state["tracker"], NUMPY).slot_arrays()
    phi = tracker.existence_features(bank, bank["alive"])
    rule = tracker.output_score(bank, CFG.tracker_config(), NUMPY)
    for b in range(2):
        live = np.flatnonzero(bank["alive"][b])
        live = live[np.argsort(-bank["order"][b, live])]
        n = len(live)
        assert n > 0 and obs["track_mask"][b].sum() == n and obs["track_mask"][b, :n].all()
        assert obs["track_track_id"][b, :n].tolist() == bank["track_id"][b, live].tolist()
        assert (obs["track_track_id"][b, n:] == -1).all()
        np.testing.assert_allclose(obs["track_features"][b, :n].numpy(), phi[b, live],
                                   rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(obs["track_score"][b, :n].numpy(), rule[b, live], rtol=1e-6)


def test_zero_track_actions_are_the_env_without_them():
    data, plain_cfg = _data(), core.EnvConfig(window=6, detection_reward="iou")
    cfg = core.EnvConfig(window=6, detection_reward="iou", track_actions=True)
    episodes = core.sample_episodes(data, 3, window=6, generator=torch.Generator().manual_seed(1))
    s0, o0 = core.reset(data, episodes, config=plain_cfg)
    s1, o1 = core.reset(data, episodes, config=cfg)
    for _ in range(6):
        action = _zero_action(o1)
        s0, o0, r0, _ = core.step(data, s0, action["residuals"], config=plain_cfg)
        s1, o1, r1, _ = core.step(data, s1, action, config=cfg)
        assert torch.equal(r0, r1)
        for key in o0.keys():
            assert torch.equal(o0[key], o1[key]), key
        assert (s0["tracker"] == s1["tracker"]).all()


def test_terminated_track_is_gone_and_scored_zero():
    data = _data()
    state, obs = core.reset(data, core.whole_sequences(data, [0, 1]), config=CFG)
    for _ in range(4):
        state, obs, _, _ = core.step(data, state, _zero_action(obs), config=CFG)
    action = _zero_action(obs)
    action["track"][:, 0, 1] = 1.0  # terminate the newest track of each environment
    victims = obs["track_track_id"][:, 0].tolist()
    others = obs["track_track_id"][:, 1:].clone()
    state, obs, _, _ = core.step(data, state, action, config=CFG)
    assert obs["track_scored"][:, 0].all() and (obs["track_reward"][:, 0] == 0).all()
    for b, victim in enumerate(victims):
        assert victim >= 0 and victim not in obs["tracks_track_id"][b].tolist()
        assert victim not in obs["track_track_id"][b].tolist()
        survived = set(obs["tracks_track_id"][b].tolist()) & set(others[b].tolist()) - {-1}
        assert survived  # the others were left to the rule


def _gt_table(boxes_file: np.ndarray) -> TrackTable:
    n = len(boxes_file)
    return TrackTable(frame=np.zeros(n, dtype=np.int64), track_id=np.arange(n),
                      type=np.array(["Car"] * n, dtype=object), truncation=np.zeros(n),
                      occlusion=np.zeros(n), alpha=np.zeros(n),
                      box2d=np.tile([0.0, 0.0, 100.0, 100.0], (n, 1)), box3d=boxes_file,
                      score=np.full(n, -1.0))


def _evaluation_tp(trk_file: np.ndarray, gt_file: np.ndarray) -> np.ndarray:
    """The evaluation's own matching of one frame (:mod:`trackenv.metrics.clear`): ``(T,)``
    whether each tracker box is matched."""
    entry = SeqMapEntry("0000", 0, 0)
    tracks = _gt_table(trk_file)
    run = prepare_run({"0000": tracks}, {"0000": _gt_table(gt_file)}, [entry], EvalParams())
    match = match_run(run, np.ones(len(trk_file), dtype=bool))
    tp = np.zeros(len(trk_file), dtype=bool)
    tp[run.pair_trk[match[match >= 0]]] = True
    return tp


def _box(x: float, z: float = 10.0) -> list[float]:
    return [x, 0.0, z, 0.0, L, W, H]  # internal (x, y, z, ry, l, w, h)


def _out(boxes, orders, scores, emit, seen, terminated) -> TensorDict:
    """A one-environment tracker output with the observed tracks' ``track_order``."""
    return TensorDict(
        emit=torch.tensor([emit]), box=torch.tensor([boxes], dtype=torch.float64),
        order=torch.tensor([orders]), score=torch.tensor([scores], dtype=torch.float64),
        track_order=torch.tensor([seen]), track_terminated=torch.tensor([terminated]),
        batch_size=[1])


def test_track_reward_of_a_hand_made_frame():
    # ground truth at x = 0 and x = 20. Tracks (creation order): 0 on the first (IoU 1: TP),
    # 1 shifted 1 m along x onto it too (IoU 3/5: loses to track 0 -> FP), 2 far away (FP),
    # 3 terminated (dead, not output), 4 observed but not output, 5 born this frame, 3 m
    # from the second ground truth (IoU 1/7 < 0.25: FP, not observed: no reward slot).
    gt = torch.tensor([[_box(0.0), _box(20.0)]], dtype=torch.float64)
    gt_mask = torch.tensor([[True, True]])
    out = _out(boxes=[_box(0.0), _box(1.0), _box(50.0), _box(0.0), _box(80.0), _box(23.0)],
               orders=[0, 1, 2, 3, 4, 5], scores=[0.9, 0.8, 1.7, 0.5, 0.4, 0.6],
               emit=[True, True, True, False, False, True],
               seen=[4, 3, 2, 1, 0, -1, -1], terminated=[False, True] + [False] * 5)
    file = geometry.internal_to_file(out["box"][0].numpy())
    assert _evaluation_tp(file[[5, 2, 1, 0]], geometry.internal_to_file(gt[0].numpy())
                          ).tolist() == [False, False, False, True]
    got = lifecycle.track_reward(out, gt, gt_mask)
    # slots, newest first: 4 (not output), 3 (terminated), 2 (FP, p clamped to 1), 1 (FP), 0 (TP)
    assert got["track_reward"][0].tolist() == pytest.approx([0.0, 0.0, -1.0, -0.8, 0.9, 0, 0])
    assert got["track_scored"][0].tolist() == [False, True, True, True, True, False, False]
    assert got["track_true"][0].tolist() == [False, False, False, False, True, False, False]


def _reward_by_definition(out, credit, true):
    """The per-track reward over every (observed track, bank slot) pair: ``sum_k [same track]
    credit_k`` where output (``+ 0``: a zero sum reads +0, whatever the order of numpy's sum),
    ``any_k [same track] true_k``."""
    seen, order, emit = (out[k].numpy() for k in ("track_order", "order", "emit"))
    same = (seen[:, :, None] == order[:, None, :]) & (seen >= 0)[..., None]
    emitted = (same & emit[:, None, :]).any(-1)
    return {"track_reward": np.where(emitted, (same * credit[:, None, :]).sum(-1) + 0.0, 0.0),
            "track_scored": emitted | out["track_terminated"].numpy(),
            "track_true": (same & true[:, None, :]).any(-1)}


@pytest.mark.parametrize("seed", range(6))
def test_track_reward_is_the_pairwise_definition_bit_for_bit(seed, monkeypatch):
    # random banks: stale orders in dead slots, zero credits of both signs (p = 0), a frame
    # whose every slot is a false positive, an environment without output
    rng = np.random.default_rng(seed)
    batch, slots, seen_slots = 3, 12, 9
    order = np.stack([rng.permutation(30)[:slots] for _ in range(batch)])
    emit = rng.uniform(size=(batch, slots)) < [[0.5], [1.0], [0.0]]
    order[~emit] = np.where(rng.uniform(size=(~emit).sum()) < 0.3, -1, order[~emit])
    p = np.where(rng.uniform(size=(batch, slots)) < 0.4, 0.0, rng.uniform(size=(batch, slots)))
    true = emit & (rng.uniform(size=(batch, slots)) < [[0.5], [0.0], [0.5]])
    credit = np.where(emit, np.where(true, p, -p), 0.0)
    seen = np.full((batch, seen_slots), -1)
    for b in range(batch):
        pool = np.concatenate([order[b][order[b] >= 0], [40, 41]])
        n = rng.integers(0, min(len(pool), seen_slots) + 1)
        seen[b, :n] = rng.choice(pool, n, replace=False)
    out = TensorDict(emit=torch.tensor(emit), order=torch.tensor(order),
                     track_order=torch.tensor(seen),
                     track_terminated=torch.tensor(rng.uniform(size=seen.shape) < 0.2),
                     batch_size=[batch])
    monkeypatch.setattr(lifecycle, "_frame_credit", lambda *_: (credit, true))
    got = lifecycle.track_reward(out, torch.zeros(batch, 1, 7, dtype=torch.float64),
                                 torch.zeros(batch, 1, dtype=torch.bool))
    for key, value in _reward_by_definition(out, credit, true).items():
        assert got[key].numpy().tobytes() == value.astype(got[key].numpy().dtype).tobytes(), key
    assert not np.signbit(got["track_reward"].numpy()[got["track_reward"].numpy() == 0]).any()


def test_true_positives_are_the_evaluations_matching_on_random_frames():
    rng = np.random.default_rng(5)
    shared = 0
    for _ in range(40):
        gt = np.column_stack([rng.uniform(1.4, 1.7, 6), rng.uniform(1.7, 2.0, 6),
                              rng.uniform(3.8, 4.6, 6), rng.uniform(-8, 8, 6), np.zeros(6),
                              rng.uniform(5, 20, 6), rng.uniform(-np.pi, np.pi, 6)])
        pick = rng.integers(0, 6, 9)
        trk = gt[pick] + rng.normal(0, [0.05, 0.05, 0.1, 0.6, 0.05, 0.6, 0.2], (9, 7))
        ours = frame_true_positives(trk, gt, lifecycle.IOU_THRESHOLD)
        assert ours.tolist() == _evaluation_tp(trk, gt).tolist()
        shared += len(set(pick.tolist())) < len(pick)
    assert shared > 10  # most frames had several candidates per ground truth: the Hungarian


def test_track_reward_of_env_steps_against_the_evaluation():
    data = _data()
    episodes = core.whole_sequences(data, [0, 1])
    state, obs = core.reset(data, episodes, config=CFG)
    generator = torch.Generator().manual_seed(0)
    checked = 0
    for _ in range(10):
        action = _zero_action(obs)
        action["track"] = torch.rand(action["track"].shape, generator=generator) * 2 - 1
        seen = obs["track_track_id"].clone()
        frame = state["start"] + state["t"]
        state, obs, _, _ = core.step(data, state, action, config=CFG)
        for b in range(2):
            valid = obs["tracks_valid"][b]
            trk = geometry.internal_to_file(obs["tracks_box"][b][valid].double().numpy())
            gt = data.gt_boxes[int(episodes["seq"][b]), int(frame[b])]
            gt = gt[data.gt_mask[int(episodes["seq"][b]), int(frame[b])]].double().numpy()
            tp = dict(zip(obs["tracks_track_id"][b][valid].tolist(),
                          _evaluation_tp(trk, geometry.internal_to_file(gt)), strict=True))
            p = dict(zip(obs["tracks_track_id"][b][valid].tolist(),
                         obs["tracks_score"][b][valid].clamp(0, 1).tolist(), strict=True))
            for m, track_id in enumerate(seen[b].tolist()):
                reward, scored = float(obs["track_reward"][b, m]), bool(obs["track_scored"][b, m])
                assert bool(obs["track_true"][b, m]) == bool(tp.get(track_id, False))
                if track_id < 0:
                    assert not scored and reward == 0.0
                elif action["track"][b, m, 1] > 0:
                    assert scored and reward == 0.0 and track_id not in tp
                elif track_id in tp:
                    assert scored and reward == pytest.approx(p[track_id] if tp[track_id]
                                                              else -p[track_id], abs=1e-6)
                    checked += 1
                else:
                    assert not scored and reward == 0.0
    assert checked > 50


def test_rollouts_see_the_env_observation_and_output_its_tracks():
    data = _data()
    cfg = core.EnvConfig(track_actions=True, window=None)
    seen_by_runner = []

    def recording(obs):
        seen_by_runner.append(obs.clone())
        return _lifecycle_policy(obs)

    tables = core.rollout_tracks(data, config=cfg, policy=recording)
    state, obs = core.reset(data, core.whole_sequences(data, [0, 1]), config=cfg)
    terminated = 0
    for t, runner_obs in enumerate(seen_by_runner):
        for key in runner_obs.keys():
            assert torch.equal(runner_obs[key], obs[key]), (t, key)
        action = _lifecycle_policy(obs)["action"]
        terminated += int(((action["track"][..., 1] > 0) & obs["track_mask"]).sum())
        state, obs, _, _ = core.step(data, state, action, config=cfg)
        for b, entry in enumerate(data.entries):
            rows = tables[entry.name].frame == entry.first + t
            ids = obs["tracks_track_id"][b][obs["tracks_valid"][b]].tolist()
            assert tables[entry.name].track_id[rows].tolist() == ids
    assert terminated > 0 and len(seen_by_runner) == int(data.length.max())


def _synth_folders(tmp_path: Path):
    root = tmp_path / "synth"
    assert cli.main(["synth", "--out", str(root), "--seed", "4", "--sequences", "2",
                     "--frames", "20", "--splits", "train"]) == 0
    det = root / "detections" / "train"
    return [det / "ego", det / "1"], root / "labels" / "train" / "seqmap.txt"


def _v2v4real_folders(root: Path, tmp_path: Path):
    """Two sequences of the V2V4Real train split (their own sequence map)."""
    entries = [e for e in read_seqmap(root / "labels" / "train" / "seqmap.txt")
               if e.name in ("0000", "0002")]
    write_seqmap(tmp_path / "seqmap.txt", entries)
    det = root / "detections" / "pointpillars" / "train"
    return [det / "ego", det / "1"], tmp_path / "seqmap.txt"


@pytest.mark.parametrize("source", ["synthetic", "v2v4real"])
@pytest.mark.parametrize("run_config", [None, "configs/strict_v2v4real.yaml"])
def test_pass_through_policy_writes_the_files_of_trackenv_track(tmp_path, monkeypatch, request,
                                                               source, run_config):
    """Zero residuals and zero track actions through the env's rollout give byte for byte the
    result files of ``trackenv track`` (the constant-covariance dmstrack tracker; and the
    shipped strict config: min_hits 0 and the existence model)."""
    monkeypatch.chdir(REPO)
    folders, seqmap_path = (_synth_folders(tmp_path) if source == "synthetic" else
                            _v2v4real_folders(request.getfixturevalue("v2v4real"), tmp_path))
    out = tmp_path / "cli"
    given = ["--preset", "dmstrack"] if run_config is None else ["--config", run_config]
    assert cli.main(["track", *given, "--detections", *map(str, folders), "--out", str(out),
                     "--seqmap", str(seqmap_path)]) == 0
    config = (tracker.TrackerConfig.preset("dmstrack") if run_config is None
              else load_run_config(run_config).tracker_config())
    assert bool(config.existence) == (run_config is not None)
    seqmap = read_seqmap(seqmap_path)
    dets = load_detection_folders(folders, seqmap)
    env_cfg = core.EnvConfig(tracker=config, track_actions=True, window=None)
    data = core.env_data(pad_detections([(e, dets[e.name]) for e in seqmap]), env_cfg)

    def pass_through(obs):
        return TensorDict(action=TensorDict(_zero_action(obs), batch_size=obs.batch_size),
                          batch_size=obs.batch_size)

    tables = core.rollout_tracks(data, config=env_cfg, policy=pass_through)
    for entry in seqmap:
        write_tracking(tmp_path / f"{entry.name}.txt", tables[entry.name])
        ours = (tmp_path / f"{entry.name}.txt").read_bytes()
        assert ours and ours == (out / f"{entry.name}.txt").read_bytes()


def test_config_and_action_errors_name_the_problem():
    with pytest.raises(ValueError, match="track_score_scale"):
        core.EnvConfig(track_actions=True, track_score_scale=0.0)
    with pytest.raises(ValueError, match="track_actions must be a bool"):
        core.EnvConfig(track_actions=1)
    data = _data()
    state, obs = core.reset(data, core.whole_sequences(data, [0]), config=CFG)
    action = _zero_action(obs)
    with pytest.raises(ValueError, match="keys 'residuals'"):
        core.step(data, state, action["residuals"], config=CFG)
    with pytest.raises(ValueError, match=r"action\['track'\] must have shape"):
        core.step(data, state, {**action, "track": action["track"][:, :-1]}, config=CFG)
    small = core.EnvConfig(track_actions=True, window=6, max_tracks=2)
    state, obs = core.reset(data, core.whole_sequences(data, [0]), config=small)
    with pytest.raises(RuntimeError, match="track slots"):
        for _ in range(3):
            state, obs, _, _ = core.step(data, state, _zero_action(obs), config=small)


def test_native_vector_env_equals_sync_vector_env_with_track_actions():
    kw = {"data": _data(), "window": 3, "track_actions": True}
    sync = gym.make_vec("trackenv/CoopTrack-v0", num_envs=2, vectorization_mode="sync", **kw)
    native = gym.make_vec("trackenv/CoopTrack-v0", num_envs=2,
                          vectorization_mode="vector_entry_point", **kw)
    sync.reset(seed=3)
    native.reset(seed=3)
    sync.action_space.seed(0)
    for _ in range(5):  # past a truncation and its restart
        action = sync.action_space.sample()
        a, b = sync.step(action), native.step(action)
        for k in a[0]:
            np.testing.assert_array_equal(a[0][k], b[0][k])
        np.testing.assert_allclose(a[1], b[1], rtol=1e-6)
        for k in lifecycle.TRACK_REWARD_KEYS:
            np.testing.assert_array_equal(a[4][k], b[4][k])


def test_track_sequences_runs_a_life_cycle_policy_as_the_rollout(tmp_path):
    folders, seqmap_path = _synth_folders(tmp_path)
    seqmap = read_seqmap(seqmap_path)
    env_cfg = core.EnvConfig(track_actions=True, window=None)
    run = track_sequences(folders, seqmap, env_cfg, policy=_lifecycle_policy)
    dets = load_detection_folders(folders, seqmap)
    data = core.env_data(pad_detections([(e, dets[e.name]) for e in seqmap]), env_cfg)
    tables = core.rollout_tracks(data, config=env_cfg, policy=_lifecycle_policy)
    plain = core.rollout_tracks(data, config=env_cfg)
    for entry in seqmap:
        for name, table in (("cli", run.tables[entry.name]), ("env", tables[entry.name]),
                            ("rule", plain[entry.name])):
            write_tracking(tmp_path / f"{name}.txt", table)
        env = (tmp_path / "env.txt").read_bytes()
        assert env == (tmp_path / "cli.txt").read_bytes()
        assert env != (tmp_path / "rule.txt").read_bytes()  # the policy changed the tracks


def test_helpers_give_the_same_values_on_numpy_banks_and_outputs():
    """The inference path's numpy state (a bank, dicts of arrays) gets the values of the
    TensorDict path, as arrays."""
    data = _data()
    m = core.num_output_slots(data, CFG)
    state, obs = core.reset(data, core.whole_sequences(data, [0, 1]), config=CFG)
    for _ in range(4):
        state, obs, _, _ = core.step(data, state, _zero_action(obs), config=CFG)
    bank = TrackBank.from_tensordict(state["tracker"], NUMPY)
    as_torch = lifecycle.observe_tracks(state["tracker"], CFG, m, TORCH)
    as_numpy = lifecycle.observe_tracks(bank, CFG, m, NUMPY)
    for key in lifecycle.TRACK_OBS_KEYS:
        assert isinstance(as_numpy[key], np.ndarray) and as_numpy[key].dtype == as_torch[
            key].numpy().dtype
        np.testing.assert_array_equal(as_numpy[key], as_torch[key].numpy())
    track = torch.rand(2, m, 3, generator=torch.Generator().manual_seed(0)) * 2 - 1
    act_t, seen_t = lifecycle.track_action(state["tracker"], track, CFG, m)
    act_n, seen_n = lifecycle.track_action(bank, track.numpy(), CFG, m)
    for key in act_t:
        np.testing.assert_array_equal(act_t[key], act_n[key])
    _, out = core.transition(data, state, {"residuals": _zero_action(obs)["residuals"],
                                           "track": track}, config=CFG)
    frame = state["seq"] * data.det_mask.shape[1] + state["start"] + state["t"]
    gt, gt_mask = (x.flatten(0, 1)[frame] for x in (data.gt_boxes, data.gt_mask))
    numpy_out = {k: out[k].numpy() for k in ("emit", "box", "order", "score")}
    numpy_out.update({k: v.numpy() for k, v in seen_t.items()})
    reward_t = lifecycle.track_reward(out, gt, gt_mask)
    reward_n = lifecycle.track_reward(numpy_out, gt.numpy(), gt_mask.numpy())
    for key in lifecycle.TRACK_REWARD_KEYS:
        np.testing.assert_array_equal(reward_n[key], reward_t[key].numpy())
    assert reward_t["track_scored"].any()
