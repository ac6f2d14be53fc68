"""Gymnasium shells: checker, registration, seeding, options, the batched vector env."""

from __future__ import annotations

import re

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode

import trackenv.envs
from trackenv.data.v2v4real import read_seqmap
from trackenv.envs import functional as core
from trackenv.envs.gym_env import CoopTrackEnv
from trackenv.envs.vector_env import CoopTrackVectorEnv

COOP, V2V = trackenv.envs.ENV_IDS


def test_ids_are_registered():
    assert COOP == "trackenv/CoopTrack-v0" and V2V == "trackenv/V2V4Real-v0"
    assert gym.spec(COOP).vector_entry_point.endswith("CoopTrackVectorEnv")
    trackenv.envs.register_envs()  # a second registration is a no-op


@pytest.mark.filterwarnings("ignore:.*infinity.*")
def test_env_checker_passes():
    env = gym.make(COOP)
    check_env(env.unwrapped)
    assert isinstance(env.unwrapped, CoopTrackEnv)
    assert env.observation_space["pos"].dtype == np.float32


def test_seeded_resets_and_chosen_episodes():
    env = gym.make(COOP).unwrapped
    a, info_a = env.reset(seed=3)
    b, info_b = env.reset(seed=3)
    assert info_a["frame"] == info_b["frame"] and info_a["sequence"] == info_b["sequence"]
    for key in a:
        np.testing.assert_array_equal(a[key], b[key])
    obs, info = env.reset(options={"sequence": 2, "start": 5})
    assert (info["sequence"], info["frame"]) == (2, 5)
    expected = env.data.boxes[2, 5].numpy().astype(np.float32)
    np.testing.assert_array_equal(obs["boxes"], expected)
    for _ in range(10):
        obs, reward, terminated, truncated, info = env.step(np.zeros(env.action_space.shape,
                                                                     np.float32))
        assert reward <= 0 and not terminated
    assert truncated and info["tracks_valid"].any()
    with pytest.raises(ValueError, match="start"):
        env.reset(options={"sequence": 0, "start": 145})
    with pytest.raises(ValueError, match="sequence"):
        env.reset(options={"sequence": 99})


def test_vector_entry_point_matches_single_envs_and_autoresets_next_step():
    venv = gym.make_vec(COOP, num_envs=3, vectorization_mode="vector_entry_point",
                        config=core.EnvConfig(window=4))
    assert isinstance(venv.unwrapped, CoopTrackVectorEnv)
    assert venv.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    obs, infos = venv.reset(seed=0)
    assert obs["boxes"].shape == (3,) + venv.single_observation_space["boxes"].shape
    episodes = list(zip(infos["sequence"], infos["frame"], strict=True))
    zero = np.zeros(venv.action_space.shape, np.float32)
    rewards, truncs = [], []
    for _ in range(5):
        obs, r, term, trunc, infos = venv.step(zero)
        rewards.append(r)
        truncs.append(trunc)
        assert not term.any()
    rewards, truncs = np.array(rewards), np.array(truncs)
    assert truncs[3].all() and not truncs[[0, 1, 2, 4]].any()
    assert (rewards[4] == 0).all() and (infos["frame"] != [f for _, f in episodes]).any()
    assert not infos["tracks_valid"].any()  # the autoreset step tracks nothing
    single = CoopTrackEnv(config=core.EnvConfig(window=4))
    for i, (seq, start) in enumerate(episodes):
        single.reset(options={"sequence": int(seq), "start": int(start)})
        own = [single.step(zero[i])[1] for _ in range(4)]
        np.testing.assert_array_equal(np.array(own, dtype=np.float64), rewards[:4, i])


