"""The batched track bank of AB3DMOT / DMSTrack and its frame step, in torch.

One call of :func:`step` processes one frame of ``B`` independent environments (sequences) with
``C`` CAVs each (CAV 0 is the receiver; ``C = 1`` is single-sensor AB3DMOT) exactly as
``docs/tracker-spec.md`` describes: ``frame_count += 1``; predict every track; for CAV
``0 .. C-1`` in order: associate its detections with the tracks as they stand (including
tracks born from an earlier CAV of this frame), update the matched tracks, create one track per
unmatched detection; then the output rule; then deaths.

State: a :class:`~tensordict.TensorDict` with batch size ``[B]`` of padded tensors over ``K``
track slots (``K`` grows when needed, see :class:`TrackerConfig`):

| key | shape | meaning |
|---|---|---|
| ``x`` | ``(B, K, 10)`` | state ``(x, y, z, ry, l, w, h, vx, vy, vz)`` |
| ``P`` | ``(B, K, 10, 10)`` | covariance |
| ``alive`` | ``(B, K)`` bool | slot holds a track |
| ``track_id`` | ``(B, K)`` int64 | id (``first_id`` + creation index); -1 in empty slots |
| ``order`` | ``(B, K)`` int64 | creation index within the environment; -1 in empty slots |
| ``hits``, ``age``, ``since_update`` | ``(B, K)`` int64 | AB3DMOT's counters |
| ``score`` | ``(B, K)`` | score of the last matched detection |
| ``frame_count`` | ``(B,)`` int64 | frames seen |
| ``next_id`` | ``(B,)`` int64 | id of the next new track |
| ``slot_end`` | ``(B,)`` int64 | first never-used slot (births append here) |
| ``extra`` | ``(B, K, ...)`` | optional: the last matched detection's ``step(extra=)`` values |

Live tracks sit in slots ordered by creation (births append at ``slot_end``; a full bank is
compacted, order kept, and grows or raises): association sees tracks in creation order, as
AB3DMOT's list. The covariance keeps the constant-velocity structure (diagonal ``Q``, ``R``,
``P0``), so the filter runs on its 16 non-zero entries (:func:`trackenv.kalman.update_cv`).

Differentiable with respect to ``residuals`` (DMSTrack's learned covariances) and the boxes:
association indices are computed without gradients, every tensor in the graph is written out
of place (``torch.where``, ``index_put``, ``scatter``, ``gather``).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
import torch
from tensordict import TensorDict

from trackenv import association, geometry, kalman

__all__ = ["TrackerConfig", "init_state", "step", "tracking_loss", "live_boxes"]

_DTYPES = {"float32": torch.float32, "float64": torch.float64}
_ON_FULL = ("grow", "raise")

# integer fields packed side by side inside a step: (track_id, order, hits, age, since_update)
_INT_KEYS = ("track_id", "order", "hits", "age", "since_update")
_ID, _ORDER, _HITS, _AGE, _SINCE = range(len(_INT_KEYS))
_HIT_MUL = torch.tensor([1, 1, 1, 1, 0])  # an update keeps id/order/age, zeroes since_update
_HIT_ADD = torch.tensor([0, 0, 1, 0, 0])  # ... and adds a hit
_PREDICT_ADD = torch.tensor([0, 0, 0, 1, 1])  # a prediction ages the track
_N_FLOAT = kalman.DIM_X + kalman.N_PACKED + 1  # x (10), packed P (16), score (1)
_X, _PC, _SCORE = slice(0, 10), slice(10, 26), 26
_YAW = 3


def _positive_tuple(name: str, values, length: int) -> tuple[float, ...]:
    values = tuple(float(v) for v in values)
    if len(values) != length:
        raise ValueError(f"TrackerConfig.{name} needs {length} values, got {len(values)}")
    if not all(math.isfinite(v) and v > 0 for v in values):
        raise ValueError(f"TrackerConfig.{name} must be finite and > 0 ({values})")
    return values


@dataclass(frozen=True)
class TrackerConfig:
    """Every constant of the tracker; presets :meth:`preset` ``"ab3dmot"`` and ``"dmstrack"``.

    Covariances are diagonals: ``q_diag`` (Q, 10), ``p0_diag`` (default initial P, 10),
    ``r_diag`` (default R, 7). ``joseph``: Joseph-form covariance update (else ``(I - K H) P``).
    ``dtype``: ``"float64"`` or ``"float32"`` for the whole filter. ``metric``, ``algorithm``,
    ``threshold``: association (:mod:`trackenv.association`; distances are given as distances).
    ``min_hits``, ``max_age``: life cycle. ``capacity``: initial track slots per environment;
    ``on_full``: ``"grow"`` (double the slots) or ``"raise"`` when a frame's births do not fit.
    ``first_id``: id of an environment's first track. ``min_variance``: clamp of learned
    variances. ``affinity_dtype``: precision the affinity matrix is stored in before matching.
    """

    q_diag: tuple[float, ...] = (1.0,) * 7 + (0.01,) * 3
    p0_diag: tuple[float, ...] = (10.0,) * 7 + (10000.0,) * 3
    r_diag: tuple[float, ...] = (1.0,) * 7
    joseph: bool = True
    dtype: str = "float64"
    metric: str = "giou_3d"
    algorithm: str = "hungarian"
    threshold: float = -0.2
    min_hits: int = 3
    max_age: int = 2
    capacity: int = 64
    on_full: str = "grow"
    first_id: int = 1
    min_variance: float = 0.01
    affinity_dtype: str = "float32"

    def __post_init__(self):
        object.__setattr__(self, "q_diag", _positive_tuple("q_diag", self.q_diag, kalman.DIM_X))
        object.__setattr__(self, "p0_diag", _positive_tuple("p0_diag", self.p0_diag, kalman.DIM_X))
        object.__setattr__(self, "r_diag", _positive_tuple("r_diag", self.r_diag, kalman.DIM_Z))
        if self.dtype not in _DTYPES:
            raise ValueError(
                f"TrackerConfig.dtype must be one of {sorted(_DTYPES)} ({self.dtype!r})"
            )
        if self.affinity_dtype not in _DTYPES:
            raise ValueError(
                f"TrackerConfig.affinity_dtype must be one of {sorted(_DTYPES)}"
                f" ({self.affinity_dtype!r})"
            )
        if self.metric not in association.METRICS:
            raise ValueError(
                f"TrackerConfig.metric must be one of {association.METRICS} ({self.metric!r})"
            )
        if self.algorithm not in association.ALGORITHMS:
            raise ValueError(
                f"TrackerConfig.algorithm must be one of {association.ALGORITHMS}"
                f" ({self.algorithm!r})"
            )
        if not math.isfinite(self.threshold):
            raise ValueError(f"TrackerConfig.threshold must be finite ({self.threshold})")
        if self.metric in association.DISTANCE_METRICS and self.threshold <= 0:
            raise ValueError(
                f"TrackerConfig.threshold is a distance for metric {self.metric!r} and must be"
                f" > 0 ({self.threshold})"
            )
        if self.metric in association.OVERLAP_METRICS and not -1.0 <= self.threshold <= 1.0:
            raise ValueError(
                f"TrackerConfig.threshold of overlap metric {self.metric!r} must lie in"
                f" [-1, 1] ({self.threshold})"
            )
        for name, low in (("min_hits", 0), ("max_age", 1), ("capacity", 1)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ValueError(f"TrackerConfig.{name} must be an integer >= {low} ({value!r})")
        if isinstance(self.first_id, bool) or not isinstance(self.first_id, int):
            raise ValueError(f"TrackerConfig.first_id must be an integer ({self.first_id!r})")
        if self.on_full not in _ON_FULL:
            raise ValueError(f"TrackerConfig.on_full must be one of {_ON_FULL} ({self.on_full!r})")
        if not (math.isfinite(self.min_variance) and self.min_variance > 0):
            raise ValueError(f"TrackerConfig.min_variance must be > 0 ({self.min_variance})")
        if not isinstance(self.joseph, bool):
            raise ValueError(f"TrackerConfig.joseph must be a bool ({self.joseph!r})")

    @classmethod
    def preset(cls, name: str, **overrides) -> TrackerConfig:
        """``"ab3dmot"``: the CoBEVT / late-fusion baselines (float64, ``P0 = diag(10 x7,
        10000 x3)``, ``R = I7``, Joseph form). ``"dmstrack"``: the multi-sensor KF (float32,
        ``P0 = I10``, ``R = I7``, ``P = (I - K H) P``). Both: GIoU 3D, Hungarian, -0.2,
        ``min_hits = 3``, ``max_age = 2``, ``Q = diag(1 x7, 0.01 x3)``."""
        presets = {
            "ab3dmot": {},
            "dmstrack": {"p0_diag": (1.0,) * 10, "joseph": False, "dtype": "float32"},
        }
        if name not in presets:
            raise ValueError(f"unknown tracker preset {name!r}; expected one of {sorted(presets)}")
        return cls(**{**presets[name], **overrides})

    @classmethod
    def from_dict(cls, values: dict) -> TrackerConfig:
        """Build from a mapping (e.g. YAML); unknown keys are an error."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - names)
        if unknown:
            raise ValueError(f"unknown TrackerConfig fields {unknown}")
        return cls(**values)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def replace(self, **changes) -> TrackerConfig:
        return dataclasses.replace(self, **changes)

    @property
    def torch_dtype(self) -> torch.dtype:
        return _DTYPES[self.dtype]


