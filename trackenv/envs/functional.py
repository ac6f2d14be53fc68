"""The functional environment: batched ``reset`` / ``step`` around the tracker.

One environment step is one frame of one (sub-)sequence. ``B`` environments run side by side,
each on its own episode (a sequence of :class:`TrackData`, from a start frame, for a number of
frames), all through one tracker call. Two backends, one set of functions (the backend is the
state's): TensorDicts of tensors (:func:`trackenv.tracker.step`; differentiable, the
supervised learner's and a TorchRL env's path with gradients), or dicts of numpy arrays (the
inference path of the gymnasium env and of the TorchRL env without gradients: the tracker's
bank through :func:`trackenv.tracker.step_bank`, no TensorDict, no torch but one norm), with
the same numbers bit for bit (tests/test_core.py). :func:`to_tensordict` / :func:`to_numpy`
convert a state or an observation between them (sharing memory).

``step = transition + reward + observation + done``, each in its module:
:func:`trackenv.envs.transition.transition` (the tracker on the frame; also the one frame step
of the whole-sequence runner :func:`trackenv.envs.rollout.run_batch`, behind
:func:`rollout_tracks` and ``trackenv track``), :func:`trackenv.envs.reward.reward`,
:func:`trackenv.envs.observation.observe`. This docstring is their specification.

Observation of a frame (batch ``[B]``; ``C`` CAVs, ``D`` padded detections per CAV,
``M`` output slots; the data's float dtype unless noted):

| key | shape | meaning |
|---|---|---|
| ``boxes`` | ``(B, C, D, 7)`` | detections in the receiver's frame, ``(x, y, z, ry, l, w, h)`` |
| ``score`` | ``(B, C, D)`` | detection scores in ``[0, 1]`` (``EnvConfig.score_transform``) |
| ``det_mask`` | ``(B, C, D)`` bool | real detections (the rest is padding) |
| ``cav`` | ``(B, C, D)`` int64 | sending CAV of each entry (0 = receiver) |
| ``pos`` | ``(B, C, D, 18)`` | positional feature, normalised (:mod:`trackenv.envs.features`) |
| ``pos_valid`` | ``(B, C, D, 18)`` bool | which positional values are known |
| ``bev`` | ``(B, C, D, ch, S, S)`` | BEV map per detection (only where the data has maps) |
| ``age`` | ``(B, C, D)`` int64 | frames since capture (only with a V2V link, ``EnvConfig``) |
| ``receiver_pose`` | ``(B, 4)`` | the receiver's world pose (only where the data has it) |
| ``t`` | ``(B,)`` int64 | index of this frame in the episode |
| ``tracks_box`` | ``(B, M, 7)`` | the previous frame's output tracks (none after a reset) |
| ``tracks_track_id`` | ``(B, M)`` int64 | their ids (-1: empty slot) |
| ``tracks_score`` | ``(B, M)`` | their confidences |
| ``tracks_valid`` | ``(B, M)`` bool | occupied slots |
| ``tracks_row`` | ``(B, M)`` int64 | data row of each track's last matched detection (-1: none) |
| ``track_features`` | ``(B, M, F)`` | existence features of each live track (``track_actions``) |
| ``track_mask`` | ``(B, M)`` bool | live-track slots (``track_actions``) |
| ``track_track_id`` | ``(B, M)`` int64 | their ids (-1: empty slot; ``track_actions``) |
| ``track_score`` | ``(B, M)`` | their score under the output rule (``track_actions``) |

The tracks are the emitted ones in output order (reverse creation), padded to ``M``
(:func:`num_output_slots`); flat keys, so that TorchRL's transforms and gymnasium's vector
infos take them as they are. ``D`` and ``M`` can be fixed independently of the data
(``EnvConfig.max_detections``, ``max_tracks``): the spaces are then the same on every split.

Action: ``(B, C, D, 10)`` in ``[-1, 1]`` (clamped), one 10-vector per detection (another shape
is a ValueError, never broadcast); masked entries are ignored. The tracker gets the residual
``s = action_scale * action`` of DMSTrack's learned
covariance ``d = (sqrt(diag(P0_def)) + s)^2`` (clamped at ``min_variance``), ``P0 = diag(d)`` for a
track born from the detection and ``R = diag(d[:7])`` for an update with it. Zero actions give the
constant-covariance ``dmstrack`` tracker.

Life-cycle actions (``EnvConfig.track_actions``; :mod:`trackenv.envs.track_actions`): the
``track_*`` keys are the live tracks of the tracker's bank as the previous frame left it (births and
deaths done, before this frame's prediction), newest first (decreasing creation order), padded
to ``M``: ``track_features`` are :func:`trackenv.tracker.existence_model.existence_features` (``F =
len(EXISTENCE_FEATURES)``, in :data:`~trackenv.tracker.existence_model.EXISTENCE_FEATURES` order)
and ``track_score`` the output rule's score of that bank (:func:`trackenv.tracker.output_score`).
The action is then a mapping (TorchRL: a ``Composite`` under ``"action"``) of ``residuals (B,
C, D, 10)`` (as above) and ``track (B, M, 3)`` in ``[-1, 1]``, one ``[score, terminate,
confirm]`` per observed track (padding ignored): the track's output score this frame moves by
``r = track_score_scale * clamp(a0, -1, 1)`` (with an existence model ``p = sigmoid(logit +
r)``, else ``confidence + r``; then ``single_cav_factor``), ``a1 > 0`` ends the track before
the frame's association (never associated nor output again), ``a2 > 0`` outputs a tentative
track (``hits < min_hits``) this frame (:mod:`trackenv.tracker.track_decisions`). Tracks born in the
frame follow the rule. ``track = 0`` (with zero residuals) is the default tracker exactly.

Reward ``(B, 1)``: minus the mean DMSTrack regression error of this frame,
``-sum / max(pairs, 1)`` of :func:`trackenv.tracker.tracking_loss` (ground truth greedily paired
with the live tracks within ``gate`` metres, BEV centre distance; L2 norm of the 7-vector
difference). Frames without a pair give 0. Differentiable in the actions.

Per-detection reward (``EnvConfig.detection_reward``; in the observation that follows the
step, zeros after a reset): ``detection_reward (B, C, D)`` is, for the track the detection
updated and its ground-truth pair above, minus the pair's ``|| gt - track ||_2`` (``"error"``)
or their 3D IoU (``"iou"``, not differentiable); ``detection_scored (B, C, D)`` bool where the
pair exists (the detection updated a live track paired with ground truth; not a birth, whose
box is the detection itself). Each update's covariance acts first on that track:
a learner can credit the detection's own action with it (:mod:`learners.pg_common`).

Per-track reward (``EnvConfig.track_actions``; in the observation that follows the step, zeros
after a reset), over the ``M`` observed tracks the action addressed: ``track_reward (B, M)`` is,
for a track output this frame, ``+p`` if the evaluation's matching of the frame matches it to
ground truth and ``-p`` if not (a false positive), ``p`` its output score clamped to ``[0, 1]``;
the matching is the strict protocol's: every output box of the frame against the frame's
ground truth, 3D IoU at least 0.25, Hungarian on ``1 - IoU``
(:func:`trackenv.metrics.matching.frame_true_positives`). A terminated track gets 0, a track not
output 0. ``track_scored (B, M)`` bool: output or terminated; ``track_true (B, M)`` bool: output
and matched (the sign of ``+-p``, also where ``p = 0``). Not differentiable.

Episodes end by truncation only: after ``length`` frames (``window`` frames, or the whole
sequence when ``window`` is None); ``done = truncated``, nothing terminates. A fresh tracker
(``frame_count = 0``, no tracks) starts each episode, so a window is tracked as if its first
frame began the sequence.

Process note: importing this module (:mod:`trackenv.envs.env_config`) registers
``os.register_at_fork(after_in_child=...)`` that makes a forked child run torch single-threaded
(as PyTorch's DataLoader workers do): libgomp's thread pool does not survive ``fork``, and a
child's first multi-threaded op would hang (gymnasium ``AsyncVectorEnv`` and TorchRL
``ParallelEnv`` fork by default on Linux).
"""