def test_detection_reward_in_info_of_single_and_vector_envs():
    cfg = core.EnvConfig(window=4, detection_reward="error")
    single = CoopTrackEnv(config=cfg)
    venv = CoopTrackVectorEnv(2, config=cfg)
    _, info = single.reset(options={"sequence": 1, "start": 0})
    assert not info["detection_scored"].any()
    venv.reset(seed=0)
    zero = np.zeros(single.action_space.shape, np.float32)
    scored = 0
    for k in range(5):  # the fifth vector step is the autoreset step: nothing tracked
        if k < 4:
            _, reward, _, _, info = single.step(zero)
        else:
            with pytest.warns(UserWarning, match="truncated"):
                _, reward, _, _, info = single.step(zero)
            assert reward == 0.0
        _, _, _, _, infos = venv.step(np.stack([zero, zero]))
        r, m = info["detection_reward"], info["detection_scored"]
        assert r.shape == m.shape == zero.shape[:-1] and r.dtype == np.float32
        assert (r[~m] == 0).all() and (r[m] < 0).all()
        scored += int(m.sum())
        assert infos["detection_reward"].shape == (2,) + zero.shape[:-1]
    assert scored > 0 and not infos["detection_scored"].any()
    assert "detection_reward" not in CoopTrackEnv().reset(seed=0)[1]


@pytest.mark.parametrize("mode, vector_kwargs", [("sync", {}), ("async", {"context": "fork"})])
def test_sync_and_async_vector_envs(mode, vector_kwargs):
    # fork explicitly: once torchrl's ParallelEnv ran, the default start method is spawn
    venv = gym.make_vec(COOP, num_envs=2, vectorization_mode=mode, vector_kwargs=vector_kwargs)
    try:
        obs, _ = venv.reset(seed=1)
        obs, rewards, term, trunc, _ = venv.step(venv.action_space.sample())
        assert rewards.shape == (2,) and obs["pos"].shape[0] == 2
    finally:
        venv.close()


def test_v2v4real_id(v2v4real):
    with pytest.raises(ValueError, match="data_root"):
        gym.make(V2V)
    env = gym.make(V2V, data_root=v2v4real, split="test").unwrapped
    obs, _ = env.reset(seed=0)
    assert "bev" not in obs
    assert (obs["pos_valid"][1, :, 8:] == 0).all() and (obs["pos_valid"][0] == 1).all()
    venv = gym.make_vec(V2V, num_envs=2, vectorization_mode="vector_entry_point",
                        data_root=v2v4real)
    train = read_seqmap(v2v4real / "labels" / "train" / "seqmap.txt")
    assert venv.unwrapped.data.names == tuple(e.name for e in train)  # train by default
    obs, _ = venv.reset(seed=0)
    _, rewards, *_ = venv.step(np.zeros(venv.action_space.shape, np.float32))
    assert rewards.shape == (2,) and (rewards <= 0).all()


def test_bad_arguments():
    with pytest.raises(ValueError, match="num_envs"):
        CoopTrackVectorEnv(0)
    with pytest.raises(ValueError, match="render_mode"):
        CoopTrackEnv(render_mode="bogus")
    venv = CoopTrackVectorEnv(2)
    with pytest.raises(ValueError, match="seed"):
        venv.reset(seed=[1, 2, 3])
    with pytest.raises(ValueError, match="reset_mask"):
        venv.reset(options={"reset_mask": np.array([True, False])})  # before a first reset
    venv.reset(seed=0)
    with pytest.raises(ValueError, match="reset_mask"):
        venv.reset(options={"reset_mask": np.zeros(2, dtype=bool)})


def test_wrong_action_shapes_are_errors_naming_the_expected_shape():
    env = CoopTrackEnv()
    env.reset(seed=0)
    shape = env.action_space.shape
    for bad in (np.zeros(10, np.float32), np.zeros(shape[:1] + (1, 10), np.float32)):
        with pytest.raises(ValueError, match=re.escape(str(shape))):
            env.step(bad)
    venv = CoopTrackVectorEnv(2)
    venv.reset(seed=0)
    with pytest.raises(ValueError, match=re.escape(str(venv.action_space.shape))):
        venv.step(np.zeros(shape, np.float32))  # one env's action for two