# ----------------------------------------------------------------------------- state


def _empty_rows(config: TrackerConfig, batch: int, slots: int):
    """Float, int and alive rows of empty slots: ``x = 0``, ``P = P0``, ids -1."""
    dtype = config.torch_dtype
    fl = torch.zeros(batch, slots, _N_FLOAT, dtype=dtype)
    fl[..., kalman.DIM_X:kalman.DIM_X * 2] = torch.tensor(config.p0_diag, dtype=dtype)
    it = torch.zeros(batch, slots, len(_INT_KEYS), dtype=torch.int64)
    it[..., _ID] = -1
    it[..., _ORDER] = -1
    return fl, it, torch.zeros(batch, slots, dtype=torch.bool)


def init_state(batch_size: int, config: TrackerConfig, *,
               capacity: int | None = None) -> TensorDict:
    """A fresh tracker for ``batch_size`` environments: no tracks, ``frame_count = 0``."""
    if isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 1:
        raise ValueError(f"batch_size must be a positive integer ({batch_size!r})")
    slots = config.capacity if capacity is None else capacity
    if isinstance(slots, bool) or not isinstance(slots, int) or slots < 1:
        raise ValueError(f"capacity must be a positive integer ({capacity!r})")
    fl, it, alive = _empty_rows(config, batch_size, slots)
    counters = torch.zeros(batch_size, dtype=torch.int64)
    return _pack_state(
        {"fl": fl, "it": it, "alive": alive, "extra": {}, "frame_count": counters,
         "next_id": counters + config.first_id, "slot_end": counters.clone()},
        batch_size,
    )


