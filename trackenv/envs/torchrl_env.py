"""TorchRL shell of :mod:`trackenv.envs.functional`: ``TrackEnv(EnvBase)`` with batch size ``[B]``.

``B`` environments step together through one tracker call. The tracker's state lives inside the
env (it is large and grows); observations, actions, rewards and done flags are those of
:mod:`trackenv.envs.functional` (see its docstring for the tables). ``step`` is differentiable: with
actions that require gradients, the reward and the next observation's ``tracks.box`` carry
gradients through every Kalman update since the episode's reset; nothing is written in place.
Detach between sub-sequences by resetting (each episode starts a fresh tracker). Steps that
need no gradient (grad mode off, or actions that do not require grad, and no gradient carried
in the state) run :mod:`trackenv.envs.functional`'s numpy path, the same numbers without a
TensorDict inside; their observation is wrapped as one at the boundary (sharing memory).

With ``EnvConfig(track_actions=True)`` (the track life cycle as actions) the action spec is a
``Composite`` under ``"action"``: ``("action", "residuals") (B, C, D, 10)`` and ``("action",
"track") (B, M, 3)``, and the observation spec gains ``track_features``, ``track_mask``,
``track_track_id``, ``track_score``, ``track_reward``, ``track_scored``, ``track_true``
(``tracks_score`` becomes unbounded: score residuals move output scores out of ``[0, 1]``).

Partial resets follow TorchRL's ``"_reset"`` convention ``(B, 1)``: only the flagged environments
draw a new episode (:func:`trackenv.envs.functional.partial_reset`, as the gymnasium vector env
does).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import torch
from gymnasium.utils import seeding
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Binary, Bounded, Composite, Unbounded
from torchrl.envs import EnvBase, Transform

from trackenv.data import synthetic
from trackenv.data.v2v4real import load_label_folder
from trackenv.envs import functional as core
from trackenv.envs import track_actions as lifecycle
from trackenv.envs.gym_env import draw_episode
from trackenv.metrics import NuscParams, evaluate
from trackenv.tracker.existence_model import EXISTENCE_FEATURES

__all__ = ["TrackEnv", "evaluate_policy", "SEEDINGS"]

SEEDINGS = ("gymnasium", "batch")


class TrackEnv(EnvBase):
    """Cooperative 3D multi-object tracking with a learned covariance as a TorchRL environment.

    Args:
        batch_size: ``[B]``, the number of environments run as one batch, or ``[]`` (one
            environment, unbatched: TorchRL's single-env default).
        data: a :class:`trackenv.envs.functional.TrackData`; default: the embedded
            synthetic scenario (``core.default_data(seed=data_seed, split=split)``), or the
            V2V4Real files when ``data_root`` is given (split ``train`` by default).
        config: :class:`trackenv.envs.functional.EnvConfig` (tracker preset, window, action
            scale, gate, ``max_detections`` / ``max_tracks`` fixing the specs); default
            ``EnvConfig()``.
        seed: seed of the episode draws (``set_seed`` changes it); None (default) draws from
            fresh entropy, so that sub-envs of a ``SerialEnv`` or collector workers differ.
        seeding: ``"gymnasium"`` (default): as gymnasium seeds, environment ``i`` draws from
            ``gymnasium.utils.seeding.np_random(seed + i)``, so ``TrackEnv(batch_size=[B],
            seed=s)`` gives environment ``i`` the episodes of ``gym.make(id).reset(seed=s +
            i)`` and of env ``i`` of the vector env's ``reset(seed=s)`` (same data and config),
            reset after reset, partial resets included (consecutive seeds share streams, as
            in gymnasium's vector envs: reseed ``B`` apart). ``"batch"``: one torch generator
            seeded ``seed`` draws the ``B`` episodes together at every reset (the learners'
            runs, whose logs and checkpoints it reproduces).
        data_root, split, cavs, detector: V2V4Real files
        (:func:`trackenv.envs.functional.load_v2v4real`).
        data_seed: seed of the default synthetic scenario.
        device: only ``"cpu"`` (the association runs in numpy).

    Example::

        env = TrackEnv(batch_size=[4], seed=0)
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
        seed: int | None = None,
        data_root=None,
        split: str | None = None,
        cavs: Sequence[str] = ("ego", "1"),
        detector: str = "pointpillars",
        data_seed: int = 0,
        device: str | torch.device = "cpu",
        seeding: str = "gymnasium",
    ):
        batch_size = torch.Size(batch_size)
        if len(batch_size) > 1 or (len(batch_size) == 1 and batch_size[0] < 1):
            raise ValueError(f"batch_size must be [] or [B] with B >= 1, got {list(batch_size)}")
        if torch.device(device).type != "cpu":
            raise ValueError(f"device must be cpu, got {device}")
        if seeding not in SEEDINGS:
            raise ValueError(f"seeding must be one of {SEEDINGS}, got {seeding!r}")
        if data is None:
            data = core.load_data(data_root=data_root, split=split, cavs=cavs, detector=detector,
                                  data_seed=data_seed)
        super().__init__(batch_size=batch_size, device=device)
        self.config = core.EnvConfig() if config is None else config
        self.data = core.env_data(data, self.config)
        self._num = batch_size[0] if len(batch_size) else 1  # environments inside
        self.seeding = seeding
        self._rngs: list[np.random.Generator] = []  # "gymnasium": one per environment (seed + i)
        self._generator = torch.Generator()  # "batch"
        # the state and last observation (batch [num]): numpy dicts
        # (trackenv.envs.functional.reset), or TensorDicts while gradients flow (core.step's torch
        # path)
        self._state: dict | TensorDict | None = None
        self._obs: dict | TensorDict | None = None
        self._make_specs()
        self.set_seed(seed)

    # ------------------------------------------------------------------------ specs

    def _make_specs(self) -> None:
        lead, data, dtype = tuple(self.batch_size), self.data, self.config.torch_dtype
        c, d = data.num_cavs, data.max_detections
        m = core.num_output_slots(data, self.config)
        det, slots = lead + (c, d), lead + (m,)
        longest = int(data.length.max())
        obs = {
            "boxes": Unbounded(shape=det + (7,), dtype=dtype),
            # env_data maps the scores into [0, 1] (EnvConfig.score_transform) or refuses
            "score": Bounded(low=0.0, high=1.0, shape=det, dtype=dtype),
            "det_mask": Binary(shape=det, dtype=torch.bool),
            "cav": Bounded(low=0, high=c - 1, shape=det, dtype=torch.int64),
            "pos": Bounded(low=-math.pi, high=math.pi, shape=det + (18,), dtype=dtype),
            "pos_valid": Binary(shape=det + (18,), dtype=torch.bool),
            "t": Bounded(low=0, high=longest, shape=lead, dtype=torch.int64),
            "tracks_box": Unbounded(shape=slots + (7,), dtype=dtype),
            "tracks_track_id": Unbounded(shape=slots, dtype=torch.int64),
            "tracks_score": Bounded(low=0.0, high=1.0, shape=slots, dtype=dtype),
            "tracks_valid": Binary(shape=slots, dtype=torch.bool),
            "tracks_row": Unbounded(shape=slots, dtype=torch.int64),
        }
        if self.config.detection_reward is not None:
            obs["detection_reward"] = Unbounded(shape=det, dtype=dtype)
            obs["detection_scored"] = Binary(shape=det, dtype=torch.bool)
        if self.config.use_bev and data.bev is not None:
            obs["bev"] = Unbounded(shape=det + tuple(data.bev.shape[4:]), dtype=dtype)
        if data.age is not None:  # a V2V link: frames since each detection was captured
            obs["age"] = Bounded(low=0, high=longest, shape=det, dtype=torch.int64)
        if data.receiver_pose is not None:
            obs["receiver_pose"] = Unbounded(shape=lead + (4,), dtype=dtype)
        residuals = Bounded(low=-1.0, high=1.0, shape=det + (core.ACTION_DIM,), dtype=dtype)
        if self.config.track_actions:  # score residuals move output scores out of [0, 1]
            obs.update(_track_specs(slots, dtype))
            obs["tracks_score"] = Unbounded(shape=slots, dtype=dtype)
            track = Bounded(low=-1.0, high=1.0, shape=slots + (lifecycle.TRACK_ACTION_DIM,),
                            dtype=dtype)
            self.full_action_spec = Composite(
                action=Composite(residuals=residuals, track=track, shape=lead), shape=lead)
        else:
            self.action_spec = residuals
        self.observation_spec = Composite(obs, shape=lead)
        self.reward_spec = Unbounded(shape=lead + (1,), dtype=dtype)
        flag = {"shape": lead + (1,), "dtype": torch.bool}
        self.done_spec = Composite(done=Binary(**flag), terminated=Binary(**flag),
                                   truncated=Binary(**flag), shape=lead)

    # ------------------------------------------------------------------------ EnvBase

    # one torch thread through TorchRL's own work around a step too (core.single_threaded)
    step = core.single_threaded(EnvBase.step)
    reset = core.single_threaded(EnvBase.reset)
    step_and_maybe_reset = core.single_threaded(EnvBase.step_and_maybe_reset)

    def _set_seed(self, seed: int | None) -> None:
        if self.seeding == "batch":
            if seed is None:
                self._generator.seed()  # fresh entropy
            else:
                self._generator.manual_seed(int(seed))
            return
        self._rngs = [seeding.np_random(None if seed is None else int(seed) + i)[0]
                      for i in range(self._num)]  # None: fresh entropy

    def _outside(self, td: TensorDict) -> TensorDict:
        """A batch ``[num]`` TensorDict as the env's batch size (``[]``: the one env)."""
        return td if len(self.batch_size) else td[0]

    def _episodes(self, mask: np.ndarray | None) -> dict[str, np.ndarray]:
        """The next episodes ``(num,)`` numpy: ``"gymnasium"`` seeding, a draw from environment
        ``i``'s generator where ``mask`` (None: every environment; gymnasium's draw,
        :func:`trackenv.envs.gym_env.draw_episode`), the current episode elsewhere (unused);
        ``"batch"``, ``num`` episodes drawn together (the unmasked ones unused)."""
        if self.seeding == "batch":
            return core.to_numpy(core.sample_episodes(self.data, self._num,
                                                      window=self.config.window,
                                                      generator=self._generator))
        rows = []
        for i, rng in enumerate(self._rngs):
            if mask is None or mask[i]:
                rows.append(draw_episode(self.data, self.config, None, i, rng))
            else:
                rows.append({k: np.asarray(self._state[k][i:i + 1]) for k in
                             ("seq", "start", "length")})
        return {k: np.concatenate([r[k] for r in rows]) for k in rows[0]}

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        mask = None
        if tensordict is not None and "_reset" in tensordict.keys():
            mask = tensordict["_reset"].reshape(self._num)
        partial = mask is not None and not bool(mask.all())
        episodes = self._episodes(mask.numpy() if partial else None)
        if isinstance(self._state, TensorDictBase) and partial:  # kept envs keep their gradients
            self._state, self._obs = core.partial_reset(self.data, self._state, self._obs, mask,
                                                        core.to_tensordict(episodes),
                                                        config=self.config)
            obs = self._obs.clone(False)
        else:
            state, obs = self._state, self._obs
            if isinstance(state, TensorDictBase):
                state, obs = core.to_numpy(state), core.to_numpy(obs)
            self._state, self._obs = core.partial_reset(
                self.data, state, obs, mask.numpy() if partial else None, episodes,
                config=self.config)
            obs = core.to_tensordict(self._obs)
        flag = torch.zeros(self._num, 1, dtype=torch.bool)
        obs.update({"done": flag, "terminated": flag.clone(), "truncated": flag.clone()})
        return self._outside(obs)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        if self._state is None:
            raise RuntimeError("TrackEnv.step called before reset")
        action = tensordict["action"]
        for key in self.action_keys:
            spec, value = self.full_action_spec[key], tensordict[key]
            if value.shape != spec.shape:
                raise ValueError(f"{key} must have shape {tuple(spec.shape)} (action_spec), "
                                 f"got {tuple(value.shape)}")
        if not len(self.batch_size):
            action = action.unsqueeze(0)
        # gradients through the torch path: an action that requires grad, or a state that
        # carries them from the steps before; else the numpy path (same numbers, no TensorDict)
        torch_state = isinstance(self._state, TensorDictBase)
        leaves = action.values() if isinstance(action, TensorDictBase) else (action,)
        if torch.is_grad_enabled() and (any(a.requires_grad for a in leaves) or torch_state):
            if not torch_state:
                self._state = core.to_tensordict(self._state)
            self._state, self._obs, reward, done = core.step(self.data, self._state, action,
                                                             config=self.config)
            obs = self._obs.clone(False)
        else:
            if torch_state:
                self._state = core.to_numpy(self._state)
            act = ({k: v.detach().numpy() for k, v in action.items()}
                   if isinstance(action, TensorDictBase) else action.detach().numpy())
            self._state, self._obs, reward, done = core.step(self.data, self._state, act,
                                                             config=self.config)
            obs = core.to_tensordict(self._obs)
            reward, done = torch.from_numpy(reward), torch.from_numpy(done)
        obs.update({"reward": reward, "done": done, "terminated": torch.zeros_like(done),
                    "truncated": done})
        return self._outside(obs)


def _track_specs(slots: tuple[int, ...], dtype: torch.dtype) -> dict:
    """The per-track observation and reward specs of ``track_actions`` (``slots = lead +
    (M,)``; :mod:`trackenv.envs.track_actions`)."""
    return {
        "track_features": Unbounded(shape=slots + (len(EXISTENCE_FEATURES),), dtype=dtype),
        "track_mask": Binary(shape=slots, dtype=torch.bool),
        "track_track_id": Unbounded(shape=slots, dtype=torch.int64),
        "track_score": Unbounded(shape=slots, dtype=dtype),
        "track_reward": Unbounded(shape=slots, dtype=dtype),
        "track_scored": Binary(shape=slots, dtype=torch.bool),
        "track_true": Binary(shape=slots, dtype=torch.bool),
    }


def evaluate_policy(actor: Callable[[TensorDictBase], TensorDictBase],
                    env_transforms: Transform | None = None, *, split: str = "test",
                    data_root=None, cavs: Sequence[str] = ("ego", "1"),
                    detector: str = "pointpillars", data_seed: int = 0,
                    config: core.EnvConfig | None = None, protocol: str = "reference",
                    batch_size: int | None = None, metrics: str | Sequence[str] = ("kitti",),
                    nuscenes: NuscParams | None = None) -> dict:
    """The tracking metrics (AMOTA, AMOTP, MOTA, ...; :func:`trackenv.metrics.evaluate`) of a
    policy trained with plain TorchRL, over every whole sequence of ``split``.

    ``actor``: any TensorDict -> TensorDict callable writing ``"action"`` (with
    ``config.track_actions``: ``("action", "residuals")`` and ``("action", "track")``; a
    ``TensorDictModule``, ``ProbabilisticActor`` under the interaction type its caller sets,
    TorchScript wrapped in one), trained on ``TransformedEnv(TrackEnv(...), env_transforms)``: each
    observation of :func:`trackenv.envs.rollout.rollout_tracks` goes through ``env_transforms``
    (their forward call, as the transformed env applies them) before the actor, and the action back
    through their inverse. Data: the V2V4Real files under ``data_root`` (labels from
    ``labels/<split>``), else the synthetic scenario of ``data_seed``. ``config`` as the env was
    trained with (``window`` unused: whole sequences); ``batch_size`` sequences run side by side
    (default all). ``metrics``, ``nuscenes``: as :func:`trackenv.metrics.evaluate`
    (``("kitti", "nuscenes")`` adds the nuScenes tracking metrics under ``"nuscenes"``). Runs
    without gradients.
    """
    config = core.EnvConfig() if config is None else config
    data = core.load_data(data_root=data_root, split=split, cavs=cavs, detector=detector,
                          data_seed=data_seed)
    if data_root is None:
        scenario = synthetic.generate(synthetic.SynthConfig(), seed=data_seed, split=split)
        labels = scenario.labels
    else:
        labels = load_label_folder(Path(data_root) / "labels" / split, list(data.entries))

    def policy(obs: TensorDictBase) -> TensorDictBase:
        td = obs.clone(False)
        if env_transforms is not None:
            td = env_transforms(td)
        td = actor(td)
        return td if env_transforms is None else env_transforms.inv(td)

    tables = core.rollout_tracks(core.env_data(data, config), config=config, policy=policy,
                                 batch_size=batch_size)
    return evaluate(tables, labels, list(data.entries), protocol=protocol, metrics=metrics,
                    nuscenes=nuscenes)
