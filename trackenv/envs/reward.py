"""The env's rewards of a tracked frame (defined in :mod:`trackenv.envs.functional`'s
docstring): the frame reward ``(B, 1)``, the per-detection rewards
(``EnvConfig.detection_reward``) and the per-track rewards (``EnvConfig.track_actions``,
:func:`trackenv.envs.track_actions.track_reward`), on the state's backend. Only the env's
step computes them; the whole-sequence runner has no labels to score against.
"""

from __future__ import annotations

from trackenv import tracker
from trackenv.backend import backend_for
from trackenv.envs import track_actions as lifecycle
from trackenv.envs.env_config import EnvConfig
from trackenv.envs.frame_data import at, backend, frame_index
from trackenv.envs.track_data import TrackData

__all__ = ["reward"]


def _detection_reward(out, term, paired):
    """``(reward (B, C, D), scored (B, C, D))``: each detection gets the term ``(B, K)`` of the
    track it updated (an error counts negatively), where that track is ``paired`` with ground
    truth; births and padding are not scored."""
    k = out["det_track"]
    xp = backend_for(k)
    safe = k.clip(0, None).reshape(k.shape[0], -1)  # (B, C D): a gather keeps gradients
    scored = (k >= 0) & ~out["det_born"] & xp.gather_slots(paired, safe).reshape(k.shape)
    return xp.where(scored, xp.gather_slots(term, safe).reshape(k.shape), 0.0), scored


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
