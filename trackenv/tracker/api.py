"""The tracker's calls with keyword inputs: :func:`step` on a TensorDict state (the
differentiable path, and the TorchRL env's), and the bank as a dict (:func:`init_bank`,
:func:`step_bank`, :func:`bank_state`) that the env callers hold until they keep a
:class:`~trackenv.tracker.bank.TrackBank` (each a thin adapter over
:func:`trackenv.tracker.step.step_frame`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from trackenv.backend import NUMPY, Backend, backend_for_gradients, to_numpy, to_torch
from trackenv.tracker.bank import TrackBank
from trackenv.tracker.step import FrameInputs, step_frame
from trackenv.tracker.tracker_config import TrackerConfig

if TYPE_CHECKING:
    from tensordict import TensorDict

__all__ = ["step", "step_bank", "init_state", "init_bank", "bank_state"]


def init_state(batch_size: int, config: TrackerConfig, *, capacity: int | None = None):
    """A fresh tracker state (TensorDict, batch ``[batch_size]``): no tracks,
    ``frame_count = 0`` (:meth:`trackenv.tracker.bank.TrackBank.empty`)."""
    return TrackBank.empty(batch_size, config, capacity=capacity).to_tensordict()


def init_bank(batch: int, config: TrackerConfig, *, capacity: int | None = None,
              xp: Backend = NUMPY) -> dict:
    """An empty bank of ``batch`` environments as a dict (:meth:`TrackBank.to_dict`)."""
    return TrackBank.empty(batch, config, capacity=capacity, xp=xp).to_dict()


def bank_state(bank: dict):
    """A bank dict (:func:`step_bank`'s) as the TensorDict state of :func:`step` (sharing its
    memory)."""
    return TrackBank.from_dict(bank).to_tensordict()


def step_bank(bank: dict, boxes, score, mask_np: np.ndarray, config: TrackerConfig, *,
              residuals=None, extra=None, ego=None, age=None, track_action=None):
    """One frame on a bank dict of numpy arrays or torch tensors (:meth:`TrackBank.to_dict`;
    the inputs in the same backend and the filter's dtype; ``mask_np`` numpy); returns
    ``(bank, out)`` as :func:`step` describes, ``out`` a dict of the same backend's arrays.
    ``age (B, C, D)`` numpy int or None: frames since each detection was captured.
    ``track_action``: None, or the life-cycle decisions over the bank's slots ``(B, K)``
    (``score``, ``terminate``, ``confirm``; :mod:`trackenv.tracker.track_decisions`)."""
    frame = FrameInputs(boxes, score, mask_np, residuals=residuals, extra=extra or {}, age=age,
                        ego=ego)
    new, out = step_frame(TrackBank.from_dict(bank), frame, config, track_action)
    return new.to_dict(), out


def _out_tensordict(out: dict, batch: int) -> TensorDict:
    from tensordict import TensorDict  # see TrackBank.to_tensordict

    source = {k: to_torch(v) for k, v in out.items() if k != "extra"}
    if out["extra"]:
        source["extra"] = TensorDict({k: to_torch(v) for k, v in out["extra"].items()},
                                     batch_size=[batch, out["emit"].shape[1]])
    return TensorDict(source, batch_size=[batch])


def step(state: TensorDict, boxes, score, mask, config: TrackerConfig, *, residuals=None,
         extra=None, ego=None, age=None, track_action=None):
    """Process one frame; returns ``(new_state, out)``.

    ``boxes (B, C, D, 7)`` internal order ``(x, y, z, ry, l, w, h)``, ``score (B, C, D)``,
    ``mask (B, C, D)`` bool (valid detections; padding may be anywhere), CAV 0 the receiver.
    ``residuals (B, C, D, 10)`` or None: DMSTrack's per-detection covariance residuals ``s``;
    a track born from a detection starts with ``P0 = diag(d)``, a detection updates with
    ``R = diag(d_R)`` (:func:`trackenv.kalman.diagonal_from_residuals`); None uses the config's
    ``p0_diag`` / ``r_diag``. ``extra``: mapping of per-detection tensors ``(B, C, D, ...)``
    carried into the state as the values of each track's last matched detection. ``ego (B, 5)``
    or None: the receiver's motion since the last frame (:mod:`trackenv.geometry.ego_motion`),
    applied to the tracks right after the prediction. ``age (B, C, D)`` int or None (all 0): frames
    since each detection was captured (a delayed V2V message, :mod:`trackenv.data.v2v_link`); each
    CAV's detections are fused one age at a time, the oldest first: associated against the tracks
    retrodicted to their capture (``x - age v``), then predicted to this frame with the matched
    track's velocity, ``z + age v``, with ``R + age Q + age^2 P_vv``; a delayed detection that
    matches no track is born where it was seen. ``track_action``: None, or a mapping of ``(B,
    K)`` tensors or arrays over the state's slots: the life-cycle decisions ``score`` (a
    residual on the output score), ``terminate``, ``confirm``
    (:mod:`trackenv.tracker.track_decisions`); None or zeros: the rule.

    ``out`` (batch ``[B]``): ``emit (B, K)`` the output rule (write emitted tracks in decreasing
    ``order``); ``box (B, K, 7)`` every slot's current box (posterior if updated this frame,
    prior if coasting; differentiable); ``track_id``, ``score`` (the confidence, or the
    existence probability, times ``single_cav_factor`` for tracks matched by one CAV only),
    ``order (B, K)``; ``alive (B, K)`` the live tracks before this frame's deaths (what the
    training loss sees); ``det_track (B, C, D)`` the slot each detection updated or created
    (-1: padding, or a detection below ``birth_score`` that matched no track); ``det_born (B, C,
    D)`` whether it created a track; ``extra`` the carried values.

    Without gradients (grad mode off, or no input requiring grad) the step runs on numpy views
    of the state and returns tensors sharing its arrays; with gradients it runs the same code in
    torch.
    """
    extra = dict(extra) if extra else {}
    carried = list(state["extra"].values()) if "extra" in state.keys() else []
    xp = backend_for_gradients(state["x"], state["Pc"], state["score"], boxes, score, residuals,
                               *extra.values(), *carried)
    fdt = xp.float_dtype(config)
    frame = FrameInputs(
        xp.asarray(boxes, fdt), xp.asarray(score, fdt), to_numpy(mask).astype(bool),
        residuals=None if residuals is None else xp.asarray(residuals, fdt),
        extra={k: xp.asarray(v) for k, v in extra.items()}, ego=ego,
        age=None if age is None else to_numpy(age))
    bank, out = step_frame(TrackBank.from_tensordict(state, xp), frame, config, track_action)
    return bank.to_tensordict(), _out_tensordict(out, frame.mask.shape[0])