def test_flat_kwargs_and_config_dict():
    env = gym.make(COOP, window=5, action_scale=1.5).unwrapped
    assert (env.config.window, env.config.action_scale) == (5, 1.5)
    assert gym.make(COOP, config={"window": 5}).unwrapped.config.window == 5
    venv = gym.make_vec(COOP, num_envs=2, vectorization_mode="vector_entry_point", window=3)
    assert venv.unwrapped.config.window == 3
    with pytest.raises(TypeError, match="windw"):
        gym.make(COOP, windw=5)


def test_max_detections_fixes_the_spaces_across_splits():
    train = CoopTrackEnv(max_detections=80, max_tracks=100)
    test = CoopTrackEnv(split="test", data_seed=1, max_detections=80, max_tracks=100)
    assert train.observation_space == test.observation_space
    assert train.action_space == test.action_space == gym.spaces.Box(-1, 1, (2, 80, 10))
    _, info = train.reset(seed=0)
    assert info["tracks_box"].shape == (100, 7)
    most = CoopTrackEnv(space_defaults=None).data.max_detections  # the data's own D
    with pytest.raises(ValueError, match=f"more than max_detections = {most - 1}"):
        CoopTrackEnv(max_detections=most - 1)
    small = CoopTrackEnv(max_tracks=1, window=None)
    small.reset(options={"sequence": 0})
    with pytest.raises(RuntimeError, match="max_tracks"):
        for _ in range(20):
            small.step(np.zeros(small.action_space.shape, np.float32))


def test_masks_and_cav_indices_have_the_torchrl_dtypes():
    env = CoopTrackEnv()
    obs, _ = env.reset(seed=0)
    space = env.observation_space
    for key, dtype in (("det_mask", np.bool_), ("pos_valid", np.bool_), ("cav", np.int64)):
        assert space[key].dtype == dtype and obs[key].dtype == dtype, key
    assert np.isfinite(space["cav"].high).all() and space["score"].high.max() == 1


def test_stepping_after_truncation_warns():
    env = CoopTrackEnv(window=2)
    env.reset(seed=0)
    zero = np.zeros(env.action_space.shape, np.float32)
    env.step(zero)
    assert env.step(zero)[3]
    with pytest.warns(UserWarning, match="truncated"):
        env.step(zero)


def test_render_rgb_array():
    env = gym.make(COOP, render_mode="rgb_array")
    env.reset(seed=0)
    env.step(env.action_space.sample())
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    assert frame.std() > 0  # something is drawn
    venv = CoopTrackVectorEnv(2, render_mode="rgb_array")
    venv.reset(seed=0)
    frames = venv.render()
    assert len(frames) == 2 and frames[0].shape == frame.shape


def test_record_video(tmp_path):
    pytest.importorskip("moviepy")
    env = gym.wrappers.RecordVideo(gym.make(COOP, render_mode="rgb_array", window=3),
                                   str(tmp_path), episode_trigger=lambda _: True)
    env.reset(seed=0)
    for _ in range(3):
        env.step(env.action_space.sample())
    env.close()
    assert list(tmp_path.glob("*.mp4"))


class _ClipRecorder:
    """Stands in for ``moviepy``'s ``ImageSequenceClip`` (what ``RecordVideo`` encodes with):
    keeps the frames and writes them with imageio-ffmpeg when it is installed."""

    clips: list = []

    def __init__(self, frames, fps):
        self.frames, self.fps = [np.array(f) for f in frames], fps
        _ClipRecorder.clips.append(self)

    def write_videofile(self, path, logger=None):
        try:
            import imageio_ffmpeg
        except ImportError:
            return
        h, w = self.frames[0].shape[:2]
        writer = imageio_ffmpeg.write_frames(path, (w, h), fps=self.fps, macro_block_size=1)
        writer.send(None)
        for frame in self.frames:
            writer.send(np.ascontiguousarray(frame))
        writer.close()


