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

Process note: importing this module registers ``os.register_at_fork(after_in_child=...)`` that
makes a forked child run torch single-threaded (as PyTorch's DataLoader workers do): libgomp's
thread pool does not survive ``fork``, and a child's first multi-threaded op would hang
(gymnasium ``AsyncVectorEnv`` and TorchRL ``ParallelEnv`` fork by default on Linux).
"""

from __future__ import annotations

import dataclasses
import weakref
from collections.abc import Callable, Sequence

import numpy as np
import torch
from tensordict import TensorDict

from trackenv import tracker
from trackenv.data.v2v4real import TrackTable
from trackenv.envs import track_actions as lifecycle
from trackenv.envs.batching import to_numpy, to_tensordict, where_reset
from trackenv.envs.data_sources import default_data, from_scenario, load_data, load_v2v4real
from trackenv.envs.emitted_tracks import empty_tracks, output_tracks
from trackenv.envs.env_config import (
    ACTION_DIM,
    MAX_ACTION_SCALE,
    TRACK_KEYS,
    EnvConfig,
    single_threaded,
)
from trackenv.envs.episodes import sample_episodes, whole_sequences
from trackenv.envs.features import positional_feature
from trackenv.envs.rollout import run_batch
from trackenv.envs.track_data import TrackData, with_link, with_scores
from trackenv.tracker.bank import NUMPY, TORCH, to_state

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
    "policy_residual_fn",
    "policy_action_fn",
    "num_output_slots",
    "single_threaded",
    "to_tensordict",
    "to_numpy",
]

def env_data(data: TrackData, config: EnvConfig) -> TrackData:
    """The data as loaded, as the envs use it: delivered over the config's V2V link
    (:func:`trackenv.envs.track_data.with_link`), scores mapped into ``[0, 1]`` (``with_scores``,
    ``score_transform``), floats in the config's dtype, padded to ``config.max_detections``
    (ValueError naming a frame with more), positional features precomputed."""
    if not config.link().perfect:
        data = with_link(data, (config.link(),) * (data.num_cavs - 1), config.link_seed)
    data = with_scores(data, config.score_map()).to(config.torch_dtype)
    if config.max_detections is not None:
        data = data.padded(config.max_detections)
    return data.with_features()


def num_output_slots(data: TrackData, config: EnvConfig) -> int:
    """``M``: ``config.max_tracks``, else ``max_age * C * D``, a bound on the tracks output in
    one frame (each has been updated or born from a distinct detection in the last ``max_age``
    frames)."""
    if config.max_tracks is not None:
        return config.max_tracks
    return config.tracker_config().max_age * data.num_cavs * data.max_detections


# ----------------------------------------------------------------------------- reset / step


def _backend(state):
    """The backend of a state (or episodes, or observation): numpy for dicts of numpy arrays
    (the inference path), torch for TensorDicts (gradients)."""
    return NUMPY if isinstance(state["seq"], np.ndarray) else TORCH


_NUMPY_FIELDS: dict[int, dict[str, np.ndarray]] = {}


def _numpy_fields(data: TrackData) -> dict[str, np.ndarray]:
    """The data's per-frame fields as numpy views ``(N * T, ...)``, made once per data."""
    key = id(data)
    if key not in _NUMPY_FIELDS:
        fields = {f.name: getattr(data, f.name) for f in dataclasses.fields(data)}
        _NUMPY_FIELDS[key] = {k: v.flatten(0, 1).numpy() for k, v in fields.items()
                              if isinstance(v, torch.Tensor) and v.dim() > 1}
        weakref.finalize(data, _NUMPY_FIELDS.pop, key, None)
    return _NUMPY_FIELDS[key]


def _frame_index(data: TrackData, state):
    """``(B,)`` index ``seq * T + frame`` of each environment's current frame (the last one once
    done) into the data's ``(N * T, ...)`` views."""
    xp = _backend(state)
    t = xp.where(state["t"] < state["length"], state["t"], state["length"] - 1)
    return state["seq"] * data.det_mask.shape[1] + state["start"] + t


def _at(data: TrackData, name: str, index):
    """``data.<name> (N, T, ...)`` at the flat frame indices ``index (B,)`` -> ``(B, ...)``: one
    ``index_select`` of rows (torch; cheaper than advanced indexing of two dimensions), or
    numpy indexing of the cached flat view (numpy ``index``)."""
    if isinstance(index, np.ndarray):
        return _numpy_fields(data)[name][index]
    return getattr(data, name).flatten(0, 1).index_select(0, index)


def _take(a, index):
    """``a (B, K, ...)`` at the slots ``index (B, M)`` -> ``(B, M, ...)`` (a gather: keeps
    gradients)."""
    if isinstance(a, np.ndarray):
        return np.take_along_axis(a, index, 1)
    return a.gather(1, index)


def _features(data: TrackData, frame):
    """``pos, pos_valid (B, C, D, 18)`` of the frames: precomputed ones where the data has them
    (:func:`env_data`), else computed."""
    if data.pos is not None:
        return _at(data, "pos", frame), _at(data, "pos_valid", frame)
    boxes, pose, valid = (torch.as_tensor(_at(data, k, frame))
                          for k in ("boxes", "pose", "pose_valid"))
    pos, valid = positional_feature(boxes, pose.unsqueeze(-2), valid.unsqueeze(-1))
    pos = pos.to(data.boxes.dtype)
    return (pos.numpy(), valid.numpy()) if isinstance(frame, np.ndarray) else (pos, valid)


def observe(data: TrackData, state, *, config: EnvConfig):
    """The observation of each environment's current frame (without the step-made keys:
    :data:`TRACK_KEYS`, the detection rewards), in the state's backend."""
    xp = _backend(state)
    frame = _frame_index(data, state)
    mask = _at(data, "det_mask", frame) & (state["t"] < state["length"])[:, None, None]
    pos, pos_valid = _features(data, frame)
    batch, c, d = mask.shape
    if xp.is_torch:
        cav = torch.arange(c).view(1, c, 1).expand(batch, c, d)
    else:
        cav = np.empty((batch, c, d), dtype=np.int64)
        cav[:] = np.arange(c)[:, None]
    obs = {"boxes": _at(data, "boxes", frame), "score": _at(data, "score", frame),
           "det_mask": mask, "cav": cav, "pos": pos, "pos_valid": pos_valid, "t": state["t"]}
    if config.use_bev and data.bev is not None:
        obs["bev"] = _at(data, "bev", frame)
    if data.age is not None:
        obs["age"] = _at(data, "age", frame)
    if data.receiver_pose is not None:
        obs["receiver_pose"] = _at(data, "receiver_pose", frame)
    if config.track_actions:  # the live tracks the track action addresses
        obs.update(lifecycle.observe_tracks(state["tracker"], config,
                                            num_output_slots(data, config)))
    return TensorDict(obs, batch_size=[batch]) if xp.is_torch else obs


@single_threaded
def reset(data: TrackData, episodes, *, config: EnvConfig):
    """Start the episodes ``episodes`` (``seq``, ``start``, ``length`` ``(B,)``).

    Returns ``(state, obs)``: ``state`` holds the episodes, ``t = 0`` and a fresh tracker under
    ``"tracker"``; ``obs`` is the first frame's observation (no tracks, zero detection rewards).
    ``episodes`` a TensorDict (batch ``[B]``): TensorDicts (the torch path, gradients); a dict of
    numpy arrays: dicts of numpy arrays, the tracker a bank (:mod:`trackenv.tracker.bank`; the
    inference path, no torch); :func:`step` keeps the backend.
    """
    xp = _backend(episodes)
    batch = len(episodes["seq"])
    bank = tracker.init_bank(batch, config.tracker_config())
    # the carried data row of each track's last matched detection, present from the start so
    # that fresh and running states have the same keys (where_reset)
    bank["extra"] = {"row": np.full(bank["alive"].shape, -1, dtype=np.int64)}
    state = {"seq": episodes["seq"], "start": episodes["start"],
             "length": episodes["length"], "t": xp.zeros((batch,), xp.int64),
             "tracker": to_state(bank) if xp.is_torch else bank}
    if xp.is_torch:
        state = TensorDict(state, batch_size=[batch])
    obs = observe(data, state, config=config)
    fdt = obs["score"].dtype
    obs.update(empty_tracks(xp, batch, num_output_slots(data, config), fdt))
    if config.detection_reward is not None:
        obs["detection_reward"] = xp.zeros(obs["score"].shape, fdt)
        obs["detection_scored"] = xp.zeros(obs["score"].shape, xp.bool_)
    if config.track_actions:
        obs.update(lifecycle.empty_track_reward(batch, num_output_slots(data, config),
                                                obs["score"]))
    return state, obs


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


def _detection_reward(out, term, paired):
    """``(reward (B, C, D), scored (B, C, D))``: each detection gets the term ``(B, K)`` of the
    track it updated (an error counts negatively), where that track is ``paired`` with ground
    truth; births and padding are not scored."""
    k = out["det_track"]
    safe = k.clip(0, None).reshape(k.shape[0], -1)
    scored = (k >= 0) & ~out["det_born"] & _take(paired, safe).reshape(k.shape)
    xp = NUMPY if isinstance(k, np.ndarray) else TORCH
    return xp.where(scored, _take(term, safe).reshape(k.shape), 0.0), scored


def _residuals(action, mask, config: EnvConfig):
    """``s = action_scale * clamp(action, -1, 1)`` ``(B, C, D, 10)``, 0 at padded detections."""
    s = config.action_scale * action.clip(-1.0, 1.0)
    xp = NUMPY if isinstance(action, np.ndarray) else TORCH
    return xp.where(mask[..., None], s, 0.0)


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
    return np.asarray(_at(data, "receiver_motion", frame))


def transition(data: TrackData, state, action, *, config: EnvConfig):
    """Track each environment's current frame with ``action (B, C, D, 10)`` (with
    ``track_actions`` a mapping of ``residuals`` and ``track``); returns ``(state, out)``: the
    advanced state (``t + 1`` where not done) and the tracker's step output with ``emit``
    cleared where done (environments already done track nothing; their track actions are
    ignored); with ``track_actions`` also ``track_order``, ``track_terminated`` ``(B, M)``
    (:func:`trackenv.envs.track_actions.track_action`). A TensorDict state steps through
    :func:`trackenv.tracker.step`, a numpy one (numpy ``action``) through
    :func:`trackenv.tracker.step_bank`."""
    xp = _backend(state)
    frame = _frame_index(data, state)
    active = state["t"] < state["length"]
    mask = _at(data, "det_mask", frame) & active[:, None, None]
    action, track = lifecycle.split_action(action, config)
    _check_action(action, mask)
    track_action = seen = None
    if track is not None:
        track_action, seen = lifecycle.track_action(state["tracker"], track, config,
                                                    num_output_slots(data, config), active)
    inputs = [_at(data, "boxes", frame), _at(data, "score", frame),
              _residuals(action, mask, config)]
    cfg = config.tracker_config()
    if not xp.is_torch:  # step_bank takes the filter's dtype
        inputs = [v.astype(xp.float_dtype(cfg), copy=False) for v in inputs]
    boxes, score, s = inputs
    trk, out = (tracker.step if xp.is_torch else tracker.step_bank)(
        state["tracker"], boxes, score, mask, cfg, residuals=s,
        extra={"row": _at(data, "row", frame)},
        age=None if data.age is None else _at(data, "age", frame), ego=_ego(data, frame, config),
        track_action=track_action)
    out["emit"] = out["emit"] & active[:, None]
    if seen is not None:
        out.update(seen)
    new_state = {"seq": state["seq"], "start": state["start"], "length": state["length"],
                 "t": state["t"] + active, "tracker": trk}  # t += 1 where not done
    if xp.is_torch:
        new_state = TensorDict(new_state, batch_size=state.batch_size)
    return new_state, out


def _reward(data: TrackData, state, out, *, config: EnvConfig):
    """``reward (B, 1)`` of the frame ``out`` tracked (``state``: the state before it), and the
    per-detection rewards (``EnvConfig.detection_reward``) and per-track rewards
    (``EnvConfig.track_actions``; empty without)."""
    xp = _backend(state)
    frame = _frame_index(data, state)
    active = state["t"] < state["length"]
    gt_mask = _at(data, "gt_mask", frame) & active[:, None]
    gt_boxes = _at(data, "gt_boxes", frame)
    per_detection = {}
    if config.detection_reward is None:
        total, pairs = tracker.tracking_loss(out, gt_boxes, gt_mask, gate=config.gate)
    else:  # one pairing for both rewards
        total, pairs, term, paired = tracker.track_terms(out, gt_boxes, gt_mask, gate=config.gate,
                                                         measure=config.detection_reward)
        term = term if config.detection_reward == "iou" else -term
        reward, scored = _detection_reward(out, term, paired)
        per_detection = {"detection_reward": reward, "detection_scored": scored}
    if config.track_actions:
        per_detection.update(lifecycle.track_reward(out, gt_boxes, gt_mask))
    # r = -sum / max(pairs, 1), 0 once done
    reward = xp.where(active, -total / xp.asarray(pairs.clip(1, None), total.dtype), 0.0)
    return reward[:, None], per_detection


@single_threaded
def step(data: TrackData, state, action, *, config: EnvConfig):
    """Track the current frame with ``action (B, C, D, 10)`` (with ``track_actions``: a
    mapping of ``residuals`` and ``track``); returns ``(state, obs, reward,
    done)``: the advanced state, the next frame's observation (with this frame's output tracks
    and detection rewards), ``reward (B, 1)`` and ``done (B, 1)`` bool (the episode's last
    frame was tracked). Environments already done track nothing and get reward 0. Out of place
    throughout: transition, reward, observation, done. A TensorDict state (torch ``action``)
    gives TensorDicts and tensors (differentiable); a numpy state (:func:`reset`; numpy
    ``action``) gives dicts of numpy arrays, the same numbers (the inference path)."""
    new_state, out = transition(data, state, action, config=config)
    reward, per_detection = _reward(data, state, out, config=config)
    obs = observe(data, new_state, config=config)
    obs.update(output_tracks(out, num_output_slots(data, config)))
    obs.update(per_detection)
    done = (new_state["t"] >= new_state["length"])[:, None]
    return new_state, obs, reward, done


Policy = Callable[[TensorDict], TensorDict]


def policy_residual_fn(data: TrackData, policy: Policy, config: EnvConfig):
    """A :func:`trackenv.envs.rollout.run_batch` ``residual_fn`` acting as in :func:`step`: the
    observation of each sequence's frame (:func:`observe`, without ``tracks``), then
    ``s = action_scale * clamp(policy(obs)["action"], -1, 1)``, 0 at padded detections."""

    def residuals(frame: TensorDict) -> torch.Tensor:
        seq = frame["seq"]
        state = TensorDict(seq=seq, start=torch.zeros_like(seq), length=data.length[seq],
                           t=frame["t"], batch_size=[len(seq)])
        obs = observe(data, state, config=config)
        return _residuals(policy(obs)["action"], obs["det_mask"], config)

    return residuals


def policy_action_fn(data: TrackData, policy: Policy, config: EnvConfig):
    """A :func:`trackenv.envs.rollout.run_batch` ``action_fn`` acting as :func:`step` does with
    ``track_actions``: the env's observation of each sequence's frame (:func:`observe` with the
    runner's bank as the tracker state: the per-track keys included), then the policy's
    ``("action", "residuals")`` as residuals and ``("action", "track")`` as the tracker's
    ``track_action`` (:func:`trackenv.envs.track_actions.track_action`)."""
    slots = num_output_slots(data, config)

    def act(frame: TensorDict, bank: dict):
        seq = frame["seq"]
        state = TensorDict(seq=seq, start=torch.zeros_like(seq), length=data.length[seq],
                           t=frame["t"], tracker=tracker.bank_state(bank),
                           batch_size=[len(seq)])
        obs = observe(data, state, config=config)
        action, track = lifecycle.split_action(policy(obs)["action"], config)
        track_action, _ = lifecycle.track_action(state["tracker"], track, config, slots)
        return _residuals(action, obs["det_mask"], config), track_action

    return act


@single_threaded
def rollout_tracks(data: TrackData, *, config: EnvConfig | None = None,
                   policy: Policy | None = None, sequences: Sequence[int] | None = None,
                   batch_size: int | None = None) -> dict[str, TrackTable]:
    """Track whole sequences with the env's tracker and actions; returns ``{name: TrackTable}``.

    ``policy`` maps an observation TensorDict (:func:`observe`) to one with ``"action" (B, C, D,
    10)`` (e.g. :func:`trackenv.policy.covariance_network.covariance_module`), with
    ``config.track_actions`` with ``("action", "residuals")`` and ``("action", "track") (B, M, 3)``
    (:func:`policy_action_fn`); None gives zero actions (constant covariance, the rule).
    ``sequences`` (indices, default all) run ``batch_size`` at a time (default: all as one batch)
    through the one sequence runner (:func:`trackenv.envs.rollout.run_batch`); the results do not
    depend on the batching. Ids run on across the sequences in the given order, as AB3DMOT's global
    counter numbers them. Runs without gradients; the episode length is each sequence's
    (``config.window`` unused). Data not yet delivered over the config's V2V link is delivered first
    (:func:`trackenv.envs.track_data.with_link`). ``config`` None: ``EnvConfig()``.
    """
    config = EnvConfig() if config is None else config
    order = list(range(data.num_sequences)) if sequences is None else list(sequences)
    size = len(order) if batch_size is None else batch_size
    if size < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")
    if data.age is None and not config.link().perfect:  # the env's link, as env_data gives it
        data = with_link(data, (config.link(),) * (data.num_cavs - 1), config.link_seed)
    residual_fn = action_fn = None
    if policy is not None and config.track_actions:
        action_fn = policy_action_fn(data, policy, config)
    elif policy is not None:
        residual_fn = policy_residual_fn(data, policy, config)
    tables: dict[str, TrackTable] = {}
    ids_used = 0
    for lo in range(0, len(order), size):
        group = order[lo:lo + size]
        results, used = run_batch(data, config.tracker_config(), sequences=group,
                                  residual_fn=residual_fn, action_fn=action_fn,
                                  id_offset=ids_used,
                                  ego=data.receiver_motion.numpy()
                                  if config.ego_motion and data.receiver_motion is not None
                                  else None)
        ids_used += used
        tables.update({data.entries[i].name: tab for i, tab in zip(group, results, strict=True)})
    return tables