def _pack_state(s: dict, batch: int) -> TensorDict:
    fl, it = s["fl"], s["it"]
    source = {
        "x": fl[..., _X],
        "P": kalman.unpack_covariance(fl[..., _PC]),
        "score": fl[..., _SCORE],
        "alive": s["alive"],
        "frame_count": s["frame_count"],
        "next_id": s["next_id"],
        "slot_end": s["slot_end"],
    }
    for i, key in enumerate(_INT_KEYS):
        source[key] = it[..., i]
    if s["extra"]:
        source["extra"] = TensorDict(s["extra"], batch_size=[batch, fl.shape[1]])
    return TensorDict(source, batch_size=[batch])


def _unpack_state(state: TensorDict) -> dict:
    fl = torch.cat(
        [state["x"], kalman.pack_covariance(state["P"]), state["score"].unsqueeze(-1)], -1
    )
    it = torch.stack([state[key] for key in _INT_KEYS], -1)
    extra = dict(state["extra"].items()) if "extra" in state.keys() else {}
    return {
        "fl": fl, "it": it, "alive": state["alive"], "extra": extra,
        "frame_count": state["frame_count"], "next_id": state["next_id"],
        "slot_end": state["slot_end"],
    }


def _compact_and_grow(s: dict, need: np.ndarray, config: TrackerConfig) -> dict:
    """Make room for ``need (B,)`` births per environment: compact (creation order kept), then
    grow the slots (``on_full = "grow"``) or raise."""
    slots = s["fl"].shape[1]
    alive = s["alive"]
    perm = torch.argsort((~alive).to(torch.int8), dim=1, stable=True)  # live slots first, in order
    s = dict(s)
    s["fl"] = s["fl"].gather(1, perm[..., None].expand_as(s["fl"]))
    s["it"] = s["it"].gather(1, perm[..., None].expand_as(s["it"]))
    s["alive"] = alive.gather(1, perm)
    s["extra"] = {
        k: v.gather(1, perm.reshape(perm.shape + (1,) * (v.dim() - 2)).expand_as(v))
        for k, v in s["extra"].items()
    }
    n_alive = s["alive"].sum(1)
    s["slot_end"] = n_alive
    required = int((n_alive.numpy() + need).max())
    if required > slots:
        if config.on_full == "raise":
            raise RuntimeError(
                f"track capacity {slots} exceeded: an environment needs {required} slots"
                " (TrackerConfig.on_full='raise')"
            )
        grown = max(2 * slots, required)
        batch = alive.shape[0]
        fl, it, empty = _empty_rows(config, batch, grown - slots)
        s["fl"] = torch.cat([s["fl"], fl.to(s["fl"].dtype)], 1)
        s["it"] = torch.cat([s["it"], it], 1)
        s["alive"] = torch.cat([s["alive"], empty], 1)
        s["extra"] = {
            k: torch.cat([v, v.new_zeros((batch, grown - slots) + v.shape[2:])], 1)
            for k, v in s["extra"].items()
        }
    return s


