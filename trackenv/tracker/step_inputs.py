"""The inputs of the tracker's frame step: the frame's detections (:class:`FrameInputs`), one
CAV's as the bank's update and birth take them (:class:`CavDetections`), and a configuration's
filter constants in one backend (:class:`FilterConstants`)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from trackenv import geometry, kalman
from trackenv.backend import Backend, backend_for
from trackenv.geometry.ego_motion import HEADING
from trackenv.tracker.motion_models import MotionModel, ground_velocity, model_constants

if TYPE_CHECKING:
    from trackenv.tracker.tracker_config import TrackerConfig

__all__ = ["FrameInputs", "CavDetections", "FilterConstants"]


@dataclass(frozen=True)
class FrameInputs:
    """One frame's detections and what comes with them (``B`` environments, ``C`` CAVs, CAV 0
    the receiver, ``D`` detection slots; floats in the bank's backend and float dtype)."""

    boxes: Any
    """``(B, C, D, 7)`` boxes, internal order ``(x, y, z, ry, l, w, h)``"""
    score: Any
    """``(B, C, D)`` detection scores"""
    mask: np.ndarray
    """``(B, C, D)`` numpy bool: valid detections (padding may be anywhere)"""
    residuals: Any = None
    """``(B, C, D, 10)`` covariance residuals, or None (the config's diagonals)"""
    residual_map: str = "dmstrack"
    """the map of ``residuals`` onto the variances (:data:`trackenv.kalman.RESIDUAL_MAPS`)"""
    extra: dict = field(default_factory=dict)
    """``(B, C, D, ...)`` per-detection values the tracks carry, by name"""
    age: np.ndarray | None = None
    """``(B, C, D)`` numpy int: frames since each detection was captured (None: all 0)"""
    ego: Any = None
    """``(B, 5)``: the receiver's motion since the last frame, or None"""

    def __post_init__(self):
        if self.residual_map not in kalman.RESIDUAL_MAPS:
            raise ValueError(f"residual_map must be one of {kalman.RESIDUAL_MAPS}, got "
                             f"{self.residual_map!r}")
        shape = tuple(self.mask.shape)
        if len(shape) != 3:
            raise ValueError(f"FrameInputs.mask must be (B, C, D), got shape {shape}")
        if tuple(self.boxes.shape[:3]) != shape or tuple(self.score.shape) != shape:
            raise ValueError(f"FrameInputs.boxes (B, C, D, 7) and score (B, C, D) must match the"
                             f" mask's shape {shape}, got {tuple(self.boxes.shape)} and "
                             f"{tuple(self.score.shape)}")


@dataclass(frozen=True)
class FilterConstants:
    """A configuration's filter constants in its float dtype and one backend (cached: the
    arrays are shared, never written)."""

    config: TrackerConfig
    """the tracker configuration"""
    q: Any
    """``(n,)`` diagonal of ``Q`` over the motion model's state (``(10,)`` for ``cv``)"""
    p0: Any
    """``(10,)`` default diagonal of ``P0``'s box and velocity entries (a detection's)"""
    r: Any
    """``(7,)`` default diagonal of ``R``"""
    angles: np.ndarray
    """``(pi, 2 pi, pi / 2, 3 pi / 2, 1)`` in the float dtype, numpy: the compiled forms'"""
    model: MotionModel
    """the motion model (:mod:`trackenv.tracker.motion_models`)"""
    mc: np.ndarray
    """the motion model's constants in the float dtype, numpy
    (:func:`~trackenv.tracker.motion_models.model_constants`)"""
    p0_extra: Any
    """``(e,)`` ``P0`` of the state entries beyond the shared ones (dense models; ``cv``: none)"""

    broadcasts: dict = field(default_factory=dict, repr=False, compare=False)
    """``(name, shape)`` -> ``q``, ``p0`` or ``r`` broadcast to ``shape + (n,)`` (made once)"""

    @classmethod
    def of(cls, config: TrackerConfig, xp: Backend) -> FilterConstants:
        """The constants of ``config`` on backend ``xp`` (made once per configuration object
        and backend: the step asks every frame)."""
        key = (id(config), xp.name)
        cached = _CONSTANTS.get(key)
        if cached is None or cached.config is not config:
            if len(_CONSTANTS) >= _MAX_CACHED:
                _CONSTANTS.clear()
            fdt = xp.float_dtype(config)
            model = config.motion()
            cached = _CONSTANTS[key] = cls(
                config, xp.asarray(config.state_q(), fdt), xp.asarray(config.p0_diag, fdt),
                xp.asarray(config.r_diag, fdt),
                np.array([geometry.PI, geometry.TWO_PI, geometry.HALF_PI,
                          geometry.THREE_HALF_PI, 1.0], dtype=config.dtype),
                model, model_constants(config.dtype, HEADING[config.motion_axes]),
                xp.asarray(np.asarray(config.motion_p0_diag(), config.dtype)))
        return cached

    def broadcast(self, name: str, shape: tuple) -> Any:
        """The constant ``name`` (``"q"``, ``"p0"``, ``"r"``) broadcast to ``shape + (n,)``
        (a read-only view, made once per shape)."""
        key = (name, shape)
        if key not in self.broadcasts:
            const = getattr(self, name)
            self.broadcasts[key] = backend_for(const).broadcast_to(const, shape + tuple(
                const.shape))
        return self.broadcasts[key]


