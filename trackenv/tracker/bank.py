"""The track bank: named, padded arrays over ``K`` slots per environment, numpy or torch.

:class:`TrackBank` holds these arrays (``B`` environments, ``K`` slots), all of one backend
(:mod:`trackenv.backend`: numpy on the inference path, torch on the gradient path):

| field | shape | meaning |
|---|---|---|
| ``x`` | ``(B, K, n)`` | state: the box ``(x, y, z, ry, l, w, h)``, then the motion's (1) |
| ``Pc`` | ``(B, K, 16)`` / ``(B, K, n, n)`` | covariance: packed (``cv``, (2)) or dense (others) |
| ``score`` | ``(B, K)`` | confidence: the last / mean / max / refined matched detection score |
| ``alive`` | ``(B, K)`` bool | slot holds a track |
| ``track_id`` | ``(B, K)`` int64 | id (``first_id`` + creation index); -1 in empty slots |
| ``order`` | ``(B, K)`` int64 | creation index within the environment; -1 in empty slots |
| ``hits``, ``age``, ``since_update`` | ``(B, K)`` int64 | AB3DMOT's counters |
| ``cavs`` | ``(B, K)`` int64 | bit ``c`` set once CAV ``c`` has matched the track |
| ``frame_count`` | ``(B,)`` int64 | frames seen |
| ``next_id`` | ``(B,)`` int64 | id of the next new track |
| ``slot_end`` | ``(B,)`` int64 | first never-used slot (births append here) |
| ``extra`` | dict of ``(B, K, ...)`` | the last matched detection's ``step(extra=)`` values |

(1) ``vx, vy, vz`` for constant velocity (``n = 10``), other entries for the other motion models
(:mod:`trackenv.tracker.motion_models`); (2) :func:`trackenv.kalman.pack_covariance`.

Its methods are the tracker's operations on the bank: :meth:`~TrackBank.predict`,
:meth:`~TrackBank.update`, :meth:`~TrackBank.birth`, :meth:`~TrackBank.output`,
:meth:`~TrackBank.compact`; :mod:`trackenv.tracker.step` strings them into a frame. Each hot
operation has a compiled form (numpy, :mod:`trackenv.tracker.bank_kernels`) beside its array
form (torch, differentiable), both in :mod:`trackenv.tracker.bank_forms`, and the backend
chooses (:meth:`trackenv.backend.Backend.form`); both give the same bits.

Contract: a bank method never changes the arrays of the bank it is called on, nor the arrays it
is given; it returns a new bank. The one exception is a *fresh* bank (``fresh=True``), which
:meth:`~TrackBank.predict` returns: its slot arrays (and ``extra``'s) were allocated in this
frame and no one else holds them, so on numpy :meth:`~TrackBank.update` and
:meth:`~TrackBank.birth` of a fresh bank write their results into those arrays (the compiled
loops, no copy per CAV) and hand them on to the bank they return. A fresh bank is therefore
used once, as the step uses it (predict, then update and birth per CAV, then the output and the
deaths, which return a bank that is not fresh). The torch path never writes in place.

Live tracks sit in slots ordered by creation (births append at ``slot_end``; a full bank is
compacted, order kept, and grows or raises): association sees tracks in creation order, as
AB3DMOT's list. The TensorDict state of :func:`trackenv.tracker.step` holds the same keys
(``extra`` a nested TensorDict) and shares the arrays' memory (:meth:`~TrackBank.to_tensordict`).
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from trackenv import kalman
from trackenv.backend import NUMPY, Backend, backend_for, to_torch
from trackenv.geometry import ego_motion
from trackenv.tracker import bank_kernels as kernels
from trackenv.tracker import confidence, dense_kalman, immortal
from trackenv.tracker import track_decisions as decisions
from trackenv.tracker.bank_forms import FORMS, SLOT_KEYS, empty_slots
from trackenv.tracker.step_inputs import CavDetections, FilterConstants

if TYPE_CHECKING:
    from tensordict import TensorDict

    from trackenv.tracker.tracker_config import TrackerConfig

__all__ = ["TrackBank"]

ENV_KEYS = ("frame_count", "next_id", "slot_end")
_DICT_KEYS = frozenset(SLOT_KEYS + ENV_KEYS + ("extra",))
SHRINK_FROM = 4  # shrunk: only a bank grown to this many times its configured capacity


@dataclass(frozen=True)
class TrackBank:
    """The tracks of ``B`` environments in ``K`` slots each (shapes: the module docstring)."""

    x: Any
    """``(B, K, n)`` states (``n = 10`` for constant velocity)"""
    Pc: Any
    """``(B, K, 16)`` packed covariances (constant velocity) or ``(B, K, n, n)`` dense ones"""
    score: Any
    """``(B, K)`` confidences"""
    alive: Any
    """``(B, K)`` bool: the slot holds a track"""
    track_id: Any
    """``(B, K)`` int64 ids, -1 in empty slots"""
    order: Any
    """``(B, K)`` int64 creation indices, -1 in empty slots"""
    hits: Any
    """``(B, K)`` int64 matched detections"""
    age: Any
    """``(B, K)`` int64 frames since birth"""
    since_update: Any
    """``(B, K)`` int64 frames since the last match"""
    cavs: Any
    """``(B, K)`` int64 bit set of the CAVs that matched the track"""
    frame_count: Any
    """``(B,)`` int64 frames seen"""
    next_id: Any
    """``(B,)`` int64 id of the next new track"""
    slot_end: Any
    """``(B,)`` int64 first never-used slot"""
    extra: dict = field(default_factory=dict)
    """``(B, K, ...)`` the last matched detection's carried values, by name"""
    fresh: bool = field(default=False, repr=False, compare=False)
    """the slot arrays were allocated in this frame (see the module docstring's contract)"""

    def __post_init__(self):
        batch, slots = tuple(self.alive.shape)
        arrays = [(k, getattr(self, k)) for k in SLOT_KEYS]
        for name, array in arrays + [(f"extra[{k!r}]", v) for k, v in self.extra.items()]:
            if tuple(array.shape[:2]) != (batch, slots):
                raise ValueError(f"TrackBank.{name} must have the slots' shape (B, K) = "
                                 f"{(batch, slots)} first, got {tuple(array.shape)}")
        for key in ENV_KEYS:
            if tuple(getattr(self, key).shape) != (batch,):
                raise ValueError(f"TrackBank.{key} must have shape (B,) = ({batch},), got "
                                 f"{tuple(getattr(self, key).shape)}")

    # ------------------------------------------------------------------------- construction

    @classmethod
    def empty(cls, batch: int, config: TrackerConfig, *, capacity: int | None = None,
              xp: Backend = NUMPY) -> TrackBank:
        """A bank of ``batch`` environments with ``capacity`` (``config.capacity``) empty slots
        and ``frame_count = 0``."""
        if isinstance(batch, bool) or not isinstance(batch, int) or batch < 1:
            raise ValueError(f"batch_size must be a positive integer ({batch!r})")
        slots = config.capacity if capacity is None else capacity
        if isinstance(slots, bool) or not isinstance(slots, int) or slots < 1:
            raise ValueError(f"capacity must be a positive integer ({capacity!r})")
        counters = np.zeros(batch, dtype=np.int64)
        arrays = {**empty_slots(config, batch, slots), "frame_count": counters,
                  "next_id": counters + config.first_id, "slot_end": counters.copy()}
        return cls(**{k: xp.asarray(v) for k, v in arrays.items()})

    @classmethod
    def from_dict(cls, arrays: dict) -> TrackBank:
        """The bank of a dict of its fields (the arrays, not copied)."""
        if arrays.keys() != _DICT_KEYS:
            raise ValueError(f"a bank dict has the keys {sorted(_DICT_KEYS)}, got "
                             f"{sorted(arrays)}")
        bank = object.__new__(cls)
        bank.__dict__.update(arrays, fresh=False)
        return bank

    def to_dict(self) -> dict:
        """The fields as a dict (the arrays, not copied; ``fresh`` left out)."""
        out = self.__dict__.copy()
        del out["fresh"]
        out.pop("xp", None)  # the cached backend
        return out

    @classmethod
    def from_tensordict(cls, state: TensorDict, xp: Backend = NUMPY) -> TrackBank:
        """The bank of a TensorDict state (:meth:`to_tensordict`): its tensors (``xp`` torch)
        or numpy views of them."""
        arrays = {k: xp.asarray(state.get(k)) for k in SLOT_KEYS + ENV_KEYS}
        extra = state.get("extra", None)
        arrays["extra"] = {} if extra is None else {k: xp.asarray(v) for k, v in extra.items()}
        return cls.from_dict(arrays)

    @classmethod
    def of(cls, state, xp: Backend = NUMPY) -> TrackBank:
        """The bank ``state`` holds, on backend ``xp``: a :class:`TrackBank` (the env state's
        ``"tracker"`` on the numpy path; itself where it is on ``xp``) or its TensorDict form
        (the torch path, :meth:`to_tensordict`)."""
        bank = state if isinstance(state, TrackBank) else cls.from_tensordict(state, xp)
        return bank if bank.xp is xp else bank.to_backend(xp)

    def to_tensordict(self) -> TensorDict:
        """The bank as a TensorDict with batch ``[B]`` (sharing the arrays' memory)."""
        from tensordict import TensorDict  # here: it imports torch._dynamo, ~2 s the CLI skips

        batch, slots = tuple(self.alive.shape)
        source = {k: to_torch(getattr(self, k)) for k in SLOT_KEYS + ENV_KEYS}
        if self.extra:
            source["extra"] = TensorDict({k: to_torch(v) for k, v in self.extra.items()},
                                         batch_size=[batch, slots])
        return TensorDict(source, batch_size=[batch])

    def to_backend(self, xp: Backend) -> TrackBank:
        """The bank on backend ``xp`` (numpy: detached views of tensors; torch: tensors sharing
        the arrays' memory)."""
        arrays = {k: xp.asarray(v) for k, v in self.to_dict().items() if k != "extra"}
        return TrackBank.from_dict({**arrays, "extra": {k: xp.asarray(v)
                                                        for k, v in self.extra.items()}})

    def replace(self, **changes) -> TrackBank:
        """A new bank with some fields replaced (validated)."""
        return dataclasses.replace(self, **changes)

    def _replace(self, **changes) -> TrackBank:
        """:meth:`replace` without validation: the step's own fast path (a bank per
        operation)."""
        bank = object.__new__(TrackBank)
        bank.__dict__.update(self.__dict__, **changes)
        return bank

    # ------------------------------------------------------------------------- views

    @functools.cached_property
    def xp(self) -> Backend:
        """The backend of the arrays (found once per bank; :meth:`_replace` passes it on)."""
        return backend_for(self.x)

    @property
    def capacity(self) -> int:
        """``K``, the slots per environment."""
        return self.x.shape[1]

    def slot_arrays(self) -> dict:
        """The ``(B, K, ...)`` arrays by name (:data:`SLOT_KEYS`), e.g. for
        :func:`trackenv.tracker.existence_features`."""
        return {k: getattr(self, k) for k in SLOT_KEYS}

    def covariance(self):
        """The dense covariance ``P (B, K, n, n)``: ``Pc`` unpacked (``cv``) or as it is."""
        return kalman.unpack_covariance(self.Pc) if self.Pc.ndim == 3 else self.Pc

    # ------------------------------------------------------------------------- operations

    def with_extra(self, extra: dict) -> TrackBank:
        """Slots for every key of the per-detection values ``extra`` ``(B, C, D, ...)`` (zeros
        until a detection carries a value)."""
        missing = [k for k in extra if k not in self.extra]
        if not missing:
            return self
        batch, slots = tuple(self.alive.shape)
        carried = dict(self.extra)
        for k in missing:
            carried[k] = self.xp.zeros((batch, slots) + tuple(extra[k].shape[3:]),
                                       extra[k].dtype)
        return self._replace(extra=carried)

    def terminated(self, kill: np.ndarray) -> TrackBank:
        """The tracks of ``kill (B, K)`` (numpy bool) dead: ``alive &= ~kill``."""
        return self._replace(alive=self.alive & self.xp.asarray(~kill))

    def compact(self, need: np.ndarray, config: TrackerConfig) -> TrackBank:
        """Room for ``need (B,)`` births per environment: the live slots first (creation order
        kept), then more slots (``on_full = "grow"``: at least double) or a RuntimeError."""
        xp, slots = self.xp, self.capacity
        alive = xp.numpy(self.alive)
        perm = np.argsort(~alive, axis=1, kind="stable")  # live slots first, in slot order
        moved = {k: xp.gather_slots(getattr(self, k), perm) for k in SLOT_KEYS}
        n_alive = alive.sum(1)
        bank = self._replace(**moved, extra={k: xp.gather_slots(v, perm)
                                             for k, v in self.extra.items()},
                             slot_end=xp.asarray(n_alive.astype(np.int64)), fresh=False)
        required = int((n_alive + need).max())
        if required <= slots:
            return bank
        if config.on_full == "raise":
            raise RuntimeError(f"track capacity {slots} exceeded: an environment needs "
                               f"{required} slots (TrackerConfig.on_full='raise')")
        return bank._grown(max(2 * slots, required), config)

    def _grown(self, slots: int, config: TrackerConfig) -> TrackBank:
        """The bank with empty slots appended up to ``slots``."""
        xp, batch, more = self.xp, self.x.shape[0], slots - self.capacity
        empty = empty_slots(config, batch, more)
        grown = {k: xp.cat_slots(getattr(self, k), xp.asarray(empty[k])) for k in SLOT_KEYS}
        extra = {k: xp.cat_slots(v, xp.zeros((batch, more) + tuple(v.shape[2:]), v.dtype))
                 for k, v in self.extra.items()}
        return self._replace(**grown, extra=extra)

    def shrunk(self, config: TrackerConfig) -> TrackBank:
        """The bank in fewer slots once most of them are dead (a crowd of tracks has died):
        grown to at least ``SHRINK_FROM`` times ``config.capacity`` (an ordinary bank, grown
        once or twice, is left alone: it would shrink and grow again frame after frame) and
        with live tracks in under a quarter of every environment's slots, :meth:`compact`
        (creation order kept) into ``max(2 * live, config.capacity)`` slots; else itself. A
        later step grows it again where births need the room."""
        if self.capacity < SHRINK_FROM * config.capacity:
            return self
        alive = self.xp.numpy(self.alive)
        live = int(alive.sum(1).max(initial=0))
        slots = max(2 * live, config.capacity)
        if 4 * live >= self.capacity or slots >= self.capacity:
            return self
        bank = self.compact(np.zeros(len(alive), dtype=np.int64), config)
        return bank._replace(**{k: getattr(bank, k)[:, :slots] for k in SLOT_KEYS},
                             extra={k: v[:, :slots] for k, v in bank.extra.items()})

    def predict(self, consts: FilterConstants) -> TrackBank:
        """New frame: ``frame_count += 1``; ``x = F x`` (yaw wrapped), ``P = F P F^T + Q``;
        ``age += 1``, ``since_update += 1`` for live tracks. Returns a fresh bank (new slot
        arrays throughout)."""
        forms = FORMS[consts.model.dense]["predict"]
        x, pc, copies = self.xp.form(*forms)(self, consts)
        return self._replace(frame_count=self.frame_count + 1, x=x, Pc=pc, **copies,
                             age=self.age + self.alive,
                             since_update=self.since_update + self.alive, fresh=True)

    def decayed(self, factor: float, step: float) -> TrackBank:
        """The confidences decayed, ``c <- factor c - step`` (clipped at 0 when ``step > 0``;
        :func:`trackenv.tracker.confidence.decay`; a new ``score``, freshness kept)."""
        return self._replace(score=confidence.decay(self.score, factor, step))

    def moved(self, ego, consts: FilterConstants | None = None) -> TrackBank:
        """The live tracks moved by the receiver's motion ``ego (B, 5)``
        (:func:`trackenv.geometry.ego_motion.move_states`; a new ``x``; ``consts``' motion
        model, None: constant velocity). A dense covariance turns with the ground plane
        (:func:`trackenv.tracker.dense_kalman.rotated_covariance`); the packed one is kept."""
        model = None if consts is None else consts.model
        if model is None or not model.dense:
            return self._replace(x=ego_motion.move_states(self.x, self.alive, ego))
        return self._replace(
            x=ego_motion.move_states(self.x, self.alive, ego, pairs=model.ground_pairs),
            Pc=dense_kalman.rotated_covariance(self.Pc, self.alive, ego, model.ground_pairs))

    def update(self, t2d: np.ndarray, dets: CavDetections, consts: FilterConstants
               ) -> TrackBank:
        """The Kalman update of each slot ``(b, k)`` with ``d = t2d[b, k] >= 0`` (numpy ``(B,
        K)``, -1: none) by the detection ``dets.boxes[b, d]`` (``R = diag(dets.r[b, d])``):
        orientation correction, update, yaw wrap, confidence (``score_mode``), ``hits += 1``,
        ``since_update = 0``, ``cavs |= 1 << dets.cav``, the carried ``extra``."""
        env, slot = np.nonzero(t2d >= 0)
        if not len(env):
            return self
        det = t2d[env, slot]
        forms = FORMS[consts.model.dense]["update"]
        bank = self.xp.form(*forms)(self, t2d, (env, slot, det), dets, consts)
        return bank._put_extra((env, slot), det, dets)

    def birth(self, env: np.ndarray, det: np.ndarray, dets: CavDetections,
              consts: FilterConstants) -> tuple[TrackBank, np.ndarray]:
        """One new track per detection ``dets[env[m], det[m]]`` (``env`` ascending, birth order
        within an environment), appended at ``slot_end`` with the next ids: ``x0 = (z, 0, 0,
        0)``, ``P0 = diag(dets.p0)``, one hit. Returns ``(bank, slot (M,))``."""
        xp = self.xp
        slot, new_id, added = kernels.appended(env, xp.numpy(self.slot_end),
                                               xp.numpy(self.next_id))
        forms = FORMS[consts.model.dense]["birth"]
        bank = xp.form(*forms)(self, (env, det, slot, new_id), dets, consts)
        bank = bank._put_extra((env, slot), det, dets)
        added = xp.asarray(added)
        return bank._replace(next_id=bank.next_id + added, slot_end=bank.slot_end + added), slot

    def _put_extra(self, index, det: np.ndarray, dets: CavDetections) -> TrackBank:
        """Slots ``index = (env, slot)`` take the carried values of the detections ``det``."""
        if not dets.extra:
            return self
        return self.xp.form(*FORMS["put_extra"])(self, index, det, dets)

    def output(self, config: TrackerConfig, action: dict | None = None) -> dict:
        """The output rule: which tracks this frame emits and with what score (``action``: the
        life-cycle decisions, :func:`trackenv.tracker.track_decisions.bank_action`; ``confirm``
        counts as enough hits, ``score`` moves the score). Returns the step's ``out`` without
        ``det_track`` / ``det_born`` (:func:`trackenv.tracker.step`)."""
        since, alive = self.since_update, self.alive
        young = (self.frame_count <= config.min_hits)[:, None]
        recent = immortal.recent(since, self.score, max_age=config.max_age,
                                 immortal=config.immortal, coast_min_score=config.coast_min_score)
        confirmed = self.hits >= config.min_hits
        if action is not None:
            confirmed = confirmed | self.xp.asarray(action["confirm"])
        emit = alive & recent & (confirmed | young)
        if not config.emit_coasting:
            emit = emit & (since == 0)
        score = decisions.output_score(self.slot_arrays(), config,
                                       residual=None if action is None else action["score"])
        return {"emit": emit, "box": self.x[..., :kalman.DIM_Z], "track_id": self.track_id,
                "score": score, "order": self.order, "alive": alive, "extra": dict(self.extra)}

    def deaths(self, config: TrackerConfig) -> TrackBank:
        """The bank after this frame's deaths, ``alive &= since_update < max_age`` (or by
        confidence: :func:`trackenv.tracker.immortal.survives`; not fresh: the caller holds
        it)."""
        survives = immortal.survives(self.since_update, self.score, max_age=config.max_age,
                                     immortal=config.immortal, death_score=config.death_score)
        return self._replace(alive=self.alive & survives, fresh=False)

    def _writable(self, keys) -> TrackBank:
        """This bank if fresh; else one with copies of the arrays ``keys`` (numpy: for a
        compiled form to write into)."""
        if self.fresh:
            return self
        return self._replace(**{k: getattr(self, k).copy() for k in keys})