# ----------------------------------------------------------------------------- step


def _with_yaw(v, yaw):
    """``v (..., n)`` with column 3 replaced by ``yaw (...)`` (out of place)."""
    return torch.cat([v[..., :_YAW], yaw.unsqueeze(-1), v[..., _YAW + 1:]], -1)


def _gather_rows(values, index):
    """``values (B, D, ...)`` at ``index (B, K)`` -> ``(B, K, ...)``."""
    shape = index.shape + values.shape[2:]
    return values.gather(1, index.reshape(index.shape + (1,) * (values.dim() - 2)).expand(shape))


def _cav_update(s, c, matching, boxes, score, r_det, r_const, extra, config):
    """Update the tracks matched to CAV ``c``'s detections (out of place)."""
    matched_np = matching.trk_to_det >= 0
    if not matched_np.any():
        return s
    matched = torch.from_numpy(matched_np)
    index = torch.from_numpy(np.maximum(matching.trk_to_det, 0))
    fl = s["fl"]
    z = _gather_rows(boxes[:, c], index)  # (B, K, 7)
    r = r_const if r_det is None else _gather_rows(r_det[:, c], index)
    pre, obs = geometry.orientation_correction(fl[..., _YAW], z[..., _YAW])
    x, pc = kalman.update_cv(_with_yaw(fl[..., _X], pre), fl[..., _PC], _with_yaw(z, obs), r,
                             joseph=config.joseph)
    x = _with_yaw(x, geometry.wrap_angle(x[..., _YAW]))
    new = torch.cat([x, pc, _gather_rows(score[:, c], index).unsqueeze(-1)], -1)
    s = dict(s)
    s["fl"] = torch.where(matched.unsqueeze(-1), new, fl)
    it = s["it"]
    s["it"] = torch.where(matched.unsqueeze(-1), it * _HIT_MUL + _HIT_ADD, it)
    if extra:
        s["extra"] = {
            k: torch.where(
                matched.reshape(matched.shape + (1,) * (v.dim() - 2)),
                _gather_rows(extra[k][:, c], index).to(v.dtype), v,
            )
            for k, v in s["extra"].items()
        }
    return s


