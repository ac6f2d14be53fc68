"""The env's rewards of a tracked frame (defined in :mod:`trackenv.envs.functional`'s
docstring): the frame reward ``(B, 1)``, the per-detection rewards
(``EnvConfig.detection_reward``) and the per-track rewards (``EnvConfig.track_actions``,
:func:`trackenv.envs.track_actions.track_reward`), on the state's backend. Only the env's
step computes them; the whole-sequence runner has no labels to score against.
"""

from __future__ import annotations

import numpy as np

from trackenv import tracker
from trackenv.envs import track_actions as lifecycle
from trackenv.envs.env_config import EnvConfig
from trackenv.envs.frame_data import at, backend, frame_index
from trackenv.envs.track_data import TrackData
from trackenv.tracker.bank import NUMPY, TORCH

__all__ = ["reward"]


def _take(a, index):
    """``a (B, K, ...)`` at the slots ``index (B, M)`` -> ``(B, M, ...)`` (a gather: keeps
    gradients)."""
    if isinstance(a, np.ndarray):
        return np.take_along_axis(a, index, 1)
    return a.gather(1, index)


def _detection_reward(out, term, paired):
    """``(reward (B, C, D), scored (B, C, D))``: each detection gets the term ``(B, K)`` of the
    track it updated (an error counts negatively), where that track is ``paired`` with ground
    truth; births and padding are not scored."""
    k = out["det_track"]
    safe = k.clip(0, None).reshape(k.shape[0], -1)
    scored = (k >= 0) & ~out["det_born"] & _take(paired, safe).reshape(k.shape)
    xp = NUMPY if isinstance(k, np.ndarray) else TORCH
    return xp.where(scored, _take(term, safe).reshape(k.shape), 0.0), scored


def reward(data: TrackData, state, out, *, config: EnvConfig):
    """``reward (B, 1)`` of the frame ``out`` tracked (``state``: the state before it), and the
    per-detection rewards (``EnvConfig.detection_reward``) and per-track rewards
    (``EnvConfig.track_actions``) as a dict of observation keys (empty without either)."""
    xp = backend(state)
    frame = frame_index(data, state)
    active = state["t"] < state["length"]
    gt_mask = at(data, "gt_mask", frame) & active[:, None]
    gt_boxes = at(data, "gt_boxes", frame)
    per_key = {}
    if config.detection_reward is None:
        total, pairs = tracker.tracking_loss(out, gt_boxes, gt_mask, gate=config.gate)
    else:  # one pairing for both rewards
        total, pairs, term, paired = tracker.track_terms(out, gt_boxes, gt_mask, gate=config.gate,
                                                         measure=config.detection_reward)
        term = term if config.detection_reward == "iou" else -term
        rewards, scored = _detection_reward(out, term, paired)
        per_key = {"detection_reward": rewards, "detection_scored": scored}
    if config.track_actions:
        per_key.update(lifecycle.track_reward(out, gt_boxes, gt_mask))
    # r = -sum / max(pairs, 1), 0 once done
    r = xp.where(active, -total / xp.asarray(pairs.clip(1, None), total.dtype), 0.0)
    return r[:, None], per_key
