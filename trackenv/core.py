"""The functional environment: batched ``reset`` / ``step`` on TensorDicts around the tracker.

One environment step is one frame of one (sub-)sequence. ``B`` environments run side by side,
each on its own episode (a sequence of :class:`TrackData`, from a start frame, for a number of
frames), all through one call of :func:`trackenv.tracker.step`.

Observation of a frame (TensorDict, batch ``[B]``; ``C`` CAVs, ``D`` padded detections per CAV,
``M`` output slots; the data's float dtype unless noted):

| key | shape | meaning |
|---|---|---|
| ``boxes`` | ``(B, C, D, 7)`` | detections in the receiver's frame, ``(x, y, z, ry, l, w, h)`` |
| ``score`` | ``(B, C, D)`` | detection scores |
| ``det_mask`` | ``(B, C, D)`` bool | real detections (the rest is padding) |
| ``cav`` | ``(B, C, D)`` int64 | sending CAV of each entry (0 = receiver) |
| ``pos`` | ``(B, C, D, 18)`` | positional feature, normalised (:mod:`trackenv.features`) |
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

Life-cycle actions (``EnvConfig.track_actions``; :mod:`trackenv.lifecycle`): the ``track_*``
keys are the live tracks of the tracker's bank as the previous frame left it (births and
deaths done, before this frame's prediction), newest first (decreasing creation order), padded
to ``M``: ``track_features`` are :func:`trackenv.existence.existence_features` (``F =
len(EXISTENCE_FEATURES)``, in :data:`~trackenv.existence.EXISTENCE_FEATURES` order) and
``track_score`` the output rule's score of that bank (:func:`trackenv.tracker.output_score`).
The action is then a mapping (TorchRL: a ``Composite`` under ``"action"``) of ``residuals (B,
C, D, 10)`` (as above) and ``track (B, M, 3)`` in ``[-1, 1]``, one ``[score, terminate,
confirm]`` per observed track (padding ignored): the track's output score this frame moves by
``r = track_score_scale * clamp(a0, -1, 1)`` (with an existence model ``p = sigmoid(logit +
r)``, else ``confidence + r``; then ``single_cav_factor``), ``a1 > 0`` ends the track before
the frame's association (never associated nor output again), ``a2 > 0`` outputs a tentative
track (``hits < min_hits``) this frame (:mod:`trackenv.tracker.lifecycle`). Tracks born in the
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
ground truth, 3D IoU at least 0.25, Hungarian on ``1 - IoU`` (:func:`trackenv.lifecycle.
true_positives`). A terminated track gets 0, a track not output 0. ``track_scored (B, M)``
bool: output or terminated. Not differentiable.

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

from collections.abc import Callable, Sequence

import torch
from tensordict import TensorDict

from trackenv import lifecycle, tracker
from trackenv.batched import where_reset
from trackenv.data.v2v4real import TrackTable
from trackenv.env_config import (
    ACTION_DIM,
    MAX_ACTION_SCALE,
    TRACK_KEYS,
    EnvConfig,
    single_threaded,
)
from trackenv.features import positional_feature
from trackenv.padded import TrackData, with_link
from trackenv.sequence import run_batch
from trackenv.trackdata import default_data, from_scenario, load_data, load_v2v4real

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
]

def env_data(data: TrackData, config: EnvConfig) -> TrackData:
    """The data as the envs use it: delivered over the config's V2V link
    (:func:`trackenv.padded.with_link`), floats in the config's dtype, padded to
    ``config.max_detections`` (ValueError naming a frame with more), positional features
    precomputed (:meth:`TrackData.with_features`)."""
    if not config.link().perfect:
        data = with_link(data, (config.link(),) * (data.num_cavs - 1), config.link_seed)
    data = data.to(config.torch_dtype)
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


# ----------------------------------------------------------------------------- episodes


def sample_episodes(data: TrackData, batch_size: int, *, window: int | None,
                    generator: torch.Generator) -> TensorDict:
    """Draw ``batch_size`` episodes: ``seq``, ``start``, ``length`` ``(B,)`` int64.

    With a ``window`` every window of every sequence at least that long is equally likely; without
    one each sequence is equally likely and runs from its first frame to its last.
    """
    lengths = data.length
    if window is None:
        seq = torch.randint(len(lengths), (batch_size,), generator=generator)
        return TensorDict(seq=seq, start=torch.zeros_like(seq), length=lengths[seq],
                          batch_size=[batch_size])
    count = (lengths - window + 1).clamp_min(0)  # windows per sequence
    total = int(count.sum())
    if total == 0:
        raise ValueError(f"no sequence has {window} frames (window); longest has "
                         f"{int(lengths.max())}")
    k = torch.randint(total, (batch_size,), generator=generator)
    ends = torch.cumsum(count, 0)
    seq = torch.searchsorted(ends, k, right=True)
    start = k - (ends[seq] - count[seq])
    return TensorDict(seq=seq, start=start, length=torch.full_like(seq, window),
                      batch_size=[batch_size])


def whole_sequences(data: TrackData, sequences: Sequence[int]) -> TensorDict:
    """Episodes running the given sequences (indices into ``data``) from start to end."""
    seq = torch.as_tensor(list(sequences), dtype=torch.int64)
    if seq.numel() == 0 or (seq < 0).any() or (seq >= data.num_sequences).any():
        raise ValueError(f"sequence indices must lie in 0..{data.num_sequences - 1}, got "
                         f"{list(sequences)}")
    return TensorDict(seq=seq, start=torch.zeros_like(seq), length=data.length[seq],
                      batch_size=[len(seq)])


# ----------------------------------------------------------------------------- reset / step


def _frame_index(data: TrackData, state: TensorDict) -> torch.Tensor:
    """``(B,)`` index ``seq * T + frame`` of each environment's current frame (the last one once
    done) into the data's ``(N * T, ...)`` views."""
    t = torch.minimum(state["t"], state["length"] - 1)
    return state["seq"] * data.det_mask.shape[1] + state["start"] + t


