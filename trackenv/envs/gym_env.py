"""Gymnasium shell of :mod:`trackenv.envs.functional` (one environment) and what it shares with the
natively batched vector env (:mod:`trackenv.envs.vector_env`): the spaces, the action and
observation conversions, the episode draw and the bird's-eye frame.

Registered ids (:func:`trackenv.envs.register_envs`, run on ``import trackenv.envs``):

| id | data | env | vector env |
|---|---|---|---|
| ``trackenv/CoopTrack-v0`` | synthetic | ``CoopTrackEnv`` | ``vector_env.CoopTrackVectorEnv`` |
| ``trackenv/V2V4Real-v0`` | V2V4Real | ``V2V4RealEnv`` | ``vector_env.V2V4RealVectorEnv`` |

``gym.make_vec(id, num_envs=N, vectorization_mode="vector_entry_point")`` runs the ``N``
environments as one batch through the tracker; ``"sync"`` and ``"async"`` wrap single envs.
"""

from __future__ import annotations

import dataclasses
import warnings
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces

from trackenv import geometry
from trackenv.envs import SPACE_DEFAULTS, render
from trackenv.envs import functional as core
from trackenv.envs import track_actions as lifecycle
from trackenv.envs.episodes import draw_windows
from trackenv.envs.features import POS_DIM
from trackenv.tracker.existence_model import EXISTENCE_FEATURES

__all__ = ["CoopTrackEnv", "V2V4RealEnv"]  # the rest serves the vector env

_SEED_BOUND = 2**62
COOP_SPACES, V2V_SPACES = SPACE_DEFAULTS["trackenv/CoopTrack-v0"], SPACE_DEFAULTS[
    "trackenv/V2V4Real-v0"]  # the classes' default space_defaults
_CONFIG_FIELDS = tuple(f.name for f in dataclasses.fields(core.EnvConfig))
_RENDER_MODES = ["rgb_array", "human"]
_FLOAT = np.float32


def env_config(config: core.EnvConfig | dict | None = None, **fields) -> core.EnvConfig:
    """An :class:`trackenv.envs.functional.EnvConfig` from ``config`` (a config, a dict of its
    fields, or None) with the flat keyword arguments ``fields`` replacing its fields
    (``gym.make(id, window=5)``); unknown names are a TypeError listing the known ones."""
    if isinstance(config, dict):
        fields = {**config, **fields}
        config = None
    unknown = sorted(set(fields) - set(_CONFIG_FIELDS))
    if unknown:  # Python's own wording, which wrappers (TorchRL's GymEnv) recognise
        raise TypeError(f"got an unexpected keyword argument {unknown[0]!r} (EnvConfig fields: "
                        f"{', '.join(_CONFIG_FIELDS)})")
    if config is not None and not isinstance(config, core.EnvConfig):
        raise TypeError(f"config must be an EnvConfig, a dict or None, got {config!r}")
    return dataclasses.replace(config or core.EnvConfig(), **fields)


def env_setup(config, fields: dict, data: core.TrackData | None, *, data_root, split, cavs,
              detector: str, data_seed: int, space_defaults: dict | None = None
              ) -> tuple[core.EnvConfig, core.TrackData, np.dtype]:
    """What both gymnasium shells build first: the env config (:func:`env_config`; when the env
    loads the id's own data, ``data`` None, the fields of ``space_defaults`` set where it leaves
    them None: a registered id's fixed spaces, :data:`trackenv.envs.SPACE_DEFAULTS`), the data
    as the env uses it (loaded unless given; :func:`trackenv.envs.track_data.env_data`) and the
    filter's float dtype (the actions step in it)."""
    config = env_config(config, **fields)
    unset = {k: v for k, v in (space_defaults or {}).items()
             if data is None and getattr(config, k) is None}
    config = env_config(config, **unset) if unset else config
    if data is None:
        data = core.load_data(data_root=data_root, split=split, cavs=cavs, detector=detector,
                              data_seed=data_seed)
    return config, core.env_data(data, config), np.dtype(config.tracker_config().dtype)


