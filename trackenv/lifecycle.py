"""The track life cycle as actions in the environment (``EnvConfig.track_actions``): the
per-track observation, the per-track action and the per-track reward.

The ``M`` observed tracks of a frame are the live tracks of the tracker's bank as the previous
frame left it (its births and deaths done; this frame's prediction not yet), in decreasing
creation order (newest first), padded to ``M`` (:func:`observed_slots`). The per-track action
``track (B, M, 3)`` addresses the same slots; the per-track reward of the next observation
credits the same tracks. :mod:`trackenv.core`'s docstring is the specification; the tracker's
side is :mod:`trackenv.tracker.lifecycle`.
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.optimize import linear_sum_assignment
from tensordict import TensorDict

from trackenv import existence, geometry
from trackenv.env_config import EnvConfig
from trackenv.metrics import EvalParams, iou_3d_matrix
from trackenv.tracker.bank import NUMPY, from_state
from trackenv.tracker.lifecycle import output_score

__all__ = ["TRACK_ACTION_DIM", "TRACK_OBS_KEYS", "TRACK_REWARD_KEYS", "IOU_THRESHOLD",
           "observed_slots", "observe_tracks", "empty_track_reward", "track_action",
           "true_positives", "track_reward"]

TRACK_ACTION_DIM = 3  # [score, terminate, confirm]
TRACK_OBS_KEYS = ("track_features", "track_mask", "track_track_id", "track_score")
TRACK_REWARD_KEYS = ("track_reward", "track_scored")
IOU_THRESHOLD = EvalParams().iou_threshold  # the evaluation's 3D IoU gate (0.25)


def observed_slots(alive: np.ndarray, order: np.ndarray, slots: int) -> np.ndarray:
    """``(B, M)`` bank slot of each observed track: the live slots of ``alive (B, K)`` in
    decreasing creation ``order (B, K)``, -1 past them; RuntimeError when more than ``M =
    slots`` tracks live."""
    n_live = int(alive.sum(1).max(initial=0))
    if n_live > slots:
        raise RuntimeError(f"{n_live} live tracks, more than the {slots} track slots "
                           f"(EnvConfig.max_tracks)")
    key = np.where(alive, order, -1)
    if key.shape[1] < slots:
        key = np.concatenate([key, np.full((len(key), slots - key.shape[1]), -1)], 1)
    index = np.argsort(-key, axis=1, kind="stable")[:, :slots]  # newest first, empty last
    return np.where(np.take_along_axis(key, index, 1) >= 0, index, -1)


def _bank(tracker_state: TensorDict) -> dict:
    return from_state(tracker_state, NUMPY)


def observe_tracks(tracker_state: TensorDict, config: EnvConfig, slots: int
                   ) -> dict[str, torch.Tensor]:
    """The per-track observation (:data:`TRACK_OBS_KEYS`) of a tracker state: ``track_features
    (B, M, F)`` (:func:`trackenv.existence.existence_features`), ``track_mask (B, M)``,
    ``track_track_id (B, M)`` (-1 empty) and ``track_score (B, M)`` (the output rule's score of
    the bank as it stands), zeros in empty slots."""
    bank = _bank(tracker_state)
    alive = bank["alive"]
    index = observed_slots(alive, bank["order"], slots)
    valid = index >= 0
    env, safe = np.arange(len(index))[:, None], np.maximum(index, 0)
    phi = existence.existence_features(bank, alive)[env, safe]
    score = output_score(bank, config.tracker_config(), NUMPY)[env, safe]
    dtype = config.torch_dtype
    return {
        "track_features": torch.from_numpy(np.where(valid[..., None], phi, 0.0)).to(dtype),
        "track_mask": torch.from_numpy(valid),
        "track_track_id": torch.from_numpy(np.where(valid, bank["track_id"][env, safe], -1)),
        "track_score": torch.from_numpy(np.where(valid, score, 0.0)).to(dtype),
    }


def empty_track_reward(batch: int, slots: int, dtype: torch.dtype) -> dict[str, torch.Tensor]:
    """:data:`TRACK_REWARD_KEYS` after a reset: zeros, nothing scored."""
    return {"track_reward": torch.zeros(batch, slots, dtype=dtype),
            "track_scored": torch.zeros(batch, slots, dtype=torch.bool)}


def track_action(tracker_state: TensorDict, track: torch.Tensor, config: EnvConfig,
                 slots: int) -> tuple[dict[str, np.ndarray], dict[str, torch.Tensor]]:
    """The tracker's ``track_action`` over the bank's slots ``(B, K)`` from the env's ``track
    (B, M, 3)`` over the observed tracks: ``score = track_score_scale * clamp(a0, -1, 1)``,
    ``terminate = a1 > 0``, ``confirm = a2 > 0`` (padding slots ignored). Also returns what the
    per-track reward needs: ``track_order (B, M)`` (creation index of each observed track, -1
    empty) and ``track_terminated (B, M)``."""
    bank = _bank(tracker_state)
    alive, order = bank["alive"], bank["order"]
    expected = (len(alive), slots, TRACK_ACTION_DIM)
    if tuple(track.shape) != expected:
        raise ValueError(f"action['track'] must have shape (B, M, {TRACK_ACTION_DIM}) = "
                         f"{expected}, got {tuple(track.shape)}")
    index = observed_slots(alive, order, slots)
    a = track.detach().to(torch.float64).clamp(-1.0, 1.0).numpy()
    env, m = np.nonzero(index >= 0)
    k = index[env, m]
    action = {"score": np.zeros(alive.shape), "terminate": np.zeros(alive.shape, dtype=bool),
              "confirm": np.zeros(alive.shape, dtype=bool)}
    action["score"][env, k] = config.track_score_scale * a[env, m, 0]  # r = scale * a0
    action["terminate"][env, k] = a[env, m, 1] > 0
    action["confirm"][env, k] = a[env, m, 2] > 0
    terminated = np.zeros(index.shape, dtype=bool)
    terminated[env, m] = action["terminate"][env, k]
    seen_order = np.take_along_axis(order, np.maximum(index, 0), 1)
    seen = {"track_order": torch.from_numpy(np.where(index >= 0, seen_order, -1)),
            "track_terminated": torch.from_numpy(terminated)}
    return action, seen


def true_positives(trk_boxes: np.ndarray, gt_boxes: np.ndarray,
                   threshold: float = IOU_THRESHOLD) -> np.ndarray:
    """``(T,)`` whether each tracker box of one frame ``trk_boxes (T, 7)`` (file order, in
    output order) is matched to one of ``gt_boxes (G, 7)``, as the evaluation matches a frame
    (:func:`trackenv.metrics.clear.match_run`): pairs with cost ``1 - IoU <= 1 - threshold``;
    a pair whose boxes have no other candidate is matched directly, the rest by the Hungarian
    method on the cost with blocked entries ``1 + min(rows, cols)``."""
    tp = np.zeros(len(trk_boxes), dtype=bool)
    if not len(trk_boxes) or not len(gt_boxes):
        return tp
    iou = iou_3d_matrix(gt_boxes, trk_boxes)  # (G, T)
    cost = 1.0 - iou
    g, t = np.nonzero((iou > 0.0) & (cost <= 1.0 - threshold))
    lone = (np.bincount(g, minlength=len(gt_boxes))[g] == 1) & (
        np.bincount(t, minlength=len(trk_boxes))[t] == 1)
    tp[t[lone]] = True
    g, t = g[~lone], t[~lone]
    if len(g):
        rows, ri = np.unique(g, return_inverse=True)
        cols, ci = np.unique(t, return_inverse=True)
        sub = np.full((len(rows), len(cols)), 1.0 + min(len(rows), len(cols)))  # blocked
        sub[ri, ci] = cost[g, t]
        gated = np.zeros(sub.shape, dtype=bool)
        gated[ri, ci] = True
        r, c = linear_sum_assignment(sub)
        tp[cols[c[gated[r, c]]]] = True
    return tp


def _frame_credit(out: TensorDict, gt_boxes: np.ndarray, gt_mask: np.ndarray) -> np.ndarray:
    """``(B, K)`` credit of each emitted slot: ``+p`` if a true positive, ``-p`` if not (``p``
    its output score clamped to ``[0, 1]``), 0 where not emitted."""
    emit, order = out["emit"].numpy(), out["order"].numpy()
    box = geometry.internal_to_file(out["box"].detach().to(torch.float64).numpy())
    p = np.clip(out["score"].detach().to(torch.float64).numpy(), 0.0, 1.0)
    credit = np.zeros(emit.shape)
    for b in range(len(emit)):
        slots = np.flatnonzero(emit[b])
        slots = slots[np.argsort(-order[b, slots], kind="stable")]  # output order
        tp = true_positives(box[b, slots], geometry.internal_to_file(gt_boxes[b][gt_mask[b]]))
        credit[b, slots] = np.where(tp, p[b, slots], -p[b, slots])  # +p TP, -p FP
    return credit


def track_reward(out: TensorDict, gt_boxes: torch.Tensor, gt_mask: torch.Tensor,
                 dtype: torch.dtype) -> dict[str, torch.Tensor]:
    """:data:`TRACK_REWARD_KEYS` ``(B, M)`` of a frame's tracker output ``out`` (with
    ``track_order``, ``track_terminated`` of :func:`track_action`) against its ground truth
    ``gt_boxes (B, G, 7)``, ``gt_mask (B, G)``: each observed track output this frame gets its
    credit (+p true positive, -p false positive), a terminated one 0 (scored), one not output
    0 (not scored)."""
    credit = _frame_credit(out, gt_boxes.detach().to(torch.float64).numpy(), gt_mask.numpy())
    seen, terminated = out["track_order"].numpy(), out["track_terminated"].numpy()
    same = (seen[:, :, None] == out["order"].numpy()[:, None, :]) & (seen >= 0)[..., None]
    emitted = (same & out["emit"].numpy()[:, None, :]).any(-1)  # (B, M)
    reward = np.where(emitted, (same * credit[:, None, :]).sum(-1), 0.0)
    return {"track_reward": torch.from_numpy(reward).to(dtype),
            "track_scored": torch.from_numpy(emitted | terminated)}


def split_action(action, config: EnvConfig):
    """``(residuals, track)`` of an env action: the action itself and None without
    ``track_actions``; else the mapping's ``"residuals"`` and ``"track"`` (a ValueError names
    the keys when it is not such a mapping)."""
    if not config.track_actions:
        return action, None
    keys = set(action.keys()) if hasattr(action, "keys") else None
    if keys != {"residuals", "track"}:
        raise ValueError("with EnvConfig.track_actions the action is a mapping with keys "
                         f"'residuals' (B, C, D, 10) and 'track' (B, M, {TRACK_ACTION_DIM}), "
                         f"got {type(action).__name__}"
                         + ("" if keys is None else f" with keys {sorted(keys)}"))
    return action["residuals"], action["track"]