def _at(field: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """``field (N, T, ...)`` at the flat frame indices ``index (B,)`` -> ``(B, ...)`` (one
    ``index_select`` of rows: cheaper than advanced indexing of two dimensions)."""
    return field.flatten(0, 1).index_select(0, index)


def _empty_tracks(batch: int, slots: int, dtype: torch.dtype) -> dict[str, torch.Tensor]:
    none = torch.full((batch, slots), -1, dtype=torch.int64)
    return {"tracks_box": torch.zeros(batch, slots, 7, dtype=dtype), "tracks_track_id": none,
            "tracks_score": torch.zeros(batch, slots, dtype=dtype),
            "tracks_valid": torch.zeros(batch, slots, dtype=torch.bool),
            "tracks_row": none.clone()}


def _output_tracks(out: TensorDict, slots: int) -> dict[str, torch.Tensor]:
    """The emitted tracks of a tracker step in output order (decreasing creation index), padded
    to ``slots`` (:data:`TRACK_KEYS`; ``tracks_row``: the data row of the track's last matched
    detection). ``tracks_box`` keeps its gradient."""
    emit = out["emit"]
    batch, k = emit.shape
    n_emit = int(emit.sum(1).max())
    if n_emit > slots:
        raise RuntimeError(f"{n_emit} tracks emitted in one frame, more than the {slots} output "
                           f"slots (EnvConfig.max_tracks)")
    key = torch.where(emit, out["order"], -1)
    if k < slots:
        key = torch.cat([key, key.new_full((batch, slots - k), -1)], 1)
    index = torch.sort(key, dim=1, descending=True, stable=True).indices[:, :slots]
    valid = key.gather(1, index) >= 0
    safe = index.clamp_max(k - 1)
    box = out["box"].gather(1, safe.unsqueeze(-1).expand(batch, slots, out["box"].shape[-1]))
    return {
        "tracks_box": torch.where(valid.unsqueeze(-1), box, 0.0),
        "tracks_track_id": torch.where(valid, out["track_id"].gather(1, safe), -1),
        "tracks_score": torch.where(valid, out["score"].gather(1, safe), 0.0),
        "tracks_valid": valid,
        "tracks_row": torch.where(valid, out["extra", "row"].gather(1, safe), -1),
    }


def _features(data: TrackData, frame: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``pos, pos_valid (B, C, D, 18)`` of the frames: precomputed ones where the data has them
    (:func:`env_data`), else computed."""
    if data.pos is not None:
        return _at(data.pos, frame), _at(data.pos_valid, frame)
    pos, valid = positional_feature(_at(data.boxes, frame), _at(data.pose, frame).unsqueeze(-2),
                                    _at(data.pose_valid, frame).unsqueeze(-1))
    return pos.to(data.boxes.dtype), valid


def observe(data: TrackData, state: TensorDict, *, config: EnvConfig) -> TensorDict:
    """The observation of each environment's current frame (without the step-made keys:
    :data:`TRACK_KEYS`, the detection rewards)."""
    frame = _frame_index(data, state)
    mask = _at(data.det_mask, frame) & (state["t"] < state["length"])[:, None, None]
    pos, pos_valid = _features(data, frame)
    batch, c, d = mask.shape
    obs = {
        "boxes": _at(data.boxes, frame),
        "score": _at(data.score, frame),
        "det_mask": mask,
        "cav": torch.arange(c).view(1, c, 1).expand(batch, c, d),
        "pos": pos,
        "pos_valid": pos_valid,
        "t": state["t"],
    }
    if config.use_bev and data.bev is not None:
        obs["bev"] = _at(data.bev, frame)
    if data.age is not None:
        obs["age"] = _at(data.age, frame)
    if data.receiver_pose is not None:
        obs["receiver_pose"] = data.receiver_pose.flatten(0, 1).index_select(0, frame)
    if config.track_actions:  # the live tracks the track action addresses
        obs.update(lifecycle.observe_tracks(state["tracker"], config,
                                            num_output_slots(data, config)))
    return TensorDict(obs, batch_size=[batch])


@single_threaded
def reset(data: TrackData, episodes: TensorDict, *, config: EnvConfig
          ) -> tuple[TensorDict, TensorDict]:
    """Start the episodes ``episodes`` (``seq``, ``start``, ``length``, batch ``[B]``).

    Returns ``(state, obs)``: ``state`` holds the episodes, ``t = 0`` and a fresh tracker under
    ``"tracker"``; ``obs`` is the first frame's observation (no tracks, zero detection rewards).
    """
    batch = episodes.batch_size[0]
    trk = tracker.init_state(batch, config.tracker_config())
    slots = trk["alive"].shape[1]
    # the carried data row of each track's last matched detection, present from the start so
    # that fresh and running states have the same keys (where_reset)
    trk["extra"] = TensorDict(row=torch.full((batch, slots), -1, dtype=torch.int64),
                              batch_size=[batch, slots])
    state = TensorDict(
        seq=episodes["seq"], start=episodes["start"], length=episodes["length"],
        t=torch.zeros(batch, dtype=torch.int64), tracker=trk, batch_size=[batch],
    )
    obs = observe(data, state, config=config)
    obs.update(_empty_tracks(batch, num_output_slots(data, config), data.boxes.dtype))
    if config.detection_reward is not None:
        obs["detection_reward"] = torch.zeros(obs["score"].shape, dtype=data.boxes.dtype)
        obs["detection_scored"] = torch.zeros(obs["score"].shape, dtype=torch.bool)
    if config.track_actions:
        obs.update(lifecycle.empty_track_reward(batch, num_output_slots(data, config),
                                                obs["score"]))
    return state, obs


@single_threaded
def partial_reset(data: TrackData, state: TensorDict | None, obs: TensorDict | None,
                  mask: torch.Tensor | None, episodes: TensorDict, *, config: EnvConfig
                  ) -> tuple[TensorDict, TensorDict]:
    """Restart the environments where ``mask (B,)`` bool with ``episodes`` (batch ``[B]``; the
    rows of the others are not used); the others keep their ``state`` and observation ``obs``
    (the last :func:`reset` / :func:`step` output). ``state`` None or ``mask`` None restarts
    all. The one partial reset of both shells."""
    fresh, fresh_obs = reset(data, episodes, config=config)
    if state is None or mask is None or bool(mask.all()):
        return fresh, fresh_obs
    return where_reset(mask, fresh, state), where_reset(mask, fresh_obs, obs)


def _detection_reward(out: TensorDict, term, paired):
    """``(reward (B, C, D), scored (B, C, D))``: each detection gets the term ``(B, K)`` of the
    track it updated (an error counts negatively), where that track is ``paired`` with ground
    truth; births and padding are not scored."""
    k = out["det_track"]
    safe = k.clamp_min(0).flatten(1)
    scored = (k >= 0) & ~out["det_born"] & paired.gather(1, safe).view_as(k)
    return torch.where(scored, term.gather(1, safe).view_as(k), 0.0), scored


def _residuals(action: torch.Tensor, mask: torch.Tensor, config: EnvConfig) -> torch.Tensor:
    """``s = action_scale * clamp(action, -1, 1)`` ``(B, C, D, 10)``, 0 at padded detections."""
    s = config.action_scale * action.clamp(-1.0, 1.0)
    return torch.where(mask.unsqueeze(-1), s, 0.0)


def _check_action(action: torch.Tensor, mask: torch.Tensor) -> None:
    expected = tuple(mask.shape) + (ACTION_DIM,)
    if tuple(action.shape) != expected:
        raise ValueError(f"action must have shape (B, C, D, {ACTION_DIM}) = {expected}, got "
                         f"{tuple(action.shape)}")


def _ego(data: TrackData, frame: torch.Tensor, config: EnvConfig):
    """``(B, 5)`` receiver motion into each environment's frame (``config.ego_motion`` and
    receiver poses), else None. A fresh tracker has no track to move at an episode's start."""
    if not config.ego_motion or data.receiver_motion is None:
        return None
    return _at(data.receiver_motion, frame).numpy()