def _cav_births(s, c, matching, boxes, score, p0_det, p0_const, extra, config, det_track):
    """One new track per unmatched detection of CAV ``c``, appended in birth order."""
    n_new = matching.num_births
    if not n_new.any():
        return s
    env = np.repeat(np.arange(len(n_new)), n_new)
    rank = np.concatenate([np.arange(n) for n in n_new])
    det = matching.births[env, rank]
    slot_end = s["slot_end"].numpy()
    slot = slot_end[env] + rank
    det_track[env, c, det] = slot
    env_t, det_t, slot_t = (torch.from_numpy(v) for v in (env, det, slot))
    fl = s["fl"]
    z = boxes[env_t, c, det_t]  # (M, 7)
    p0 = p0_const.expand(len(env), -1) if p0_det is None else p0_det[env_t, c, det_t]
    x0 = torch.cat([z, z.new_zeros(len(env), kalman.DIM_X - kalman.DIM_Z)], -1)
    pc0 = torch.cat([p0, p0.new_zeros(len(env), kalman.N_PACKED - kalman.DIM_X)], -1)
    row = torch.cat([x0, pc0, score[env_t, c, det_t].unsqueeze(-1)], -1).to(fl.dtype)
    new_id = s["next_id"][env_t] + torch.from_numpy(rank)
    order = new_id - config.first_id
    ones = torch.ones_like(new_id)
    it_row = torch.stack([new_id, order, ones, 0 * ones, 0 * ones], -1)
    s = dict(s)
    s["fl"] = fl.index_put((env_t, slot_t), row)
    s["it"] = s["it"].index_put((env_t, slot_t), it_row)
    s["alive"] = s["alive"].index_put((env_t, slot_t), torch.ones_like(env_t, dtype=torch.bool))
    if extra:
        s["extra"] = {
            k: v.index_put((env_t, slot_t), extra[k][env_t, c, det_t].to(v.dtype))
            for k, v in s["extra"].items()
        }
    added = torch.from_numpy(n_new)
    s["next_id"] = s["next_id"] + added
    s["slot_end"] = s["slot_end"] + added
    return s


def _ensure_extra(s: dict, extra, batch: int) -> dict:
    if not extra:
        return s
    missing = [k for k in extra if k not in s["extra"]]
    if not missing:
        return s
    slots = s["fl"].shape[1]
    s = dict(s)
    s["extra"] = dict(s["extra"])
    for k in missing:
        v = extra[k]
        s["extra"][k] = v.new_zeros((batch, slots) + tuple(v.shape[3:]))
    return s


