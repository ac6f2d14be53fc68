"""The multi-agent env of the sending decision, functional and batched (numpy): every CAV but
the receiver is an agent that chooses, per frame, which of its detections to send.

``B`` environments run side by side; ``A = C - 1`` agents (CAVs ``1 .. C-1``; CAV 0 is the
receiver), ``D`` padded detections per CAV and frame, ``M`` output-track slots. One step is one
frame ``t`` of each environment's episode:

1. Each agent asks to send some of its detections captured at ``t`` (``send (B, A, D)`` bool;
   padding ignored). Over a byte budget (:class:`trackenv.envs.sending.SendConfig`) the env
   sends the highest-scored of those asked for, as many as fit, and counts the rest as
   ``dropped`` in the info (:func:`trackenv.envs.sending.enforce_budget`).
2. The decision travels with the message: the V2V link's loss and latency
   (:mod:`trackenv.data.v2v_link`, the config's link or the given ones) apply to what was sent,
   so a detection captured at ``t`` and delayed ``k`` frames reaches the receiver at ``t + k``
   if it was sent at ``t``. What arrives at frame ``t`` (and the receiver's own detections) is
   fused by the env's tracker step (:func:`trackenv.envs.transition.transition` with ``keep=``:
   ages, ego motion and the tracker as in the single-agent env).
3. The receiver feeds back its output tracks and its own detections of each frame; agent ``a``
   gets those of frame ``t - 1 - lag_a``, ``lag_a`` the fixed latency of its link in frames
   (``ceil(latency_ms / period)``; the feedback is neither lost nor jittered nor priced).

Observation of the agents (batch ``[B]``, the data's float dtype unless noted):

| key | shape | meaning |
|---|---|---|
| ``boxes`` | ``(B, A, D, 7)`` | the agent's detections at capture (receiver's frame) |
| ``score`` | ``(B, A, D)`` | their scores |
| ``det_mask`` | ``(B, A, D)`` bool | real detections |
| ``receiver_gap`` | ``(B, A, D)`` | BEV distance (m) to the nearest fed-back receiver detection |
| ``track_gap`` | ``(B, A, D)`` | BEV distance (m) to the nearest fed-back output track |
| ``tracks_box`` | ``(B, A, M, 7)`` | the fed-back output tracks (output order) |
| ``tracks_valid`` | ``(B, A, M)`` bool | their slots |
| ``t`` | ``(B, A)`` int64 | the frame of the episode |

The gaps are capped at ``SendConfig.gap_cap`` (also their value where nothing was fed back).

Reward ``(B,)``, the same for every agent (shared): the receiver's tracking reward of the frame
(``SendConfig.reward``: the env's ``error`` reward, :func:`trackenv.envs.reward.reward`, or
``count``, its output boxes matched to ground truth minus the unmatched ones under the strict
protocol's matching, over the frame's ground-truth boxes) minus ``byte_price`` times the bytes
all agents sent. The info has per agent (``(B, A)``): ``bytes`` sent, ``requested``, ``sent``,
``dropped`` (by the budget) boxes, ``agent_reward`` (the tracking reward minus the price of its
own bytes), and per environment ``tracking_reward``, ``team_reward`` ``(B,)``. Episodes end by
truncation as in the single-agent env (:mod:`trackenv.envs.functional`). "Send all" at zero
price tracks exactly what ``trackenv track`` tracks; "send none", the receiver alone.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from trackenv import geometry
from trackenv.data.v2v_link import message_delays
from trackenv.envs.emitted_tracks import empty_tracks, output_tracks
from trackenv.envs.env_config import EnvConfig
from trackenv.envs.frame_data import at, frame_index
from trackenv.envs.observation import num_output_slots
from trackenv.envs.reward import reward as tracking_error_reward
from trackenv.envs.sending import BOX_BYTES, SendConfig, enforce_budget
from trackenv.envs.track_actions import _frame_credit
from trackenv.envs.track_data import TrackData, delivered
from trackenv.envs.transition import initial_state, transition

__all__ = ["SendData", "send_data", "initial_send_state", "observe_agents", "send_transition",
           "send_step", "AGENT_KEYS", "INFO_AGENT_KEYS", "INFO_ENV_KEYS"]

AGENT_KEYS = ("boxes", "score", "det_mask", "receiver_gap", "track_gap", "tracks_box",
              "tracks_valid", "t")
INFO_AGENT_KEYS = ("bytes", "requested", "sent", "dropped", "agent_reward")
INFO_ENV_KEYS = ("tracking_reward", "team_reward")


@dataclass(frozen=True)
class SendData:
    """The data of the multi-agent env: what the agents capture and what reaches the receiver."""

    captured: TrackData
    """``(N, T, C, D)``: every CAV's detections at capture (perfect link; what an agent sees)"""
    delivered: TrackData
    """``(N, T, C, D')``: the same as the link delivers them, if sent (arrival frames, ages)"""
    capture: np.ndarray
    """``(N, T, C, D')`` int64: each delivered detection's capture slot ``t c d`` as the flat
    index ``(t * C + c) * D + d`` into ``captured``'s frames of its sequence (-1: padding)"""
    lags: np.ndarray
    """``(A,)`` int64: frames the receiver's feedback to each agent takes past the next frame"""

    @property
    def num_agents(self) -> int:
        return self.captured.num_cavs - 1


