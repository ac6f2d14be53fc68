"""Whole sequences through the env's frame step: the one frame loop of every tracking run
(``trackenv track``, its Ray workers, :func:`rollout_tracks`, ``evaluate_policy``, the
learners' held-out evaluation).

:func:`run_batch` runs a batch of sequences as whole-sequence episodes of the env: a fresh
numpy state (:func:`trackenv.envs.transition.initial_state`), then for every frame the env's own
:func:`~trackenv.envs.transition.transition`, with

- the action ``policy`` takes on the env's observation of that state
  (:func:`trackenv.envs.observation.observe`, as a TensorDict; :func:`policy_action`), or, for
  a policy whose action at a detection depends on that detection's observation only (its
  ``planned_actions``: trackenv's covariance networks), the same actions of every frame computed
  at once before the loop (:mod:`trackenv.policy.frame_batches`: no per-frame TensorDict, large
  matrix products),
- or the residuals of a ``residual_fn`` (tracker units, e.g. a synthetic scenario's true ones),
- or neither: the rule (no observation is made, no TensorDict, no torch op).

Inference only, at tracker speed: the loop runs under :func:`torch.inference_mode` with one
torch thread (:func:`~trackenv.envs.env_config.single_threaded`, restored after: a policy's
tensors are tiny, and torch's thread pool slows them down, the more the busier the machine),
and the tracker gets each frame padded to that frame's own detections (:func:`frame_widths`),
and the track bank cut back to fewer slots once a crowd of tracks has died
(:meth:`~trackenv.tracker.TrackBank.shrunk`), so the cost of a frame follows its own size, not
the largest frame's. A policy observes the
env's observation at the data's width (the shapes of ``evaluate_policy``'s and the env's
spaces), its action cut to the frame's width (the rest is padding, which the tracker ignores);
a policy with a true ``any_width`` (trackenv's checkpoints,
:attr:`trackenv.policy.actors.Actor.any_width`: each detection and track on its own) observes
each frame at its own width too. The files depend on none of this
(tests/test_rollout_speed.py).

No reward is computed (the runner has no labels). The rows each frame emits become one
:class:`TrackTable` per sequence (:mod:`trackenv.envs.track_tables`). A batch of ``B``
sequences gives exactly the results of ``B`` runs of one sequence (environments never interact);
ids run on across the sequences of a run (sequence ``i`` starts after the ids the earlier ones
used, as AB3DMOT's global counter). :func:`rollout_tracks` is the env's whole-sequence rollout
(an :class:`EnvConfig` with its V2V link, batches of sequences) through it.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

import numpy as np
import torch

from trackenv import tracker
from trackenv.backend import to_numpy, to_torch
from trackenv.data.v2v4real import TrackTable
from trackenv.envs.env_config import ACTION_DIM, EnvConfig, single_threaded
from trackenv.envs.frame_data import at, frame_index
from trackenv.envs.observation import num_output_slots, observe
from trackenv.envs.track_actions import TRACK_ACTION_DIM, TRACK_OBS_KEYS
from trackenv.envs.track_data import TrackData, with_link
from trackenv.envs.track_tables import TYPE_NAMES, emitted_rows, id_offsets, sequence_tables
from trackenv.envs.transition import initial_state, transition

if TYPE_CHECKING:
    from tensordict import TensorDictBase

__all__ = ["Policy", "run_batch", "rollout_tracks", "existence_rows", "covariance_rows",
           "frame_widths", "WIDTH_STEP"]

Policy = Callable[["TensorDictBase"], "TensorDictBase"]
ResidualFn = Callable[[dict], "torch.Tensor | np.ndarray"]


def policy_action(policy: Policy, data: TrackData, state: dict, config: EnvConfig):
    """The env action ``policy`` takes at each environment's current frame of the numpy
    ``state``: it sees :func:`~trackenv.envs.observation.observe` of the state as a TensorDict
    (sharing its memory); its ``"action"`` comes back as numpy (with ``track_actions`` a dict of
    its ``residuals`` and ``track``), as :func:`~trackenv.envs.transition.transition` takes it.
    With ``track_actions``, a policy that acts on each track on its own (``any_width``) observes
    the frame's live tracks only (:func:`track_width` slots), its ``track`` padded back to the
    observation's ``M``."""
    obs = observe(data, state, config=config)
    if not (config.track_actions and getattr(policy, "any_width", False)):
        return _act(policy, obs, len(state["t"]))
    slots = obs["track_mask"].shape[1]  # each track on its own: the live ones observed
    width = track_width(int(obs["track_mask"].sum(1).max(initial=0)), slots)
    obs = {k: np.ascontiguousarray(v[:, :width]) if k in TRACK_OBS_KEYS else v
           for k, v in obs.items()}
    action = _act(policy, obs, len(state["t"]))
    track = action.get("track") if hasattr(action, "keys") else None
    if track is None or width == slots:
        return action  # (transition names what is missing)
    if track.shape[1:] != (width, TRACK_ACTION_DIM):
        raise ValueError(f"action['track'] must have shape (B, M, {TRACK_ACTION_DIM}) with M = "
                         f"{width} (the observation's), got {tuple(track.shape)}")
    full = np.zeros((len(track), slots, TRACK_ACTION_DIM), track.dtype)
    full[:, :width] = track  # the slots past the observed: padding
    return {**action, "track": full}


