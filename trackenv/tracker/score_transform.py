"""Named maps of detection scores onto the scores a component reads as probabilities.

Detectors write scores in their own units: V2V4Real's PointPillars files probabilities in
``[0, 1]``, AB3DMOT's KITTI PointRCNN files logits (-0.85 .. 16.3). The tracker takes any finite
score, and ``trackenv track`` writes the score the detector gave. The components that read a
score as a probability take it through a transform named in their configuration, never
silently:

| name | ``p`` of a score ``s`` | parameters |
|---|---|---|
| ``identity`` | ``s`` | none (``scale = 1``, ``shift = 0``) |
| ``affine`` | ``a s + b`` | ``scale = a > 0``, ``shift = b`` |
| ``sigmoid`` | ``1 / (1 + exp(-(a s + b)))`` | ``scale = a > 0``, ``shift = b`` |

An affine map keeps every result of the evaluation: it ranks a track by the mean of its box
scores, and an increasing affine map commutes with the mean. A sigmoid does not (the mean of
``sigmoid(s)`` is not ``sigmoid`` of the mean), so it changes the ranking of tracks and the
AMOTA family. Where it is used: :class:`trackenv.envs.env_config.EnvConfig` ``score_transform``
(the env's ``score`` observation, its tracker and its rewards) and
:class:`~trackenv.tracker.TrackerConfig` ``existence_score_transform`` (the ``confidence``
feature of the existence model, :mod:`trackenv.tracker.existence_model`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from trackenv.tracker.existence_model import sigmoid

__all__ = ["SCORE_TRANSFORMS", "ScoreTransform"]

SCORE_TRANSFORMS = ("identity", "affine", "sigmoid")


@dataclass(frozen=True)
class ScoreTransform:
    """One map of the table above; ``field`` names the configuration fields in messages."""

    name: str = "identity"
    """``identity``, ``affine`` or ``sigmoid``."""
    scale: float = 1.0
    """``a`` (> 0; 1 for the identity)."""
    shift: float = 0.0
    """``b`` (0 for the identity)."""
    field: str = "score"
    """prefix of the configuration's fields (``score`` -> ``score_transform``, ...)."""

    def __post_init__(self):
        f = self.field
        if self.name not in SCORE_TRANSFORMS:
            raise ValueError(f"{f}_transform must be one of {SCORE_TRANSFORMS} ({self.name!r})")
        for key, value in (("scale", self.scale), ("shift", self.shift)):
            if isinstance(value, bool) or not isinstance(value, (int, float)) \
                    or not math.isfinite(value):
                raise ValueError(f"{f}_{key} must be a finite number ({value!r})")
        if self.scale <= 0:
            raise ValueError(f"{f}_scale must be > 0 (an increasing map; {self.scale!r})")
        if self.name == "identity" and (self.scale, self.shift) != (1.0, 0.0):
            raise ValueError(f"{f}_scale / {f}_shift ({self.scale}, {self.shift}) need"
                             f" {f}_transform affine or sigmoid (it is identity)")

    @property
    def is_identity(self) -> bool:
        return self.name == "identity"

    def __call__(self, score) -> np.ndarray:
        """``p`` of scores ``score (...)`` (float64; the identity returns them as they are)."""
        if self.is_identity:
            return score
        u = self.scale * np.asarray(score, dtype=np.float64) + self.shift  # u = a s + b
        if self.name == "affine":
            return u
        with np.errstate(over="ignore"):  # exp(-u) = inf for u < -709: p = 0
            return sigmoid(u)

    def describe(self) -> str:
        """``identity``, ``affine 0.05 s + 0.04``, ``sigmoid(0.5 s + 0)``."""
        if self.is_identity:
            return "identity"
        body = f"{self.scale:g} s + {self.shift:g}"
        return f"affine {body}" if self.name == "affine" else f"sigmoid({body})"
