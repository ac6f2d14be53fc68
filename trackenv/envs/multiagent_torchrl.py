"""TorchRL shell of the multi-agent sending env (:mod:`trackenv.envs.send_env`, whose docstring
is the spec): :class:`SendEnv`, a natively batched ``EnvBase`` with TorchRL's multi-agent
layout (one group ``"agents"``, as VMAS and ``PettingZooWrapper(...,
group_map=MarlGroupMapType.ALL_IN_ONE_GROUP)`` give it), batch ``[B]`` like
:class:`trackenv.envs.torchrl_env.TrackEnv`:

- ``("agents", "observation", k)`` ``(B, A, ...)``: the keys of
  :data:`~trackenv.envs.send_env.AGENT_KEYS` (floats float32);
- ``("agents", "info", k)`` ``(B, A)`` float32: ``bytes``, ``requested``, ``sent``,
  ``dropped``, ``agent_reward``, ``tracking_reward``, ``team_reward`` (0 after a reset);
- ``("agents", "action")`` ``(B, A, D)`` float32: 1 sends the detection (``> 0.5``; padding
  ignored);
- ``("agents", "reward")`` ``(B, A, 1)``: the shared team reward;
- ``("agents", "done" | "terminated" | "truncated")`` ``(B, A, 1)`` bool, and ``"done"``,
  ``"terminated"``, ``"truncated"`` ``(B, 1)`` bool per environment (all agents together).

The ``B`` environments share the episode length (``window``); a partial reset (``"_reset"``
``(B, 1)``) restarts only the flagged ones (:func:`trackenv.envs.batching.where_reset`). The
state is numpy throughout (no gradients through the sending decision).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Binary, Bounded, Composite, Unbounded
from torchrl.envs import EnvBase

from trackenv.envs.batching import where_reset
from trackenv.envs.env_config import EnvConfig, single_threaded
from trackenv.envs.send_env import (
    INFO_AGENT_KEYS,
    INFO_ENV_KEYS,
    initial_send_state,
    observe_agents,
    send_step,
)
from trackenv.envs.send_setup import agent_fields, draw_episodes, load_send_data, send_configs
from trackenv.envs.sending import SendConfig
from trackenv.envs.track_data import TrackData

__all__ = ["SendEnv"]

_TORCH = {np.dtype(np.float32): torch.float32, np.dtype(np.bool_): torch.bool,
          np.dtype(np.int64): torch.int64}


def _spec(shape, dtype, low, high):
    dtype = _TORCH[np.dtype(dtype)]
    if dtype is torch.bool:
        return Binary(shape=shape, dtype=torch.bool)
    if low is None:
        return Unbounded(shape=shape, dtype=dtype)
    return Bounded(low=low, high=high, shape=shape, dtype=dtype)


class SendEnv(EnvBase):
    """Each CAV but the receiver chooses which detections to send, ``B`` environments at once.

    Args: ``batch_size`` (``[B]``, or ``[]``: one environment), ``seed`` (episode draws; None:
    fresh entropy), and those of :class:`trackenv.envs.multiagent_pz.SendParallelEnv`
    (``config``, ``send_config``, their fields flat, ``data``, ``data_root``, ``split``,
    ``cavs``, ``detector``, ``data_seed``, ``num_cavs``)."""

    batch_locked = True

    def __init__(self, *, batch_size: Sequence[int] = (1,), seed: int | None = None,
                 config: EnvConfig | None = None, send_config: SendConfig | None = None,
                 data: TrackData | None = None, data_root=None, split: str | None = None,
                 cavs: Sequence[str] = ("ego", "1"), detector: str = "pointpillars",
                 data_seed: int = 0, num_cavs: int | None = None, **fields):
        batch_size = torch.Size(batch_size)
        if len(batch_size) > 1 or (len(batch_size) == 1 and batch_size[0] < 1):
            raise ValueError(f"batch_size must be [] or [B] with B >= 1, got {list(batch_size)}")
        super().__init__(batch_size=batch_size, device="cpu")
        self.config, self.send_config = send_configs(config, send_config, fields)
        self.data = load_send_data(self.config, data=data, data_root=data_root, split=split,
                                   cavs=cavs, detector=detector, data_seed=data_seed,
                                   num_cavs=num_cavs)
        self.n_agents = self.data.num_agents
        self._num = batch_size[0] if len(batch_size) else 1
        self._fields = agent_fields(self.data, self.config, self.send_config)
        self._rng = np.random.default_rng()
        self._state: dict | None = None
        self._obs: dict | None = None
        self._make_specs()
        self.set_seed(seed)

    def _make_specs(self) -> None:
        lead = tuple(self.batch_size)
        group = lead + (self.n_agents,)
        obs = Composite({k: _spec(group + shape, *rest)
                         for k, (shape, *rest) in self._fields.items()}, shape=group)
        info = Composite({k: Unbounded(shape=group, dtype=torch.float32)
                          for k in INFO_AGENT_KEYS + INFO_ENV_KEYS}, shape=group)
        self.observation_spec = Composite(
            agents=Composite(observation=obs, info=info, shape=group), shape=lead)
        self.action_spec = Composite(agents=Composite(
            action=Binary(shape=group + (self.data.captured.max_detections,),
                          dtype=torch.float32), shape=group), shape=lead)
        self.reward_spec = Composite(agents=Composite(
            reward=Unbounded(shape=group + (1,), dtype=torch.float32), shape=group), shape=lead)
        flags = {k: Binary(shape=lead + (1,), dtype=torch.bool)
                 for k in ("done", "terminated", "truncated")}
        agent_flags = {k: Binary(shape=group + (1,), dtype=torch.bool)
                       for k in ("done", "terminated", "truncated")}
        self.done_spec = Composite(**flags, agents=Composite(agent_flags, shape=group),
                                   shape=lead)

    step = single_threaded(EnvBase.step)
    reset = single_threaded(EnvBase.reset)
    step_and_maybe_reset = single_threaded(EnvBase.step_and_maybe_reset)

    def _set_seed(self, seed: int | None) -> None:
        self._rng = np.random.default_rng(seed)

    def _observation(self, info: dict | None) -> dict:
        obs = {k: torch.from_numpy(np.asarray(self._obs[k], dtype=v[1]))
               for k, v in self._fields.items()}
        shape = (self._num, self.n_agents)
        zeros = np.zeros(shape, dtype=np.float32)
        infos = {k: zeros if info is None else np.asarray(info[k], np.float32)
                 for k in INFO_AGENT_KEYS}
        infos.update({k: zeros if info is None else
                      np.repeat(np.asarray(info[k], np.float32)[:, None], shape[1], 1)
                      for k in INFO_ENV_KEYS})
        return {"observation": obs, "info": {k: torch.from_numpy(v) for k, v in infos.items()}}

    def _out(self, agents: dict, done: np.ndarray, reward=None) -> TensorDictBase:
        flag = torch.from_numpy(done.reshape(self._num, 1))
        agent_flag = flag[:, None].expand(self._num, self.n_agents, 1)
        agents = {**agents, "done": agent_flag.clone(), "terminated": torch.zeros_like(agent_flag),
                  "truncated": agent_flag.clone()}
        if reward is not None:
            agents["reward"] = torch.from_numpy(np.asarray(reward, np.float32)).reshape(
                self._num, 1, 1).expand(self._num, self.n_agents, 1).clone()
        td = TensorDict({"agents": TensorDict(agents, batch_size=[self._num, self.n_agents]),
                         "done": flag.clone(), "terminated": torch.zeros_like(flag),
                         "truncated": flag.clone()}, batch_size=[self._num])
        return td if len(self.batch_size) else td[0]

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        episodes = draw_episodes(self.data, self.config, self._num, self._rng)
        state = initial_send_state(self.data, episodes, config=self.config)
        obs = observe_agents(self.data, state, send_config=self.send_config)
        mask = None
        if tensordict is not None and "_reset" in tensordict.keys():
            mask = tensordict["_reset"].reshape(self._num).numpy()
        if self._state is not None and mask is not None and not mask.all():
            state, obs = where_reset(mask, state, self._state), where_reset(mask, obs, self._obs)
        self._state, self._obs = state, obs
        return self._out(self._observation(None), np.zeros(self._num, dtype=bool))

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        if self._state is None:
            raise RuntimeError("SendEnv.step called before reset")
        action = tensordict["agents", "action"]
        shape = tuple(self.action_spec["agents", "action"].shape)
        if tuple(action.shape) != shape:
            raise ValueError(f"('agents', 'action') must have shape {shape}, got"
                             f" {tuple(action.shape)}")
        send = action.detach().reshape(self._num, self.n_agents, -1).numpy() > 0.5
        self._state, self._obs, team, done, info = send_step(
            self.data, self._state, send, config=self.config, send_config=self.send_config)
        return self._out(self._observation(info), done, team)
