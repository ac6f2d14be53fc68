"""PettingZoo shell of the multi-agent sending env (:mod:`trackenv.envs.send_env`, whose
docstring is the spec): :class:`SendParallelEnv`, a ``pettingzoo.ParallelEnv``, and its factory
:func:`parallel_env` (PettingZoo's convention; also ``trackenv.multiagent.parallel_env``).

```python
from trackenv.multiagent import parallel_env

env = parallel_env(window=10, byte_price=1e-3, byte_budget=280)   # synthetic, 2 CAVs
env = parallel_env(num_cavs=4)                                    # synthetic, 3 agents
env = parallel_env(data_root="../shared/data/v2v4real")          # V2V4Real train, 1 agent
obs, infos = env.reset(seed=0)
actions = {a: env.action_space(a).sample() for a in env.agents}  # MultiBinary(D): send or not
obs, rewards, terminations, truncations, infos = env.step(actions)
```

Agents ``cav_1 .. cav_{C-1}`` (every CAV but the receiver); per agent the observation is a
``Dict`` of :data:`trackenv.envs.send_env.AGENT_KEYS` (float32 values, bool masks, ``t`` int64),
the action ``MultiBinary(D)`` (1: send the detection; padding ignored), the reward the shared
team reward; the info holds the agent's ``bytes``, ``requested``, ``sent``, ``dropped``,
``agent_reward`` and the environment's ``tracking_reward``, ``team_reward`` (0 after a reset),
``sequence``, ``frame`` (of the observation returned). Episodes (``window`` frames, or whole
sequences with ``window=None``) end by truncation: every agent leaves together and ``agents``
becomes empty. ``reset(seed=s)`` draws the episode from ``s`` (the same seed, the same
episodes, observations and rewards); ``options={"sequence": i}`` runs sequence ``i`` from its
first frame. Messages captured before an episode's first frame are not delivered in it (no
agent decided them).
"""

from __future__ import annotations

import functools
from collections.abc import Sequence

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from trackenv.envs.env_config import EnvConfig, single_threaded
from trackenv.envs.send_env import (
    INFO_AGENT_KEYS,
    INFO_ENV_KEYS,
    initial_send_state,
    observe_agents,
    send_step,
)
from trackenv.envs.send_setup import (
    agent_fields,
    agent_names,
    draw_episodes,
    load_send_data,
    send_configs,
)
from trackenv.envs.sending import SendConfig
from trackenv.envs.track_data import TrackData

__all__ = ["SendParallelEnv", "parallel_env"]


def _box(shape, dtype, low, high) -> spaces.Box:
    low = -np.inf if low is None else low
    high = np.inf if high is None else high
    return spaces.Box(low, high, shape, dtype)


