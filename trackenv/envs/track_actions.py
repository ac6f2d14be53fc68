"""The track life cycle as actions in the environment (``EnvConfig.track_actions``): the
per-track observation, the per-track action and the per-track reward.

The ``M`` observed tracks of a frame are the live tracks of the tracker's bank as the previous
frame left it (its births and deaths done; this frame's prediction not yet), in decreasing
creation order (newest first), padded to ``M`` (:func:`observed_slots`). The per-track action
``track (B, M, 3)`` addresses the same slots; the per-track reward of the next observation
credits the same tracks. :mod:`trackenv.envs.functional`'s docstring is the specification; the
tracker's side is :mod:`trackenv.tracker.track_decisions`.
"""

from __future__ import annotations

import numpy as np

from trackenv import geometry
from trackenv.backend import Backend, backend_for, to_numpy
from trackenv.envs.env_config import EnvConfig
from trackenv.metrics import EvalParams
from trackenv.metrics.matching import frame_true_positives
from trackenv.tracker import TrackBank, ordered_slots, output_score
from trackenv.tracker import existence_model as existence

__all__ = ["TRACK_ACTION_DIM", "TRACK_OBS_KEYS", "TRACK_REWARD_KEYS", "IOU_THRESHOLD",
           "observed_slots", "observe_tracks", "empty_track_reward", "track_action",
           "track_reward"]

TRACK_ACTION_DIM = 3  # [score, terminate, confirm]
TRACK_OBS_KEYS = ("track_features", "track_mask", "track_track_id", "track_score")
TRACK_REWARD_KEYS = ("track_reward", "track_scored", "track_true")
IOU_THRESHOLD = EvalParams().iou_threshold  # the evaluation's 3D IoU gate (0.25)


def observed_slots(alive: np.ndarray, order: np.ndarray, slots: int) -> np.ndarray:
    """``(B, M)`` bank slot of each observed track: the live slots of ``alive (B, K)`` in
    decreasing creation ``order (B, K)`` (:func:`trackenv.tracker.ordered_slots`, the output
    order), -1 past them; RuntimeError when more than ``M = slots`` tracks live."""
    n_live = int(alive.sum(1).max(initial=0))
    if n_live > slots:
        raise RuntimeError(f"{n_live} live tracks, more than the {slots} track slots "
                           f"(EnvConfig.max_tracks)")
    env, rank, slot = ordered_slots(alive, order)
    index = np.full((len(alive), slots), -1, dtype=np.int64)
    index[env, rank] = slot
    return index


def _as(arrays: dict[str, np.ndarray], xp: Backend, fdt=None) -> dict:
    """``arrays`` on backend ``xp``; floats in ``fdt`` (a numpy or torch dtype, None: as they
    are)."""
    return {k: xp.asarray(v, fdt if fdt is not None and v.dtype.kind == "f" else None)
            for k, v in arrays.items()}


def _observed_bank(bank: TrackBank, index: np.ndarray, keys) -> dict:
    """The bank's slot arrays ``keys`` at the observed slots ``index (B, M)``, cut to the most
    live tracks of an environment, and ``alive (B, n)`` (False past them)."""
    n = max(int((index >= 0).sum(1).max(initial=0)), 1)
    index = index[:, :n]
    env, safe = np.arange(len(index))[:, None], np.maximum(index, 0)
    sub = {k: getattr(bank, k)[env, safe] for k in keys}  # (B, n, ...)
    sub["alive"] = index >= 0
    return sub