def step(state: TensorDict, boxes, score, mask, config: TrackerConfig, *, residuals=None,
         extra=None):
    """Process one frame; returns ``(new_state, out)``.

    ``boxes (B, C, D, 7)`` internal order ``(x, y, z, ry, l, w, h)``, ``score (B, C, D)``,
    ``mask (B, C, D)`` bool (valid detections; padding may be anywhere), CAV 0 the receiver.
    ``residuals (B, C, D, 10)`` or None: DMSTrack's per-detection covariance residuals ``s``;
    a track born from a detection starts with ``P0 = diag(d)``, a detection updates with
    ``R = diag(d_R)`` (:func:`trackenv.kalman.diagonal_from_residuals`); None uses the config's
    ``p0_diag`` / ``r_diag``. ``extra``: mapping of per-detection tensors ``(B, C, D, ...)``
    carried into the state as the values of each track's last matched detection.

    ``out`` (batch ``[B]``): ``emit (B, K)`` the output rule (write emitted tracks in decreasing
    ``order``); ``box (B, K, 7)`` every slot's current box (posterior if updated this frame,
    prior if coasting; differentiable); ``track_id``, ``score``, ``order (B, K)``; ``alive (B, K)``
    the live tracks before this frame's deaths (what the training loss sees);
    ``det_track (B, C, D)`` the slot each detection updated or created (-1: padding);
    ``det_born (B, C, D)`` whether it created a track; ``extra`` the carried values.
    """
    s = _unpack_state(state)
    batch, n_cav, n_det = mask.shape
    dtype = config.torch_dtype
    boxes = boxes.to(dtype)
    score = score.to(dtype)
    mask_np = mask.detach().cpu().numpy().astype(bool)
    s = _ensure_extra(s, extra, batch)
    need = mask_np.sum((1, 2))
    if (s["slot_end"].numpy() + need > s["fl"].shape[1]).any():
        s = _compact_and_grow(s, need, config)
    if residuals is None:
        p0_det = r_det = None
    else:
        residuals = residuals.to(dtype)
        p0_det = kalman.diagonal_from_residuals(residuals, config.p0_diag,
                                                min_variance=config.min_variance)
        r_det = kalman.diagonal_from_residuals(residuals[..., :kalman.DIM_Z], config.r_diag,
                                               min_variance=config.min_variance)
    p0_const = torch.tensor(config.p0_diag, dtype=dtype)
    r_const = torch.tensor(config.r_diag, dtype=dtype)
    q = torch.tensor(config.q_diag, dtype=dtype)

    # frame_count += 1; predict every track (since_update += 1, age += 1)
    s["frame_count"] = s["frame_count"] + 1
    fl = s["fl"]
    x, pc = kalman.predict_cv(fl[..., _X], fl[..., _PC], q)
    x = _with_yaw(x, geometry.wrap_angle(x[..., _YAW]))
    s["fl"] = torch.cat([x, pc, fl[..., _SCORE:]], -1)
    s["it"] = s["it"] + _PREDICT_ADD * s["alive"].unsqueeze(-1)

    det_track = np.full((batch, n_cav, n_det), -1, dtype=np.int64)
    det_born = np.zeros((batch, n_cav, n_det), dtype=bool)
    affinity_dtype = np.float32 if config.affinity_dtype == "float32" else np.float64
    for c in range(n_cav):
        if not mask_np[:, c].any():
            continue
        fl_np = s["fl"].detach().numpy()
        trk_var = det_var = None
        if config.metric == "mahalanobis":
            trk_var = fl_np[..., kalman.DIM_X:kalman.DIM_X + kalman.DIM_Z]
            det_var = (r_const.expand(batch, n_det, -1) if r_det is None else r_det[:, c])
        matching = association.associate(
            boxes[:, c], mask_np[:, c], fl_np[..., :kalman.DIM_Z], s["alive"].numpy(),
            metric=config.metric, threshold=config.threshold, algorithm=config.algorithm,
            det_var=det_var, trk_var=trk_var, affinity_dtype=affinity_dtype,
        )
        det_track[:, c] = matching.det_to_trk
        s = _cav_update(s, c, matching, boxes, score, r_det, r_const, extra, config)
        s = _cav_births(s, c, matching, boxes, score, p0_det, p0_const, extra, config, det_track)
        det_born[:, c] = det_track[:, c] >= 0
        det_born[:, c] &= matching.det_to_trk < 0

    # output rule, then deaths
    it = s["it"]
    alive = s["alive"]
    since = it[..., _SINCE]
    young = (s["frame_count"] <= config.min_hits).unsqueeze(-1)
    recent = since < config.max_age
    emit = alive & recent & ((it[..., _HITS] >= config.min_hits) | young)
    fl = s["fl"]
    out = {
        "emit": emit, "box": fl[..., :kalman.DIM_Z], "track_id": it[..., _ID],
        "score": fl[..., _SCORE], "order": it[..., _ORDER], "alive": alive,
        "det_track": torch.from_numpy(det_track), "det_born": torch.from_numpy(det_born),
    }
    if s["extra"]:
        out["extra"] = TensorDict(dict(s["extra"]), batch_size=list(alive.shape))
    s["alive"] = alive & recent
    return _pack_state(s, batch), TensorDict(out, batch_size=[batch])