from __future__ import annotations

from trackenv.envs.batching import to_numpy, to_tensordict, where_reset
from trackenv.envs.data_sources import default_data, from_scenario, load_data, load_v2v4real
from trackenv.envs.env_config import (
    ACTION_DIM,
    MAX_ACTION_SCALE,
    TRACK_KEYS,
    EnvConfig,
    single_threaded,
)
from trackenv.envs.episodes import sample_episodes, whole_sequences
from trackenv.envs.observation import (
    num_output_slots,
    observe,
    reset_observation,
    step_observation,
)
from trackenv.envs.reward import reward
from trackenv.envs.rollout import rollout_tracks
from trackenv.envs.track_data import TrackData, env_data
from trackenv.envs.transition import initial_state, transition

__all__ = [
    "ACTION_DIM",
    "TRACK_KEYS",
    "MAX_ACTION_SCALE",
    "EnvConfig",
    "TrackData",
    "load_v2v4real",
    "from_scenario",
    "default_data",
    "load_data",
    "env_data",
    "sample_episodes",
    "whole_sequences",
    "reset",
    "observe",
    "transition",
    "step",
    "partial_reset",
    "where_reset",
    "rollout_tracks",
    "num_output_slots",
    "single_threaded",
    "to_tensordict",
    "to_numpy",
]


