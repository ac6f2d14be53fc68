"""The track bank of AB3DMOT / DMSTrack and its frame step: one tracker for every caller.

One call of :func:`step` (TensorDict state) or :func:`step_frame` (the same step on a
:class:`TrackBank` of numpy arrays or torch tensors) processes one frame of ``B`` independent
environments (sequences) with ``C`` CAVs each (CAV 0 is the receiver; ``C = 1`` is
single-sensor AB3DMOT) exactly as ``docs/tracker-spec.md`` describes: ``frame_count += 1``;
predict every track; for CAV ``0 .. C-1`` in order: associate its detections with the tracks
as they stand (including tracks born from an earlier CAV of this frame), update the matched
tracks, create one track per unmatched detection; then the output rule; then deaths.

- :mod:`~trackenv.tracker.tracker_config`: :class:`TrackerConfig`, its presets and validation;
- :mod:`~trackenv.tracker.bank`: :class:`TrackBank`, the named arrays of the bank (fields and
  shapes) and its operations (predict, update, birth, output, compact; the TensorDict form);
- :mod:`~trackenv.tracker.bank_kernels`: the compiled loops of the inference path;
- :mod:`~trackenv.tracker.step`: the frame, :func:`step_frame` (:class:`FrameInputs`);
- :mod:`~trackenv.tracker.api`: :func:`step` and :func:`init_state` (a TensorDict state), the
  keyword calls;
- :mod:`~trackenv.tracker.track_decisions`: the life cycle as actions (``step(track_action=)``:
  per-track score residual, terminate, confirm) and the output score.

The covariance keeps the constant-velocity structure (diagonal ``Q``, ``R``, ``P0``), so the
filter runs on its 16 non-zero entries (``Pc``, :func:`trackenv.kalman.update_cv`); the other
motion models (``TrackerConfig.motion_model``: :mod:`~trackenv.tracker.motion_models`) run an
extended Kalman filter on a dense covariance (:mod:`~trackenv.tracker.dense_kalman`).
Differentiable with respect to ``residuals`` (DMSTrack's learned covariances) and the boxes:
association indices are computed without gradients, every tensor in the graph is written out
of place (``torch.where``, ``index_put``, gathers). Without gradients the step runs on numpy
arrays, its predict / update / birth as compiled loops (bitwise-identical numbers).

The training loss and the existence model live beside it (:mod:`trackenv.tracker.tracking_loss`,
:mod:`trackenv.tracker.existence_model`) and are re-exported here.
"""

from trackenv import kalman
from trackenv.tracker.api import init_state, step
from trackenv.tracker.bank import TrackBank
from trackenv.tracker.bank_kernels import ordered_slots
from trackenv.tracker.existence_model import (
    EXISTENCE_FEATURES,
    existence_features,
    existence_param_count,
    existence_probability,
)
from trackenv.tracker.step import FrameInputs, step_frame
from trackenv.tracker.track_decisions import TRACK_ACTION_KEYS, output_score
from trackenv.tracker.tracker_config import SCORE_MODES, TrackerConfig
from trackenv.tracker.tracking_loss import TRACK_TERMS, track_terms, tracking_loss

__all__ = [
    "TrackerConfig", "SCORE_MODES", "TrackBank", "FrameInputs", "step_frame", "step",
    "init_state", "covariance", "tracking_loss",
    "track_terms", "TRACK_TERMS", "EXISTENCE_FEATURES", "existence_features",
    "existence_probability", "existence_param_count", "TRACK_ACTION_KEYS", "output_score",
    "ordered_slots",
]


def covariance(state_or_bank):
    """The dense covariance ``P (B, K, n, n)`` of a state's (or bank's) ``Pc``: unpacked
    (constant velocity's 16 entries) or as it is (the other motion models; a
    :class:`TrackBank`: :meth:`TrackBank.covariance`)."""
    pc = state_or_bank["Pc"]
    return kalman.unpack_covariance(pc) if pc.ndim == 3 else pc