def observe_tracks(tracker_state, config: EnvConfig, slots: int, xp: Backend) -> dict:
    """The per-track observation (:data:`TRACK_OBS_KEYS`) of a tracker state (a
    :class:`~trackenv.tracker.TrackBank` or its TensorDict form): ``track_features (B, M, F)``
    (:func:`trackenv.tracker.existence_model.existence_features`), ``track_mask (B, M)``,
    ``track_track_id (B, M)`` (-1 empty) and ``track_score (B, M)`` (the output rule's score
    of the bank as it stands), zeros in empty slots; on backend ``xp``, floats in the config's
    dtype."""
    bank = TrackBank.of(tracker_state)
    index = observed_slots(bank.alive, bank.order, slots)
    env, m = np.nonzero(index >= 0)  # the observed tracks, newest first
    slot = index[env, m]
    tracker_config = config.tracker_config()
    rows = existence.existence_rows(bank.slot_arrays(), bank.alive, (env, slot),
                                    tracker_config.existence_score_map(),
                                    tracker_config.motion_model)  # (n, F)
    sub = _observed_bank(bank, index, ("x", "score", "cavs"))  # the output rule's inputs
    score = np.where(sub["alive"], output_score(sub, tracker_config, phi=rows), 0.0)
    batch = len(index)
    obs = {"track_features": np.zeros((batch, slots, rows.shape[1])),
           "track_mask": np.zeros((batch, slots), dtype=bool),
           "track_track_id": np.full((batch, slots), -1, dtype=bank.track_id.dtype),
           "track_score": np.zeros((batch, slots), dtype=score.dtype)}
    obs["track_features"][env, m] = rows
    obs["track_mask"][env, m] = True
    obs["track_track_id"][env, m] = bank.track_id[env, slot]
    obs["track_score"][:, :score.shape[1]] = score
    return _as(obs, xp, xp.float_dtype(config.tracker_config()))


def empty_track_reward(batch: int, slots: int, like) -> dict:
    """:data:`TRACK_REWARD_KEYS` after a reset: zeros, nothing scored (in the backend and float
    dtype of the array ``like``)."""
    zeros = {"track_reward": np.zeros((batch, slots)),
             "track_scored": np.zeros((batch, slots), dtype=bool),
             "track_true": np.zeros((batch, slots), dtype=bool)}
    return _as(zeros, backend_for(like), like.dtype)


def track_action(tracker_state, track, config: EnvConfig, slots: int, active=None
                 ) -> tuple[dict[str, np.ndarray], dict]:
    """The tracker's ``track_action`` over the bank's slots ``(B, K)`` from the env's ``track
    (B, M, 3)`` over the observed tracks: ``score = track_score_scale * clamp(a0, -1, 1)``,
    ``terminate = a1 > 0``, ``confirm = a2 > 0`` (padding slots, and environments not
    ``active (B,)`` when given, ignored: the rule). Also returns what the
    per-track reward needs: ``track_order (B, M)`` (creation index of each observed track, -1
    empty) and ``track_terminated (B, M)``, in ``track``'s backend (a tensor or an array)."""
    bank = TrackBank.of(tracker_state)
    alive, order = bank.alive, bank.order
    expected = (len(alive), slots, TRACK_ACTION_DIM)
    if tuple(track.shape) != expected:
        raise ValueError(f"action['track'] must have shape (B, M, {TRACK_ACTION_DIM}) = "
                         f"{expected}, got {tuple(track.shape)}")
    index = observed_slots(alive, order, slots)
    env, m = np.nonzero(index >= 0)  # the observed tracks
    k = index[env, m]
    a = np.clip(to_numpy(track)[env, m].astype(np.float64), -1.0, 1.0)  # (n, 3)
    if active is not None:
        a[~to_numpy(active)[env]] = 0.0
    action = {"score": np.zeros(alive.shape), "terminate": np.zeros(alive.shape, dtype=bool),
              "confirm": np.zeros(alive.shape, dtype=bool)}
    action["score"][env, k] = config.track_score_scale * a[:, 0]  # r = scale * a0
    action["terminate"][env, k] = a[:, 1] > 0
    action["confirm"][env, k] = a[:, 2] > 0
    seen = {"track_order": np.full(index.shape, -1, dtype=order.dtype),
            "track_terminated": np.zeros(index.shape, dtype=bool)}
    seen["track_order"][env, m] = order[env, k]
    seen["track_terminated"][env, m] = a[:, 1] > 0
    return action, _as(seen, backend_for(track))


