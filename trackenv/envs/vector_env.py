"""The natively batched gymnasium vector env of :mod:`trackenv.envs.functional`: ``num_envs``
:class:`trackenv.envs.gym_env.CoopTrackEnv` run as one batch through the tracker
(``gym.make_vec(id, num_envs=N, vectorization_mode="vector_entry_point")``; ids:
:mod:`trackenv.envs`)."""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from typing import Any

import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from trackenv.envs import functional as core
from trackenv.envs import render
from trackenv.envs.gym_env import (
    COOP_SPACES,
    V2V_SPACES,
    action_space,
    array_action,
    bev_frame,
    draw_episode,
    env_setup,
    numpy_info,
    numpy_obs,
    observation_space,
)

__all__ = ["CoopTrackVectorEnv", "V2V4RealVectorEnv"]


class CoopTrackVectorEnv(VectorEnv):
    """``num_envs`` :class:`CoopTrackEnv` run as one batch through the tracker.

    Same spaces (batched), rewards and episodes as :class:`CoopTrackEnv`: environment ``i`` has
    its own random generator, seeded as ``SyncVectorEnv`` seeds its ``i``-th env (``reset(seed=s)``
    gives ``s + i``; a list gives one seed each), so the same seed gives the same episodes in the
    ``"vector_entry_point"``, ``"sync"`` and ``"async"`` modes. ``reset(options=)``: ``"sequence"``
    and ``"start"`` (an int for all, or one per env) and ``"reset_mask"`` (bool ``(num_envs,)``:
    only those restart). ``autoreset_mode`` (``metadata["autoreset_mode"]``): ``NEXT_STEP``
    (default: the step after a truncation restarts that env, its action ignored, reward 0),
    ``SAME_STEP`` (the truncating step restarts it and returns the new episode's first
    observation; ``infos["final_obs"]``, ``infos["final_info"]`` hold the last one) or
    ``DISABLED`` (restart with ``reset(options={"reset_mask": ...})``). Infos: the
    :data:`trackenv.envs.functional.TRACK_KEYS` arrays ``(num_envs, M, ...)``, ``"sequence"`` and
    ``"frame"`` ``(num_envs,)``, each with its ``"_key"`` mask.
    """

    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": 10,
                                "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int = 1, *, config: core.EnvConfig | dict | None = None,
                 data: core.TrackData | None = None, data_seed: int = 0,
                 split: str | None = None, data_root=None, cavs: Sequence[str] = ("ego", "1"),
                 detector: str = "pointpillars", render_mode: str | None = None,
                 autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
                 space_defaults=COOP_SPACES, **fields):
        if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        self.autoreset_mode = AutoresetMode(autoreset_mode)
        self.metadata = {**self.metadata, "autoreset_mode": self.autoreset_mode}
        self.num_envs = num_envs
        self.config, self.data, self._float = env_setup(
            config, fields, data, data_root=data_root, split=split, cavs=cavs, detector=detector,
            data_seed=data_seed, space_defaults=space_defaults)
        self.single_observation_space = observation_space(self.data, self.config)
        self.single_action_space = action_space(self.data, self.config)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._rngs: list[np.random.Generator | None] = [None] * num_envs
        # numpy (trackenv.envs.functional.reset): no torch in a step
        self._state: dict | None = None
        self._obs: dict | None = None
        self._done = np.zeros(num_envs, dtype=bool)  # truncated at the last step

    def _episodes(self, mask: np.ndarray, options: dict | None) -> dict[str, np.ndarray]:
        """The next episodes ``(num_envs,)`` of the envs in ``mask`` (the others' rows: theirs)."""
        rows = []
        for i in range(self.num_envs):
            if mask[i]:
                rows.append(draw_episode(self.data, self.config, options, i, self._rngs[i]))
            else:
                rows.append({k: self._state[k][i:i + 1] for k in ("seq", "start", "length")})
        return {k: np.concatenate([r[k] for r in rows]) for k in rows[0]}

    def _restart(self, mask: np.ndarray, options: dict | None = None) -> None:
        episodes = self._episodes(mask, options)
        self._state, self._obs = core.partial_reset(
            self.data, self._state, self._obs, mask, episodes, config=self.config)
        self._done[mask] = False

    def _infos(self, mask: np.ndarray | None = None) -> dict[str, Any]:
        every = np.ones(self.num_envs, dtype=bool) if mask is None else mask
        infos = {}
        for k, v in numpy_info(self._obs, self._state).items():
            infos[k], infos["_" + k] = v, every.copy()
        return infos

    @core.single_threaded
    def reset(self, *, seed: int | Sequence[int | None] | None = None,
              options: dict | None = None):
        seeds = _seeds(seed, self.num_envs)
        options = dict(options or {})
        mask = _reset_mask(options.pop("reset_mask", None), self.num_envs)
        if self._state is None and not mask.all():
            raise ValueError("options['reset_mask'] needs a first reset of every environment")
        for i in np.flatnonzero(mask):
            if seeds[i] is not None or self._rngs[i] is None:
                self._rngs[i], _ = seeding.np_random(seeds[i])
        self._restart(mask, options)
        return numpy_obs(self._obs, self.single_observation_space), self._infos(mask)

    @core.single_threaded
    def step(self, actions):
        if self._state is None:
            raise RuntimeError("CoopTrackVectorEnv.step called before reset")
        act = array_action(actions, self.action_space, self._float, batched=True)
        restart = self._done.copy() if self.autoreset_mode == AutoresetMode.NEXT_STEP else None
        if self.autoreset_mode == AutoresetMode.DISABLED and self._done.any():
            warnings.warn(f"CoopTrackVectorEnv.step after truncation of envs "
                          f"{np.flatnonzero(self._done).tolist()} (autoreset DISABLED): reset them"
                          f" with options={{'reset_mask': ...}}; they track nothing", stacklevel=2)
        self._state, self._obs, reward, done = core.step(self.data, self._state, act,
                                                         config=self.config)
        truncated = done[:, 0].copy()
        rewards = reward[:, 0].astype(np.float64)
        if restart is not None and restart.any():  # NEXT_STEP: this step only restarts
            self._restart(restart)
            truncated &= ~restart
            rewards[restart] = 0.0
        final = None
        if self.autoreset_mode == AutoresetMode.SAME_STEP and truncated.any():
            final = self._final(truncated)
            self._restart(truncated)
        self._done = truncated.copy() if self.autoreset_mode != AutoresetMode.SAME_STEP else \
            np.zeros(self.num_envs, dtype=bool)
        infos = self._infos()
        if final is not None:
            infos.update(final)
        return (numpy_obs(self._obs, self.single_observation_space),
                rewards, np.zeros(self.num_envs, dtype=bool),
                truncated, infos)

    def _final(self, mask: np.ndarray) -> dict[str, Any]:
        """``final_obs`` (object array of the last observations) and ``final_info`` of the envs
        in ``mask``, as ``SyncVectorEnv`` gives them in ``SAME_STEP`` mode."""
        obs = numpy_obs(self._obs, self.single_observation_space)
        info = numpy_info(self._obs, self._state)
        out: dict[str, Any] = {}
        for i in np.flatnonzero(mask):
            single = {k: v[i] for k, v in info.items()}
            out = self._add_info(out, {"final_obs": {k: v[i].copy() for k, v in obs.items()},
                                       "final_info": single}, int(i))
        return out

    def render(self):
        """A tuple of each environment's current frame ``(H, W, 3)`` uint8
        (``render_mode="rgb_array"``), else None."""
        if self.render_mode is None:
            return None
        if self._state is None:
            raise RuntimeError("CoopTrackVectorEnv.render called before reset")
        return tuple(render.rgb_array(bev_frame(self.data, self._state, self._obs, b))
                     for b in range(self.num_envs))


