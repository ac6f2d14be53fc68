"""The tracker's configuration: every constant, the presets, validation at construction."""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass

import numpy as np
import torch

from trackenv import association, kalman
from trackenv.geometry.ego_motion import HEADING
from trackenv.tracker import confidence, detection_nms, immortal, two_stage
from trackenv.tracker.existence_model import existence_param_count
from trackenv.tracker.motion_models import MOTION_MODELS, MotionModel, motion_model
from trackenv.tracker.score_transform import ScoreTransform

__all__ = ["TrackerConfig", "SCORE_MODES"]

_DTYPES = {"float32": torch.float32, "float64": torch.float64}
_ON_FULL = ("grow", "raise")
SCORE_MODES = ("last", "mean", "max", "refine")


def _positive_tuple(name: str, values, length: int) -> tuple[float, ...]:
    values = tuple(float(v) for v in values)
    if len(values) != length:
        raise ValueError(f"TrackerConfig.{name} needs {length} values, got {len(values)}")
    if not all(math.isfinite(v) and v > 0 for v in values):
        raise ValueError(f"TrackerConfig.{name} must be finite and > 0 ({values})")
    return values


@dataclass(frozen=True)
class TrackerConfig:
    """Every constant of the tracker; presets :meth:`preset` ``"ab3dmot"`` and ``"dmstrack"``.

    Covariances are diagonals: ``q_diag`` (Q, 10), ``p0_diag`` (default initial P, 10),
    ``r_diag`` (default R, 7). ``joseph``: Joseph-form covariance update (else ``(I - K H) P``).
    ``dtype``: ``"float64"`` or ``"float32"`` for the whole filter. ``metric``, ``algorithm``,
    ``threshold``: association (:mod:`trackenv.association`; distances are given as distances).
    ``min_hits``, ``max_age``: life cycle. ``capacity``: initial track slots per environment;
    ``on_full``: ``"grow"`` (double the slots) or ``"raise"`` when a frame's births do not fit.
    ``first_id``: id of an environment's first track; ``sequence_ids``: every sequence of a run
    numbers its tracks from ``first_id`` (DMSTrack) rather than going on from the previous
    sequence's (AB3DMOT). ``min_variance``: clamp of learned
    variances. ``affinity_dtype``: precision the affinity matrix is stored in before matching.

    False-positive controls (the defaults reproduce the published trackers): ``score_mode``, a
    track's confidence from its matched detection scores: ``"last"`` (AB3DMOT), ``"mean"``
    (running mean over its hits) or ``"max"``. ``birth_score``: an unmatched detection whose
    score is below it creates no track (low-score detections only extend tracks).
    ``single_cav_factor``: the output score is the confidence times this factor until a second
    CAV has matched the track (cross-CAV support). ``emit_coasting``: whether tracks not updated
    in this frame are output (with their prediction). ``birth_gap``: an unmatched detection whose
    ground-plane centre lies within this distance (m) of a live track creates no track
    (duplicate suppression: e.g. a second CAV's box of an object that failed the 3D association
    because of that CAV's pose error); 0 disables it. ``existence``: empty (off), or the
    flattened parameters of a learned existence model (:func:`existence_probability`, fitted by
    ``learners/existence.py``) with hidden layer widths ``existence_hidden`` (none: logistic
    regression): the output score becomes the probability that the track's box is a true
    positive given its :func:`existence_features`, before ``single_cav_factor``.
    ``existence_score_transform`` (``identity``, ``affine``, ``sigmoid``) with
    ``existence_score_scale``, ``existence_score_shift``: the map of the track's confidence
    onto the existence model's ``confidence`` feature (:mod:`trackenv.tracker.score_transform`;
    a model fitted on probabilities needs logit scores mapped; the output without an existence
    model keeps the confidence as it is).

    Association, confidence and life-cycle options of the trackers after AB3DMOT (issue 31;
    all off by default): ``detection_nms`` (IoU threshold, 0: off) with
    ``detection_nms_scope`` (``within`` / ``across`` CAVs / ``both``), ``detection_nms_metric``
    (``iou_bev``, ``iou_3d``) and ``detection_nms_suppressed`` (``drop``: removed from the
    frame; ``update``: still updates, never starts a track): greedy NMS of each frame's
    detections (:mod:`trackenv.tracker.detection_nms`). ``two_stage_score`` (None: one stage):
    detections below it only extend tracks that the high-score ones left unmatched, with
    association threshold ``two_stage_threshold`` (None: ``threshold``), and never start one
    (:mod:`trackenv.tracker.two_stage`). ``score_mode = "refine"``, ``score_decay``,
    ``score_decay_step``: the confidence refined by each match, ``1 - (1 - c)(1 - s)``, and
    decayed at each prediction, ``c <- score_decay c - score_decay_step``
    (:mod:`trackenv.tracker.confidence`). ``coast_min_score`` (a coasting track is output only
    if its confidence reaches it), ``death_score`` (a track whose confidence falls below it
    dies), ``immortal`` (no ``max_age``: tracks never die but by ``death_score``; coasting ones
    are output only through ``coast_min_score``) (:mod:`trackenv.tracker.immortal`).

    Motion (``docs/motion-models.md``): ``motion_model`` ``cv`` (the published trackers), ``ca``,
    ``ctrv``, ``ctra`` or ``bicycle`` (:mod:`trackenv.tracker.motion_models`: the state after
    the box, the transition, the EKF on a dense covariance). ``q_diag`` / ``p0_diag`` (and a
    detection's residuals) give the box's entries and the model's shared ones (``ca``: ``vx, vy,
    vz``; the turning models: speed ``v`` from ``vx``'s, ``vy`` from ``vy``'s); ``motion_q`` /
    ``motion_p0`` the diagonals of the other entries (empty: the model's defaults).
    ``motion_axes``: the boxes' heading convention (``v2v4real``: heading ``(cos ry, sin ry)`` in
    ``(x, z)``; ``kitti``: ``(cos ry, -sin ry)``), which the turning models move along.

    Scores: any finite detector score (probabilities, logits); the confidence, the written score
    and ``birth_score`` are in the detector's units. ``birth_score`` 0 (the default) is no
    threshold (every unmatched detection gives birth, as AB3DMOT); any other value, a negative
    one too, is applied. ``single_cav_factor`` scales the score towards 0: it lowers a
    non-negative score (a probability) only, so leave it at 1 for signed scores.
    """

    q_diag: tuple[float, ...] = (1.0,) * 7 + (0.01,) * 3
    p0_diag: tuple[float, ...] = (10.0,) * 7 + (10000.0,) * 3
    r_diag: tuple[float, ...] = (1.0,) * 7
    joseph: bool = True
    dtype: str = "float64"
    metric: str = "giou_3d"
    algorithm: str = "hungarian"
    threshold: float = -0.2
    min_hits: int = 3
    max_age: int = 2
    capacity: int = 64
    on_full: str = "grow"
    first_id: int = 1
    sequence_ids: bool = False
    min_variance: float = 0.01
    affinity_dtype: str = "float32"
    score_mode: str = "last"
    birth_score: float = 0.0
    single_cav_factor: float = 1.0
    emit_coasting: bool = True
    birth_gap: float = 0.0
    existence: tuple[float, ...] = ()
    existence_hidden: tuple[int, ...] = ()
    existence_score_transform: str = "identity"
    existence_score_scale: float = 1.0
    existence_score_shift: float = 0.0
    detection_nms: float = 0.0
    detection_nms_scope: str = "both"
    detection_nms_metric: str = "iou_bev"
    detection_nms_suppressed: str = "drop"
    two_stage_score: float | None = None
    two_stage_threshold: float | None = None
    score_decay: float = 1.0
    score_decay_step: float = 0.0
    coast_min_score: float | None = None
    death_score: float | None = None
    immortal: bool = False
    motion_model: str = "cv"
    motion_q: tuple[float, ...] = ()
    motion_p0: tuple[float, ...] = ()
    motion_axes: str = "v2v4real"

    def __post_init__(self):
        self._check_covariances()
        self._check_association()
        self._check_counts()
        self._check_options()
        self._check_false_positive_controls()
        self._check_tracker_options()
        self._check_motion()

    def _check_motion(self):
        """The motion model, its extra diagonals (as tuples) and the heading convention."""
        if self.motion_model not in MOTION_MODELS:
            raise ValueError(f"TrackerConfig.motion_model must be one of {MOTION_MODELS}"
                             f" ({self.motion_model!r})")
        if self.motion_axes not in HEADING:
            raise ValueError(f"TrackerConfig.motion_axes must be one of {sorted(HEADING)}"
                             f" ({self.motion_axes!r})")
        extra = self.motion().extra
        for name in ("motion_q", "motion_p0"):
            values = tuple(float(v) for v in getattr(self, name))
            object.__setattr__(self, name, values)
            if values and len(values) != extra:
                raise ValueError(f"TrackerConfig.{name} needs {extra} values for motion_model"
                                 f" {self.motion_model!r} (or none: its defaults), got {values}")
            if not all(1e-9 <= v <= 1e9 for v in values):
                raise ValueError(f"TrackerConfig.{name} must lie in [1e-9, 1e9] ({values})")

    def motion(self) -> MotionModel:
        """The motion model (:mod:`trackenv.tracker.motion_models`)."""
        return motion_model(self.motion_model)

    def state_q(self) -> tuple[float, ...]:
        """The diagonal of ``Q`` over the model's state: ``q_diag``'s box and shared entries,
        then ``motion_q`` (empty: the model's defaults)."""
        model = self.motion()
        return self.q_diag[:7 + model.shared] + (self.motion_q or model.default_q)

    def motion_p0_diag(self) -> tuple[float, ...]:
        """``P0``'s diagonal over the model's entries beyond the shared ones (``motion_p0``, or
        the model's defaults): constants, never from the residuals."""
        return self.motion_p0 or self.motion().default_p0

    def state_p0(self) -> tuple[float, ...]:
        """The default ``P0`` diagonal over the model's state (``p0_diag``'s box and shared
        entries, then :meth:`motion_p0_diag`)."""
        return self.p0_diag[:7 + self.motion().shared] + self.motion_p0_diag()

    def _check_covariances(self):
        """The diagonals as tuples of finite positive floats of the right lengths."""
        object.__setattr__(self, "q_diag", _positive_tuple("q_diag", self.q_diag, kalman.DIM_X))
        object.__setattr__(self, "p0_diag", _positive_tuple("p0_diag", self.p0_diag, kalman.DIM_X))
        object.__setattr__(self, "r_diag", _positive_tuple("r_diag", self.r_diag, kalman.DIM_Z))

    def _check_association(self):
        """The dtypes, the metric, the algorithm and the metric's threshold."""
        if self.dtype not in _DTYPES:
            raise ValueError(
                f"TrackerConfig.dtype must be one of {sorted(_DTYPES)} ({self.dtype!r})"
            )
        if self.affinity_dtype not in _DTYPES:
            raise ValueError(
                f"TrackerConfig.affinity_dtype must be one of {sorted(_DTYPES)}"
                f" ({self.affinity_dtype!r})"
            )
        if self.metric not in association.METRICS:
            raise ValueError(
                f"TrackerConfig.metric must be one of {association.METRICS} ({self.metric!r})"
            )
        if self.algorithm not in association.ALGORITHMS:
            raise ValueError(
                f"TrackerConfig.algorithm must be one of {association.ALGORITHMS}"
                f" ({self.algorithm!r})"
            )
        if not math.isfinite(self.threshold):
            raise ValueError(f"TrackerConfig.threshold must be finite ({self.threshold})")
        if self.metric in association.DISTANCE_METRICS and self.threshold <= 0:
            raise ValueError(
                f"TrackerConfig.threshold is a distance for metric {self.metric!r} and must be"
                f" > 0 ({self.threshold})"
            )
        if self.metric in association.OVERLAP_METRICS and not -1.0 <= self.threshold <= 1.0:
            raise ValueError(
                f"TrackerConfig.threshold of overlap metric {self.metric!r} must lie in"
                f" [-1, 1] ({self.threshold})"
            )

    def _check_counts(self):
        """The life-cycle counts, the slots, the ids and the limits of issue 16."""
        for name, low in (("min_hits", 0), ("max_age", 1), ("capacity", 1)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ValueError(f"TrackerConfig.{name} must be an integer >= {low} ({value!r})")
        if isinstance(self.first_id, bool) or not isinstance(self.first_id, int):
            raise ValueError(f"TrackerConfig.first_id must be an integer ({self.first_id!r})")
        # limits (issue 16): ids exact in int64 and float64, slots that fit memory, 1/var finite
        if not 0 <= self.first_id <= 2**53:
            raise ValueError(f"TrackerConfig.first_id must lie in 0..2**53 ({self.first_id})")
        if self.capacity > 100_000:
            raise ValueError(f"TrackerConfig.capacity must be <= 100000 ({self.capacity})")
        for name in ("q_diag", "p0_diag", "r_diag"):
            if not all(1e-9 <= v <= 1e9 for v in getattr(self, name)):
                raise ValueError(f"TrackerConfig.{name} must lie in [1e-9, 1e9] "
                                 f"({getattr(self, name)})")

    def _check_options(self):
        """``on_full``, ``min_variance``, the flags, ``score_mode`` and the score controls."""
        if self.on_full not in _ON_FULL:
            raise ValueError(f"TrackerConfig.on_full must be one of {_ON_FULL} ({self.on_full!r})")
        if not (math.isfinite(self.min_variance) and self.min_variance > 0):
            raise ValueError(f"TrackerConfig.min_variance must be > 0 ({self.min_variance})")
        if not isinstance(self.sequence_ids, bool):
            raise ValueError(f"TrackerConfig.sequence_ids must be a bool ({self.sequence_ids!r})")
        if not isinstance(self.joseph, bool):
            raise ValueError(f"TrackerConfig.joseph must be a bool ({self.joseph!r})")
        if self.score_mode not in SCORE_MODES:
            raise ValueError(
                f"TrackerConfig.score_mode must be one of {SCORE_MODES} ({self.score_mode!r})"
            )
        if not math.isfinite(self.birth_score):
            raise ValueError(f"TrackerConfig.birth_score must be finite ({self.birth_score})")
        if not (math.isfinite(self.single_cav_factor) and self.single_cav_factor >= 0):
            raise ValueError(
                f"TrackerConfig.single_cav_factor must be finite and >= 0"
                f" ({self.single_cav_factor})"
            )

    def _check_false_positive_controls(self):
        """The existence model (as tuples), ``birth_gap`` and ``emit_coasting``."""
        existence = tuple(float(w) for w in self.existence)
        hidden = tuple(self.existence_hidden)
        object.__setattr__(self, "existence", existence)
        object.__setattr__(self, "existence_hidden", hidden)
        if not all(isinstance(h, int) and not isinstance(h, bool) and h > 0 for h in hidden):
            raise ValueError(f"TrackerConfig.existence_hidden must be positive ints ({hidden})")
        if existence and len(existence) != existence_param_count(hidden):
            raise ValueError(
                f"TrackerConfig.existence needs {existence_param_count(hidden)} parameters for"
                f" hidden layers {hidden}, got {len(existence)}"
            )
        if not all(math.isfinite(w) for w in existence):
            raise ValueError("TrackerConfig.existence parameters must be finite")
        if not (math.isfinite(self.birth_gap) and self.birth_gap >= 0):
            raise ValueError(f"TrackerConfig.birth_gap must be finite and >= 0 ({self.birth_gap})")
        if not isinstance(self.emit_coasting, bool):
            raise ValueError(f"TrackerConfig.emit_coasting must be a bool ({self.emit_coasting!r})")

    def _check_tracker_options(self) -> None:
        """The existence score map, and the options of :mod:`~trackenv.tracker.detection_nms`,
        :mod:`~trackenv.tracker.two_stage`, :mod:`~trackenv.tracker.confidence` and
        :mod:`~trackenv.tracker.immortal`."""
        self.existence_score_map()  # validated
        detection_nms.check_options(self.detection_nms, self.detection_nms_scope,
                                    self.detection_nms_metric, self.detection_nms_suppressed)
        two_stage.check_options(self.two_stage_score, self.two_stage_threshold, self.metric)
        confidence.check_options(self.score_decay, self.score_decay_step)
        immortal.check_options(self.immortal, self.coast_min_score, self.death_score)

    @classmethod
    def preset(cls, name: str, **overrides) -> TrackerConfig:
        """``"ab3dmot"``: the CoBEVT / late-fusion baselines (float64, ``P0 = diag(10 x7,
        10000 x3)``, ``R = I7``, Joseph form). ``"dmstrack"``: the multi-sensor KF (float32,
        ``P0 = I10``, ``R = I7``, ``P = (I - K H) P``, ids from 0 in every sequence). Both: GIoU
        3D, Hungarian, -0.2, ``min_hits = 3``, ``max_age = 2``, ``Q = diag(1 x7, 0.01 x3)``."""
        presets = {
            "ab3dmot": {},
            "dmstrack": {"p0_diag": (1.0,) * 10, "joseph": False, "dtype": "float32",
                         "first_id": 0, "sequence_ids": True},
        }
        if name not in presets:
            raise ValueError(f"unknown tracker preset {name!r}; expected one of {sorted(presets)}")
        return cls(**{**presets[name], **overrides})

    @classmethod
    def from_dict(cls, values: dict) -> TrackerConfig:
        """Build from a mapping (e.g. YAML); unknown keys are an error."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - names)
        if unknown:
            raise ValueError(f"unknown TrackerConfig fields {unknown}")
        return cls(**values)

    def existence_score_map(self) -> ScoreTransform:
        """The map of the confidence onto the existence model's ``confidence`` feature."""
        return ScoreTransform(self.existence_score_transform, self.existence_score_scale,
                              self.existence_score_shift, field="TrackerConfig.existence_score")

    @functools.cached_property
    def existence_params(self) -> np.ndarray:
        """``existence`` as one read-only float64 array (made once, not every frame)."""
        params = np.asarray(self.existence, dtype=np.float64)
        params.setflags(write=False)
        return params

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def replace(self, **changes) -> TrackerConfig:
        return dataclasses.replace(self, **changes)

    @property
    def torch_dtype(self) -> torch.dtype:
        return _DTYPES[self.dtype]