def _capture_index(captured: TrackData, new: TrackData, origin) -> np.ndarray:
    """:attr:`SendData.capture` of the delivered ``new`` (``origin``: per sequence the captured
    row of each delivered row, :func:`trackenv.envs.track_data.delivered`)."""
    n, t, c, d = captured.det_mask.shape
    out = np.full(tuple(new.det_mask.shape), -1, dtype=np.int64)
    flat = np.arange(t * c * d).reshape(t, c, d)
    for i in range(n):
        row, valid = captured.row[i].numpy(), captured.det_mask[i].numpy()
        slot_of_row = np.full(int(row.max(initial=-1)) + 1, -1, dtype=np.int64)
        slot_of_row[row[valid]] = flat[valid]
        new_row = new.row[i].numpy()
        keep = new_row >= 0
        out[i][keep] = slot_of_row[np.asarray(origin[i])[new_row[keep]]]
    return out


def send_data(data: TrackData, config: EnvConfig, *, links=None, link_seed: int | None = None,
              motions=None) -> SendData:
    """The multi-agent env's data of ``data`` (undelivered, as loaded): captured in the config's
    float dtype, padded to ``config.max_detections``; delivered over ``links`` (one
    :class:`~trackenv.data.v2v_link.LinkConfig` per agent; default the config's link, seed
    ``config.link_seed``), ``motions`` (optional ``(T, 5)`` per sequence) moving delayed boxes
    into the receiver's frame at arrival (:func:`trackenv.envs.track_data.delivered`)."""
    if data.age is not None:
        raise ValueError("send_data takes the data as captured (not delivered over a link)")
    if data.num_cavs < 2:
        raise ValueError("the multi-agent env needs at least two CAVs (the receiver and one"
                         " agent)")
    links = tuple(links) if links is not None else (config.link(),) * (data.num_cavs - 1)
    seed = config.link_seed if link_seed is None else link_seed
    captured = data.to(config.torch_dtype)
    if config.max_detections is not None:
        captured = captured.padded(config.max_detections)
    if all(link.perfect for link in links) and motions is None:
        new, origin = captured, [np.arange(sum(len(t) for t in tabs)) for tabs in data.tables]
    else:
        new, origin = delivered(captured, links, seed, motions=motions)
    fixed = [dataclasses.replace(link, jitter_ms=0.0) for link in links]
    lags = np.array([int(message_delays(link, 1, np.random.default_rng(0))[0])
                     for link in fixed], dtype=np.int64)
    return SendData(captured=captured, delivered=new,
                    capture=_capture_index(captured, new, origin), lags=lags)