def test_record_video_captures_every_rendered_frame(tmp_path, monkeypatch):
    """``RecordVideo`` without moviepy: its capture path hands the encoder one ``(H, W, 3)``
    uint8 frame per reset and step (the env's ``render()``), at the env's ``render_fps``."""
    import sys
    import types

    names = ("moviepy", "moviepy.video", "moviepy.video.io", "moviepy.video.io.ImageSequenceClip")
    modules = {name: types.ModuleType(name) for name in names}
    modules["moviepy.video.io.ImageSequenceClip"].ImageSequenceClip = _ClipRecorder
    for name, module in modules.items():
        monkeypatch.setitem(sys.modules, name, module)
    monkeypatch.setattr(_ClipRecorder, "clips", [])
    base = gym.make(COOP, render_mode="rgb_array", window=3)
    env = gym.wrappers.RecordVideo(base, str(tmp_path / "videos"), episode_trigger=lambda _: True)
    env.reset(seed=0)
    truncated = False
    steps = 0
    while not truncated:
        *_, truncated, _ = env.step(env.action_space.sample())
        steps += 1
    env.close()
    (clip,) = _ClipRecorder.clips
    assert steps == 3 and len(clip.frames) == 1 + steps
    assert clip.fps == base.metadata["render_fps"]
    first = clip.frames[0]
    assert first.dtype == np.uint8 and first.ndim == 3 and first.shape[2] == 3
    assert all(f.shape == first.shape for f in clip.frames)
    assert any(not np.array_equal(f, first) for f in clip.frames[1:])  # the tracks move
    import importlib.util

    if importlib.util.find_spec("imageio_ffmpeg") is not None:  # encoded: one MP4, every frame
        import imageio_ffmpeg

        (video,) = (tmp_path / "videos").glob("*.mp4")
        assert imageio_ffmpeg.count_frames_and_secs(str(video))[0] == 1 + steps


def _run(venv, seed, steps: int, options=None):
    """Infos' episodes, observations' boxes, rewards and truncations of ``steps`` zero steps."""
    _, infos = venv.reset(seed=seed, options=options)
    zero = np.zeros(venv.action_space.shape, np.float32)
    seqs, frames, boxes, rewards, truncs = [infos["sequence"]], [infos["frame"]], [], [], []
    for _ in range(steps):
        obs, r, _, trunc, infos = venv.step(zero)
        seqs.append(infos["sequence"])
        frames.append(infos["frame"])
        boxes.append(obs["boxes"])
        rewards.append(r)
        truncs.append(trunc)
    return [np.array(v) for v in (seqs, frames, boxes, rewards, truncs)]


def test_same_seed_same_episodes_in_native_sync_and_async_modes():
    kw = {"num_envs": 2, "window": 3}
    native = gym.make_vec(COOP, vectorization_mode="vector_entry_point", **kw)
    sync = gym.make_vec(COOP, vectorization_mode="sync", **kw)
    async_ = gym.make_vec(COOP, vectorization_mode="async", vector_kwargs={"context": "fork"},
                          **kw)
    try:
        for seed in (4, [7, 1]):
            ours = _run(native, seed, 8)
            assert ours[4][2].all() and ours[4][6].all()  # two autoresets within the run
            for other in (sync, async_):
                for a, b in zip(ours, _run(other, seed, 8), strict=True):
                    np.testing.assert_array_equal(a, b)
        first = [np.stack(_run(native, s, 0)[:2]) for s in (5, 6)]
        assert not np.array_equal(*first)  # another seed, other episodes
    finally:
        async_.close()


