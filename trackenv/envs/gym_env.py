"""Gymnasium shells of :mod:`trackenv.core`: one environment, and a natively batched vector env.

Registered ids (:func:`trackenv.envs.register_envs`, run on ``import trackenv.envs``):

| id | data | env | vector env |
|---|---|---|---|
| ``trackenv/CoopTrack-v0`` | synthetic | :class:`CoopTrackEnv` | :class:`CoopTrackVectorEnv` |
| ``trackenv/V2V4Real-v0`` | V2V4Real | :class:`V2V4RealEnv` | :class:`V2V4RealVectorEnv` |

``gym.make_vec(id, num_envs=N, vectorization_mode="vector_entry_point")`` runs the ``N``
environments as one batch through the tracker; ``"sync"`` and ``"async"`` wrap single envs.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space
from tensordict import TensorDict

from trackenv import core
from trackenv.features import POS_DIM

__all__ = [
    "CoopTrackEnv",
    "V2V4RealEnv",
    "CoopTrackVectorEnv",
    "V2V4RealVectorEnv",
    "observation_space",
    "action_space",
]

_SEED_BOUND = 2**62
_INFO_KEYS = ("box", "track_id", "score", "valid")


def observation_space(data: core.TrackData, config: core.EnvConfig) -> spaces.Dict:
    """The ``Dict`` space of one environment (float32 arrays, masks as 0/1)."""
    c, d = data.num_cavs, data.max_detections
    f32 = np.float32
    obs = {
        "boxes": spaces.Box(-np.inf, np.inf, (c, d, 7), f32),
        "score": spaces.Box(0.0, 1.0, (c, d), f32),
        "det_mask": spaces.Box(0.0, 1.0, (c, d), f32),
        "cav": spaces.Box(0.0, float(c - 1), (c, d), f32),
        "pos": spaces.Box(-math.pi, math.pi, (c, d, POS_DIM), f32),
        "pos_valid": spaces.Box(0.0, 1.0, (c, d, POS_DIM), f32),
    }
    if config.use_bev and data.bev is not None:
        obs["bev"] = spaces.Box(-np.inf, np.inf, (c, d) + tuple(data.bev.shape[4:]), f32)
    return spaces.Dict(obs)


def action_space(data: core.TrackData) -> spaces.Box:
    """``Box(-1, 1, (C, D, 10), float32)``."""
    return spaces.Box(-1.0, 1.0, (data.num_cavs, data.max_detections, core.ACTION_DIM),
                      np.float32)


def _numpy_obs(obs: TensorDict, space: spaces.Dict) -> dict[str, np.ndarray]:
    """Batched observation TensorDict -> ``{key: float32 array (B, ...)}``."""
    return {k: obs[k].detach().to(torch.float32).numpy() for k in space.spaces}


def _numpy_tracks(obs: TensorDict) -> dict[str, np.ndarray]:
    tracks = obs["tracks"]
    out = {k: tracks[k].detach().numpy() for k in _INFO_KEYS}
    out["box"] = out["box"].astype(np.float32)
    out["score"] = out["score"].astype(np.float32)
    return out


def _numpy_detection_reward(obs: TensorDict) -> dict[str, np.ndarray]:
    """``detection_reward`` (float32) and ``detection_scored`` ``(B, C, D)`` where present."""
    out = {}
    if "detection_reward" in obs.keys():
        out["detection_reward"] = obs["detection_reward"].detach().to(torch.float32).numpy()
        out["detection_scored"] = obs["detection_scored"].detach().numpy()
    return out


def _generator(np_random: np.random.Generator) -> torch.Generator:
    """A torch generator drawn from the env's numpy generator (seeded by ``reset(seed=)``)."""
    return torch.Generator().manual_seed(int(np_random.integers(_SEED_BOUND)))


def _chosen_episode(data: core.TrackData, config: core.EnvConfig, options: dict) -> TensorDict:
    """The episode of ``reset(options={"sequence": i, "start": s})``."""
    seq = int(options["sequence"])
    if not 0 <= seq < data.num_sequences:
        raise ValueError(f"options['sequence'] must lie in 0..{data.num_sequences - 1}, got {seq}")
    start = int(options.get("start", 0))
    total = int(data.length[seq])
    length = total - start if config.window is None else config.window
    if start < 0 or length < 1 or start + length > total:
        raise ValueError(f"options['start'] = {start} leaves no episode of {length} frames in "
                         f"sequence {seq} ({total} frames)")
    as_t = torch.tensor([seq]), torch.tensor([start]), torch.tensor([length])
    return TensorDict(seq=as_t[0], start=as_t[1], length=as_t[2], batch_size=[1])