def _act(policy: Policy, obs: dict, batch: int):
    """``policy``'s action on the numpy observation ``obs`` as numpy (its ``frame_action``
    where it has one, else through a TensorDict sharing the arrays' memory)."""
    from tensordict import TensorDict  # here: it imports torch._dynamo, runs without a policy skip

    frame_action = getattr(policy, "frame_action", None)
    if frame_action is not None:
        return frame_action(obs)
    with torch.inference_mode(False):  # ordinary tensors: an actor's writes into them show
        td = TensorDict({k: to_torch(v) for k, v in obs.items()}, batch_size=[batch])
    action = policy(td)["action"]
    if hasattr(action, "keys"):  # residuals and track
        return {k: to_numpy(v) for k, v in action.items()}
    return to_numpy(action)


def track_width(live: int, slots: int) -> int:
    """The observed track slots of a frame whose environments hold at most ``live`` tracks, of
    ``slots`` (``M``): at least ``live + WIDTH_STEP``, ``slots`` modulo :data:`WIDTH_STEP` (at
    most ``slots``): each track's row keeps its place modulo 16 in every matrix product of a
    per-track network (the same bits as at ``M``: :mod:`trackenv.policy.frame_batches`), and
    the last elements of each array, where an elementwise op's SIMD loop ends, stay padding."""
    width = live + WIDTH_STEP
    return min(width + (slots - width) % WIDTH_STEP, slots)


def _given_residuals(residual_fn: ResidualFn, data: TrackData, state: dict) -> np.ndarray:
    """``residual_fn``'s residuals ``(B, C, D, 10)`` of the current frame as numpy; it sees the
    frame's ``boxes``, ``score``, ``mask``, ``row`` ``(B, C, D, ...)`` (``row``: the data row of
    each entry, -1 padding), ``seq`` and ``t`` ``(B,)`` as torch tensors."""
    frame = frame_index(data, state)
    mask = at(data, "det_mask", frame) & (state["t"] < state["length"])[:, None, None]
    inputs = {"boxes": at(data, "boxes", frame), "score": at(data, "score", frame),
              "mask": mask, "row": at(data, "row", frame), "seq": state["seq"], "t": state["t"]}
    return to_numpy(residual_fn({k: to_torch(v) for k, v in inputs.items()}))


WIDTH_STEP = 16  # the tracker's per-frame detection widths are multiples of this (few shapes)