class SendParallelEnv(ParallelEnv):
    """Each CAV but the receiver chooses which detections to send (module docstring).

    Args: ``config`` (:class:`~trackenv.envs.env_config.EnvConfig`), ``send_config``
    (:class:`~trackenv.envs.sending.SendConfig`), any of their fields flat (``window=5``,
    ``byte_price=1e-3``); ``data`` (a ready :class:`~trackenv.envs.track_data.TrackData`, as
    loaded), ``data_root``, ``split``, ``cavs``, ``detector`` (V2V4Real), ``data_seed``,
    ``num_cavs`` (synthetic; :func:`trackenv.envs.send_setup.load_send_data`)."""

    metadata = {"name": "trackenv_send_v0", "render_modes": [], "is_parallelizable": True}

    def __init__(self, *, config: EnvConfig | None = None, send_config: SendConfig | None = None,
                 data: TrackData | None = None, data_root=None, split: str | None = None,
                 cavs: Sequence[str] = ("ego", "1"), detector: str = "pointpillars",
                 data_seed: int = 0, num_cavs: int | None = None, **fields):
        self.config, self.send_config = send_configs(config, send_config, fields)
        self.data = load_send_data(self.config, data=data, data_root=data_root, split=split,
                                   cavs=cavs, detector=detector, data_seed=data_seed,
                                   num_cavs=num_cavs)
        self.possible_agents = list(agent_names(self.data))
        self.agents: list[str] = []
        self._fields = agent_fields(self.data, self.config, self.send_config)
        self._rng = np.random.default_rng()
        self._state: dict | None = None
        self._obs: dict | None = None

    @functools.cache  # noqa: B019 (the same space object every call)
    def observation_space(self, agent: str) -> spaces.Dict:
        self._index(agent)
        return spaces.Dict({k: _box(*v) for k, v in self._fields.items()})

    @functools.cache  # noqa: B019
    def action_space(self, agent: str) -> spaces.MultiBinary:
        self._index(agent)
        return spaces.MultiBinary(self.data.captured.max_detections)

    def _index(self, agent: str) -> int:
        if agent not in self.possible_agents:
            raise ValueError(f"unknown agent {agent!r} (agents: {self.possible_agents})")
        return self.possible_agents.index(agent)

    def _agent_obs(self) -> dict:
        return {a: {k: np.asarray(self._obs[k][0, i], dtype=v[1])
                    for k, v in self._fields.items()}
                for i, a in enumerate(self.possible_agents)}

    def _episode(self, options: dict | None) -> dict:
        if options and "sequence" in options:
            seq = int(options["sequence"])
            if not 0 <= seq < self.data.captured.num_sequences:
                raise ValueError(f"options['sequence'] must lie in 0.."
                                 f"{self.data.captured.num_sequences - 1}, got {seq}")
            total = int(self.data.captured.length[seq])
            length = total if self.config.window is None else min(self.config.window, total)
            return {k: np.array([v], dtype=np.int64)
                    for k, v in (("seq", seq), ("start", 0), ("length", length))}
        return draw_episodes(self.data, self.config, 1, self._rng)

    @single_threaded
    def reset(self, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        self._state = initial_send_state(self.data, self._episode(options), config=self.config)
        self._obs = observe_agents(self.data, self._state, send_config=self.send_config)
        self.agents = list(self.possible_agents)
        zeros = dict.fromkeys(INFO_AGENT_KEYS + INFO_ENV_KEYS, 0.0)  # the step's keys
        return self._agent_obs(), {a: {**zeros, **self._where()} for a in self.agents}

    def _where(self) -> dict:
        env = self._state["env"]
        return {"sequence": int(env["seq"][0]),
                "frame": int(env["start"][0] + min(env["t"][0], env["length"][0] - 1))}

    @single_threaded
    def step(self, actions: dict):
        if not self.agents:
            raise RuntimeError("SendParallelEnv.step with no agents: the episode ended; call"
                               " reset()")
        unknown = sorted(set(actions) - set(self.agents))
        if unknown:
            raise ValueError(f"actions for unknown agents {unknown} (agents: {self.agents})")
        d = self.data.captured.max_detections
        send = np.zeros((1, len(self.possible_agents), d), dtype=bool)
        for i, agent in enumerate(self.possible_agents):
            if agent in actions:  # an agent without an action sends nothing
                a = np.asarray(actions[agent])
                if a.shape != (d,):
                    raise ValueError(f"action of {agent} must have shape ({d},), got {a.shape}")
                send[0, i] = a.astype(bool)
        self._state, self._obs, team, done, info = send_step(
            self.data, self._state, send, config=self.config, send_config=self.send_config)
        where = self._where()
        infos = {a: {**{k: float(info[k][0, i]) for k in INFO_AGENT_KEYS},
                     **{k: float(info[k][0]) for k in INFO_ENV_KEYS}, **where}
                 for i, a in enumerate(self.possible_agents)}
        obs = self._agent_obs()
        agents, truncated = self.agents, bool(done[0])
        rewards = {a: float(team[0]) for a in agents}
        if truncated:
            self.agents = []
        return (obs, rewards, dict.fromkeys(agents, False), dict.fromkeys(agents, truncated),
                infos)

    def close(self):
        pass


def parallel_env(**kwargs) -> SendParallelEnv:
    """PettingZoo's factory: ``SendParallelEnv(**kwargs)``."""
    return SendParallelEnv(**kwargs)