def _frame_credit(out, gt_boxes: np.ndarray, gt_mask: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray]:
    """``(credit, true)`` ``(B, K)`` of each emitted slot: ``+p`` if a true positive, ``-p`` if
    not (``p`` its output score clamped to ``[0, 1]``: a probability, the env's scores being
    mapped into ``[0, 1]`` by ``EnvConfig.score_transform``; the clamp acts only where a score
    residual or ``single_cav_factor`` moved it out), 0 where not emitted; whether it is a
    true positive."""
    emit, order = to_numpy(out["emit"]), to_numpy(out["order"])
    env, _, slot = ordered_slots(emit, order)  # output order
    box = geometry.internal_to_file(to_numpy(out["box"])[env, slot].astype(np.float64))
    p = np.clip(to_numpy(out["score"])[env, slot].astype(np.float64), 0.0, 1.0)
    tp = np.zeros(len(env), dtype=bool)
    for b in np.unique(env):
        rows = env == b
        tp[rows] = frame_true_positives(box[rows],
                                        geometry.internal_to_file(gt_boxes[b][gt_mask[b]]),
                                        IOU_THRESHOLD)
    credit, true = np.zeros(emit.shape), np.zeros(emit.shape, dtype=bool)
    credit[env, slot] = np.where(tp, p, -p)  # +p TP, -p FP
    true[env, slot] = tp
    return credit, true


def track_reward(out, gt_boxes, gt_mask) -> dict:
    """:data:`TRACK_REWARD_KEYS` ``(B, M)`` of a frame's tracker output ``out`` (with
    ``track_order``, ``track_terminated`` of :func:`track_action`) against its ground truth
    ``gt_boxes (B, G, 7)``, ``gt_mask (B, G)``: each observed track output this frame gets its
    credit (+p true positive, -p false positive), a terminated one 0 (scored), one not output
    0 (not scored); ``track_true``: output and a true positive (what the sign of ``+-p`` says,
    also where ``p = 0``). In the backend and float dtype of ``gt_boxes`` (tensors or
    arrays)."""
    credit, true = _frame_credit(out, to_numpy(gt_boxes).astype(np.float64), to_numpy(gt_mask))
    seen, terminated = to_numpy(out["track_order"]), to_numpy(out["track_terminated"])
    env, slot = _emitted_slot(seen, to_numpy(out["order"]), to_numpy(out["emit"]))
    emitted = slot >= 0  # (B, M): the observed track was output this frame
    got = credit[env, np.maximum(slot, 0)] + 0.0  # a zero credit (p = 0) reads +0
    return _as({"track_reward": np.where(emitted, got, 0.0),
                "track_scored": emitted | terminated,
                "track_true": emitted & true[env, np.maximum(slot, 0)]},
               backend_for(gt_boxes), gt_boxes.dtype)


def _emitted_slot(seen: np.ndarray, order: np.ndarray, emit: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray]:
    """``(env, slot)`` ``(B, M)``: for each observed track (creation index ``seen (B, M)``, -1
    empty) the bank slot that output it this frame (``emit (B, K)``, creation indices ``order
    (B, K)``: unique among live slots), -1 where none."""
    env = np.broadcast_to(np.arange(len(seen))[:, None], seen.shape)
    out_env, out_slot = np.nonzero(emit)
    if not len(out_env):
        return env, np.full(seen.shape, -1)
    stride = int(max(order.max(), seen.max())) + 2
    key = out_env * stride + order[out_env, out_slot]  # (E,) by environment, then order
    by_key = np.argsort(key, kind="stable")
    key, out_slot = key[by_key], out_slot[by_key]
    want = env * stride + seen
    at = np.minimum(np.searchsorted(key, want), len(key) - 1)
    return env, np.where((seen >= 0) & (key[at] == want), out_slot[at], -1)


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