def test_reset_mask_restarts_only_the_masked_envs_as_sync_does():
    native = CoopTrackVectorEnv(3, window=6)
    sync = gym.make_vec(COOP, num_envs=3, vectorization_mode="sync", window=6)
    zero = np.zeros(native.action_space.shape, np.float32)
    mask = np.array([False, True, False])
    results = []
    for venv in (native, sync):
        venv.reset(seed=3)
        for _ in range(2):
            before, *_, before_infos = venv.step(zero)
        obs, infos = venv.reset(options={"reset_mask": mask})
        assert infos["_sequence"].tolist() == mask.tolist()
        after = venv.step(zero)
        results.append((obs, infos, after, before, before_infos))
    (obs, infos, after, before, before_infos), (s_obs, s_infos, s_after, *_) = results
    for key in obs:
        np.testing.assert_array_equal(obs[key][~mask], before[key][~mask])
        np.testing.assert_array_equal(obs[key], s_obs[key])
    assert infos["frame"][0] == before_infos["frame"][0]
    assert not infos["tracks_valid"][1].any() and infos["tracks_valid"][0].any()
    np.testing.assert_array_equal(infos["frame"][mask], s_infos["frame"][mask])
    np.testing.assert_array_equal(after[1], s_after[1])  # the rewards of the next step


def test_options_sequence_applies_to_every_env():
    venv = CoopTrackVectorEnv(2, window=4)
    _, infos = venv.reset(seed=0, options={"sequence": 2})
    assert infos["sequence"].tolist() == [2, 2] and infos["frame"].tolist() == [0, 0]
    _, infos = venv.reset(options={"sequence": [0, 1], "start": [3, 4]})
    assert infos["sequence"].tolist() == [0, 1] and infos["frame"].tolist() == [3, 4]


def test_same_step_autoreset_matches_sync():
    mode = AutoresetMode.SAME_STEP
    native = CoopTrackVectorEnv(2, window=2, autoreset_mode=mode)
    sync = gym.make_vec(COOP, num_envs=2, vectorization_mode="sync", window=2,
                        vector_kwargs={"autoreset_mode": mode})
    assert native.metadata["autoreset_mode"] == mode == sync.metadata["autoreset_mode"]
    zero = np.zeros(native.action_space.shape, np.float32)
    outs = []
    for venv in (native, sync):
        venv.reset(seed=2)
        venv.step(zero)
        outs.append(venv.step(zero))
    (obs, r, _, trunc, infos), (s_obs, s_r, _, s_trunc, s_infos) = outs
    assert trunc.all() and s_trunc.all()
    np.testing.assert_array_equal(r, s_r)
    assert infos["_final_obs"].all() and infos["frame"].tolist() == s_infos["frame"].tolist()
    for i in range(2):
        for key in obs:
            np.testing.assert_array_equal(infos["final_obs"][i][key],
                                          s_infos["final_obs"][i][key])
            np.testing.assert_array_equal(obs[key][i], s_obs[key][i])
    np.testing.assert_array_equal(infos["final_info"]["tracks_box"],
                                  s_infos["final_info"]["tracks_box"])
    assert not infos["tracks_valid"].any()  # the returned observation starts a new episode


def test_disabled_autoreset_warns_and_resets_by_mask():
    venv = CoopTrackVectorEnv(2, window=2, autoreset_mode=AutoresetMode.DISABLED)
    assert venv.metadata["autoreset_mode"] == AutoresetMode.DISABLED
    assert CoopTrackVectorEnv.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    venv.reset(seed=0)
    zero = np.zeros(venv.action_space.shape, np.float32)
    venv.step(zero)
    assert venv.step(zero)[3].all()
    with pytest.warns(UserWarning, match="DISABLED"):
        _, rewards, *_ = venv.step(zero)
    assert (rewards == 0).all()
    _, infos = venv.reset(options={"reset_mask": np.array([True, False])})
    with pytest.warns(UserWarning, match=r"envs \[1\]"):
        _, rewards, _, trunc, _ = venv.step(zero)
    assert trunc.tolist() == [False, True] and rewards[1] == 0