def initial_send_state(sd: SendData, episodes, *, config: EnvConfig) -> dict:
    """A fresh state for ``episodes`` (``seq``, ``start``, ``length`` ``(B,)`` numpy): the env's
    (``"env"``, :func:`trackenv.envs.transition.initial_state`), no decision yet (``"sent"
    (B, T * C * D)`` bool by capture slot) and no feedback (``"tracks_box" (B, H, M, 7)``,
    ``"tracks_valid" (B, H, M)``: the output tracks of the last ``H = max(lags) + 1`` frames,
    the newest first)."""
    env = initial_state(sd.delivered, episodes, config=config)
    batch = len(env["t"])
    _, t, c, d = sd.captured.det_mask.shape
    slots, history = num_output_slots(sd.delivered, config), int(sd.lags.max(initial=0)) + 1
    tracks = empty_tracks(np, batch * history, slots, sd.captured.boxes.numpy().dtype)
    return {"env": env, "sent": np.zeros((batch, t * c * d), dtype=bool),
            "tracks_box": tracks["tracks_box"].reshape(batch, history, slots, 7),
            "tracks_valid": tracks["tracks_valid"].reshape(batch, history, slots)}


def _gap(boxes, mask, other, other_mask, cap: float) -> np.ndarray:
    """``(B, A, D)``: BEV distance of each of ``boxes (B, A, D, 7)`` to the nearest of ``other
    (B, A, K, 7)`` where ``other_mask``, at most ``cap`` (``cap`` at padding)."""
    k = int(other_mask.sum(-1).max(initial=0))
    if k == 0:
        return np.full(mask.shape, cap, dtype=boxes.dtype)
    order = np.argsort(~other_mask, axis=-1, kind="stable")[..., :k]  # the real ones first
    near = np.take_along_axis(other, order[..., None], -2)
    real = np.take_along_axis(other_mask, order, -1)
    dist = geometry.center_distance_bev(boxes[..., :, None, :], near[..., None, :, :])
    dist = np.where(real[..., None, :], dist, np.inf).min(-1)
    return np.where(mask, np.minimum(dist, cap), cap).astype(boxes.dtype)


def observe_agents(sd: SendData, state: dict, *, send_config: SendConfig) -> dict:
    """The agents' observation of each environment's current frame (module docstring)."""
    env = state["env"]
    frame = frame_index(sd.captured, env)
    active = env["t"] < env["length"]
    boxes, score = at(sd.captured, "boxes", frame), at(sd.captured, "score", frame)
    mask = at(sd.captured, "det_mask", frame) & active[:, None, None]
    own, own_score, own_mask = boxes[:, 1:], score[:, 1:], mask[:, 1:]
    batch, agents = own_mask.shape[:2]
    # the receiver's feedback: its frame t - 1 - lag (none before the episode's start)
    back = np.minimum(env["t"], env["length"] - 1)[:, None] - 1 - sd.lags  # (B, A)
    fed = frame[:, None] - np.minimum(env["t"], env["length"] - 1)[:, None] + back.clip(0)
    rx = at(sd.captured, "boxes", fed.reshape(-1))[:, 0].reshape(batch, agents, -1, 7)
    rx_mask = at(sd.captured, "det_mask", fed.reshape(-1))[:, 0].reshape(batch, agents, -1)
    rx_mask = rx_mask & (back >= 0)[..., None]
    tracks_box = state["tracks_box"][:, sd.lags]  # (B, A, M, 7)
    tracks_valid = state["tracks_valid"][:, sd.lags]
    cap = send_config.gap_cap
    return {"boxes": own, "score": own_score, "det_mask": own_mask,
            "receiver_gap": _gap(own, own_mask, rx, rx_mask, cap),
            "track_gap": _gap(own, own_mask, tracks_box, tracks_valid, cap),
            "tracks_box": tracks_box, "tracks_valid": tracks_valid,
            "t": np.repeat(env["t"][:, None], agents, 1)}


def _keep(sd: SendData, frame: np.ndarray, sent: np.ndarray) -> np.ndarray:
    """``(B, C, D')`` bool: which delivered detections of the frames were sent at capture."""
    cap = at_capture(sd, frame)
    got = np.take_along_axis(sent, cap.clip(0).reshape(len(cap), -1), 1).reshape(cap.shape)
    return got & (cap >= 0)


def at_capture(sd: SendData, frame: np.ndarray) -> np.ndarray:
    """:attr:`SendData.capture` at the flat frame indices ``frame (B,)`` -> ``(B, C, D')``."""
    return sd.capture.reshape((-1,) + sd.capture.shape[2:])[frame]


