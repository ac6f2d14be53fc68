"""The environment's parameters (:class:`EnvConfig`) and the single-threaded wrapper of the
shells' steps (:func:`single_threaded`)."""

from __future__ import annotations

import functools
import math
import os
from dataclasses import dataclass

import torch

from trackenv import kalman, tracker
from trackenv.data.v2v_link import LinkConfig
from trackenv.tracker.score_transform import ScoreTransform

ACTION_DIM = 10
DETECTION_REWARDS = (None, *tracker.TRACK_TERMS)
MAX_ACTION_SCALE = 1e3  # largest |s| (m): variances up to ~1e6 stay finite in float32
# the previous frame's output tracks in the observation, flat keys ``(B, M, ...)``
TRACK_KEYS = ("tracks_box", "tracks_track_id", "tracks_score", "tracks_valid", "tracks_row")
os.register_at_fork(after_in_child=functools.partial(torch.set_num_threads, 1))
_DTYPES = {"float32": torch.float32, "float64": torch.float64}


def single_threaded(fn):
    """``fn`` run with one torch thread (restored after): an env step is many small ops, which
    torch's thread pool slows down (5-10x on a loaded machine) instead of speeding up. The
    shells wrap their whole step and reset with it (conversions included)."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        threads = torch.get_num_threads()
        if threads == 1:
            return fn(*args, **kwargs)
        torch.set_num_threads(1)
        try:
            return fn(*args, **kwargs)
        finally:
            torch.set_num_threads(threads)

    return wrapper


@functools.cache
def _tracker_config(preset: str, dtype: str | None) -> tracker.TrackerConfig:
    """One (frozen) tracker configuration per preset and dtype: every env step asks for it."""
    if dtype is None:
        return tracker.TrackerConfig.preset(preset)
    return tracker.TrackerConfig.preset(preset, dtype=dtype)


@dataclass(frozen=True)
class EnvConfig:
    """Parameters of the environment.

    ``preset``: tracker preset (:meth:`trackenv.tracker.TrackerConfig.preset`). ``window``:
    episode length in frames (None: whole sequences; sequences shorter than a window are not
    used). ``action_scale``: ``s = action_scale * action``. ``action_map``: the map of ``s`` onto
    the detection's variances ``d`` (:func:`trackenv.kalman.diagonal_from_residuals`;
    ``P0 = diag(d)`` around the preset's ``p0_diag``, ``R = diag(d_R)`` around its ``r_diag``):
    ``"symlog"`` (the default: one-to-one, ``sqrt(d) = sqrt(d_def) (1 + s)`` for ``s >= 0``,
    ``sqrt(d_def) / (1 - s)`` below; distinct actions give distinct covariances while the
    smallest, ``d_def / (1 + action_scale)^2``, stays above ``min_variance``: ``action_scale
    <= 9`` for both presets) or ``"dmstrack"`` (DMSTrack's ``d = (sqrt(d_def) + s)^2``, which
    folds ``s < -sqrt(d_def)`` back onto the positive side: with the default scale ``action =
    -1`` gives the covariance of ``action = 0``; the shipped checkpoints' map). ``gate``: reward
    gating distance (m).
    ``dtype``: float dtype of the tracker and the observations (None: the preset's).
    ``use_bev``: put the data's BEV maps into the observation (ignored when it has none).
    ``detection_reward``: None, or add each detection's reward to the observation
    (``detection_reward``, ``detection_scored``; module docstring): ``"error"`` (minus the
    regression error of the track it updated) or ``"iou"`` (that track's 3D IoU with its
    ground truth). ``tracker``: a full tracker configuration (every option; e.g. a run
    config's preset with overrides) used instead of ``preset`` (``dtype``, when given, still
    overrides its dtype).
    ``max_detections``: ``D``, the detections per CAV and frame of the
    observation and action (None: the data's most); a frame with more is an error.
    ``max_tracks``: ``M``, the output slots of the observation (None: ``max_age * C * D``;
    needed with an immortal tracker that outputs coasting tracks, which has no such bound).
    ``latency_ms``, ``jitter_ms``, ``packet_loss``, ``loss_model``, ``burst_length``: the V2V
    link of every CAV after the receiver (:class:`trackenv.data.v2v_link.LinkConfig`; the defaults
    are a perfect link), drawn with ``link_seed``; with a link the observation has each detection's
    ``age`` (frames since capture) and the tracker fuses delayed detections by their age.
    ``ego_motion``: where the data has the receiver's poses (synthetic), compensate its motion
    in the tracker (:mod:`trackenv.geometry.ego_motion`: tracks moved into each new receiver frame
    after the prediction); the observation has ``receiver_pose`` whenever the data has it.
    ``track_actions``: the action gains the per-track life-cycle part ``track (B, M, 3)``
    (score residual, terminate, confirm) and the observation the per-track keys and rewards
    (:mod:`trackenv.envs.functional`, :mod:`trackenv.envs.track_actions`). ``track_score_scale``:
    the score residual is ``track_score_scale * clamp(a0, -1, 1)``.
    ``score_transform`` (``identity``, ``affine``, ``sigmoid``) with ``score_scale``,
    ``score_shift``: the map of the data's detection scores onto the env's scores
    (:mod:`trackenv.tracker.score_transform`; :func:`trackenv.envs.functional.env_data`). The
    env reads a score as a probability (the ``score`` observation is bounded to ``[0, 1]``, the
    life-cycle reward weighs a track by its score, the existence features and the policies take
    it as one): its tracker, observations and rewards all see the mapped score, and data whose
    mapped scores leave ``[0, 1]`` is refused (naming the range). The identity keeps
    probabilities (V2V4Real, synthetic) as they are; logits (e.g. KITTI PointRCNN) need
    ``sigmoid``, or ``affine`` onto ``[0, 1]``, which keeps every evaluation number.
    """

    preset: str = "dmstrack"
    window: int | None = 10
    action_scale: float = 2.0
    action_map: str = "symlog"
    gate: float = 4.0
    dtype: str | None = None
    use_bev: bool = True
    detection_reward: str | None = None
    tracker: tracker.TrackerConfig | None = None
    max_detections: int | None = None
    max_tracks: int | None = None
    latency_ms: float = 0.0
    jitter_ms: float = 0.0
    packet_loss: float = 0.0
    loss_model: str = "bernoulli"
    burst_length: float = 1.0
    link_seed: int = 0
    ego_motion: bool = False
    track_actions: bool = False
    track_score_scale: float = 4.0
    score_transform: str = "identity"
    score_scale: float = 1.0
    score_shift: float = 0.0

    def __post_init__(self):
        tracker.TrackerConfig.preset(self.preset)
        if self.window is not None and (isinstance(self.window, bool) or self.window < 1):
            raise ValueError(f"window must be None or >= 1, got {self.window!r}")
        if not (math.isfinite(self.action_scale) and 0 < self.action_scale <= MAX_ACTION_SCALE):
            raise ValueError(f"action_scale must lie in (0, {MAX_ACTION_SCALE:g}] (a std residual"
                             f" in m; past it the filter overflows), got {self.action_scale}")
        if self.action_map not in kalman.RESIDUAL_MAPS:
            raise ValueError(f"action_map must be one of {kalman.RESIDUAL_MAPS}, got "
                             f"{self.action_map!r}")
        if not (math.isfinite(self.gate) and self.gate > 0):
            raise ValueError(f"gate must be > 0, got {self.gate}")
        if self.detection_reward not in DETECTION_REWARDS:
            raise ValueError(f"detection_reward must be one of {DETECTION_REWARDS}, got "
                             f"{self.detection_reward!r}")
        if self.dtype is not None and self.dtype not in _DTYPES:
            raise ValueError(f"dtype must be None or one of {sorted(_DTYPES)}, got {self.dtype!r}")
        if self.tracker is not None and not isinstance(self.tracker, tracker.TrackerConfig):
            raise ValueError(f"tracker must be None or a TrackerConfig, got {self.tracker!r}")
        if self.tracker is not None and self.dtype not in (None, self.tracker.dtype):
            object.__setattr__(self, "tracker", self.tracker.replace(dtype=self.dtype))
        for name in ("max_detections", "max_tracks"):
            value = getattr(self, name)
            if value is not None and (isinstance(value, bool) or not isinstance(value, int)
                                      or value < 1):
                raise ValueError(f"{name} must be None or an integer >= 1, got {value!r}")
        if not isinstance(self.track_actions, bool):
            raise ValueError(f"track_actions must be a bool, got {self.track_actions!r}")
        if not (math.isfinite(self.track_score_scale) and self.track_score_scale > 0):
            raise ValueError(f"track_score_scale must be finite and > 0, got "
                             f"{self.track_score_scale!r}")
        self.link()  # validated as a LinkConfig
        self.score_map()  # validated as a ScoreTransform

    def link(self) -> LinkConfig:
        """The link of every CAV after the receiver."""
        return LinkConfig(latency_ms=self.latency_ms, jitter_ms=self.jitter_ms,
                          packet_loss=self.packet_loss, loss_model=self.loss_model,
                          burst_length=self.burst_length)

    def score_map(self) -> ScoreTransform:
        """The map of the data's detection scores onto the env's (``score_transform``)."""
        return ScoreTransform(self.score_transform, self.score_scale, self.score_shift)

    def tracker_config(self) -> tracker.TrackerConfig:
        """The tracker's configuration (``tracker`` or the preset, with ``dtype`` when given)."""
        if self.tracker is None:
            return _tracker_config(self.preset, self.dtype)
        return self.tracker

    @property
    def torch_dtype(self) -> torch.dtype:
        return self.tracker_config().torch_dtype