def observation_space(data: core.TrackData, config: core.EnvConfig) -> spaces.Dict:
    """The ``Dict`` space of one environment: float32 values, bool masks, int64 CAV indices
    (the dtypes of the TorchRL env's masks and indices)."""
    c, d = data.num_cavs, data.max_detections
    obs = {
        "boxes": spaces.Box(-np.inf, np.inf, (c, d, 7), _FLOAT),
        "score": spaces.Box(0.0, 1.0, (c, d), _FLOAT),  # score_transform maps into [0, 1]
        "det_mask": spaces.Box(0, 1, (c, d), np.bool_),
        "cav": spaces.Box(0, c - 1, (c, d), np.int64),
        "pos": spaces.Box(-np.pi, np.pi, (c, d, POS_DIM), _FLOAT),
        "pos_valid": spaces.Box(0, 1, (c, d, POS_DIM), np.bool_),
    }
    if config.use_bev and data.bev is not None:
        obs["bev"] = spaces.Box(-np.inf, np.inf, (c, d) + tuple(data.bev.shape[4:]), _FLOAT)
    if data.age is not None:  # a V2V link: frames since each detection was captured
        obs["age"] = spaces.Box(0, int(data.length.max()), (c, d), np.int64)
    if data.receiver_pose is not None:
        obs["receiver_pose"] = spaces.Box(-np.inf, np.inf, (4,), _FLOAT)
    if config.track_actions:  # the live tracks the track action addresses
        m = core.num_output_slots(data, config)
        obs["track_features"] = spaces.Box(-np.inf, np.inf, (m, len(EXISTENCE_FEATURES)),
                                           _FLOAT)
        obs["track_mask"] = spaces.Box(0, 1, (m,), np.bool_)
        obs["track_track_id"] = spaces.Box(-1, np.iinfo(np.int64).max, (m,), np.int64)
        obs["track_score"] = spaces.Box(-np.inf, np.inf, (m,), _FLOAT)
    return spaces.Dict(obs)


def action_space(data: core.TrackData, config: core.EnvConfig | None = None
                 ) -> spaces.Box | spaces.Dict:
    """``Box(-1, 1, (C, D, 10), float32)``; with ``config.track_actions`` ``Dict(residuals=
    that Box, track=Box(-1, 1, (M, 3), float32))``."""
    residuals = spaces.Box(-1.0, 1.0, (data.num_cavs, data.max_detections, core.ACTION_DIM),
                           _FLOAT)
    if config is None or not config.track_actions:
        return residuals
    track = spaces.Box(-1.0, 1.0, (core.num_output_slots(data, config),
                                   lifecycle.TRACK_ACTION_DIM), _FLOAT)
    return spaces.Dict({"residuals": residuals, "track": track})


def array_action(action, space: spaces.Space, dtype: np.dtype, batched: bool):
    """An action of ``space`` (an array, or a dict of arrays for a ``Dict`` space) as float
    arrays of ``dtype`` (the filter's) with a leading batch dimension; a ValueError names a
    wrong shape."""
    if isinstance(space, spaces.Dict):
        if not isinstance(action, dict) or set(action) != set(space.spaces):
            raise ValueError(f"action must be a dict with keys {sorted(space.spaces)} "
                             f"(action_space), got {type(action).__name__}"
                             + (f" with keys {sorted(action)}" if isinstance(action, dict) else ""))
        return {k: array_action(action[k], sub, dtype, batched)
                for k, sub in space.spaces.items()}
    action = np.asarray(action)
    if action.shape != space.shape:
        raise ValueError(f"action must have shape {space.shape} (action_space), got "
                         f"{action.shape}")
    act = action.astype(dtype, copy=False)
    return act if batched else act[None]


def _numpy(x: np.ndarray) -> np.ndarray:
    """Floats as float32 (no copy where they already are)."""
    return x.astype(np.float32, copy=False) if x.dtype.kind == "f" else x