class CoopTrackEnv(gym.Env):
    """Cooperative 3D multi-object tracking: choose the Kalman covariances of each detection.

    ## Description

    Two or more connected vehicles (CAVs) detect the cars around them; every CAV's detections
    arrive, already in the receiving vehicle's frame, at the receiver, which runs the DMSTrack
    multi-sensor Kalman filter (AB3DMOT life cycle: GIoU 3D association, ``min_hits = 3``,
    ``max_age = 2``; one update per CAV per frame, ego first). Each step is one frame; the agent
    sets, per detection, the residuals of its measurement and initial covariances. Zero actions
    give the published constant-covariance tracker exactly. Details: ``trackenv.core``.

    ## Action Space

    ``Box(-1, 1, (C, D, 10), float32)``: one 10-vector per padded detection slot (``C`` CAVs,
    ``D`` slots each). Slots without a detection are ignored.

    | Index | Residual of | Min | Max |
    |---|---|---|---|
    | 0..2 | position ``x, y, z`` std | -1 | 1 |
    | 3 | yaw std | -1 | 1 |
    | 4..6 | size ``l, w, h`` std | -1 | 1 |
    | 7..9 | initial velocity std (new tracks only) | -1 | 1 |

    The tracker uses ``s = action_scale * action`` (default 2) and
    ``d = (sqrt(diag(P0_def)) + s)^2`` clamped at 0.01, ``R = diag(d[:7])``, ``P0 = diag(d)``;
    ``P0_def = I`` (``dmstrack`` preset), so ``action = 0`` means unit standard deviations.

    ## Observation Space

    ``Dict`` of float32 arrays, padded to ``D`` detections per CAV:

    | Key | Shape | Min | Max | Meaning |
    |---|---|---|---|---|
    | ``boxes`` | ``(C, D, 7)`` | -inf | inf | ``(x, y, z, ry, l, w, h)``, receiver's frame |
    | ``score`` | ``(C, D)`` | 0 | 1 | detection score |
    | ``det_mask`` | ``(C, D)`` | 0 | 1 | 1 where a detection is present |
    | ``cav`` | ``(C, D)`` | 0 | C-1 | sending CAV (0: the receiver) |
    | ``pos`` | ``(C, D, 18)`` | -pi | pi | DMSTrack's positional feature, normalised |
    | ``pos_valid`` | ``(C, D, 18)`` | 0 | 1 | 1 where the positional value is known |
    | ``bev`` | ``(C, D, 2, S, S)`` | -inf | inf | BEV map per detection (synthetic data only) |

    On the V2V4Real files there are no CAV poses: ``pos`` values 8..17 (the sending CAV's frame
    and its transform) are 0 and invalid for CAV 1, and there is no ``bev``.

    ## Rewards

    ``r = -sum_pairs ||g - x||_2 / max(pairs, 1)``: ground-truth boxes are paired greedily with the
    live tracks after the frame's updates (BEV centre distance below ``gate`` = 4 m); each pair
    contributes the L2 norm of the 7-vector difference (yaw orientation-corrected), DMSTrack's
    training loss. Frames without a pair give 0; the reward is at most 0.

    ## Info

    ``info["tracks"]``: the tracks output for the frame just tracked, in output order,
    ``box (M, 7)``, ``track_id (M,)``, ``score (M,)``, ``valid (M,)``;
    ``info["sequence"]``, ``info["frame"]``: the sequence index and the frame index of the
    observation returned. With ``EnvConfig(detection_reward="error" | "iou")`` also
    ``info["detection_reward"] (C, D)`` float32 and ``info["detection_scored"] (C, D)`` bool:
    each detection's reward for the frame just tracked (:mod:`trackenv.core`).

    ## Starting State

    A fresh tracker (no tracks) at the first frame of an episode drawn uniformly among all
    windows of ``config.window`` frames (default 10) of all sequences, or, with ``window=None``,
    a whole sequence drawn uniformly. ``reset(options={"sequence": i, "start": s})`` picks one.

    ## Episode End

    Never terminates. Truncates after ``window`` frames (or at the sequence's end).

    ## Arguments

    | Argument | Default | Meaning |
    |---|---|---|
    | ``config`` | ``EnvConfig()`` | preset, window, action scale, gate, dtype, detection reward |
    | ``data`` | None | a ready :class:`trackenv.core.TrackData` |
    | ``data_seed`` | 0 | seed of the synthetic scenario |
    | ``split`` | ``"train"`` | synthetic split (``"test"`` for V2V4Real) |
    | ``data_root`` | None | V2V4Real folder (required by ``trackenv/V2V4Real-v0``) |
    | ``cavs`` | ``("ego", "1")`` | V2V4Real detection folders, receiver first |
    | ``detector`` | ``"pointpillars"`` | V2V4Real detector folder |

    ```python
    >>> import gymnasium as gym, trackenv.envs
    >>> env = gym.make("trackenv/CoopTrack-v0")
    >>> obs, info = env.reset(seed=0)
    >>> obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    ```

    ## Version History

    * v0: Initial version.
    """

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(self, *, config: core.EnvConfig | None = None, data: core.TrackData | None = None,
                 data_seed: int = 0, split: str | None = None, data_root=None,
                 cavs: Sequence[str] = ("ego", "1"), detector: str = "pointpillars",
                 render_mode: str | None = None):
        if render_mode is not None:
            raise ValueError(f"render_mode must be None (no rendering), got {render_mode!r}")
        self.config = core.EnvConfig() if config is None else config
        if data is None:
            data = core.load_data(data_root=data_root, split=split, cavs=cavs, detector=detector,
                                  data_seed=data_seed)
        self.data = data.to(self.config.torch_dtype)
        self.observation_space = observation_space(self.data, self.config)
        self.action_space = action_space(self.data)
        self._state: TensorDict | None = None

    def _info(self, obs: TensorDict) -> dict[str, Any]:
        state = self._state
        tracks = {k: v[0] for k, v in _numpy_tracks(obs).items()}
        frame = int(state["start"][0] + torch.minimum(state["t"], state["length"] - 1)[0])
        info = {"tracks": tracks, "sequence": int(state["seq"][0]), "frame": frame}
        info.update({k: v[0] for k, v in _numpy_detection_reward(obs).items()})
        return info

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if options and "sequence" in options:
            episodes = _chosen_episode(self.data, self.config, options)
        else:
            episodes = core.sample_episodes(self.data, 1, window=self.config.window,
                                            generator=_generator(self.np_random))
        self._state, obs = core.reset(self.data, episodes, config=self.config)
        out = {k: v[0] for k, v in _numpy_obs(obs, self.observation_space).items()}
        return out, self._info(obs)

    def step(self, action):
        if self._state is None:
            raise RuntimeError("CoopTrackEnv.step called before reset")
        act = torch.as_tensor(np.asarray(action, dtype=np.float32)).to(self.config.torch_dtype)
        with torch.no_grad():
            self._state, obs, reward, done = core.step(self.data, self._state, act[None],
                                                       config=self.config)
        out = {k: v[0] for k, v in _numpy_obs(obs, self.observation_space).items()}
        return out, float(reward[0, 0]), False, bool(done[0, 0]), self._info(obs)


