"""The env's state and its one-frame transition: the one frame step of the env's
:func:`~trackenv.envs.functional.step` and of the whole-sequence runner
(:func:`trackenv.envs.rollout.run_batch`).

A state holds the episodes (``seq``, ``start``, ``length`` ``(B,)``), ``t (B,)`` (the frame of
the episode tracked next) and the tracker under ``"tracker"``; its backend is the episodes':
a dict of numpy arrays with a numpy :class:`~trackenv.tracker.TrackBank` (stepped by
:func:`trackenv.tracker.step_frame`; the inference path, no TensorDict), or a TensorDict with
the bank's TensorDict form (stepped by :func:`trackenv.tracker.step`; gradients). :func:`transition`
tracks each environment's current frame with an env action (the table of
:mod:`trackenv.envs.functional`'s docstring), residuals given directly, or neither (the rule);
it computes neither a reward nor an observation.
"""

from __future__ import annotations

import numpy as np

from trackenv import tracker
from trackenv.backend import backend_for, to_numpy
from trackenv.envs import track_actions as lifecycle
from trackenv.envs.env_config import ACTION_DIM, EnvConfig
from trackenv.envs.frame_data import at, backend, frame_index
from trackenv.envs.observation import num_output_slots
from trackenv.envs.track_data import TrackData

__all__ = ["initial_state", "transition"]


def initial_state(data: TrackData, episodes, *, config: EnvConfig):
    """A fresh state for ``episodes`` (``seq``, ``start``, ``length`` ``(B,)``; a TensorDict or
    a dict of numpy arrays, which picks the backend): ``t = 0`` and a fresh tracker
    (``frame_count = 0``, no tracks; :meth:`trackenv.tracker.TrackBank.empty`)."""
    xp = backend(episodes)
    batch = len(episodes["seq"])
    bank = tracker.TrackBank.empty(batch, config.tracker_config())
    # the carried data row of each track's last matched detection, present from the start so
    # that fresh and running states have the same keys (where_reset)
    bank = bank.replace(extra={"row": np.full(bank.alive.shape, -1, dtype=np.int64)})
    state = {"seq": episodes["seq"], "start": episodes["start"],
             "length": episodes["length"], "t": xp.zeros((batch,), xp.int64), "tracker": bank}
    return xp.batched(state, batch)


def _residuals(action, mask, config: EnvConfig):
    """``s = action_scale * clamp(action, -1, 1)`` ``(B, C, D, 10)``, 0 at padded detections."""
    s = config.action_scale * action.clip(-1.0, 1.0)
    return backend_for(action).where(mask[..., None], s, 0.0)


def _check_action(action, mask) -> None:
    expected = tuple(mask.shape) + (ACTION_DIM,)
    if tuple(action.shape) != expected:
        raise ValueError(f"action must have shape (B, C, D, {ACTION_DIM}) = {expected}, got "
                         f"{tuple(action.shape)}")


def _ego(data: TrackData, frame, config: EnvConfig):
    """``(B, 5)`` receiver motion into each environment's frame (``config.ego_motion`` and
    receiver poses), else None. A fresh tracker has no track to move at an episode's start."""
    if not config.ego_motion or data.receiver_motion is None:
        return None
    return to_numpy(at(data, "receiver_motion", frame))


def _step_bank(bank: tracker.TrackBank, boxes, score, mask, cfg: tracker.TrackerConfig, *,
               residuals, residual_map, extra, age, ego, track_action):
    """:func:`trackenv.tracker.step_frame` on the numpy path's bank (the inputs in the filter's
    dtype)."""
    fdt = np.dtype(cfg.dtype)
    frame = tracker.FrameInputs(
        boxes.astype(fdt, copy=False), score.astype(fdt, copy=False), mask,
        residuals=None if residuals is None else residuals.astype(fdt, copy=False),
        residual_map=residual_map, extra=extra, age=age, ego=ego)
    return tracker.step_frame(bank, frame, cfg, track_action)


def transition(data: TrackData, state, action, *, config: EnvConfig, residuals=None,
               keep=None):
    """Track each environment's current frame; returns ``(state, out)``: the advanced state
    (``t + 1`` where not done) and the tracker's step output with ``emit`` cleared where done
    (environments already done track nothing; their track actions are ignored).

    ``action``: the env's action ``(B, C, D, 10)`` (with ``track_actions`` a mapping of
    ``residuals`` and ``track``; then ``out`` also has ``track_order``, ``track_terminated``
    ``(B, M)``, :func:`trackenv.envs.track_actions.track_action`; its residuals
    ``s = action_scale * clamp(action, -1, 1)`` go through ``config.action_map``), or None: the
    rule (no residuals: the preset's constant covariance; no track decisions). ``residuals``
    (with ``action`` None): the tracker's residuals ``s (B, C, D, 10)`` given directly (e.g. a
    synthetic scenario's true ones), always through DMSTrack's map (``"dmstrack"``). A
    TensorDict state steps through :func:`trackenv.tracker.step`, a numpy one (numpy
    ``action``) through :func:`trackenv.tracker.step_frame` on its bank. ``keep (B, C, D)`` bool
    (optional): only these of the frame's detections reach the tracker, the others are as
    absent (what the CAVs chose to send, :mod:`trackenv.envs.send_env`)."""
    xp = backend(state)
    frame = frame_index(data, state)
    active = state["t"] < state["length"]
    mask = at(data, "det_mask", frame) & active[:, None, None]
    if keep is not None:
        mask = mask & keep
    track_action = seen = None
    if action is not None:
        action, track = lifecycle.split_action(action, config)
        _check_action(action, mask)
        if track is not None:
            track_action, seen = lifecycle.track_action(state["tracker"], track, config,
                                                        num_output_slots(data, config), active)
        residuals = _residuals(action, mask, config)
    # an action's residuals go through the env's action map, given ones are DMSTrack's
    residual_map = config.action_map if action is not None else "dmstrack"
    trk, out = xp.form(_step_bank, tracker.step)(
        state["tracker"], at(data, "boxes", frame), at(data, "score", frame), to_numpy(mask),
        config.tracker_config(), residuals=residuals, residual_map=residual_map,
        extra={"row": at(data, "row", frame)},
        age=None if data.age is None else to_numpy(at(data, "age", frame)),
        ego=_ego(data, frame, config), track_action=track_action)
    out["emit"] = out["emit"] & active[:, None]
    if seen is not None:
        out.update(seen)
    new_state = {"seq": state["seq"], "start": state["start"], "length": state["length"],
                 "t": state["t"] + active, "tracker": trk}  # t += 1 where not done
    return xp.batched(new_state, len(active)), out
