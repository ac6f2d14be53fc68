"""Configuration of the synthetic sensors: the LiDAR + detector model and the localisation error.

The models they parameterise: :mod:`trackenv.data.synthetic_sensor` (detections, box noise,
false positives, scores), :mod:`trackenv.data.synthetic_visibility` (occlusion),
:mod:`trackenv.data.synthetic_bev` (returns, BEV maps) and :mod:`trackenv.data.synthetic_frames`
(localisation error).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from trackenv.data.synthetic_scene import _check_positive, _check_range, _check_unit

__all__ = ["NOISE_DIM", "SensorConfig", "LocalisationConfig"]


NOISE_DIM = 10  # x, y, z, ry, l, w, h, vx, vy, vz (the tracker's state order)


@dataclass(frozen=True)
class SensorConfig:
    """One LiDAR + detector per CAV (the same model for every CAV)."""

    range_max: float = 100.0
    range_half: float = 85.0  # detection probability halves here
    range_width: float = 5.0  # logistic width of the range fall-off (m)
    p_max: float = 0.995
    vis_min: float = 0.1
    vis_gamma: float = 0.3
    miss_corr: float = 0.3  # AR(1) correlation of the latent miss variable per frame
    lateral_samples: int = 5
    height_fractions: tuple[float, ...] = (0.5, 0.9)
    pos_std: float = 0.06  # tangential centre std at range 0, fully visible (m)
    radial_ratio: float = 1.5
    height_std: float = 0.06
    yaw_std: float = 0.04  # rad
    length_std: float = 0.15
    width_std: float = 0.06
    dim_height_std: float = 0.05
    range_scale: float = 60.0  # g = (1 + (r / range_scale)^range_power) (1 + occlusion_gain
    range_power: float = 1.0  # (1 - vis))
    occlusion_gain: float = 1.0
    view_gain: float = 1.0
    noise_corr: float = 0.3  # AR(1) correlation of each object's box noise per frame
    quality_spread: float = 0.3  # std of log kappa, the per-detection std multiplier
    quality_corr: float = 0.5  # AR(1) correlation of log kappa per frame
    flip_prob: float = 0.03
    flip_occlusion_gain: float = 0.1
    min_dim: float = 0.3  # noisy dimensions are clipped here (m)
    confusion_prob: float = 0.03  # a box turned by +-U(confusion_angle), e.g. 90 degrees off
    confusion_occlusion_gain: float = 0.1
    confusion_angle: tuple[float, ...] = (0.6, 1.3)
    detect_receiver: bool = True  # CAV c >= 1 may detect the ego, which is never labelled
    fp_rate: float = 2.0  # random false positives per frame and CAV
    fp_range: tuple[float, ...] = (5.0, 80.0)
    clutter_prob: float = 0.3
    clutter_corr: float = 0.9
    clutter_noise: float = 0.15  # position std of clutter boxes (m)
    ghost_prob: float = 0.05  # a true detection has a displaced low-score duplicate
    ghost_offset: tuple[float, ...] = (1.0, 3.5)  # its displacement (m)
    ghost_yaw_std: float = 0.3
    ghost_score_shift: float = -1.5  # logit of the duplicate relative to its parent's
    fp_std: tuple[float, ...] = (2.0, 0.5, 2.0, 1.0, 1.0, 0.5, 0.5, 1.0, 0.1, 1.0)
    velocity_floor: float = 0.1  # velocity std floor of true objects (m / frame)
    score_bias: float = 0.9
    score_visibility_gain: float = 1.5
    score_quality_gain: float = 1.0
    score_noise: float = 0.6
    fp_score_bias: float = -1.1
    points_at_10m: float = 60.0  # returns of a fully visible car at 10 m
    points_max: int = 400
    fp_points_at_10m: float = 15.0
    point_noise: float = 0.03
    bev_size: int = 8
    bev_extent: float = 8.0
    bev_height_scale: float = 3.0

    def __post_init__(self):
        for name in ("range_max", "range_half", "range_width", "pos_std", "radial_ratio",
                     "height_std", "yaw_std", "length_std", "width_std", "dim_height_std",
                     "range_scale", "range_power", "min_dim", "score_noise", "points_at_10m",
                     "bev_extent", "bev_height_scale", "clutter_noise", "velocity_floor"):
            _check_positive(name, getattr(self, name))
        for name in ("occlusion_gain", "view_gain", "fp_rate", "fp_points_at_10m",
                     "point_noise", "vis_gamma", "quality_spread"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be >= 0, got {value}")
        for name in ("p_max", "vis_min", "flip_prob", "clutter_prob", "ghost_prob",
                     "confusion_prob"):
            _check_unit(name, getattr(self, name))
        for name in ("miss_corr", "noise_corr", "clutter_corr", "quality_corr"):
            _check_unit(name, getattr(self, name), open_right=True)
        if self.vis_min >= 1.0:
            raise ValueError(f"vis_min must be < 1, got {self.vis_min}")
        if not (0.0 <= self.flip_prob + self.flip_occlusion_gain <= 1.0
                and self.flip_occlusion_gain >= 0):
            raise ValueError("flip_prob + flip_occlusion_gain must be in [0, 1], got "
                             f"{self.flip_prob} + {self.flip_occlusion_gain}")
        if self.lateral_samples < 1:
            raise ValueError(f"lateral_samples must be >= 1, got {self.lateral_samples}")
        if not self.height_fractions or not all(0 < f <= 1 for f in self.height_fractions):
            raise ValueError(f"height_fractions must be in (0, 1], got {self.height_fractions}")
        _check_range("fp_range", self.fp_range, strict=True)
        _check_range("ghost_offset", self.ghost_offset)
        _check_range("confusion_angle", self.confusion_angle)
        if not (0.0 <= self.confusion_prob + self.confusion_occlusion_gain <= 1.0
                and self.confusion_occlusion_gain >= 0):
            raise ValueError("confusion_prob + confusion_occlusion_gain must be in [0, 1], got "
                             f"{self.confusion_prob} + {self.confusion_occlusion_gain}")
        if not (math.isfinite(self.ghost_yaw_std) and self.ghost_yaw_std >= 0):
            raise ValueError(f"ghost_yaw_std must be >= 0, got {self.ghost_yaw_std}")
        if not math.isfinite(self.ghost_score_shift):
            raise ValueError(f"ghost_score_shift must be finite, got {self.ghost_score_shift}")
        if len(self.fp_std) != NOISE_DIM or min(self.fp_std) <= 0:
            raise ValueError(f"fp_std must be {NOISE_DIM} values > 0, got {self.fp_std}")
        if self.points_max < 1:
            raise ValueError(f"points_max must be >= 1, got {self.points_max}")
        if self.bev_size < 1:
            raise ValueError(f"bev_size must be >= 1, got {self.bev_size}")


@dataclass(frozen=True)
class LocalisationConfig:
    """Pose error of every CAV but the ego; stds drawn once per sequence and CAV."""

    translation_std: tuple[float, ...] = (0.3, 0.8)  # m, each ground axis
    yaw_std_deg: tuple[float, ...] = (0.5, 1.5)
    height_std: tuple[float, ...] = (0.8, 1.5)  # m
    pitch_std_deg: tuple[float, ...] = (1.0, 2.0)
    corr: float = 0.5  # AR(1) correlation per frame

    def __post_init__(self):
        for name in ("translation_std", "yaw_std_deg", "height_std", "pitch_std_deg"):
            _check_range(name, getattr(self, name))
        _check_unit("corr", self.corr, open_right=True)
