"""What a CAV sends: the price and budget of a message (:class:`SendConfig`), the budget's
enforcement (:func:`enforce_budget`) and the rule-based sending policies (:func:`send_policy`:
``all``, ``none``, ``topk:K``, ``unseen:R``) of the multi-agent env
(:mod:`trackenv.envs.send_env`).

Bytes are those of :func:`trackenv.envs.tracking_runs.communication_cost`: a box is 7 float32,
:data:`BOX_BYTES` = 28 bytes. A sending policy maps the agents' observation (a dict of numpy
arrays ``(B, A, ...)``, :func:`trackenv.envs.send_env.observe_agents`) to the detections each
agent asks to send, ``(B, A, D)`` bool.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from trackenv.envs.tracking_runs import BOX_FLOATS, BYTES_PER_FLOAT

__all__ = ["BOX_BYTES", "SEND_REWARDS", "SendConfig", "SendPolicy", "enforce_budget",
           "send_policy", "RULES"]

BOX_BYTES = BOX_FLOATS * BYTES_PER_FLOAT  # 7 float32 per box
SEND_REWARDS = ("error", "count")
RULES = ("all", "none", "topk:K", "unseen:R")  # the rule-based policies' specs

SendPolicy = Callable[[dict], np.ndarray]


@dataclass(frozen=True)
class SendConfig:
    """The sending decision's price, budget and reward (:mod:`trackenv.envs.send_env`)."""

    byte_price: float = 0.0
    """price per byte sent, subtracted from the team reward (reward units per byte)"""
    byte_budget: int | None = None
    """bytes one agent may send per frame (None: no limit); past it the env sends the highest
    scored of the detections asked for, as many as fit (:func:`enforce_budget`)"""
    reward: str = "error"
    """the receiver's tracking reward: ``error`` (the env's: minus the mean regression error of
    the frame, :func:`trackenv.envs.reward.reward`) or ``count`` (its output boxes that match
    ground truth minus those that do not, strict matching, over the frame's ground-truth boxes)"""
    gap_cap: float = 50.0
    """the observed distance to the receiver's nearest detection / track is capped here (m;
    also its value when the receiver fed back nothing)"""

    def __post_init__(self):
        if not (isinstance(self.byte_price, int | float) and math.isfinite(self.byte_price)
                and self.byte_price >= 0):
            raise ValueError(f"SendConfig.byte_price must be finite and >= 0"
                             f" ({self.byte_price!r})")
        if self.byte_budget is not None and (isinstance(self.byte_budget, bool)
                                             or not isinstance(self.byte_budget, int)
                                             or self.byte_budget < 0):
            raise ValueError(f"SendConfig.byte_budget must be None or an integer >= 0"
                             f" ({self.byte_budget!r})")
        if self.reward not in SEND_REWARDS:
            raise ValueError(f"SendConfig.reward must be one of {SEND_REWARDS}"
                             f" ({self.reward!r})")
        if not (math.isfinite(self.gap_cap) and self.gap_cap > 0):
            raise ValueError(f"SendConfig.gap_cap must be finite and > 0 ({self.gap_cap!r})")

    @property
    def max_boxes(self) -> int | None:
        """Boxes one agent may send per frame: ``floor(byte_budget / BOX_BYTES)``."""
        return None if self.byte_budget is None else self.byte_budget // BOX_BYTES


def enforce_budget(request: np.ndarray, score: np.ndarray, max_boxes: int | None
                   ) -> np.ndarray:
    """``(B, A, D)`` bool: of the detections each agent asks to send (``request``), the
    ``max_boxes`` highest ``score`` ones (ties: the lower index first); all of them without a
    budget. What is cut is the caller's to report (:func:`trackenv.envs.send_env.send_transition`
    counts it)."""
    if max_boxes is None:
        return request
    key = np.where(request, score, -np.inf)
    order = np.argsort(-key, axis=-1, kind="stable")
    rank = np.empty_like(order)
    np.put_along_axis(rank, order, np.arange(order.shape[-1]), axis=-1)
    return request & (rank < max_boxes)


def _top_k(k: int) -> SendPolicy:
    def policy(obs: dict) -> np.ndarray:
        return enforce_budget(obs["det_mask"], obs["score"], k)
    return policy


def _unseen(radius: float) -> SendPolicy:
    def policy(obs: dict) -> np.ndarray:  # no receiver detection within ``radius`` m
        return obs["det_mask"] & (obs["receiver_gap"] > radius)
    return policy


def send_policy(spec: str) -> SendPolicy:
    """The rule-based sending policy of ``spec``: ``all`` (every detection), ``none``,
    ``topk:K`` (each agent's ``K`` highest-scored detections), ``unseen:R`` (the detections
    with no receiver detection fed back within ``R`` m: what the receiver's sensor did not
    cover). A ValueError names a bad spec."""
    name, _, arg = str(spec).partition(":")
    try:
        if name == "all" and not arg:
            return lambda obs: obs["det_mask"].copy()
        if name == "none" and not arg:
            return lambda obs: np.zeros_like(obs["det_mask"])
        if name == "topk" and int(arg) >= 0:
            return _top_k(int(arg))
        if name == "unseen" and math.isfinite(float(arg)) and float(arg) >= 0:
            return _unseen(float(arg))
    except ValueError:
        pass
    raise ValueError(f"sending policy must be one of {', '.join(RULES)} (K >= 0, R >= 0 m),"
                     f" got {spec!r}")
