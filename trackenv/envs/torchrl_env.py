"""TorchRL shell of :mod:`trackenv.core`: ``TrackEnv(EnvBase)`` with batch size ``[B]``.

``B`` environments step together through one tracker call. The tracker's state lives inside the
env (it is large and grows); observations, actions, rewards and done flags are those of
:mod:`trackenv.core` (see its docstring for the tables). ``step`` is differentiable: with
actions that require gradients, the reward and the next observation's ``tracks.box`` carry
gradients through every Kalman update since the episode's reset; nothing is written in place.
Detach between sub-sequences by resetting (each episode starts a fresh tracker).

Partial resets follow TorchRL's ``"_reset"`` convention ``(B, 1)``: only the flagged environments
draw a new episode.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Binary, Bounded, Composite, Unbounded
from torchrl.envs import EnvBase

from trackenv import core

__all__ = ["TrackEnv"]


class TrackEnv(EnvBase):
    """Cooperative 3D multi-object tracking with a learned covariance as a TorchRL environment.

    Args:
        batch_size: ``[B]``, the number of environments run as one batch.
        data: a :class:`trackenv.core.TrackData`; default: the embedded synthetic scenario
            (``core.default_data(seed=data_seed, split=split)``), or the V2V4Real files when
            ``data_root`` is given.
        config: :class:`trackenv.core.EnvConfig` (tracker preset, window, action scale, gate);
            default ``EnvConfig()``.
        seed: seed of the episode draws (``set_seed`` changes it).
        data_root, split, cavs, detector: V2V4Real files (:func:`trackenv.core.load_v2v4real`).
        data_seed: seed of the default synthetic scenario.
        device: only ``"cpu"`` (the association runs in numpy).

    Example::

        env = TrackEnv(batch_size=[4])
        td = env.rollout(10)  # zero-mean random actions
        td["next", "reward"].shape  # (4, 10, 1)
    """

    batch_locked = True

    def __init__(
        self,
        *,
        batch_size: Sequence[int] = (1,),
        data: core.TrackData | None = None,
        config: core.EnvConfig | None = None,
        seed: int = 0,
        data_root=None,
        split: str | None = None,
        cavs: Sequence[str] = ("ego", "1"),
        detector: str = "pointpillars",
        data_seed: int = 0,
        device: str | torch.device = "cpu",
    ):
        batch_size = torch.Size(batch_size)
        if len(batch_size) != 1 or batch_size[0] < 1:
            raise ValueError(f"batch_size must be [B] with B >= 1, got {list(batch_size)}")
        if torch.device(device).type != "cpu":
            raise ValueError(f"device must be cpu, got {device}")
        if data is None:
            data = core.load_data(data_root=data_root, split=split, cavs=cavs, detector=detector,
                                  data_seed=data_seed)
        super().__init__(batch_size=batch_size, device=device)
        self.config = core.EnvConfig() if config is None else config
        self.data = data.to(self.config.torch_dtype)
        self._generator = torch.Generator()
        self._state: TensorDict | None = None
        self._carried: TensorDict | None = None  # obs keys not derived from the state
        self._make_specs()
        self.set_seed(seed)

    # ------------------------------------------------------------------------ specs

    def _make_specs(self) -> None:
        b, data, dtype = self.batch_size[0], self.data, self.config.torch_dtype
        c, d = data.num_cavs, data.max_detections
        m = core.num_output_slots(data, self.config)
        det = (b, c, d)
        obs = {
            "boxes": Unbounded(shape=det + (7,), dtype=dtype),
            "score": Bounded(low=0.0, high=1.0, shape=det, dtype=dtype),
            "det_mask": Binary(shape=det, dtype=torch.bool),
            "cav": Bounded(low=0, high=c - 1, shape=det, dtype=torch.int64),
            "pos": Bounded(low=-math.pi, high=math.pi, shape=det + (18,), dtype=dtype),
            "pos_valid": Binary(shape=det + (18,), dtype=torch.bool),
            "t": Unbounded(shape=(b,), dtype=torch.int64),
            "tracks": Composite(
                box=Unbounded(shape=(b, m, 7), dtype=dtype),
                track_id=Unbounded(shape=(b, m), dtype=torch.int64),
                score=Bounded(low=0.0, high=1.0, shape=(b, m), dtype=dtype),
                valid=Binary(shape=(b, m), dtype=torch.bool),
                row=Unbounded(shape=(b, m), dtype=torch.int64),
                shape=(b,),
            ),
        }
        if self.config.detection_reward is not None:
            obs["detection_reward"] = Unbounded(shape=det, dtype=dtype)
            obs["detection_scored"] = Binary(shape=det, dtype=torch.bool)
        if self.config.use_bev and data.bev is not None:
            obs["bev"] = Unbounded(shape=det + tuple(data.bev.shape[4:]), dtype=dtype)
        self.observation_spec = Composite(obs, shape=(b,))
        self.action_spec = Bounded(low=-1.0, high=1.0, shape=det + (core.ACTION_DIM,),
                                   dtype=dtype)
        self.reward_spec = Unbounded(shape=(b, 1), dtype=dtype)
        flag = {"shape": (b, 1), "dtype": torch.bool}
        self.done_spec = Composite(done=Binary(**flag), terminated=Binary(**flag),
                                   truncated=Binary(**flag), shape=(b,))

    # ------------------------------------------------------------------------ EnvBase

    def _set_seed(self, seed: int | None) -> None:
        self._generator.manual_seed(0 if seed is None else int(seed))

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        b = self.batch_size[0]
        episodes = core.sample_episodes(self.data, b, window=self.config.window,
                                        generator=self._generator)
        fresh, obs = core.reset(self.data, episodes, config=self.config)
        mask = None
        if tensordict is not None and "_reset" in tensordict.keys() and self._state is not None:
            mask = tensordict["_reset"].reshape(b)
        carried = obs.select(*core.CARRIED_KEYS, strict=False)
        if mask is None or bool(mask.all()):
            self._state, self._carried = fresh, carried
        else:
            self._state = core.where_reset(mask, fresh, self._state)
            self._carried = core.where_reset(mask, carried, self._carried)
            obs = core.observe(self.data, self._state, config=self.config)
            obs.update(self._carried)
        flag = torch.zeros(b, 1, dtype=torch.bool)
        obs.update({"done": flag, "terminated": flag.clone(), "truncated": flag.clone()})
        return obs

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        if self._state is None:
            raise RuntimeError("TrackEnv.step called before reset")
        state, obs, reward, done = core.step(self.data, self._state, tensordict["action"],
                                             config=self.config)
        self._state, self._carried = state, obs.select(*core.CARRIED_KEYS, strict=False)
        obs.update({"reward": reward, "done": done, "terminated": torch.zeros_like(done),
                    "truncated": done})
        return obs