# ----------------------------------------------------------------------------- training loss


def live_boxes(state_or_out: TensorDict):
    """``(box (B, K, 7), live (B, K))`` of a state (its live tracks) or a step output (the
    tracks alive before that frame's deaths)."""
    if "box" in state_or_out.keys():
        return state_or_out["box"], state_or_out["alive"]
    return state_or_out["x"][..., :kalman.DIM_Z], state_or_out["alive"]


def _greedy_pairs(dist: np.ndarray, gate: float) -> np.ndarray:
    """Greedy one-to-one pairs of a ``(G, N)`` distance matrix closer than ``gate``."""
    n_trk = dist.shape[1]
    flat = dist.reshape(-1)
    order = np.argsort(flat, kind="stable")
    order = order[flat[order] < gate]
    used_g, used_t, pairs = set(), set(), []
    for f in order.tolist():
        g, t = divmod(f, n_trk)
        if g in used_g or t in used_t:
            continue
        used_g.add(g)
        used_t.add(t)
        pairs.append((g, t))
    return np.asarray(pairs, dtype=np.int64).reshape(-1, 2)


def tracking_loss(state_or_out: TensorDict, gt_boxes, gt_mask, *, gate: float = 4.0):
    """DMSTrack's regression loss of one frame; returns ``(sum (B,), pairs (B,) int64)``.

    Ground-truth boxes ``gt_boxes (B, G, 7)`` (internal order, ``gt_mask (B, G)``) are matched
    greedily to the live tracks by BEV centre distance (without gradients); each pair closer
    than ``gate`` metres adds ``|| gt - track ||_2`` over the 7-vector, the ground truth's yaw
    orientation-corrected against the track's wrapped yaw (as DMSTrack does). The default gate
    is 4 m, the value of the released DMSTrack code that produced its published numbers and
    checkpoint (the paper's text says 2 m). Divide the sum over a sub-sequence by its pairs.
    """
    if not (math.isfinite(gate) and gate > 0):
        raise ValueError(f"gate must be a positive distance ({gate})")
    box, live = live_boxes(state_or_out)
    gt_boxes = gt_boxes.to(box.dtype)
    batch = box.shape[0]
    with torch.no_grad():
        dist = geometry.pairwise(geometry.center_distance_bev, gt_boxes.detach(),
                                 box.detach()).numpy()
    live_np, gt_np = live.numpy(), gt_mask.detach().numpy().astype(bool)
    envs, gts, trks = [], [], []
    for b in range(batch):
        g_idx, t_idx = np.flatnonzero(gt_np[b]), np.flatnonzero(live_np[b])
        pairs = _greedy_pairs(dist[b][np.ix_(g_idx, t_idx)], gate)
        envs.append(np.full(len(pairs), b))
        gts.append(g_idx[pairs[:, 0]])
        trks.append(t_idx[pairs[:, 1]])
    env = torch.from_numpy(np.concatenate(envs).astype(np.int64))
    gi = torch.from_numpy(np.concatenate(gts).astype(np.int64))
    ti = torch.from_numpy(np.concatenate(trks).astype(np.int64))
    gt, trk = gt_boxes[env, gi], box[env, ti]
    obs = geometry.wrap_angle(trk[..., _YAW])
    pre, _ = geometry.orientation_correction(gt[..., _YAW], obs)
    diff = _with_yaw(gt, pre) - _with_yaw(trk, obs)
    per_pair = torch.linalg.vector_norm(diff, dim=-1)
    total = box.new_zeros(batch).index_add(0, env, per_pair)
    count = torch.zeros(batch, dtype=torch.int64).index_add(0, env, torch.ones_like(env))
    return total, count
