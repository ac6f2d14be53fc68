"""The env's observation (the table of :mod:`trackenv.envs.functional`'s docstring).

- :func:`observe`: what each environment sees of its current frame before acting: the
  detections, their positional features, ``t``, and with ``track_actions`` the live tracks of
  the bank (:func:`trackenv.envs.track_actions.observe_tracks`). A policy acts on it (the env's
  step and the whole-sequence runner, :mod:`trackenv.envs.rollout`, alike).
- :func:`reset_observation` / :func:`step_observation`: the full observation after a reset (no
  tracks, zero rewards) or a step (the frame's output tracks and rewards added).
- :func:`num_output_slots`: ``M``, the padded number of output (and observed) tracks.
"""

from __future__ import annotations

import torch

from trackenv.backend import backend_for
from trackenv.envs import track_actions as lifecycle
from trackenv.envs.emitted_tracks import empty_tracks, output_tracks
from trackenv.envs.env_config import EnvConfig
from trackenv.envs.features import positional_feature
from trackenv.envs.frame_data import at, backend, frame_index
from trackenv.envs.track_data import TrackData

__all__ = ["num_output_slots", "observe", "reset_observation", "step_observation"]


def num_output_slots(data: TrackData, config: EnvConfig) -> int:
    """``M``: ``config.max_tracks``, else ``max_age * C * D``, a bound on the tracks output in
    one frame (each has been updated or born from a distinct detection in the last ``max_age``
    frames; ValueError without ``max_tracks`` for an immortal tracker that outputs coasting
    tracks, which has no such bound)."""
    if config.max_tracks is not None:
        return config.max_tracks
    cfg = config.tracker_config()
    if cfg.immortal and cfg.coast_min_score is not None:  # its outputs per frame: no bound
        raise ValueError("EnvConfig.max_tracks is needed with an immortal tracker whose coasting"
                         " tracks are output (coast_min_score)")
    return config.tracker_config().max_age * data.num_cavs * data.max_detections


def _features(data: TrackData, frame):
    """``pos, pos_valid (B, C, D, 18)`` of the frames: precomputed ones where the data has them
    (:func:`trackenv.envs.track_data.env_data`), else computed."""
    if data.pos is not None:
        return at(data, "pos", frame), at(data, "pos_valid", frame)
    boxes, pose, valid = (torch.as_tensor(at(data, k, frame))
                          for k in ("boxes", "pose", "pose_valid"))
    pos, valid = positional_feature(boxes, pose.unsqueeze(-2), valid.unsqueeze(-1))
    xp = backend_for(frame)
    return xp.asarray(pos.to(data.boxes.dtype)), xp.asarray(valid)


def observe(data: TrackData, state, *, config: EnvConfig):
    """The observation of each environment's current frame (without the step-made keys:
    :data:`trackenv.envs.env_config.TRACK_KEYS`, the rewards), in the state's backend (a dict of
    numpy arrays, or a TensorDict)."""
    xp = backend(state)
    frame = frame_index(data, state)
    mask = at(data, "det_mask", frame) & (state["t"] < state["length"])[:, None, None]
    pos, pos_valid = _features(data, frame)
    batch, c, d = mask.shape
    cav = xp.tile_to(xp.arange(c)[:, None], (batch, c, d))
    obs = {"boxes": at(data, "boxes", frame), "score": at(data, "score", frame),
           "det_mask": mask, "cav": cav, "pos": pos, "pos_valid": pos_valid, "t": state["t"]}
    if config.use_bev and data.bev is not None:
        obs["bev"] = at(data, "bev", frame)
    if data.age is not None:
        obs["age"] = at(data, "age", frame)
    if data.receiver_pose is not None:
        obs["receiver_pose"] = at(data, "receiver_pose", frame)
    if config.track_actions:  # the live tracks the track action addresses
        obs.update(lifecycle.observe_tracks(state["tracker"], config,
                                            num_output_slots(data, config), xp))
    return xp.batched(obs, batch)


def reset_observation(data: TrackData, state, *, config: EnvConfig):
    """The observation of a fresh state: :func:`observe`, no output tracks, zero detection and
    track rewards (where the config has them)."""
    xp = backend(state)
    batch, slots = len(state["seq"]), num_output_slots(data, config)
    obs = observe(data, state, config=config)
    fdt = obs["score"].dtype
    obs.update(empty_tracks(xp, batch, slots, fdt))
    if config.detection_reward is not None:
        obs["detection_reward"] = xp.zeros(obs["score"].shape, fdt)
        obs["detection_scored"] = xp.zeros(obs["score"].shape, xp.bool_)
    if config.track_actions:
        obs.update(lifecycle.empty_track_reward(batch, slots, obs["score"]))
    return obs


def step_observation(data: TrackData, state, out, rewards: dict, *, config: EnvConfig):
    """The observation after a step: :func:`observe` of the advanced ``state``, the output
    tracks of the tracker's step ``out`` (:func:`trackenv.envs.emitted_tracks.output_tracks`)
    and the per-detection / per-track ``rewards`` (:func:`trackenv.envs.reward.reward`)."""
    obs = observe(data, state, config=config)
    obs.update(output_tracks(out, num_output_slots(data, config)))
    obs.update(rewards)
    return obs