_CONSTANTS: dict = {}  # (id(config), backend) -> FilterConstants (holding the config: no reuse)
_MAX_CACHED = 64


class CavDetections(NamedTuple):
    """One CAV's detections of a frame as the bank's update and birth take them (``B``
    environments, ``D`` detections; the bank's backend and float dtype). A named tuple, not a
    dataclass: the step makes one per CAV and frame."""

    boxes: Any
    """``(B, D, 7)`` boxes (internal order)"""
    score: Any
    """``(B, D)`` detection scores"""
    r: Any
    """``(B, D, 7)`` diagonal of each detection's ``R``"""
    p0: Any
    """``(B, D, 10)`` diagonal of ``P0`` of a track born from it"""
    extra: dict
    """``(B, D, ...)`` values each matched or born track carries (``step(extra=)``)"""
    cav: int
    """the CAV's index (bit ``1 << cav`` of the tracks' ``cavs``)"""

    def delayed(self, bank, d2t: np.ndarray, lag: int, consts: FilterConstants
                ) -> CavDetections:
        """Detections captured ``lag`` frames ago, predicted to this frame with the ground
        velocity ``v`` of the track each is matched to (``d2t (B, D)``, -1: none, left as they
        are): ``z + lag v`` (positions), and their noise ``R + lag Q + lag^2 P_vv`` (positions;
        ``lag Q`` on all seven; ``P_vv`` the variance of ``v``,
        :func:`~trackenv.tracker.motion_models.ground_velocity`): the process noise of the
        ``lag`` frames and the velocity's error. ``bank``: the
        :class:`~trackenv.tracker.bank.TrackBank` the detections were associated with."""
        xp, q = bank.xp, consts.q
        matched = xp.asarray((d2t >= 0)[..., None])
        env = xp.asarray(np.arange(d2t.shape[0])[:, None])
        trk = xp.asarray(np.maximum(d2t, 0))
        vel, var_v = ground_velocity(bank.x[env, trk], bank.Pc[env, trk], consts.model,
                                     consts.mc)  # (B, D, 3) each
        pos = self.boxes[..., :kalman.N_VEL] + lag * vel  # z + lag v
        boxes = xp.where(matched, xp.cat([pos, self.boxes[..., kalman.N_VEL:]]), self.boxes)
        rest = xp.zeros(var_v.shape[:-1] + (kalman.DIM_Z - kalman.N_VEL,), var_v.dtype)
        extra_var = xp.cat([(lag * lag) * var_v, rest])
        r = xp.where(matched, (self.r + lag * q[:kalman.DIM_Z]) + extra_var, self.r)
        return self._replace(boxes=boxes, r=r)