def transition(data: TrackData, state: TensorDict, action, *, config: EnvConfig
               ) -> tuple[TensorDict, TensorDict]:
    """Track each environment's current frame with ``action (B, C, D, 10)`` (with
    ``track_actions`` a mapping of ``residuals`` and ``track``); returns ``(state, out)``: the
    advanced state (``t + 1`` where not done) and the tracker's step output with ``emit``
    cleared where done (environments already done track nothing; their track actions are
    ignored); with ``track_actions`` also ``track_order``, ``track_terminated`` ``(B, M)``
    (:func:`trackenv.lifecycle.track_action`)."""
    frame = _frame_index(data, state)
    active = state["t"] < state["length"]
    mask = _at(data.det_mask, frame) & active[:, None, None]
    action, track = lifecycle.split_action(action, config)
    _check_action(action, mask)
    s = _residuals(action, mask, config)
    track_action = seen = None
    if track is not None:
        track_action, seen = lifecycle.track_action(state["tracker"], track, config,
                                                    num_output_slots(data, config), active)
    trk, out = tracker.step(state["tracker"], _at(data.boxes, frame), _at(data.score, frame),
                            mask, config.tracker_config(), residuals=s,
                            extra={"row": _at(data.row, frame)},
                            age=None if data.age is None else _at(data.age, frame),
                            ego=_ego(data, frame, config), track_action=track_action)
    out["emit"] = out["emit"] & active.unsqueeze(-1)
    if seen is not None:
        out.update(seen)
    new_state = TensorDict(seq=state["seq"], start=state["start"], length=state["length"],
                           t=state["t"] + active.to(torch.int64), tracker=trk,
                           batch_size=state.batch_size)
    return new_state, out