@single_threaded
def reset(data: TrackData, episodes, *, config: EnvConfig):
    """Start the episodes ``episodes`` (``seq``, ``start``, ``length`` ``(B,)``).

    Returns ``(state, obs)``: ``state`` holds the episodes, ``t = 0`` and a fresh tracker under
    ``"tracker"`` (:func:`trackenv.envs.transition.initial_state`); ``obs`` is the first frame's
    observation (no tracks, zero detection rewards). ``episodes`` a TensorDict (batch ``[B]``):
    TensorDicts (the torch path, gradients); a dict of numpy arrays: dicts of numpy arrays, the
    tracker a bank (:mod:`trackenv.tracker.bank`; the inference path, no torch); :func:`step`
    keeps the backend.
    """
    state = initial_state(data, episodes, config=config)
    return state, reset_observation(data, state, config=config)


@single_threaded
def partial_reset(data: TrackData, state, obs, mask, episodes, *, config: EnvConfig):
    """Restart the environments where ``mask (B,)`` bool with ``episodes`` (batch ``[B]``; the
    rows of the others are not used); the others keep their ``state`` and observation ``obs``
    (the last :func:`reset` / :func:`step` output). ``state`` None or ``mask`` None restarts
    all. The one partial reset of both shells (either backend, :func:`reset`)."""
    fresh, fresh_obs = reset(data, episodes, config=config)
    if state is None or mask is None or bool(mask.all()):
        return fresh, fresh_obs
    return where_reset(mask, fresh, state), where_reset(mask, fresh_obs, obs)


@single_threaded
def step(data: TrackData, state, action, *, config: EnvConfig):
    """Track the current frame with ``action (B, C, D, 10)`` (with ``track_actions``: a
    mapping of ``residuals`` and ``track``); returns ``(state, obs, reward, done)``: the
    advanced state, the next frame's observation (with this frame's output tracks and detection
    rewards), ``reward (B, 1)`` and ``done (B, 1)`` bool (the episode's last frame was tracked).
    Environments already done track nothing and get reward 0. Out of place throughout:
    transition (:func:`trackenv.envs.transition.transition`), reward
    (:func:`trackenv.envs.reward.reward`), observation, done. A TensorDict state (torch
    ``action``) gives TensorDicts and tensors (differentiable); a numpy state (:func:`reset`;
    numpy ``action``) gives dicts of numpy arrays, the same numbers (the inference path)."""
    new_state, out = transition(data, state, action, config=config)
    frame_reward, rewards = reward(data, state, out, config=config)
    obs = step_observation(data, new_state, out, rewards, config=config)
    done = (new_state["t"] >= new_state["length"])[:, None]
    return new_state, obs, frame_reward, done