def numpy_obs(obs: dict, space: spaces.Dict) -> dict[str, np.ndarray]:
    """Batched numpy observation (:func:`trackenv.envs.functional.reset`) -> ``{key: array (B,
    ...)}`` in the space's dtypes."""
    return {k: _numpy(obs[k]) for k in space.spaces}


def numpy_info(obs: dict, state: dict) -> dict[str, np.ndarray]:
    """The info arrays ``(B, ...)``: the output tracks
    (:data:`trackenv.envs.functional.TRACK_KEYS`), the
    detection rewards where configured, ``sequence`` and ``frame`` of the observation."""
    info = {k: _numpy(obs[k]) for k in core.TRACK_KEYS}
    for k in ("detection_reward", "detection_scored", *lifecycle.TRACK_REWARD_KEYS):
        if k in obs:
            info[k] = _numpy(obs[k])
    info["sequence"] = state["seq"].copy()
    info["frame"] = state["start"] + np.minimum(state["t"], state["length"] - 1)
    return info


def _generator(np_random: np.random.Generator) -> torch.Generator:
    """A torch generator drawn from the env's numpy generator (seeded by ``reset(seed=)``)."""
    return torch.Generator().manual_seed(int(np_random.integers(_SEED_BOUND)))


def draw_episode(data: core.TrackData, config: core.EnvConfig, options: dict | None, index: int,
             np_random: np.random.Generator) -> dict[str, np.ndarray]:
    """One environment's next episode (``seq``, ``start``, ``length`` ``(1,)`` numpy):
    ``options["sequence"]`` (an int, or one per environment; ``"start"`` likewise, default 0),
    else one drawn from ``np_random``."""
    if not options or "sequence" not in options:
        drawn = draw_windows(data.length, 1, config.window, _generator(np_random))
        return dict(zip(("seq", "start", "length"), drawn, strict=True))
    pick = lambda v: int(np.asarray(v).reshape(-1)[index] if np.ndim(v) else v)  # noqa: E731
    seq, start = pick(options["sequence"]), pick(options.get("start", 0))
    if not 0 <= seq < data.num_sequences:
        raise ValueError(f"options['sequence'] must lie in 0..{data.num_sequences - 1}, got {seq}")
    total = int(data.length[seq])
    length = total - start if config.window is None else config.window
    if start < 0 or length < 1 or start + length > total:
        raise ValueError(f"options['start'] = {start} leaves no episode of {length} frames in "
                         f"sequence {seq} ({total} frames)")
    return {k: np.array([v], dtype=np.int64) for k, v in (("seq", seq), ("start", start),
                                                          ("length", length))}


def bev_frame(data: core.TrackData, state: dict, obs: dict, b: int) -> render.BevFrame:
    """What environment ``b``'s current frame shows: its detections, ground truth and the
    tracks output for the frame just tracked."""
    seq, t = int(state["seq"][b]), int(state["start"][b] + min(int(state["t"][b]),
                                                                 int(state["length"][b]) - 1))
    as_file = lambda x: geometry.internal_to_file(np.asarray(x, dtype=np.float64))  # noqa: E731
    dets = [as_file(data.boxes[seq, t, c][data.det_mask[seq, t, c]])
            for c in range(data.num_cavs)]
    valid = obs["tracks_valid"][b]
    entry = data.entries[seq]
    return render.BevFrame(
        gt=as_file(data.gt_boxes[seq, t][data.gt_mask[seq, t]]), detections=dets,
        tracks=as_file(obs["tracks_box"][b][valid]),
        track_ids=obs["tracks_track_id"][b][valid], cav_names=data.cav_names,
        title=f"sequence {entry.name} frame {entry.first + t}")