def send_transition(sd: SendData, state: dict, send, *, config: EnvConfig,
                    send_config: SendConfig) -> tuple[dict, dict, dict]:
    """Steps 1-2 of the module docstring: returns ``(state, out, counts)``, the advanced state
    (its feedback not yet pushed: :func:`push_feedback`), the tracker's step output and the
    boxes ``requested``, ``sent`` and ``dropped`` per agent ``(B, A)`` int64."""
    env = state["env"]
    frame = frame_index(sd.captured, env)
    active = env["t"] < env["length"]
    mask = at(sd.captured, "det_mask", frame)[:, 1:] & active[:, None, None]
    send = np.asarray(send)
    if send.shape != mask.shape:
        raise ValueError(f"send must have shape (B, A, D) = {mask.shape}, got {send.shape}")
    request = send.astype(bool) & mask
    sent = enforce_budget(request, at(sd.captured, "score", frame)[:, 1:],
                          send_config.max_boxes)
    _, t_max, c, d = sd.captured.det_mask.shape
    decided = state["sent"].copy()  # this frame's slots: the receiver's own always "sent"
    start = ((env["start"] + np.minimum(env["t"], env["length"] - 1)) * c * d)[:, None]
    here = np.concatenate([active[:, None, None] & np.ones((len(active), 1, d), bool), sent], 1)
    np.put_along_axis(decided, start + np.arange(c * d), here.reshape(len(active), -1), 1)
    new_env, out = transition(sd.delivered, env, None, config=config,
                              keep=_keep(sd, frame_index(sd.delivered, env), decided))
    counts = {"requested": request.sum(-1), "sent": sent.sum(-1),
              "dropped": (request & ~sent).sum(-1)}
    return {**state, "env": new_env, "sent": decided}, out, counts


def push_feedback(sd: SendData, state: dict, out: dict, config: EnvConfig) -> dict:
    """``state`` with the frame's output tracks ``out`` as the newest feedback."""
    tracks = output_tracks(out, num_output_slots(sd.delivered, config))
    box = np.concatenate([tracks["tracks_box"][:, None], state["tracks_box"][:, :-1]], 1)
    valid = np.concatenate([tracks["tracks_valid"][:, None], state["tracks_valid"][:, :-1]], 1)
    return {**state, "tracks_box": box, "tracks_valid": valid}


def _count_reward(sd: SendData, env: dict, out: dict) -> np.ndarray:
    """``(B,)``: ``(matched - unmatched) / max(G, 1)`` of the frame's output boxes against its
    ``G`` ground-truth boxes (a frame's MOTA without identity switches)."""
    frame = frame_index(sd.delivered, env)
    gt_boxes = at(sd.delivered, "gt_boxes", frame).astype(np.float64)
    gt_mask = at(sd.delivered, "gt_mask", frame)
    _, true = _frame_credit(out, gt_boxes, gt_mask)
    count = np.where(out["emit"], np.where(true, 1.0, -1.0), 0.0).sum(-1)
    count = count / np.maximum(gt_mask.sum(-1), 1)
    return np.where(env["t"] < env["length"], count, 0.0)


def send_step(sd: SendData, state: dict, send, *, config: EnvConfig, send_config: SendConfig
              ) -> tuple[dict, dict, np.ndarray, np.ndarray, dict]:
    """One frame of every environment (module docstring): returns ``(state, obs, reward (B,),
    done (B,) bool, info)``; environments already done track nothing and get reward 0."""
    env = state["env"]
    new, out, counts = send_transition(sd, state, send, config=config, send_config=send_config)
    if send_config.reward == "error":
        tracking = tracking_error_reward(sd.delivered, env, out, config=config)[0][:, 0]
    else:
        tracking = _count_reward(sd, env, out)
    new = push_feedback(sd, new, out, config)
    sent_bytes = counts["sent"] * BOX_BYTES
    price = send_config.byte_price
    team = tracking - price * sent_bytes.sum(-1)  # r = r_track - price * bytes
    info = {**counts, "bytes": sent_bytes, "agent_reward": tracking[:, None] - price * sent_bytes,
            "tracking_reward": tracking, "team_reward": team}
    done = new["env"]["t"] >= new["env"]["length"]
    return new, observe_agents(sd, new, send_config=send_config), team, done, info