def _reward(data: TrackData, state: TensorDict, out: TensorDict, *, config: EnvConfig
            ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """``reward (B, 1)`` of the frame ``out`` tracked (``state``: the state before it), and the
    per-detection rewards (``EnvConfig.detection_reward``) and per-track rewards
    (``EnvConfig.track_actions``; empty without)."""
    frame = _frame_index(data, state)
    active = state["t"] < state["length"]
    gt_mask = _at(data.gt_mask, frame) & active[:, None]
    gt_boxes = _at(data.gt_boxes, frame)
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
    reward = torch.where(active, -total / pairs.clamp_min(1).to(total.dtype), 0.0)
    return reward.unsqueeze(-1), per_detection


@single_threaded
def step(data: TrackData, state: TensorDict, action, *, config: EnvConfig
         ) -> tuple[TensorDict, TensorDict, torch.Tensor, torch.Tensor]:
    """Track the current frame with ``action (B, C, D, 10)`` (with ``track_actions``: a
    mapping of ``residuals`` and ``track``); returns ``(state, obs, reward,
    done)``: the advanced state, the next frame's observation (with this frame's output tracks
    and detection rewards), ``reward (B, 1)`` and ``done (B, 1)`` bool (the episode's last
    frame was tracked). Environments already done track nothing and get reward 0. Out of place
    throughout: transition, reward, observation, done."""
    new_state, out = transition(data, state, action, config=config)
    reward, per_detection = _reward(data, state, out, config=config)
    obs = observe(data, new_state, config=config)
    obs.update(_output_tracks(out, num_output_slots(data, config)))
    obs.update(per_detection)
    done = (new_state["t"] >= new_state["length"]).unsqueeze(-1)
    return new_state, obs, reward, done


Policy = Callable[[TensorDict], TensorDict]


def policy_residual_fn(data: TrackData, policy: Policy, config: EnvConfig):
    """A :func:`trackenv.sequence.run_batch` ``residual_fn`` acting as in :func:`step`: the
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
    """A :func:`trackenv.sequence.run_batch` ``action_fn`` acting as :func:`step` does with
    ``track_actions``: the env's observation of each sequence's frame (:func:`observe` with the
    runner's bank as the tracker state: the per-track keys included), then the policy's
    ``("action", "residuals")`` as residuals and ``("action", "track")`` as the tracker's
    ``track_action`` (:func:`trackenv.lifecycle.track_action`)."""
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
    10)`` (e.g. :func:`trackenv.policy.covariance_module`), with ``config.track_actions`` with
    ``("action", "residuals")`` and ``("action", "track") (B, M, 3)``
    (:func:`policy_action_fn`); None gives zero actions (constant covariance, the rule).
    ``sequences`` (indices, default all) run ``batch_size`` at a time (default: all as one
    batch) through the one sequence runner (:func:`trackenv.sequence.run_batch`); the results
    do not depend on the batching. Ids run on across the sequences in the given order,
    as AB3DMOT's global counter numbers them. Runs without gradients; the episode length is each
    sequence's (``config.window`` unused). Data not yet delivered over the config's V2V link
    is delivered first (:func:`trackenv.padded.with_link`). ``config`` None: ``EnvConfig()``.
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