class _Renderer:
    """``render_mode`` ``"rgb_array"`` (an image per call) or ``"human"`` (a window)."""

    def __init__(self, render_mode: str | None):
        if render_mode is not None and render_mode not in _RENDER_MODES:
            raise ValueError(f"render_mode must be None or one of {_RENDER_MODES}, got "
                             f"{render_mode!r}")
        self.mode = render_mode
        self._window: render.Window | None = None

    def __call__(self, frame: render.BevFrame) -> np.ndarray | None:
        if self.mode == "rgb_array":
            return render.rgb_array(frame)
        if self.mode == "human":
            self._window = self._window or render.Window()
            self._window(frame)
        return None

    def close(self) -> None:
        if self._window is not None:
            self._window.close()
            self._window = None


class CoopTrackEnv(gym.Env):
    """Cooperative 3D multi-object tracking: choose the Kalman covariances of each detection.

    ## Description

    Two or more connected vehicles (CAVs) detect the cars around them; every CAV's detections
    arrive, already in the receiving vehicle's frame, at the receiver, which runs the DMSTrack
    multi-sensor Kalman filter (AB3DMOT life cycle: GIoU 3D association, ``min_hits = 3``,
    ``max_age = 2``; one update per CAV per frame, ego first). Each step is one frame; the agent
    sets, per detection, the residuals of its measurement and initial covariances. Zero actions
    give the published constant-covariance tracker exactly. Details: ``trackenv.envs.functional``.

    ## Action Space

    ``Box(-1, 1, (C, D, 10), float32)``: one 10-vector per padded detection slot (``C`` CAVs,
    ``D`` slots each). Slots without a detection are ignored.

    | Index | Residual of | Min | Max |
    |---|---|---|---|
    | 0..2 | position ``x, y, z`` std | -1 | 1 |
    | 3 | yaw std | -1 | 1 |
    | 4..6 | size ``l, w, h`` std | -1 | 1 |
    | 7..9 | initial velocity std (new tracks only) | -1 | 1 |

    The tracker uses ``s = action_scale * action`` (default 2) and, by ``action_map``, the
    one-to-one ``"symlog"`` (default) ``sqrt(d) = sqrt(d_def) (1 + s)`` for ``s >= 0``,
    ``sqrt(d_def) / (1 - s)`` below, or DMSTrack's ``"dmstrack"`` ``d = (sqrt(d_def) + s)^2``
    (``action = -1`` then gives the covariance of ``action = 0``); clamped at 0.01,
    ``R = diag(d[:7])``, ``P0 = diag(d)``;
    ``P0_def = I`` (``dmstrack`` preset), so ``action = 0`` means unit standard deviations.

    With ``track_actions=True`` (the track life cycle as actions) the action space is
    ``Dict(residuals=<the Box above>, track=Box(-1, 1, (M, 3), float32))``: per observed track
    (the ``track_*`` observation slots) ``[score, terminate, confirm]``: the output score moves
    by ``track_score_scale * a0`` (default 4; the existence logit with an existence model),
    ``a1 > 0`` ends the track before this frame's association, ``a2 > 0`` outputs a tentative
    track this frame. ``track = 0`` is the default life cycle exactly.

    ## Observation Space

    ``Dict`` of arrays, padded to ``D`` detections per CAV (``EnvConfig.max_detections``, else
    the id's fixed ``D``: 96 for ``trackenv/CoopTrack-v0``, 64 for ``trackenv/V2V4Real-v0``, the
    same on every split, :data:`trackenv.envs.SPACE_DEFAULTS`; with ``space_defaults=None`` or a
    ``data`` of the user's, the data's most); a frame with more than ``D`` detections is a
    ``ValueError`` at construction naming its sequence, frame and CAV (nothing is dropped).
    Masks and CAV indices have the TorchRL env's dtypes:

    | Key | Shape | dtype | Min | Max | Meaning |
    |---|---|---|---|---|---|
    | ``boxes`` | ``(C, D, 7)`` | float32 | -inf | inf | ``(x, y, z, ry, l, w, h)``, ego frame |
    | ``score`` | ``(C, D)`` | float32 | 0 | 1 | detection score |
    | ``det_mask`` | ``(C, D)`` | bool | | | True where a detection is present |
    | ``cav`` | ``(C, D)`` | int64 | 0 | C-1 | sending CAV (0: the receiver) |
    | ``pos`` | ``(C, D, 18)`` | float32 | -pi | pi | DMSTrack's positional feature, normalised |
    | ``pos_valid`` | ``(C, D, 18)`` | bool | | | True where the positional value is known |
    | ``bev`` | ``(C, D, 2, S, S)`` | float32 | -inf | inf | BEV map per detection (synthetic) |
    | ``track_features`` | ``(M, 14)`` | float32 | -inf | inf | existence features per live track |
    | ``track_mask`` | ``(M,)`` | bool | | | True where a live track sits |
    | ``track_track_id`` | ``(M,)`` | int64 | -1 | | its id (-1: empty) |
    | ``track_score`` | ``(M,)`` | float32 | -inf | inf | its score under the output rule |

    The ``track_*`` keys (``track_actions=True`` only): the tracker's live tracks before this
    frame, newest first, padded to ``M`` (``EnvConfig.max_tracks``, else ``max_age * C * D``).

    On the V2V4Real files there are no CAV poses: ``pos`` values 8..17 (the sending CAV's frame
    and its transform) are 0 and invalid for CAV 1, and there is no ``bev``.

    ## Rewards

    ``r = -sum_pairs ||g - x||_2 / max(pairs, 1)``: ground-truth boxes are paired greedily with the
    live tracks after the frame's updates (BEV centre distance below ``gate`` = 4 m); each pair
    contributes the L2 norm of the 7-vector difference (yaw orientation-corrected), DMSTrack's
    training loss. Frames without a pair give 0; the reward is at most 0.

    ## Info

    The tracks output for the frame just tracked, in output order (flat keys):
    ``info["tracks_box"] (M, 7)`` float32, ``tracks_track_id (M,)`` int64, ``tracks_score (M,)``
    float32, ``tracks_valid (M,)`` bool, ``tracks_row (M,)`` int64;
    ``info["sequence"]``, ``info["frame"]`` (int64): the sequence index and the frame index of the
    observation returned. With ``EnvConfig(detection_reward="error" | "iou")`` also
    ``info["detection_reward"] (C, D)`` float32 and ``info["detection_scored"] (C, D)`` bool:
    each detection's reward for the frame just tracked (:mod:`trackenv.envs.functional`). With
    ``track_actions=True`` also ``info["track_reward"] (M,)`` float32, ``track_scored (M,)``
    and ``track_true (M,)`` bool over the track slots the action addressed: ``+p`` for a track
    output and matched to ground truth by the evaluation's matching of the frame (3D IoU >=
    0.25, ``track_true``), ``-p`` for one output and unmatched (``p`` its output score in
    ``[0, 1]``), 0 (scored) for a terminated track, 0 (not scored) for one not output.

    ## Starting State

    A fresh tracker (no tracks) at the first frame of an episode drawn uniformly among all
    windows of ``config.window`` frames (default 10) of all sequences, or, with ``window=None``,
    a whole sequence drawn uniformly. ``reset(options={"sequence": i, "start": s})`` picks one.

    ## Episode End

    Never terminates. Truncates after ``window`` frames (or at the sequence's end); a step after
    that warns and tracks nothing (reward 0).

    ## Rendering

    ``render_mode="rgb_array"``: ``render()`` gives the bird's-eye view of the current frame
    (ground truth, each CAV's detections, the tracks; as ``trackenv plot``) as ``(H, W, 3)``
    uint8; ``"human"`` shows it in a matplotlib window.

    ## Arguments

    | Argument | Default | Meaning |
    |---|---|---|
    | ``config`` | ``EnvConfig()`` | an ``EnvConfig`` or a dict of its fields |
    | any ``EnvConfig`` field | | flat: ``gym.make(id, window=5, max_detections=64)`` |
    | ``data`` | None | a ready :class:`trackenv.envs.functional.TrackData` |
    | ``data_seed`` | 0 | seed of the synthetic scenario |
    | ``split`` | ``"train"`` | split of either data |
    | ``data_root`` | None | V2V4Real folder (required by ``trackenv/V2V4Real-v0``) |
    | ``cavs`` | ``("ego", "1")`` | V2V4Real detection folders, receiver first |
    | ``detector`` | ``"pointpillars"`` | V2V4Real detector folder |
    | ``render_mode`` | None | None, ``"rgb_array"`` or ``"human"`` |
    | ``space_defaults`` | ``{"max_detections": 96}`` | ``EnvConfig`` fields set where the
    config leaves them None and the env loads its own data (no ``data``): the id's fixed spaces
    (``V2V4RealEnv``: 64); None: ``D`` from the data |

    ```python
    >>> import gymnasium as gym, trackenv.envs
    >>> env = gym.make("trackenv/CoopTrack-v0", window=5)
    >>> obs, info = env.reset(seed=0)
    >>> obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    ```

    ## Version History

    * v0: Initial version.
    """

    metadata: dict[str, Any] = {"render_modes": _RENDER_MODES, "render_fps": 10}

    def __init__(self, *, config: core.EnvConfig | dict | None = None,
                 data: core.TrackData | None = None, data_seed: int = 0, split: str | None = None,
                 data_root=None, cavs: Sequence[str] = ("ego", "1"),
                 detector: str = "pointpillars", render_mode: str | None = None,
                 space_defaults=COOP_SPACES, **fields):
        self._renderer = _Renderer(render_mode)
        self.render_mode = render_mode
        self.config, self.data, self._float = env_setup(
            config, fields, data, data_root=data_root, split=split, cavs=cavs, detector=detector,
            data_seed=data_seed, space_defaults=space_defaults)
        self.observation_space = observation_space(self.data, self.config)
        self.action_space = action_space(self.data, self.config)
        # numpy (trackenv.envs.functional.reset): no torch in a step
        self._state: dict | None = None
        self._obs: dict | None = None
        self._truncated = False

    def _out(self):
        obs = {k: v[0] for k, v in numpy_obs(self._obs, self.observation_space).items()}
        info = {k: v[0] for k, v in numpy_info(self._obs, self._state).items()}
        return obs, info

    @core.single_threaded
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        episode = draw_episode(self.data, self.config, options, 0, self.np_random)
        self._state, self._obs = core.reset(self.data, episode, config=self.config)
        self._truncated = False
        return self._out()

    @core.single_threaded
    def step(self, action):
        if self._state is None:
            raise RuntimeError("CoopTrackEnv.step called before reset")
        act = array_action(action, self.action_space, self._float, batched=False)
        if self._truncated:
            warnings.warn("CoopTrackEnv.step after the episode was truncated: call reset(); the "
                          "env tracks nothing more (reward 0)", stacklevel=2)
        self._state, self._obs, reward, done = core.step(self.data, self._state, act,
                                                         config=self.config)
        self._truncated = bool(done[0, 0])
        obs, info = self._out()
        return obs, float(reward[0, 0]), False, self._truncated, info

    def render(self):
        if self._state is None:
            raise RuntimeError("CoopTrackEnv.render called before reset")
        return self._renderer(bev_frame(self.data, self._state, self._obs, 0))

    def close(self):
        self._renderer.close()


class V2V4RealEnv(CoopTrackEnv):
    """:class:`CoopTrackEnv` on the V2V4Real files: ``data_root`` (required), ``split`` (default
    ``"train"``), ``cavs`` (detection folders, receiver first; default ``("ego", "1")``),
    ``detector`` (default ``"pointpillars"``). Labels give the reward; no poses, no BEV maps."""

    def __init__(self, *, data_root=None, split: str = "train", space_defaults=V2V_SPACES,
                 **kwargs):
        if data_root is None:
            raise ValueError("trackenv/V2V4Real-v0 needs data_root= (the V2V4Real folder)")
        super().__init__(data_root=data_root, split=split, space_defaults=space_defaults,
                         **kwargs)