def frame_widths(data: TrackData, sequences: np.ndarray) -> np.ndarray:
    """``(T,)`` the detection slots frame ``t`` of ``sequences`` needs: one past the last real
    detection of any of them and any CAV, rounded up to a multiple of :data:`WIDTH_STEP` (at
    least one step, at most the data's ``D``)."""
    mask = data.det_mask[torch.as_tensor(sequences)]  # (B, T, C, D)
    d = mask.shape[-1]
    used = mask.any(2).any(0)  # (T, D)
    last = torch.where(used.any(-1), d - used.flip(-1).to(torch.uint8).argmax(-1), 0).numpy()
    step = min(WIDTH_STEP, d)
    return np.minimum(np.maximum(-(-last // step) * step, step), d)


def _planned(policy, data: TrackData, sequences: np.ndarray, widths: np.ndarray):
    """The actions of every frame of ``sequences`` at its width ``widths[t]``, computed at once
    where ``policy`` can give them before the frame loop (its ``planned_actions``: trackenv's
    covariance networks, :mod:`trackenv.policy.frame_batches`) and ``data`` carries its
    positional features (None where it cannot: frame by frame)."""
    plan = getattr(policy, "planned_actions", None)
    if plan is None or data.pos is None:
        return None
    return plan(data, sequences, widths)


def _cut(action, observed: int, width: int):
    """An env action (an array ``(B, C, D, 10)`` or a mapping with ``residuals``) for the
    ``observed`` detection slots, cut to the first ``width`` (a ValueError names another
    ``D``)."""
    if action is None:
        return None
    residuals = action["residuals"] if hasattr(action, "keys") else action
    if tuple(residuals.shape[2:]) != (observed, ACTION_DIM):
        raise ValueError(f"action must have shape (B, C, D, {ACTION_DIM}) with D = {observed} "
                         f"(the observation's), got {tuple(residuals.shape)}")
    if hasattr(action, "keys"):
        return {**action, "residuals": residuals[:, :, :width]}
    return residuals[:, :, :width]


@single_threaded
def run_batch(data: TrackData, config: tracker.TrackerConfig | EnvConfig, *, sequences=None,
              policy: Policy | None = None, residual_fn: ResidualFn | None = None,
              id_offset: int = 0, progress: Callable[[int], None] | None = None,
              collect: Callable[[tracker.TrackBank, dict], np.ndarray] | None = None,
              ego: np.ndarray | None = None, type_names=TYPE_NAMES):
    """Track ``sequences`` of ``data`` (indices, default all) as one batch of whole-sequence
    episodes (inference, no gradients; module docstring); returns ``(tables, ids_used)`` (one
    :class:`TrackTable` per sequence, in the given order), and with ``collect`` also one array
    ``(N, ...)`` per table: ``collect(bank, out) (B, K, ...)`` after each frame (the
    :class:`~trackenv.tracker.TrackBank` after the step and its output,
    :func:`trackenv.tracker.step_frame`) at each output row's slot; e.g. :func:`existence_rows`
    or :func:`covariance_rows`.

    ``config``: an :class:`EnvConfig` (the env's tracker, actions and ego motion), or a
    :class:`~trackenv.tracker.TrackerConfig` (``EnvConfig(tracker=config)``). ``policy``
    (optional): an observation TensorDict -> TensorDict with ``"action"`` (the env's policy,
    :func:`policy_action`; ``data`` then as the env observes it,
    :func:`trackenv.envs.track_data.env_data`); ``residual_fn`` (or): residuals in tracker units
    from the frame's data (:func:`_given_residuals`). Sequence ``b``'s ids start at
    ``first_id + id_offset +`` the ids of sequences ``0..b-1`` (at ``first_id`` with
    ``sequence_ids``). ``progress(n)`` is called after each frame with the number of sequence
    frames it processed. ``ego (N, T, 5)`` (optional, aligned with ``data``): the receiver's
    motion per frame (:mod:`trackenv.geometry.ego_motion`), used instead of the data's.
    ``type_names``: the class table the tables' ``type`` is written with (``{id: name}``; an id
    outside it is written as its number).
    """
    env = config if isinstance(config, EnvConfig) else EnvConfig(tracker=config)
    if policy is not None and residual_fn is not None:
        raise ValueError("run_batch takes a policy or a residual_fn, not both")
    if ego is not None:
        data = dataclasses.replace(data, receiver_motion=torch.as_tensor(np.asarray(ego)))
        env = dataclasses.replace(env, ego_motion=True)
    seqs = np.arange(data.num_sequences) if sequences is None else np.asarray(sequences,
                                                                              dtype=np.int64)
    lengths = data.length.numpy()[seqs]
    state = initial_state(data, {"seq": seqs, "start": np.zeros_like(seqs), "length": lengths},
                          config=env)
    frames = int(lengths.max())
    running = (np.arange(frames)[:, None] < lengths).sum(1)  # sequences in each frame
    if env.max_tracks is None and policy is not None:  # the observed track slots of the data,
        env = dataclasses.replace(env, max_tracks=num_output_slots(data, env))  # any frame width
    widths, cut_data = frame_widths(data, seqs), {}
    any_width = bool(getattr(policy, "any_width", False))
    planned = _planned(policy, data, seqs, widths[:frames])
    chunks = []
    with torch.inference_mode():
        for t in range(frames):
            w = int(widths[t])
            if w not in cut_data:
                cut_data[w] = data.narrowed(w)
            if planned is not None:  # computed before the loop, each frame at its width
                action = planned.frame(t)
            else:
                action = None if policy is None else policy_action(
                    policy, cut_data[w] if any_width else data, state, env)
            residuals = None if residual_fn is None else _given_residuals(residual_fn, data,
                                                                          state)
            observed = w if any_width or planned is not None else data.max_detections
            state, out = transition(cut_data[w], state, _cut(action, observed, w), config=env,
                                    residuals=None if residuals is None else residuals[:, :, :w])
            rows = emitted_rows(t, out, state["tracker"], collect)
            if rows is not None:
                chunks.append(rows)
            state["tracker"] = state["tracker"].shrunk(env.tracker_config())  # after a crowd
            if progress is not None:
                progress(int(running[t]))
    offsets, created = id_offsets(state["tracker"], env.tracker_config(), id_offset)
    tables, phis = sequence_tables(data, seqs, chunks, offsets, type_names)
    if collect is not None:
        return tables, created, phis
    return tables, created


def existence_rows(bank: tracker.TrackBank, out: dict,
                   config: tracker.TrackerConfig | None = None) -> np.ndarray:
    """``collect`` of :func:`run_batch`: :func:`trackenv.tracker.existence_features` ``(B, K,
    F)`` of the tracks alive in the frame (the confidence through ``config``'s
    ``existence_score_map``, e.g. ``functools.partial(existence_rows, config=cfg)``; None: as
    it is)."""
    if config is None:
        return tracker.existence_features(bank.slot_arrays(), out["alive"])
    return tracker.existence_features(bank.slot_arrays(), out["alive"],
                                      config.existence_score_map(), config.motion_model)


def covariance_rows(bank: tracker.TrackBank, out: dict) -> np.ndarray:
    """``collect`` of :func:`run_batch`: the ground-plane ``(x, z)`` block ``(B, K, 2, 2)`` of
    each track's covariance (posterior if updated in the frame, prior if coasting)."""
    xz = [0, 2]
    return bank.covariance()[:, :, xz][:, :, :, xz]


def rollout_tracks(data: TrackData, *, config: EnvConfig | None = None,
                   policy: Policy | None = None, sequences: Sequence[int] | None = None,
                   batch_size: int | None = None) -> dict[str, TrackTable]:
    """Track whole sequences with the env's tracker and actions; returns ``{name: TrackTable}``.

    ``policy`` maps an observation TensorDict (:func:`trackenv.envs.observation.observe`) to one
    with ``"action" (B, C, D, 10)`` (e.g.
    :func:`trackenv.policy.covariance_network.covariance_module`), with ``config.track_actions``
    with ``("action", "residuals")`` and ``("action", "track") (B, M, 3)``; None gives no
    actions (constant covariance, the rule). ``sequences`` (indices, default all) run
    ``batch_size`` at a time (default: all as one batch) through :func:`run_batch`; the results
    do not depend on the batching. Ids run on across the sequences in the given order, as
    AB3DMOT's global counter numbers them. Runs without gradients, with one torch thread
    (:func:`run_batch`); the episode length is each
    sequence's (``config.window`` unused). Data not yet delivered over the config's V2V link is
    delivered first (:func:`trackenv.envs.track_data.with_link`). ``config`` None:
    ``EnvConfig()``.
    """
    config = EnvConfig() if config is None else config
    order = list(range(data.num_sequences)) if sequences is None else list(sequences)
    size = len(order) if batch_size is None else batch_size
    if size < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")
    if data.age is None and not config.link().perfect:  # the env's link, as env_data gives it
        data = with_link(data, (config.link(),) * (data.num_cavs - 1), config.link_seed)
    tables: dict[str, TrackTable] = {}
    ids_used = 0
    for lo in range(0, len(order), size):
        group = order[lo:lo + size]
        results, used = run_batch(data, config, sequences=group, policy=policy,
                                  id_offset=ids_used)
        ids_used += used
        tables.update({data.entries[i].name: tab for i, tab in zip(group, results, strict=True)})
    return tables