def _seeds(seed, n: int) -> list[int | None]:
    """Per-env seeds as ``SyncVectorEnv`` derives them: None, ``s + i`` or the list given."""
    if seed is None:
        return [None] * n
    if isinstance(seed, int) and not isinstance(seed, bool):
        return [seed + i for i in range(n)]
    seeds = list(seed)
    if len(seeds) != n:
        raise ValueError(f"seed must be an int, None or {n} seeds (one per env), got {seed!r}")
    return seeds


def _reset_mask(mask, n: int) -> np.ndarray:
    """``options["reset_mask"]`` checked as ``SyncVectorEnv`` checks it (None: every env)."""
    if mask is None:
        return np.ones(n, dtype=bool)
    if not isinstance(mask, np.ndarray) or mask.dtype != np.bool_ or mask.shape != (n,):
        raise ValueError(f"options['reset_mask'] must be a bool numpy array of shape ({n},), "
                         f"got {mask!r}")
    if not mask.any():
        raise ValueError("options['reset_mask'] must select at least one environment")
    return mask


class V2V4RealVectorEnv(CoopTrackVectorEnv):
    """:class:`CoopTrackVectorEnv` on the V2V4Real files (arguments of :class:`V2V4RealEnv`)."""

    def __init__(self, num_envs: int = 1, *, data_root=None, split: str = "train",
                 space_defaults=V2V_SPACES, **kwargs):
        if data_root is None:
            raise ValueError("trackenv/V2V4Real-v0 needs data_root= (the V2V4Real folder)")
        super().__init__(num_envs, data_root=data_root, split=split,
                         space_defaults=space_defaults, **kwargs)
