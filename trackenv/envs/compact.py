"""The compact observation: one flat, fixed-size vector of the real detections, for algorithms
that want one vector and a replay buffer of a few GB (SAC, TD3 with their default 10^6
transitions), and the matching compact action.

The padded observation holds ``C * D`` slots per frame (192 on ``trackenv/CoopTrack-v0``), most of
them padding; the compact one holds the ``K`` highest-scored real detections of the frame over all
CAVs (default :data:`DEFAULT_MAX_DETECTIONS` = 32; ties in the slot order, receiver first), one row
of :data:`COMPACT_FEATURES` each, zero rows after the last, flattened to ``(K * 11,)`` float32:

| column | meaning |
|---|---|
| ``x, y, z, ry, l, w, h`` | the box, receiver's frame (the observation's ``boxes``) |
| ``score`` | detection score |
| ``cav`` | sending CAV (0: the receiver) |
| ``age`` | frames since capture over a V2V link (0 without one) |
| ``valid`` | 1 for a detection, 0 for an empty row |

The compact action ``(K * 10,)`` in ``[-1, 1]`` is row ``k``'s 10 residuals for the detection of
row ``k`` (empty rows ignored); every detection beyond the ``K`` gets the zero action (the constant
covariance: it is still tracked, never dropped), and ``info["compact_left_out"]`` counts them per
frame. With the default ``K`` SAC's default buffer (observation, next observation, action in
float32) takes ``10^6 * (2 * 352 + 320) * 4`` bytes = 3.8 GiB.

:func:`compact_index`, :func:`compact_observation` and :func:`expand_action` are the formulas
(numpy, any leading batch); :class:`CompactDetections` is the gymnasium wrapper of a single env;
the TorchRL transform is :class:`trackenv.envs.torchrl_env_transforms.CompactDetectionsTransform`.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from trackenv.envs.env_config import ACTION_DIM

__all__ = ["COMPACT_FEATURES", "DEFAULT_MAX_DETECTIONS", "compact_index", "compact_observation",
           "expand_action", "CompactDetections"]

COMPACT_FEATURES = ("x", "y", "z", "ry", "l", "w", "h", "score", "cav", "age", "valid")
DEFAULT_MAX_DETECTIONS = 32
_BOX = 7


def compact_index(score: np.ndarray, det_mask: np.ndarray, k: int) -> np.ndarray:
    """``(..., K)`` int64: the flat slot ``c * D + d`` of the ``k``-th highest-scored real
    detection of ``score, det_mask (..., C, D)`` (ties in slot order), -1 after the last."""
    lead, slots = score.shape[:-2], score.shape[-2] * score.shape[-1]
    mask = det_mask.reshape(lead + (slots,))
    key = np.where(mask, -score.reshape(lead + (slots,)).astype(np.float64), np.inf)
    order = np.argsort(key, axis=-1, kind="stable")[..., :k]
    index = np.where(np.take_along_axis(mask, order, -1), order, -1)
    pad = k - index.shape[-1]  # fewer slots than K
    return np.pad(index, [(0, 0)] * len(lead) + [(0, pad)], constant_values=-1)


def compact_observation(obs: dict, index: np.ndarray) -> np.ndarray:
    """``(..., K * 11)`` float32: the rows of :data:`COMPACT_FEATURES` of the detections at
    ``index (..., K)`` (:func:`compact_index`) in the observation ``obs`` (``boxes (..., C, D,
    7)``, ``score``, ``cav``, optionally ``age`` ``(..., C, D)``), zero rows at -1."""
    boxes = np.asarray(obs["boxes"])
    lead, slots = boxes.shape[:-3], boxes.shape[-3] * boxes.shape[-2]
    per_slot = [boxes.reshape(lead + (slots, _BOX))]
    for key in ("score", "cav", "age"):
        value = obs.get(key)  # no age without a link: 0
        value = np.zeros(lead + (slots,)) if value is None else np.asarray(value)
        per_slot.append(value.reshape(lead + (slots, 1)))
    table = np.concatenate([p.astype(np.float32) for p in per_slot], -1)  # (..., C * D, 10)
    valid = index >= 0
    rows = np.take_along_axis(table, np.where(valid, index, 0)[..., None], -2)
    rows = np.concatenate([rows, np.ones(rows.shape[:-1] + (1,), np.float32)], -1)
    rows = np.where(valid[..., None], rows, 0.0).astype(np.float32)
    return rows.reshape(lead + (-1,))


def expand_action(action: np.ndarray, index: np.ndarray, cavs: int, slots: int) -> np.ndarray:
    """The env's action ``(..., C, D, 10)`` from a compact one ``(..., K * 10)``: row ``k`` at
    the slot ``index[..., k]``, 0 at every other slot (detections beyond ``K``, padding)."""
    lead, k = index.shape[:-1], index.shape[-1]
    rows = np.asarray(action).reshape(lead + (k, ACTION_DIM))
    full = np.zeros(lead + (cavs * slots + 1, ACTION_DIM), rows.dtype)  # the last: a sink
    target = np.where(index >= 0, index, cavs * slots)
    np.put_along_axis(full, target[..., None], rows, -2)
    return full[..., :-1, :].reshape(lead + (cavs, slots, ACTION_DIM))


class CompactDetections(gym.Wrapper):
    """A trackenv gymnasium env (``gym.make("trackenv/CoopTrack-v0")``, ``V2V4Real-v0``) with
    the compact observation ``Box(-inf, inf, (K * 11,), float32)`` and action ``Box(-1, 1, (K *
    10,), float32)`` (module docstring). ``info`` gains ``compact_left_out``: the real detections
    of the observed frame beyond the ``K`` (they get the zero action)."""

    def __init__(self, env: gym.Env, max_detections: int = DEFAULT_MAX_DETECTIONS):
        super().__init__(env)
        if isinstance(max_detections, bool) or not isinstance(max_detections, int) \
                or max_detections < 1:
            raise ValueError(f"max_detections must be an integer >= 1, got {max_detections!r}")
        if not isinstance(env.action_space, spaces.Box):
            raise ValueError(f"CompactDetections needs the residual Box action (not "
                             f"track_actions), got {env.action_space}")
        self.k = max_detections
        self.cavs, self.slots = env.observation_space["det_mask"].shape
        self.observation_space = spaces.Box(-np.inf, np.inf, (self.k * len(COMPACT_FEATURES),),
                                            np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, (self.k * ACTION_DIM,), np.float32)
        self._index: np.ndarray | None = None

    def _compact(self, obs: dict, info: dict):
        self._index = compact_index(obs["score"], obs["det_mask"], self.k)
        info = {**info, "compact_left_out": int(obs["det_mask"].sum() - (self._index >= 0).sum())}
        return compact_observation(obs, self._index), info

    def reset(self, *, seed=None, options=None):
        obs, info = self.env.reset(seed=seed, options=options)
        return self._compact(obs, info)

    def step(self, action):
        if self._index is None:
            raise RuntimeError("CompactDetections.step called before reset")
        action = np.asarray(action, dtype=np.float32)
        if action.shape != self.action_space.shape:
            raise ValueError(f"action must have shape {self.action_space.shape} (action_space), "
                             f"got {action.shape}")
        full = expand_action(action, self._index, self.cavs, self.slots)
        obs, reward, terminated, truncated, info = self.env.step(full)
        obs, info = self._compact(obs, info)
        return obs, reward, terminated, truncated, info