class V2V4RealEnv(CoopTrackEnv):
    """:class:`CoopTrackEnv` on the V2V4Real files: ``data_root`` (required), ``split`` (default
    ``"test"``), ``cavs`` (detection folders, receiver first; default ``("ego", "1")``),
    ``detector`` (default ``"pointpillars"``). Labels give the reward; no poses, no BEV maps."""

    def __init__(self, *, data_root=None, split: str = "test", cavs: Sequence[str] = ("ego", "1"),
                 detector: str = "pointpillars", config: core.EnvConfig | None = None,
                 render_mode: str | None = None):
        if data_root is None:
            raise ValueError("trackenv/V2V4Real-v0 needs data_root= (the V2V4Real folder)")
        super().__init__(config=config, data_root=data_root, split=split, cavs=cavs,
                         detector=detector, render_mode=render_mode)


class CoopTrackVectorEnv(VectorEnv):
    """``num_envs`` :class:`CoopTrackEnv` run as one batch through the tracker.

    Same spaces (batched), rewards and episodes as :class:`CoopTrackEnv`; autoreset
    ``NEXT_STEP``: the step after a truncation resets that environment (its action is ignored,
    reward 0, not truncated). ``reset(seed=)`` takes an int (or None) for the whole batch.
    Infos: ``"tracks"`` with ``(num_envs, M, ...)`` arrays, ``"sequence"`` and ``"frame"``
    ``(num_envs,)``, each with its ``"_key"`` mask.
    """

    metadata: dict[str, Any] = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int = 1, *, config: core.EnvConfig | None = None,
                 data: core.TrackData | None = None, data_seed: int = 0,
                 split: str | None = None, data_root=None, cavs: Sequence[str] = ("ego", "1"),
                 detector: str = "pointpillars", render_mode: str | None = None):
        if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        if render_mode is not None:
            raise ValueError(f"render_mode must be None (no rendering), got {render_mode!r}")
        self.num_envs = num_envs
        self.config = core.EnvConfig() if config is None else config
        if data is None:
            data = core.load_data(data_root=data_root, split=split, cavs=cavs, detector=detector,
                                  data_seed=data_seed)
        self.data = data.to(self.config.torch_dtype)
        self.single_observation_space = observation_space(self.data, self.config)
        self.single_action_space = action_space(self.data)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._state: TensorDict | None = None
        self._autoreset = np.zeros(num_envs, dtype=bool)

    def _draw(self) -> TensorDict:
        return core.sample_episodes(self.data, self.num_envs, window=self.config.window,
                                    generator=_generator(self.np_random))

    def _infos(self, obs: TensorDict) -> dict[str, Any]:
        state = self._state
        every = np.ones(self.num_envs, dtype=bool)
        frame = state["start"] + torch.minimum(state["t"], state["length"] - 1)
        infos = {"tracks": _numpy_tracks(obs), "_tracks": every,
                 "sequence": state["seq"].numpy().copy(), "_sequence": every,
                 "frame": frame.numpy(), "_frame": every.copy()}
        for k, v in _numpy_detection_reward(obs).items():
            infos[k], infos["_" + k] = v, every.copy()
        return infos

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is not None and not isinstance(seed, int):
            raise ValueError(f"seed must be an int or None for the batched env, got {seed!r}")
        super().reset(seed=seed)
        self._state, obs = core.reset(self.data, self._draw(), config=self.config)
        self._autoreset[:] = False
        return _numpy_obs(obs, self.single_observation_space), self._infos(obs)

    def step(self, actions):
        if self._state is None:
            raise RuntimeError("CoopTrackVectorEnv.step called before reset")
        act = torch.as_tensor(np.asarray(actions, dtype=np.float32)).to(self.config.torch_dtype)
        with torch.no_grad():
            state, obs, reward, done = core.step(self.data, self._state, act,
                                                 config=self.config)
            restart = torch.from_numpy(self._autoreset.copy())
            if restart.any():
                fresh, fresh_obs = core.reset(self.data, self._draw(), config=self.config)
                state = core.where_reset(restart, fresh, state)
                carried = core.where_reset(
                    restart, fresh_obs.select(*core.CARRIED_KEYS, strict=False),
                    obs.select(*core.CARRIED_KEYS, strict=False))
                obs = core.observe(self.data, state, config=self.config)
                obs.update(carried)
        self._state = state
        truncated = done[:, 0].numpy() & ~self._autoreset
        rewards = np.where(self._autoreset, 0.0, reward[:, 0].numpy()).astype(np.float64)
        self._autoreset = truncated.copy()
        terminated = np.zeros(self.num_envs, dtype=bool)
        return (_numpy_obs(obs, self.single_observation_space), rewards, terminated, truncated,
                self._infos(obs))


class V2V4RealVectorEnv(CoopTrackVectorEnv):
    """:class:`CoopTrackVectorEnv` on the V2V4Real files (arguments of :class:`V2V4RealEnv`)."""

    def __init__(self, num_envs: int = 1, *, data_root=None, split: str = "test",
                 cavs: Sequence[str] = ("ego", "1"), detector: str = "pointpillars",
                 config: core.EnvConfig | None = None, render_mode: str | None = None):
        if data_root is None:
            raise ValueError("trackenv/V2V4Real-v0 needs data_root= (the V2V4Real folder)")
        super().__init__(num_envs, config=config, data_root=data_root, split=split, cavs=cavs,
                         detector=detector, render_mode=render_mode)
